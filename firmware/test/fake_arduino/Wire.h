#pragma once
#include "Arduino.h"
class TwoWire {
  public:
    bool begin(int sda, int scl, uint32_t frequency);
    void beginTransmission(uint8_t address);
    size_t write(uint8_t data);
    uint8_t endTransmission(bool sendStop = true);
    uint8_t requestFrom(uint8_t address, uint8_t size);
    int read(void);
};
extern TwoWire Wire;
