/*
 * Host tests of the firmware logic: the shared frame codec against the test
 * vectors that the Python tests read too, the sender (XSHUT bring-up, 10 ms
 * schedule, MAVLink relay both ways, overflow), the receiver (ESP-NOW <-> USB
 * frames, link status, overflow), and the two wired together.
 *
 * usage: test_firmware PATH/TO/serial_frames.json
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "../common/dronesem_frame.h"
#include "../esp32_receiver/receiver_logic.h"
#include "../esp32_sender/sender_logic.h"
#include "check.h"
#include "fake_hal.h"
#include "json_mini.h"

int g_checks, g_failures;

/* ---- collecting parsed frames -------------------------------------------------------------- */
typedef struct {
    int n;
    uint8_t type[512];
    uint8_t len[512];
    uint8_t payload[512][256];
} frames_t;

static void collect(void *ctx, uint8_t type, const uint8_t *payload, uint8_t len) {
    frames_t *f = (frames_t *)ctx;
    if (f->n >= 512) return;
    f->type[f->n] = type;
    f->len[f->n] = len;
    memcpy(f->payload[f->n], payload, len);
    f->n++;
}

static frames_t g_frames;

/* ---- vectors ------------------------------------------------------------------------------- */
static int frame_matches_vector(const jnode *v, uint8_t type, const uint8_t *payload, uint8_t len) {
    uint8_t want[DF_MAX_FRAME], got[DF_MAX_FRAME];
    size_t nw = json_hex(json_get(v, "hex")->str, want, sizeof want);
    size_t ng = df_encode(type, payload, len, got);
    return nw == ng && !memcmp(want, got, ng);
}

static void test_vectors(const char *path) {
    jnode *root = json_parse(json_read_file(path));

    jnode *crcs = json_get(root, "crc");
    CHECK(crcs && crcs->n >= 1);
    for (size_t i = 0; i < crcs->n; i++) {
        jnode *c = crcs->items[i];
        uint8_t buf[512];
        size_t n;
        jnode *ascii = json_get(c, "ascii");
        if (ascii) { n = strlen(ascii->str); memcpy(buf, ascii->str, n); }
        else n = json_hex(json_get(c, "hex")->str, buf, sizeof buf);
        CHECK_EQ(df_crc16(buf, n), (long long)json_get(c, "crc")->num);
    }
    CHECK_EQ(df_crc16((const uint8_t *)"123456789", 9), 0x29B1);

    jnode *frames = json_get(root, "frames");
    CHECK(frames && frames->n >= 6);
    for (size_t i = 0; i < frames->n; i++) {
        jnode *v = frames->items[i];
        const char *name = json_get(v, "name")->str;
        uint8_t bytes[DF_MAX_FRAME];
        size_t n = json_hex(json_get(v, "hex")->str, bytes, sizeof bytes);
        df_parser_t p;
        df_parser_init(&p);
        memset(&g_frames, 0, sizeof g_frames);
        df_parser_feed(&p, bytes, n, collect, &g_frames);
        if (g_frames.n != 1) fprintf(stderr, "vector %s: %d frames\n", name, g_frames.n);
        CHECK_EQ(g_frames.n, 1);
        CHECK_EQ(p.garbage_bytes + p.bad_crc + p.bad_length + p.bad_type + p.truncated, 0);
        CHECK_EQ(g_frames.type[0], (long long)json_get(v, "type")->num);
        const uint8_t *pl = g_frames.payload[0];
        jnode *s = json_get(v, "sensor"), *ls = json_get(v, "link_status"), *mh = json_get(v, "mavlink_hex");
        if (s) {
            df_sensor_t d;
            CHECK_EQ(g_frames.len[0], DF_SENSOR_LEN);
            df_sensor_unpack(pl, &d);
            CHECK_EQ(d.sender_seq, (long long)json_get(s, "sender_seq")->num);
            CHECK_EQ(d.sender_ms, (long long)json_get(s, "sender_ms")->num);
            jnode *tof = json_get(s, "tof_raw"), *mm = json_get(s, "tof_mm");
            for (int k = 0; k < 6; k++) {
                CHECK_EQ(d.tof_mm[k], (long long)tof->items[k]->num);
                CHECK_EQ(df_tof_valid(d.tof_mm[k]), mm->items[k]->t != J_NULL);
                CHECK_EQ(df_tof_host_mm(d.tof_mm[k]), mm->items[k]->t == J_NULL ? -1 : (long long)mm->items[k]->num);
            }
            jnode *a = json_get(s, "accel_mps2"), *g = json_get(s, "gyro_rps");
            for (int k = 0; k < 3; k++) {
                CHECK(d.accel_mps2[k] == (float)a->items[k]->num);
                CHECK(d.gyro_rps[k] == (float)g->items[k]->num);
            }
            uint8_t again[DF_MAX_FRAME];
            CHECK_EQ(df_encode_sensor(&d, again), n);
            CHECK(!memcmp(again, bytes, n));
        } else if (ls) {
            df_link_status_t d;
            df_link_status_unpack(pl, &d);
            CHECK_EQ(d.espnow_ok, (long long)json_get(ls, "espnow_ok")->num);
            CHECK_EQ(d.espnow_fail, (long long)json_get(ls, "espnow_fail")->num);
            CHECK_EQ(d.rssi, (long long)json_get(ls, "rssi")->num);
            uint8_t again[DF_MAX_FRAME];
            CHECK_EQ(df_encode_link_status(&d, again), n);
            CHECK(!memcmp(again, bytes, n));
        } else {
            uint8_t want[256];
            size_t nw = json_hex(mh->str, want, sizeof want);
            CHECK_EQ(g_frames.len[0], nw);
            CHECK(!memcmp(pl, want, nw));
        }
        CHECK(frame_matches_vector(v, g_frames.type[0], pl, g_frames.len[0]));
    }

    /* Streams: the same frames and the same error counts as the Python parser,
     * fed whole and one byte at a time. */
    jnode *streams = json_get(root, "streams");
    CHECK(streams && streams->n >= 5);
    for (size_t i = 0; i < streams->n; i++) {
        jnode *st = streams->items[i];
        static uint8_t data[8192];
        size_t n = json_hex(json_get(st, "hex")->str, data, sizeof data);
        for (int bytewise = 0; bytewise < 2; bytewise++) {
            df_parser_t p;
            df_parser_init(&p);
            memset(&g_frames, 0, sizeof g_frames);
            if (bytewise) for (size_t k = 0; k < n; k++) df_parser_feed(&p, data + k, 1, collect, &g_frames);
            else df_parser_feed(&p, data, n, collect, &g_frames);
            CHECK_EQ(p.len, (long long)json_get(st, "pending_before_flush")->num);
            df_parser_flush(&p, collect, &g_frames);
            jnode *names = json_get(st, "frames");
            CHECK_EQ(g_frames.n, names->n);
            for (int k = 0; k < g_frames.n && k < (int)names->n; k++) {
                const jnode *match = NULL;
                for (size_t j = 0; j < frames->n; j++)
                    if (!strcmp(json_get(frames->items[j], "name")->str, names->items[k]->str)) match = frames->items[j];
                CHECK(match && frame_matches_vector(match, g_frames.type[k], g_frames.payload[k], g_frames.len[k]));
            }
            jnode *e = json_get(st, "errors");
            CHECK_EQ(p.garbage_bytes, (long long)json_get(e, "garbage_bytes")->num);
            CHECK_EQ(p.bad_type, (long long)json_get(e, "bad_type")->num);
            CHECK_EQ(p.bad_length, (long long)json_get(e, "bad_length")->num);
            CHECK_EQ(p.bad_crc, (long long)json_get(e, "bad_crc")->num);
            CHECK_EQ(p.truncated, (long long)json_get(e, "truncated")->num);
        }
    }
}

/* ---- parser robustness ---------------------------------------------------------------------- */
static uint32_t rng = 12345;
static uint32_t rnd(void) { rng = rng * 1103515245u + 12345u; return rng >> 8; }

typedef struct {
    const uint16_t *expect;
    int n, matched;
    uint32_t extra; /* valid frames that were not sent as good ones (none expected in practice) */
} fuzz_ctx_t;

static void fuzz_cb(void *vctx, uint8_t type, const uint8_t *payload, uint8_t len) {
    fuzz_ctx_t *c = (fuzz_ctx_t *)vctx;
    df_sensor_t s;
    if (type == DF_TYPE_SENSOR && len == DF_SENSOR_LEN && c->matched < c->n) {
        df_sensor_unpack(payload, &s);
        if (s.sender_seq == c->expect[c->matched]) { c->matched++; return; }
    }
    c->extra++;
}

static void test_parser_fuzz(void) {
    /* Good frames interleaved with garbage (sync bytes included) and damaged frames:
     * every good frame comes out, in order. */
    static uint8_t stream[200000];
    static uint16_t expect_seq[4000];
    size_t n = 0;
    int ngood = 0;
    for (int i = 0; i < 3000 && n < sizeof stream - 600; i++) {
        df_sensor_t s = {0};
        s.sender_seq = (uint32_t)i;
        for (int k = 0; k < 6; k++) s.tof_mm[k] = (uint16_t)rnd();
        uint8_t f[DF_MAX_FRAME];
        size_t fl = df_encode_sensor(&s, f);
        switch (rnd() % 4) {
        case 0: { /* garbage */
            size_t g = rnd() % 40;
            for (size_t k = 0; k < g; k++) stream[n++] = (rnd() % 3 == 0) ? DF_SYNC0 : (uint8_t)rnd();
            if (rnd() % 2) { stream[n++] = DF_SYNC0; stream[n++] = DF_SYNC1; }
            break;
        }
        case 1: /* damaged: one flipped byte, or cut short */
            if (rnd() % 2) { f[2 + rnd() % (fl - 2)] ^= (uint8_t)(1 + rnd() % 255); memcpy(stream + n, f, fl); n += fl; }
            else { size_t cut = 1 + rnd() % (fl - 1); memcpy(stream + n, f, cut); n += cut; }
            break;
        default:
            memcpy(stream + n, f, fl);
            n += fl;
            expect_seq[ngood++] = (uint16_t)i;
        }
    }
    df_parser_t p;
    df_parser_init(&p);
    fuzz_ctx_t ctx = {expect_seq, ngood, 0, 0};
    for (size_t pos = 0; pos < n;) {
        size_t k = 1 + rnd() % 300;
        if (k > n - pos) k = n - pos;
        df_parser_feed(&p, stream + pos, k, fuzz_cb, &ctx);
        pos += k;
    }
    df_parser_flush(&p, fuzz_cb, &ctx);
    CHECK(ngood > 1000);
    printf("parser fuzz: %d good frames, %u bad CRC, %u truncated, %u garbage bytes\n", ngood, p.bad_crc, p.truncated, p.garbage_bytes);
    CHECK_EQ(ctx.matched, ngood); /* every good frame, in order */
    CHECK_EQ(p.frames, (uint32_t)ngood + ctx.extra);
    CHECK(p.bad_crc > 0 && p.truncated > 0);
    CHECK(p.garbage_bytes > 0);
}

/* ---- sender ---------------------------------------------------------------------------------- */
/* Touching reads as "too close" (0), never as unknown; the markers keep their meaning. */
static void test_tof_readings(void) {
    CHECK_EQ(df_tof_host_mm(0), 0);
    CHECK_EQ(df_tof_host_mm(1), 0);
    CHECK_EQ(df_tof_host_mm(29), 0);
    CHECK_EQ(df_tof_host_mm(30), 30);
    CHECK_EQ(df_tof_host_mm(1243), 1243);
    CHECK_EQ(df_tof_host_mm(4000), 4000);
    CHECK_EQ(df_tof_host_mm(4001), -1);
    CHECK_EQ(df_tof_host_mm(DF_TOF_OUT_OF_RANGE), -1);
    CHECK_EQ(df_tof_host_mm(8191), -1);
    CHECK_EQ(df_tof_host_mm(DF_TOF_NO_READING), -1);
    CHECK_EQ(df_tof_valid(12), 1);
    CHECK_EQ(df_tof_valid(DF_TOF_NO_READING), 0);
    /* VL53L1X range status -> what is sent */
    CHECK_EQ(sender_tof_vl53l1x(812, SENDER_L1X_RANGE_VALID), 812);
    CHECK_EQ(sender_tof_vl53l1x(14, SENDER_L1X_RANGE_VALID), 14);
    CHECK_EQ(sender_tof_vl53l1x(41, SENDER_L1X_MIN_RANGE_CLIPPED), DF_TOF_TOO_CLOSE);
    CHECK_EQ(sender_tof_vl53l1x(0, SENDER_L1X_MIN_RANGE_FAIL), DF_TOF_TOO_CLOSE);
    CHECK_EQ(df_tof_host_mm(sender_tof_vl53l1x(41, SENDER_L1X_MIN_RANGE_CLIPPED)), 0);
    CHECK_EQ(sender_tof_vl53l1x(3900, 2 /* SignalFail */), DF_TOF_OUT_OF_RANGE);
    CHECK_EQ(sender_tof_vl53l1x(0, 4 /* OutOfBoundsFail */), DF_TOF_OUT_OF_RANGE);
    CHECK_EQ(sender_tof_vl53l1x(0, 255 /* no update */), DF_TOF_OUT_OF_RANGE);
}

static void test_sender_bringup(void) {
    fake_reset();
    g_fake.tof_begin_ok[DF_UP] = 0; /* a missing sensor reads as "no reading" */
    sender_t s;
    sender_init(&s);
    /* All six held in reset first, then each released and readdressed in turn. */
    for (int i = 0; i < 6; i++) {
        char want[32];
        snprintf(want, sizeof want, "xshut %d 0", i);
        CHECK(!strcmp(g_fake.log[i], want));
    }
    for (int i = 0; i < 6; i++) {
        char a[32], b[32];
        snprintf(a, sizeof a, "xshut %d 1", i);
        snprintf(b, sizeof b, "tof_begin %d 0x%02x", i, 0x30 + i);
        CHECK(!strcmp(g_fake.log[6 + 2 * i], a));
        CHECK(!strcmp(g_fake.log[7 + 2 * i], b));
    }
    CHECK_EQ(g_fake.delayed_ms, 70);
    CHECK_EQ(s.tof_ok[DF_UP], 0);
    CHECK_EQ(s.tof_ok[DF_FRONT], 1);
}

static void test_sender_schedule(void) {
    fake_reset();
    sender_t s;
    sender_init(&s);
    uint32_t t0 = g_fake.now_ms;
    for (int i = 0; i < 6; i++) g_fake.tof_mm[i] = (uint16_t)(100 * (i + 1));
    g_fake.tof_mm[DF_DOWN] = 8190;
    g_fake.tof_mm[DF_UP] = 12; /* closer than the minimum range: sent raw, the host reads 0 */
    g_fake.imu_raw[2] = 8192; /* +1 g on z */
    g_fake.imu_raw[6] = 655;  /* 10 dps on z */
    for (uint32_t t = t0; t < t0 + 1000; t++) {
        g_fake.now_ms = t;
        sender_step(&s, t);
    }
    CHECK_EQ(g_fake.s_nsent, 100); /* 1 s at 10 ms */
    CHECK_EQ(s.samples_sent, 100);
    for (int i = 0; i < g_fake.s_nsent; i++) {
        fake_pkt_t *pk = &g_fake.s_sent[i];
        CHECK_EQ(pk->len, 1 + DF_SENSOR_LEN);
        CHECK_EQ(pk->data[0], DF_TYPE_SENSOR);
        df_sensor_t d;
        df_sensor_unpack(pk->data + 1, &d);
        CHECK_EQ(d.sender_seq, i);
        CHECK_EQ(d.sender_ms, t0 + 10u * (uint32_t)i);
        CHECK_EQ(d.tof_mm[DF_FRONT], 100);
        CHECK_EQ(d.tof_mm[DF_DOWN], 8190);
        CHECK_EQ(d.tof_mm[DF_UP], 12);
        CHECK_EQ(df_tof_host_mm(d.tof_mm[DF_UP]), 0);
        CHECK(fabsf(d.accel_mps2[2] - 9.80665f) < 1e-4f);
        CHECK(fabsf(d.gyro_rps[2] - 10.0f * 3.14159265f / 180.0f) < 1e-4f);
    }
    /* A 35 ms stall: one late sample, the missed slots are skipped (no burst) and
     * show as a gap in sender_seq. */
    uint32_t t = t0 + 1000 + 35;
    g_fake.now_ms = t;
    int before = g_fake.s_nsent;
    sender_step(&s, t);
    sender_step(&s, t);
    CHECK_EQ(g_fake.s_nsent, before + 1);
    CHECK_EQ(s.missed_slots, 3);
    for (uint32_t u = t + 1; u <= t + 10; u++) { g_fake.now_ms = u; sender_step(&s, u); }
    CHECK_EQ(g_fake.s_nsent, before + 2);
    df_sensor_t last;
    df_sensor_unpack(g_fake.s_sent[g_fake.s_nsent - 1].data + 1, &last);
    CHECK_EQ(last.sender_seq, 100 + 1 + 3);
    /* A failing IMU resends its last good reading and counts the error. */
    g_fake.imu_ok = 0;
    for (uint32_t u = t + 11; u <= t + 40; u++) { g_fake.now_ms = u; sender_step(&s, u); }
    CHECK(s.imu_errors >= 2);
    df_sensor_unpack(g_fake.s_sent[g_fake.s_nsent - 1].data + 1, &last);
    CHECK(fabsf(last.accel_mps2[2] - 9.80665f) < 1e-4f);
    CHECK_EQ(g_fake.locks, 0);
}

static void test_sender_relay(void) {
    fake_reset();
    sender_t s;
    sender_init(&s);
    s.next_sample_ms = 1000000; /* keep sensor packets out of the way */
    /* FC -> radio: 600 bytes arrive in 64-byte reads; full packets leave at once,
     * the tail once the UART has been quiet for 2 ms. */
    for (size_t i = 0; i < 600; i++) g_fake.fc_in[i] = (uint8_t)(i * 7);
    g_fake.fc_in_len = 600;
    g_fake.fc_read_max = 64;
    uint32_t t = 5000;
    g_fake.now_ms = t;
    sender_step(&s, t);
    CHECK_EQ(g_fake.s_nsent, 2);
    CHECK_EQ(g_fake.s_sent[0].len, 250);
    CHECK_EQ(g_fake.s_sent[1].len, 250);
    sender_step(&s, t + 1);
    CHECK_EQ(g_fake.s_nsent, 2);
    sender_step(&s, t + 2);
    CHECK_EQ(g_fake.s_nsent, 3);
    CHECK_EQ(g_fake.s_sent[2].len, 1 + 600 - 2 * 249);
    uint8_t joined[600];
    size_t jl = 0;
    for (int i = 0; i < 3; i++) {
        CHECK_EQ(g_fake.s_sent[i].data[0], DF_TYPE_MAVLINK);
        memcpy(joined + jl, g_fake.s_sent[i].data + 1, g_fake.s_sent[i].len - 1);
        jl += g_fake.s_sent[i].len - 1;
    }
    CHECK_EQ(jl, 600);
    CHECK(!memcmp(joined, g_fake.fc_in, 600));

    /* A refusing radio keeps the bytes and retries. */
    g_fake.fc_in_len = 650; /* 50 more bytes */
    g_fake.s_radio_refuse = 1;
    sender_step(&s, t + 10);
    sender_step(&s, t + 20);
    CHECK(s.mav_send_fail >= 1);
    g_fake.s_radio_refuse = 0;
    sender_step(&s, t + 30);
    CHECK_EQ(g_fake.s_nsent, 4);
    CHECK_EQ(g_fake.s_sent[3].len, 51);

    /* radio -> FC, in order, through a UART that takes 100 bytes a pass. */
    uint8_t pkt[250];
    pkt[0] = DF_TYPE_MAVLINK;
    for (int i = 1; i < 250; i++) pkt[i] = (uint8_t)i;
    sender_on_espnow_recv(&s, pkt, 250);
    sender_on_espnow_recv(&s, pkt, 10);
    g_fake.fc_write_room = 100;
    for (int i = 0; i < 5; i++) sender_step(&s, t + 40 + (uint32_t)i);
    CHECK_EQ(g_fake.fc_out_len, 249 + 9);
    CHECK(!memcmp(g_fake.fc_out, pkt + 1, 249));
    CHECK(!memcmp(g_fake.fc_out + 249, pkt + 1, 9));

    /* Overflow: a stuck UART fills the queue; whole packets are refused and counted,
     * and the relay resumes once the UART drains. */
    g_fake.fc_write_room = 0;
    int pushed = 0;
    for (int i = 0; i < 20; i++) { sender_on_espnow_recv(&s, pkt, 250); pushed++; }
    CHECK_EQ(s.to_fc.dropped_records, (uint32_t)(pushed - DF_RING_SIZE / 249));
    CHECK(s.to_fc.count <= DF_RING_SIZE);
    g_fake.fc_write_room = (size_t)-1;
    sender_step(&s, t + 100);
    sender_step(&s, t + 101);
    CHECK_EQ(s.to_fc.count, 0);
    sender_on_espnow_recv(&s, (const uint8_t *)"\x07\x01", 2); /* not MAVLink */
    CHECK_EQ(s.rx_bad_packets, 1);
    CHECK_EQ(g_fake.locks, 0);
}

/* ---- receiver -------------------------------------------------------------------------------- */
static void parse_usb(df_parser_t *p, frames_t *out) {
    df_parser_init(p);
    memset(out, 0, sizeof *out);
    df_parser_feed(p, g_fake.usb_out, g_fake.usb_out_len, collect, out);
}

static void test_receiver(void) {
    fake_reset();
    receiver_t r;
    receiver_init(&r, 0);
    df_sensor_t s = {7, 70, {1243, 1911, 870, 655, 412, 0xFFFF}, {-0.11f, 0.07f, 9.81f}, {0.01f, -0.02f, -0.09f}};
    uint8_t pkt[250];
    pkt[0] = DF_TYPE_SENSOR;
    df_sensor_pack(&s, pkt + 1);
    receiver_on_espnow_recv(&r, pkt, 45, -61);
    uint8_t mav[30];
    mav[0] = DF_TYPE_MAVLINK;
    for (int i = 1; i < 30; i++) mav[i] = (uint8_t)(0xF0 + i);
    receiver_on_espnow_recv(&r, mav, 30, -60);
    receiver_on_espnow_recv(&r, (const uint8_t *)"\x01\x02", 2, -60); /* wrong length sample */
    receiver_on_send_done(&r, 1);
    receiver_on_send_done(&r, 1);
    receiver_on_send_done(&r, 0);
    receiver_step(&r, 10);
    df_parser_t p;
    static frames_t out;
    parse_usb(&p, &out);
    CHECK_EQ(out.n, 2);
    CHECK_EQ(out.type[0], DF_TYPE_SENSOR);
    df_sensor_t d;
    df_sensor_unpack(out.payload[0], &d);
    CHECK(!memcmp(&d, &s, sizeof d));
    CHECK_EQ(out.type[1], DF_TYPE_MAVLINK);
    CHECK_EQ(out.len[1], 29);
    CHECK(!memcmp(out.payload[1], mav + 1, 29));
    CHECK_EQ(r.rx_bad_packets, 1);

    /* Link status once a second with the counters. */
    size_t before = g_fake.usb_out_len;
    receiver_step(&r, 999);
    CHECK_EQ(g_fake.usb_out_len, before);
    receiver_step(&r, 1000);
    parse_usb(&p, &out);
    CHECK_EQ(out.n, 3);
    CHECK_EQ(out.type[2], DF_TYPE_LINK_STATUS);
    df_link_status_t ls;
    df_link_status_unpack(out.payload[2], &ls);
    CHECK_EQ(ls.espnow_ok, 2);
    CHECK_EQ(ls.espnow_fail, 1);
    CHECK_EQ(ls.rssi, -60);

    /* Host -> radio: a 250-byte MAVLink frame becomes 249 + 1 bytes of packets;
     * a sensor frame from the host is ignored; garbage is skipped. */
    uint8_t big[250];
    for (int i = 0; i < 250; i++) big[i] = (uint8_t)(i ^ 0x5A);
    size_t n = 0;
    g_fake.usb_in[n++] = 0x13;
    n += df_encode(DF_TYPE_MAVLINK, big, 250, g_fake.usb_in + n);
    n += df_encode_sensor(&s, g_fake.usb_in + n);
    n += df_encode(DF_TYPE_MAVLINK, big, 5, g_fake.usb_in + n);
    g_fake.usb_in_len = n;
    receiver_step(&r, 1010);
    CHECK_EQ(g_fake.r_nsent, 3);
    CHECK_EQ(g_fake.r_sent[0].len, 250);
    CHECK_EQ(g_fake.r_sent[1].len, 2);
    CHECK_EQ(g_fake.r_sent[2].len, 6);
    CHECK(!memcmp(g_fake.r_sent[0].data + 1, big, 249));
    CHECK_EQ(g_fake.r_sent[1].data[1], big[249]);
    CHECK_EQ(r.ignored_host_frames, 1);
    CHECK_EQ(r.usb.garbage_bytes, 1);

    /* Overflow: USB not draining; frames are dropped whole, and what does reach
     * the host afterwards parses without a single error. */
    g_fake.usb_out_len = 0;
    g_fake.usb_write_room = 0;
    int sent = 0;
    for (int i = 0; i < 200; i++) { s.sender_seq = (uint32_t)(100 + i); df_sensor_pack(&s, pkt + 1); receiver_on_espnow_recv(&r, pkt, 45, -50); sent++; }
    CHECK(r.usb_frames_dropped > 0);
    CHECK_EQ(r.usb_frames_dropped, (uint32_t)(sent - DF_RING_SIZE / 50));
    g_fake.usb_write_room = 33; /* odd-sized writes split frames across passes */
    for (int i = 0; i < 200; i++) receiver_step(&r, 1020 + (uint32_t)i);
    parse_usb(&p, &out);
    df_parser_flush(&p, collect, &out);
    CHECK_EQ(out.n, DF_RING_SIZE / 50);
    CHECK_EQ(p.garbage_bytes + p.bad_crc + p.truncated + p.bad_length + p.bad_type, 0);
    CHECK_EQ(g_fake.locks, 0);
}

/* ---- sender -> radio -> receiver -> USB -> parser ---------------------------------------------- */
static void test_end_to_end(void) {
    fake_reset();
    sender_t s;
    receiver_t r;
    sender_init(&s);
    receiver_init(&r, g_fake.now_ms);
    g_fake.tof_mm[DF_FRONT] = 777;
    uint32_t t0 = g_fake.now_ms;
    int delivered = 0;
    for (uint32_t t = t0; t < t0 + 500; t++) {
        g_fake.now_ms = t;
        sender_step(&s, t);
        for (; delivered < g_fake.s_nsent; delivered++)
            receiver_on_espnow_recv(&r, g_fake.s_sent[delivered].data, g_fake.s_sent[delivered].len, -55);
        receiver_step(&r, t);
    }
    df_parser_t p;
    static frames_t out;
    parse_usb(&p, &out);
    CHECK_EQ(out.n, 50);
    for (int i = 0; i < out.n; i++) {
        df_sensor_t d;
        CHECK_EQ(out.type[i], DF_TYPE_SENSOR);
        df_sensor_unpack(out.payload[i], &d);
        CHECK_EQ(d.sender_seq, i);
        CHECK_EQ(d.tof_mm[DF_FRONT], 777);
    }
    CHECK_EQ(p.garbage_bytes, 0);
}

int main(int argc, char **argv) {
    const char *vectors = argc > 1 ? argv[1] : "../tests/vectors/serial_frames.json";
    test_vectors(vectors);
    test_parser_fuzz();
    test_tof_readings();
    test_sender_bringup();
    test_sender_schedule();
    test_sender_relay();
    test_receiver();
    test_end_to_end();
    printf("firmware host tests: %d checks, %d failed\n", g_checks, g_failures);
    return g_failures ? 1 : 0;
}
