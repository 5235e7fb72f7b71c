#pragma once
#define ESP_IDF_VERSION_VAL(major, minor, patch) (((major) << 16) | ((minor) << 8) | (patch))
#ifndef FAKE_IDF_MINOR
#define FAKE_IDF_MINOR 5
#endif
#define ESP_IDF_VERSION ESP_IDF_VERSION_VAL(5, FAKE_IDF_MINOR, 0)
