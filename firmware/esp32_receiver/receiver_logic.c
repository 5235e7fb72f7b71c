#include "receiver_logic.h"

#include "receiver_hal.h"

void receiver_init(receiver_t *r, uint32_t now) {
    memset(r, 0, sizeof *r);
    df_parser_init(&r->usb);
    df_ring_init(&r->to_usb);
    r->rssi = -127;
    r->next_status_ms = now + RECEIVER_STATUS_PERIOD_MS;
}

/* Call with the lock held. */
static void queue_frame(receiver_t *r, const uint8_t *frame, size_t n) {
    if (!df_ring_push(&r->to_usb, frame, n)) r->usb_frames_dropped++;
}

void receiver_on_espnow_recv(receiver_t *r, const uint8_t *data, size_t len, int8_t rssi) {
    /* Frame it (CRC included) outside the lock: the critical section stays a copy. */
    uint8_t frame[DF_MAX_FRAME];
    size_t n = 0;
    if (len == 1 + DF_SENSOR_LEN && data[0] == DF_TYPE_SENSOR)
        n = df_encode(DF_TYPE_SENSOR, data + 1, DF_SENSOR_LEN, frame);
    else if (len >= 2 && len <= DF_ESPNOW_MAX && data[0] == DF_TYPE_MAVLINK)
        n = df_encode(DF_TYPE_MAVLINK, data + 1, (uint8_t)(len - 1), frame);
    rhal_lock();
    r->rssi = rssi;
    r->rx_packets++;
    if (n) queue_frame(r, frame, n);
    else r->rx_bad_packets++;
    rhal_unlock();
}

void receiver_on_send_done(receiver_t *r, int ok) {
    rhal_lock();
    if (ok) r->espnow_ok++;
    else r->espnow_fail++;
    rhal_unlock();
}

static void on_host_frame(void *ctx, uint8_t type, const uint8_t *payload, uint8_t len) {
    receiver_t *r = (receiver_t *)ctx;
    if (type != DF_TYPE_MAVLINK) { /* the host sends only MAVLink */
        r->ignored_host_frames++;
        return;
    }
    /* A 250-byte frame does not fit one ESP-NOW packet with its type byte: split. */
    for (uint8_t off = 0; off < len;) {
        uint8_t k = (uint8_t)((len - off) < DF_ESPNOW_MAVLINK_MAX ? (len - off) : DF_ESPNOW_MAVLINK_MAX);
        uint8_t pkt[DF_ESPNOW_MAX];
        pkt[0] = DF_TYPE_MAVLINK;
        memcpy(pkt + 1, payload + off, k);
        if (!rhal_espnow_send(pkt, (size_t)k + 1)) r->mav_to_radio_fail++;
        off = (uint8_t)(off + k);
    }
}

void receiver_step(receiver_t *r, uint32_t now) {
    uint8_t tmp[256];
    size_t n;
    while ((n = rhal_usb_read(tmp, sizeof tmp)) > 0) df_parser_feed(&r->usb, tmp, n, on_host_frame, r);

    if ((int32_t)(now - r->next_status_ms) >= 0) {
        df_link_status_t st;
        uint8_t frame[DF_LINK_STATUS_LEN + DF_OVERHEAD];
        rhal_lock();
        st.espnow_ok = r->espnow_ok;
        st.espnow_fail = r->espnow_fail;
        st.rssi = r->rssi;
        rhal_unlock();
        size_t fl = df_encode_link_status(&st, frame);
        rhal_lock();
        queue_frame(r, frame, fl);
        rhal_unlock();
        r->next_status_ms += RECEIVER_STATUS_PERIOD_MS;
        if ((int32_t)(now - r->next_status_ms) >= 0) r->next_status_ms = now + RECEIVER_STATUS_PERIOD_MS;
    }

    for (;;) {
        rhal_lock();
        size_t k = df_ring_peek(&r->to_usb, tmp, sizeof tmp);
        rhal_unlock();
        if (!k) break;
        size_t w = rhal_usb_write(tmp, k);
        rhal_lock();
        df_ring_drop(&r->to_usb, w);
        rhal_unlock();
        if (w < k) break; /* USB TX buffer full: the rest waits for the next pass */
    }
}
