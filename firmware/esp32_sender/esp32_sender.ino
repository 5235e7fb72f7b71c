// dronesem ESP32 sender: six ToF sensors and an MPU6050 sampled every 10 ms and
// sent over ESP-NOW; the flight controller's MAVLink relayed both ways.
// The logic lives in sender_logic.c (host-tested); hardware in hal_esp32.cpp.
#include "sender_hw.h"
#include "sender_logic.h"

static sender_t g_sender;

void setup() {
    sender_hw_begin(&g_sender);
    sender_init(&g_sender);
}

void loop() {
    uint32_t now = millis();
    sender_step(&g_sender, now);
    sender_hw_debug(&g_sender, now);
}
