/* Fake hardware for the host tests: scripted sensors, recorded radio and UARTs. */
#ifndef FAKE_HAL_H
#define FAKE_HAL_H
#include <stddef.h>
#include <stdint.h>

#define FAKE_MAX_PKTS 4096
#define FAKE_LOG 256
#define FAKE_IO 65536

typedef struct {
    uint8_t data[250];
    size_t len;
} fake_pkt_t;

typedef struct {
    uint32_t now_ms;
    uint32_t delayed_ms;
    /* sender side */
    char log[FAKE_LOG][32]; /* "xshut 3 1", "tof_begin 3 0x33" */
    int nlog;
    uint16_t tof_mm[6];
    int tof_begin_ok[6];
    int imu_ok;
    int16_t imu_raw[7];
    fake_pkt_t s_sent[FAKE_MAX_PKTS]; /* sender -> radio */
    int s_nsent;
    int s_radio_refuse;             /* make shal_espnow_send fail */
    uint8_t fc_in[FAKE_IO];          /* bytes the flight controller sent, not yet read */
    size_t fc_in_len, fc_in_pos;
    size_t fc_read_max;              /* bytes per shal_fc_read call (0: no limit) */
    uint8_t fc_out[FAKE_IO];         /* bytes written to the flight controller */
    size_t fc_out_len;
    size_t fc_write_room;            /* bytes the UART accepts per call */
    /* receiver side */
    fake_pkt_t r_sent[FAKE_MAX_PKTS]; /* receiver -> radio */
    int r_nsent;
    uint8_t usb_in[FAKE_IO];
    size_t usb_in_len, usb_in_pos;
    uint8_t usb_out[FAKE_IO];
    size_t usb_out_len;
    size_t usb_write_room;
    int locks; /* lock depth, must return to 0 */
} fake_t;

extern fake_t g_fake;
void fake_reset(void);

#endif
