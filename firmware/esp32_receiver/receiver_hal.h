/*
 * The receiver's hardware, as the logic sees it. hal_esp32.cpp implements it on
 * the ESP32 (USB Serial, ESP-NOW); firmware/test/fake_hal.c on the host.
 * Every call is non-blocking.
 */
#ifndef RECEIVER_HAL_H
#define RECEIVER_HAL_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

uint32_t rhal_millis(void);
/* USB serial to the laptop: whatever is waiting / whatever fits in the TX buffer. */
size_t rhal_usb_read(uint8_t *dst, size_t max);
size_t rhal_usb_write(const uint8_t *src, size_t n);
/* ESP-NOW to the sender: 1 when queued. */
int rhal_espnow_send(const uint8_t *data, size_t len);
/* Guards the queue shared with the ESP-NOW callbacks (another task on the ESP32). */
void rhal_lock(void);
void rhal_unlock(void);

#ifdef __cplusplus
}
#endif
#endif
