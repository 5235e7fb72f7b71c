/* Declarations only: enough of the Arduino-ESP32 core for `make -C firmware check-hal`
 * to compile the sketches' hardware layers on the host (never linked or run). */
#pragma once
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#define HIGH 0x1
#define LOW 0x0
#define OUTPUT 0x03
#define SERIAL_8N1 0x800001c

uint32_t millis(void);
void delay(uint32_t ms);
void pinMode(uint8_t pin, uint8_t mode);
void digitalWrite(uint8_t pin, uint8_t val);

class String {
  public:
    const char *c_str() const;
};

class HardwareSerial {
  public:
    void begin(unsigned long baud, uint32_t config = SERIAL_8N1, int8_t rxPin = -1, int8_t txPin = -1);
    size_t setRxBufferSize(size_t n);
    size_t setTxBufferSize(size_t n);
    int available(void);
    int availableForWrite(void);
    size_t readBytes(uint8_t *buffer, size_t length);
    size_t write(const uint8_t *buffer, size_t size);
    size_t printf(const char *format, ...) __attribute__((format(printf, 2, 3)));
    size_t println(const char *s);
};
extern HardwareSerial Serial;
extern HardwareSerial Serial2;

class EspClass {
  public:
    void restart(void);
};
extern EspClass ESP;

typedef struct { int owner; } portMUX_TYPE;
#define portMUX_INITIALIZER_UNLOCKED {0}
void portENTER_CRITICAL(portMUX_TYPE *mux);
void portEXIT_CRITICAL(portMUX_TYPE *mux);
