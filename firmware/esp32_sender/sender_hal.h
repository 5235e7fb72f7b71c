/*
 * The sender's hardware, as the logic sees it. hal_esp32.cpp implements it on
 * the ESP32 (Wire, VL53L0X/VL53L1X, MPU6050 registers, ESP-NOW, Serial2);
 * firmware/test/fake_hal.c implements it on the host for the tests.
 * Every call is non-blocking except shal_delay_ms (used at start only).
 */
#ifndef SENDER_HAL_H
#define SENDER_HAL_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

uint32_t shal_millis(void);
void shal_delay_ms(uint32_t ms);

/* ToF sensor i (DF_FRONT..DF_DOWN): XSHUT pin level, bring-up at the default
 * address 0x29 then move it to `address` and start continuous ranging. */
void shal_xshut_write(int sensor, int level);
int shal_tof_begin(int sensor, uint8_t address);
/* Newest range in mm when one is ready, else the previous one; DF_TOF_NO_READING on error. */
uint16_t shal_tof_read_mm(int sensor);

/* MPU6050: wake and configure (+-4 g, +-500 dps); raw reading of registers 0x3B..0x48
 * (ax, ay, az, temperature, gx, gy, gz) as big-endian int16 pairs, already combined. */
int shal_imu_begin(void);
int shal_imu_read_raw(int16_t raw[7]);

/* ESP-NOW to the receiver: 1 when queued. */
int shal_espnow_send(const uint8_t *data, size_t len);

/* Flight controller UART: whatever is waiting / whatever fits, never waits. */
size_t shal_fc_read(uint8_t *dst, size_t max);
size_t shal_fc_write(const uint8_t *src, size_t n);

/* Guards the queue shared with the ESP-NOW receive callback (another task on the ESP32). */
void shal_lock(void);
void shal_unlock(void);

#ifdef __cplusplus
}
#endif
#endif
