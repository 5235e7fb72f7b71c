/*
 * dronesem serial frame format (docs/architecture.md section 7), shared by both sketches
 * and by the host tests. Plain C99, header only, no hardware, no allocation.
 *
 *   0xA5 0x5A | type u8 | len u8 | payload[len] | crc u16 (little-endian)
 *   crc = CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) over type, len, payload
 *
 *   type 0x01 sensor sample, len 44: u32 sender_seq, u32 sender_ms,
 *             u16 tof_mm[6] (front, back, right, left, up, down; 0xFFFF none,
 *             8190 out of range, below 30 too close), f32 accel_mps2[3],
 *             f32 gyro_rps[3]
 *   type 0x02 MAVLink bytes, len 1..250, either direction
 *   type 0x03 link status, len 9: u32 espnow_ok, u32 espnow_fail, i8 rssi
 *
 * Over ESP-NOW (at most 250 bytes a packet) the sender and the receiver
 * exchange "packets": type u8 | payload, without sync word or CRC (ESP-NOW has
 * its own). A MAVLink packet therefore carries at most 249 bytes.
 *
 * The parser is the same algorithm as dronesem.link.codec.FrameParser and
 * counts errors the same way; both are checked against
 * tests/vectors/serial_frames.json.
 */
#ifndef DRONESEM_FRAME_H
#define DRONESEM_FRAME_H

#include <stddef.h>
#include <stdint.h>
#include <string.h>

#define DF_SYNC0 0xA5
#define DF_SYNC1 0x5A
#define DF_HEADER_LEN 4
#define DF_CRC_LEN 2
#define DF_OVERHEAD (DF_HEADER_LEN + DF_CRC_LEN)
#define DF_MAX_PAYLOAD 255
#define DF_MAX_FRAME (DF_OVERHEAD + DF_MAX_PAYLOAD)

#define DF_TYPE_SENSOR 0x01
#define DF_TYPE_MAVLINK 0x02
#define DF_TYPE_LINK_STATUS 0x03

#define DF_SENSOR_LEN 44
#define DF_LINK_STATUS_LEN 9
#define DF_MAVLINK_MAX 250

#define DF_ESPNOW_MAX 250
#define DF_ESPNOW_MAVLINK_MAX (DF_ESPNOW_MAX - 1)

#define DF_TOF_NO_READING 0xFFFFu
#define DF_TOF_OUT_OF_RANGE 8190u
#define DF_TOF_MIN_MM 30u /* the sensor's minimum range: anything below it means "too close" */
#define DF_TOF_MAX_MM 4000u
#define DF_TOF_TOO_CLOSE 0u /* what the sender sends when the sensor says the target is below its minimum range */

enum { DF_FRONT = 0, DF_BACK, DF_RIGHT, DF_LEFT, DF_UP, DF_DOWN, DF_TOF_COUNT };

typedef struct {
    uint32_t sender_seq;
    uint32_t sender_ms;
    uint16_t tof_mm[DF_TOF_COUNT];
    float accel_mps2[3];
    float gyro_rps[3];
} df_sensor_t;

typedef struct {
    uint32_t espnow_ok;
    uint32_t espnow_fail;
    int8_t rssi;
} df_link_status_t;

/* ---- CRC ---------------------------------------------------------------------------- */
static inline uint16_t df_crc16_update(uint16_t crc, const uint8_t *data, size_t n) {
    uint32_t c = crc; /* wide, so the shifts need no casts */
    for (size_t i = 0; i < n; i++) {
        c ^= (uint32_t)data[i] << 8;
        for (int b = 0; b < 8; b++) c = (c & 0x8000u) ? (c << 1) ^ 0x1021u : c << 1;
        c &= 0xFFFFu;
    }
    return (uint16_t)c;
}

static inline uint16_t df_crc16(const uint8_t *data, size_t n) { return df_crc16_update(0xFFFFu, data, n); }

/* ---- little-endian packing (portable: no struct layout, no alignment) --------------- */
static inline void df_put_u16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
static inline void df_put_u32(uint8_t *p, uint32_t v) {
    p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); p[2] = (uint8_t)(v >> 16); p[3] = (uint8_t)(v >> 24);
}
static inline void df_put_f32(uint8_t *p, float f) { uint32_t v; memcpy(&v, &f, 4); df_put_u32(p, v); }
static inline uint16_t df_get_u16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }
static inline uint32_t df_get_u32(const uint8_t *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}
static inline float df_get_f32(const uint8_t *p) { uint32_t v = df_get_u32(p); float f; memcpy(&f, &v, 4); return f; }

/* ---- payloads ------------------------------------------------------------------------ */
static inline void df_sensor_pack(const df_sensor_t *s, uint8_t out[DF_SENSOR_LEN]) {
    df_put_u32(out, s->sender_seq);
    df_put_u32(out + 4, s->sender_ms);
    for (int i = 0; i < DF_TOF_COUNT; i++) df_put_u16(out + 8 + 2 * i, s->tof_mm[i]);
    for (int i = 0; i < 3; i++) df_put_f32(out + 20 + 4 * i, s->accel_mps2[i]);
    for (int i = 0; i < 3; i++) df_put_f32(out + 32 + 4 * i, s->gyro_rps[i]);
}

static inline void df_sensor_unpack(const uint8_t in[DF_SENSOR_LEN], df_sensor_t *s) {
    s->sender_seq = df_get_u32(in);
    s->sender_ms = df_get_u32(in + 4);
    for (int i = 0; i < DF_TOF_COUNT; i++) s->tof_mm[i] = df_get_u16(in + 8 + 2 * i);
    for (int i = 0; i < 3; i++) s->accel_mps2[i] = df_get_f32(in + 20 + 4 * i);
    for (int i = 0; i < 3; i++) s->gyro_rps[i] = df_get_f32(in + 32 + 4 * i);
}

static inline void df_link_status_pack(const df_link_status_t *s, uint8_t out[DF_LINK_STATUS_LEN]) {
    df_put_u32(out, s->espnow_ok);
    df_put_u32(out + 4, s->espnow_fail);
    out[8] = (uint8_t)s->rssi;
}

static inline void df_link_status_unpack(const uint8_t in[DF_LINK_STATUS_LEN], df_link_status_t *s) {
    s->espnow_ok = df_get_u32(in);
    s->espnow_fail = df_get_u32(in + 4);
    s->rssi = (int8_t)in[8];
}

/* What the host makes of a raw reading (the sender sends raw; dronesem.link.codec.tof_valid does
 * the same): -1 unknown (0xFFFF no reading, 8190 out of range, anything beyond 4000 mm), 0 for a
 * reading below the 30 mm minimum range ("too close": touching reads as 0, never as unknown),
 * else the reading in mm. */
static inline int32_t df_tof_host_mm(uint16_t raw) {
    if (raw == DF_TOF_NO_READING || raw == DF_TOF_OUT_OF_RANGE || raw > DF_TOF_MAX_MM) return -1;
    if (raw < DF_TOF_MIN_MM) return 0;
    return (int32_t)raw;
}

/* A raw reading the host treats as a distance (too close included). */
static inline int df_tof_valid(uint16_t raw) { return df_tof_host_mm(raw) >= 0; }

/* ---- frames ---------------------------------------------------------------------------- */
/* Writes one frame to out (room for len + DF_OVERHEAD bytes); returns its size. */
static inline size_t df_encode(uint8_t type, const uint8_t *payload, uint8_t len, uint8_t *out) {
    out[0] = DF_SYNC0;
    out[1] = DF_SYNC1;
    out[2] = type;
    out[3] = len;
    if (len) memcpy(out + DF_HEADER_LEN, payload, len);
    df_put_u16(out + DF_HEADER_LEN + len, df_crc16(out + 2, (size_t)len + 2));
    return (size_t)len + DF_OVERHEAD;
}

static inline size_t df_encode_sensor(const df_sensor_t *s, uint8_t out[DF_SENSOR_LEN + DF_OVERHEAD]) {
    uint8_t p[DF_SENSOR_LEN];
    df_sensor_pack(s, p);
    return df_encode(DF_TYPE_SENSOR, p, DF_SENSOR_LEN, out);
}

static inline size_t df_encode_link_status(const df_link_status_t *s, uint8_t out[DF_LINK_STATUS_LEN + DF_OVERHEAD]) {
    uint8_t p[DF_LINK_STATUS_LEN];
    df_link_status_pack(s, p);
    return df_encode(DF_TYPE_LINK_STATUS, p, DF_LINK_STATUS_LEN, out);
}

/* 1: valid length for a known type; 0: known type, impossible length; -1: unknown type. */
static inline int df_length_ok(uint8_t type, uint8_t len) {
    switch (type) {
    case DF_TYPE_SENSOR: return len == DF_SENSOR_LEN;
    case DF_TYPE_MAVLINK: return len >= 1 && len <= DF_MAVLINK_MAX;
    case DF_TYPE_LINK_STATUS: return len == DF_LINK_STATUS_LEN;
    default: return -1;
    }
}

/* ---- streaming parser -------------------------------------------------------------------- */
typedef void (*df_frame_cb)(void *ctx, uint8_t type, const uint8_t *payload, uint8_t len);

typedef struct {
    uint8_t buf[2 * DF_MAX_FRAME];
    size_t len;
    uint32_t frames;
    /* Every byte in no good frame counts as garbage: bytes fed = good frames + garbage + pending. */
    uint32_t garbage_bytes;
    uint32_t bad_type;   /* sync word, unknown type */
    uint32_t bad_length; /* known type, impossible length */
    uint32_t bad_crc;    /* whole frame, wrong CRC */
    uint32_t truncated;  /* cut short by the next frame's header, or incomplete at flush */
} df_parser_t;

static inline void df_parser_init(df_parser_t *p) { memset(p, 0, sizeof *p); }

static inline int df__restarts_inside(const uint8_t *b, size_t lo, size_t hi) {
    for (size_t i = lo; i + 3 < hi; i++)
        if (b[i] == DF_SYNC0 && b[i + 1] == DF_SYNC1 && df_length_ok(b[i + 2], b[i + 3]) > 0) return 1;
    return 0;
}

static inline void df__scan(df_parser_t *p, df_frame_cb cb, void *ctx) {
    uint8_t *b = p->buf;
    size_t n = p->len, pos = 0;
    for (;;) {
        size_t s = pos;
        while (s + 1 < n && !(b[s] == DF_SYNC0 && b[s + 1] == DF_SYNC1)) s++;
        if (s + 1 >= n) { /* no sync word: keep a trailing 0xA5, it may be half of one */
            size_t keep = (n > pos && b[n - 1] == DF_SYNC0) ? 1 : 0;
            p->garbage_bytes += (uint32_t)(n - pos - keep);
            pos = n - keep;
            break;
        }
        p->garbage_bytes += (uint32_t)(s - pos);
        pos = s;
        if (n - pos < DF_HEADER_LEN) break;
        uint8_t type = b[pos + 2], len = b[pos + 3];
        int ok = df_length_ok(type, len);
        if (ok <= 0) {
            if (ok < 0) p->bad_type++; else p->bad_length++;
            p->garbage_bytes++;
            pos++;
            continue;
        }
        size_t end = pos + DF_HEADER_LEN + len + DF_CRC_LEN;
        if (end > n) break;
        if (df_crc16(b + pos + 2, (size_t)len + 2) != df_get_u16(b + end - 2)) {
            if (df__restarts_inside(b, pos + 2, end)) p->truncated++; else p->bad_crc++;
            p->garbage_bytes++;
            pos++;
            continue;
        }
        p->frames++;
        if (cb) cb(ctx, type, b + pos + DF_HEADER_LEN, len);
        pos = end;
    }
    if (pos) memmove(b, b + pos, n - pos);
    p->len = n - pos;
}

/* Feed any number of bytes; cb runs once per good frame (payload valid during the call only). */
static inline void df_parser_feed(df_parser_t *p, const uint8_t *data, size_t n, df_frame_cb cb, void *ctx) {
    while (n) {
        /* After a scan at most one incomplete frame is left, so there is always room for DF_MAX_FRAME+1. */
        size_t room = sizeof p->buf - p->len;
        size_t k = n < room ? n : room;
        memcpy(p->buf + p->len, data, k);
        p->len += k;
        data += k;
        n -= k;
        df__scan(p, cb, ctx);
    }
}

/* End of stream: a partial frame counts as truncated and the bytes behind its sync are searched again. */
static inline void df_parser_flush(df_parser_t *p, df_frame_cb cb, void *ctx) {
    while (p->len) {
        if (p->len >= 2 && p->buf[0] == DF_SYNC0 && p->buf[1] == DF_SYNC1) p->truncated++;
        p->garbage_bytes++;
        memmove(p->buf, p->buf + 1, p->len - 1);
        p->len--;
        df__scan(p, cb, ctx);
    }
}

/* ---- byte FIFO with whole-record writes (for queues filled from radio callbacks) ---------- */
#ifndef DF_RING_SIZE
#define DF_RING_SIZE 2048
#endif

typedef struct {
    uint8_t data[DF_RING_SIZE];
    size_t head, tail, count;
    uint32_t dropped_records; /* pushes refused because they did not fit */
    uint32_t dropped_bytes;
    size_t high_water;
} df_ring_t;

static inline void df_ring_init(df_ring_t *r) { memset(r, 0, sizeof *r); }
static inline size_t df_ring_free(const df_ring_t *r) { return DF_RING_SIZE - r->count; }

/* All n bytes or none: a frame is never cut in half by an overflow. Returns 1 when stored. */
static inline int df_ring_push(df_ring_t *r, const uint8_t *src, size_t n) {
    if (n > df_ring_free(r)) {
        r->dropped_records++;
        r->dropped_bytes += (uint32_t)n;
        return 0;
    }
    for (size_t i = 0; i < n; i++) {
        r->data[r->head] = src[i];
        r->head = (r->head + 1) % DF_RING_SIZE;
    }
    r->count += n;
    if (r->count > r->high_water) r->high_water = r->count;
    return 1;
}

static inline size_t df_ring_peek(const df_ring_t *r, uint8_t *dst, size_t max) {
    size_t k = r->count < max ? r->count : max;
    for (size_t i = 0; i < k; i++) dst[i] = r->data[(r->tail + i) % DF_RING_SIZE];
    return k;
}

static inline void df_ring_drop(df_ring_t *r, size_t n) {
    if (n > r->count) n = r->count;
    r->tail = (r->tail + n) % DF_RING_SIZE;
    r->count -= n;
}

static inline size_t df_ring_pop(df_ring_t *r, uint8_t *dst, size_t max) {
    size_t k = df_ring_peek(r, dst, max);
    df_ring_drop(r, k);
    return k;
}

#endif /* DRONESEM_FRAME_H */
