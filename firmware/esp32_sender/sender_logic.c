#include "sender_logic.h"

#include "sender_hal.h"

void sender_imu_convert(const int16_t raw[7], float accel_mps2[3], float gyro_rps[3]) {
    const float deg2rad = 3.14159265358979f / 180.0f;
    for (int i = 0; i < 3; i++) {
        accel_mps2[i] = (float)raw[i] / SENDER_ACCEL_LSB_PER_G * SENDER_G;
        gyro_rps[i] = (float)raw[4 + i] / SENDER_GYRO_LSB_PER_DPS * deg2rad;
    }
}

uint16_t sender_tof_vl53l1x(uint16_t mm, uint8_t range_status) {
    switch (range_status) {
    case SENDER_L1X_RANGE_VALID: return mm;
    case SENDER_L1X_MIN_RANGE_CLIPPED:
    case SENDER_L1X_MIN_RANGE_FAIL: return (uint16_t)DF_TOF_TOO_CLOSE; /* touching: too close, not unknown */
    default: return (uint16_t)DF_TOF_OUT_OF_RANGE;
    }
}

void sender_init(sender_t *s) {
    memset(s, 0, sizeof *s);
    s->period_ms = SENDER_PERIOD_MS;
    df_ring_init(&s->from_fc);
    df_ring_init(&s->to_fc);
    /* Every VL53L0X wakes at 0x29: hold all in reset, then release one at a
     * time and move it to its own address before waking the next. */
    for (int i = 0; i < DF_TOF_COUNT; i++) shal_xshut_write(i, 0);
    shal_delay_ms(SENDER_XSHUT_SETTLE_MS);
    for (int i = 0; i < DF_TOF_COUNT; i++) {
        shal_xshut_write(i, 1);
        shal_delay_ms(SENDER_XSHUT_SETTLE_MS);
        s->tof_ok[i] = (uint8_t)(shal_tof_begin(i, (uint8_t)(SENDER_TOF_ADDR_BASE + i)) ? 1 : 0);
    }
    s->imu_ok = shal_imu_begin();
    s->next_sample_ms = shal_millis();
}

static void take_sample(sender_t *s, uint32_t now) {
    df_sensor_t smp;
    smp.sender_seq = s->seq++;
    smp.sender_ms = now;
    for (int i = 0; i < DF_TOF_COUNT; i++)
        smp.tof_mm[i] = s->tof_ok[i] ? shal_tof_read_mm(i) : (uint16_t)DF_TOF_NO_READING;
    int16_t raw[7];
    if (s->imu_ok && shal_imu_read_raw(raw)) {
        sender_imu_convert(raw, s->last_accel, s->last_gyro);
    } else {
        s->imu_errors++; /* resend the last good reading rather than zeros */
    }
    memcpy(smp.accel_mps2, s->last_accel, sizeof smp.accel_mps2);
    memcpy(smp.gyro_rps, s->last_gyro, sizeof smp.gyro_rps);
    uint8_t pkt[1 + DF_SENSOR_LEN];
    pkt[0] = DF_TYPE_SENSOR;
    df_sensor_pack(&smp, pkt + 1);
    if (shal_espnow_send(pkt, sizeof pkt)) s->samples_sent++;
    else s->sample_send_fail++;
}

static void relay_fc_to_radio(sender_t *s, uint32_t now) {
    uint8_t tmp[128];
    size_t n;
    while ((n = shal_fc_read(tmp, sizeof tmp)) > 0) {
        s->fc_last_rx_ms = now;
        df_ring_push(&s->from_fc, tmp, n); /* a full queue drops the chunk and counts it */
    }
    /* Send full packets at once, and the tail of a burst once the UART has gone quiet. */
    while (s->from_fc.count >= DF_ESPNOW_MAVLINK_MAX ||
           (s->from_fc.count && now - s->fc_last_rx_ms >= SENDER_FC_IDLE_MS)) {
        uint8_t pkt[DF_ESPNOW_MAX];
        pkt[0] = DF_TYPE_MAVLINK;
        size_t k = df_ring_peek(&s->from_fc, pkt + 1, DF_ESPNOW_MAVLINK_MAX);
        if (!shal_espnow_send(pkt, k + 1)) { /* radio queue full: keep the bytes, retry next pass */
            s->mav_send_fail++;
            break;
        }
        df_ring_drop(&s->from_fc, k);
        s->mav_packets_sent++;
    }
}

static void relay_radio_to_fc(sender_t *s) {
    uint8_t tmp[256];
    for (;;) {
        shal_lock();
        size_t k = df_ring_peek(&s->to_fc, tmp, sizeof tmp);
        shal_unlock();
        if (!k) return;
        size_t w = shal_fc_write(tmp, k);
        shal_lock();
        df_ring_drop(&s->to_fc, w);
        shal_unlock();
        if (w < k) return; /* UART buffer full: the rest waits for the next pass */
    }
}

void sender_step(sender_t *s, uint32_t now) {
    relay_fc_to_radio(s, now);
    relay_radio_to_fc(s);
    if ((int32_t)(now - s->next_sample_ms) >= 0) {
        take_sample(s, now);
        s->next_sample_ms += s->period_ms;
        if ((int32_t)(now - s->next_sample_ms) >= 0) {
            /* Late by a whole period or more (a slow I2C read): skip the lost
             * slots instead of sending a burst; the host sees the seq gap. */
            uint32_t behind = (now - s->next_sample_ms) / s->period_ms + 1;
            s->missed_slots += behind;
            s->seq += behind; /* seq numbers slots, so the host counts the loss */
            s->next_sample_ms += behind * s->period_ms;
        }
    }
}

void sender_on_espnow_recv(sender_t *s, const uint8_t *data, size_t len) {
    if (len < 2 || data[0] != DF_TYPE_MAVLINK) {
        s->rx_bad_packets++;
        return;
    }
    shal_lock();
    df_ring_push(&s->to_fc, data + 1, len - 1); /* whole packet or none: MAVLink resyncs on loss */
    shal_unlock();
}
