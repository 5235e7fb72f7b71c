#pragma once
#include "Arduino.h"
#define WIFI_STA 1
class WiFiClass {
  public:
    bool mode(int m);
    bool disconnect(bool wifioff = false);
    String macAddress(void);
};
extern WiFiClass WiFi;
