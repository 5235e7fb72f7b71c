#include "fake_hal.h"

#include <stdio.h>
#include <string.h>

#include "../esp32_receiver/receiver_hal.h"
#include "../esp32_sender/sender_hal.h"

fake_t g_fake;

void fake_reset(void) {
    memset(&g_fake, 0, sizeof g_fake);
    for (int i = 0; i < 6; i++) g_fake.tof_begin_ok[i] = 1;
    g_fake.imu_ok = 1;
    g_fake.fc_write_room = (size_t)-1;
    g_fake.usb_write_room = (size_t)-1;
}

static void logf_(const char *s) {
    if (g_fake.nlog < FAKE_LOG) snprintf(g_fake.log[g_fake.nlog++], 32, "%s", s);
}

static size_t take(const uint8_t *src, size_t len, size_t *pos, uint8_t *dst, size_t max) {
    size_t k = len - *pos;
    if (k > max) k = max;
    memcpy(dst, src + *pos, k);
    *pos += k;
    return k;
}

/* --- sender -------------------------------------------------------------------------------- */
uint32_t shal_millis(void) { return g_fake.now_ms; }
void shal_delay_ms(uint32_t ms) { g_fake.now_ms += ms; g_fake.delayed_ms += ms; }
void shal_xshut_write(int sensor, int level) {
    char b[32];
    snprintf(b, sizeof b, "xshut %d %d", sensor, level);
    logf_(b);
}
int shal_tof_begin(int sensor, uint8_t address) {
    char b[32];
    snprintf(b, sizeof b, "tof_begin %d 0x%02x", sensor, address);
    logf_(b);
    return g_fake.tof_begin_ok[sensor];
}
uint16_t shal_tof_read_mm(int sensor) { return g_fake.tof_mm[sensor]; }
int shal_imu_begin(void) { return g_fake.imu_ok; }
int shal_imu_read_raw(int16_t raw[7]) {
    if (!g_fake.imu_ok) return 0;
    memcpy(raw, g_fake.imu_raw, sizeof g_fake.imu_raw);
    return 1;
}
int shal_espnow_send(const uint8_t *data, size_t len) {
    if (g_fake.s_radio_refuse || g_fake.s_nsent >= FAKE_MAX_PKTS || len > 250) return 0;
    memcpy(g_fake.s_sent[g_fake.s_nsent].data, data, len);
    g_fake.s_sent[g_fake.s_nsent++].len = len;
    return 1;
}
size_t shal_fc_read(uint8_t *dst, size_t max) {
    if (g_fake.fc_read_max && max > g_fake.fc_read_max) max = g_fake.fc_read_max;
    return take(g_fake.fc_in, g_fake.fc_in_len, &g_fake.fc_in_pos, dst, max);
}
size_t shal_fc_write(const uint8_t *src, size_t n) {
    if (n > g_fake.fc_write_room) n = g_fake.fc_write_room;
    memcpy(g_fake.fc_out + g_fake.fc_out_len, src, n);
    g_fake.fc_out_len += n;
    return n;
}
void shal_lock(void) { g_fake.locks++; }
void shal_unlock(void) { g_fake.locks--; }

/* --- receiver ------------------------------------------------------------------------------- */
uint32_t rhal_millis(void) { return g_fake.now_ms; }
size_t rhal_usb_read(uint8_t *dst, size_t max) {
    return take(g_fake.usb_in, g_fake.usb_in_len, &g_fake.usb_in_pos, dst, max);
}
size_t rhal_usb_write(const uint8_t *src, size_t n) {
    if (n > g_fake.usb_write_room) n = g_fake.usb_write_room;
    if (g_fake.usb_out_len + n > FAKE_IO) n = FAKE_IO - g_fake.usb_out_len;
    memcpy(g_fake.usb_out + g_fake.usb_out_len, src, n);
    g_fake.usb_out_len += n;
    return n;
}
int rhal_espnow_send(const uint8_t *data, size_t len) {
    if (g_fake.r_nsent >= FAKE_MAX_PKTS || len > 250) return 0;
    memcpy(g_fake.r_sent[g_fake.r_nsent].data, data, len);
    g_fake.r_sent[g_fake.r_nsent++].len = len;
    return 1;
}
void rhal_lock(void) { g_fake.locks++; }
void rhal_unlock(void) { g_fake.locks--; }
