/*
 * The C parser as a filter, for the Python cross-check (tests/test_link_c_parity.py):
 * reads a byte stream on stdin, feeds it in chunks of argv[1] bytes (default 1),
 * prints "F <type> <payload hex>" per frame and, after the flush, the counters
 * "E <garbage_bytes> <bad_type> <bad_length> <bad_crc> <truncated> <pending_before_flush>".
 */
#include <stdio.h>
#include <stdlib.h>

#include "../common/dronesem_frame.h"

static void print_frame(void *ctx, uint8_t type, const uint8_t *payload, uint8_t len) {
    (void)ctx;
    printf("F %u ", type);
    for (int i = 0; i < len; i++) printf("%02x", payload[i]);
    printf("\n");
}

int main(int argc, char **argv) {
    size_t chunk = argc > 1 ? (size_t)strtoul(argv[1], NULL, 10) : 1;
    if (chunk == 0) chunk = 1;
    static uint8_t buf[1 << 20];
    size_t n = fread(buf, 1, sizeof buf, stdin);
    df_parser_t p;
    df_parser_init(&p);
    for (size_t pos = 0; pos < n; pos += chunk)
        df_parser_feed(&p, buf + pos, n - pos < chunk ? n - pos : chunk, print_frame, NULL);
    size_t pending = p.len;
    df_parser_flush(&p, print_frame, NULL);
    printf("E %u %u %u %u %u %zu\n", p.garbage_bytes, p.bad_type, p.bad_length, p.bad_crc, p.truncated, pending);
    return 0;
}
