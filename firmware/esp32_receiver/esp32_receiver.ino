// dronesem ESP32 receiver: ESP-NOW from the sender to USB serial as
// docs/architecture.md section 7 frames, MAVLink frames from the laptop back over ESP-NOW, and a
// link status frame every second. Logic in receiver_logic.c (host-tested).
#include "receiver_hw.h"
#include "receiver_logic.h"

static receiver_t g_receiver;

void setup() {
    receiver_init(&g_receiver, millis());
    receiver_hw_begin(&g_receiver);
}

void loop() { receiver_step(&g_receiver, millis()); }
