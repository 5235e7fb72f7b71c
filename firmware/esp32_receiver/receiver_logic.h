/*
 * Receiver logic, free of hardware: ESP-NOW packets from the sender become
 * frames on USB serial (sensor samples, MAVLink), MAVLink frames from the host
 * become ESP-NOW packets, and a link status frame goes out every second.
 * Frames queued for USB are stored whole or dropped whole, so an overflow
 * never leaves half a frame on the wire.
 */
#ifndef RECEIVER_LOGIC_H
#define RECEIVER_LOGIC_H

#include "dronesem_frame.h"

#ifdef __cplusplus
extern "C" {
#endif

#define RECEIVER_STATUS_PERIOD_MS 1000u

typedef struct {
    df_parser_t usb;   /* frames from the host */
    df_ring_t to_usb;  /* frames for the host, filled by the ESP-NOW callback */
    uint32_t espnow_ok, espnow_fail; /* send results of packets to the sender */
    int8_t rssi;                     /* of the last packet from the sender, dBm */
    uint32_t rx_packets, rx_bad_packets, usb_frames_dropped;
    uint32_t mav_to_radio_fail, ignored_host_frames;
    uint32_t next_status_ms;
} receiver_t;

void receiver_init(receiver_t *r, uint32_t now);
void receiver_step(receiver_t *r, uint32_t now);
/* From the ESP-NOW callbacks. */
void receiver_on_espnow_recv(receiver_t *r, const uint8_t *data, size_t len, int8_t rssi);
void receiver_on_send_done(receiver_t *r, int ok);

#ifdef __cplusplus
}
#endif
#endif
