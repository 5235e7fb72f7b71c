/*
 * Sender logic, free of hardware: the 10 ms sampling schedule, the ToF bring-up
 * order (XSHUT one by one), IMU scaling, and the MAVLink relay between the
 * flight controller's UART and ESP-NOW in both directions, with bounded queues.
 */
#ifndef SENDER_LOGIC_H
#define SENDER_LOGIC_H

#include "dronesem_frame.h"

#ifdef __cplusplus
extern "C" {
#endif

#define SENDER_PERIOD_MS 10u        /* one sample every 10 ms (paper) */
#define SENDER_TOF_ADDR_BASE 0x30u  /* front 0x30, back 0x31, ... down 0x35 */
#define SENDER_FC_IDLE_MS 2u        /* a quiet UART this long ends a MAVLink burst: send it */
#define SENDER_XSHUT_SETTLE_MS 10u

#define SENDER_ACCEL_LSB_PER_G 8192.0f   /* +-4 g */
#define SENDER_GYRO_LSB_PER_DPS 65.5f    /* +-500 dps */
#define SENDER_G 9.80665f

typedef struct {
    uint32_t seq;
    uint32_t next_sample_ms;
    uint32_t period_ms;
    uint8_t tof_ok[DF_TOF_COUNT];
    int imu_ok;
    float last_accel[3], last_gyro[3];
    df_ring_t from_fc; /* FC UART -> ESP-NOW, filled and drained in the loop */
    df_ring_t to_fc;   /* ESP-NOW callback -> FC UART */
    uint32_t fc_last_rx_ms;
    /* counters (printed on the debug console by the sketch) */
    uint32_t samples_sent, sample_send_fail, missed_slots, imu_errors;
    uint32_t mav_packets_sent, mav_send_fail, rx_bad_packets;
} sender_t;

/* Brings up the six ToF sensors one at a time through XSHUT and the IMU. */
void sender_init(sender_t *s);
/* One pass of the main loop at time now (ms). Never blocks. */
void sender_step(sender_t *s, uint32_t now);
/* From the ESP-NOW receive callback: a packet from the receiver. */
void sender_on_espnow_recv(sender_t *s, const uint8_t *data, size_t len);
/* A VL53L1X reading and its range status (Pololu's RangeStatus) -> the raw value to send:
 * the range when valid (one below 30 mm stays below: the host reads "too close"),
 * DF_TOF_TOO_CLOSE (0) when the target is below the minimum range (status 3,
 * RangeValidMinRangeClipped, or 13, MinRangeFail), DF_TOF_OUT_OF_RANGE otherwise. */
#define SENDER_L1X_RANGE_VALID 0u
#define SENDER_L1X_MIN_RANGE_CLIPPED 3u
#define SENDER_L1X_MIN_RANGE_FAIL 13u
uint16_t sender_tof_vl53l1x(uint16_t mm, uint8_t range_status);
/* Raw MPU6050 registers -> SI units. */
void sender_imu_convert(const int16_t raw[7], float accel_mps2[3], float gyro_rps[3]);

#ifdef __cplusplus
}
#endif
#endif
