/* Board bring-up for the sender (hal_esp32.cpp): I2C, UART2, Wi-Fi/ESP-NOW. */
#ifndef SENDER_HW_H
#define SENDER_HW_H
#include "sender_logic.h"

void sender_hw_begin(sender_t *s);
void sender_hw_debug(const sender_t *s, uint32_t now);
#endif
