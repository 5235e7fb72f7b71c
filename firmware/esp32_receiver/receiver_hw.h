/* Board bring-up for the receiver (hal_esp32.cpp): USB serial, Wi-Fi/ESP-NOW. */
#ifndef RECEIVER_HW_H
#define RECEIVER_HW_H
#include "receiver_logic.h"

void receiver_hw_begin(receiver_t *r);
#endif
