/* A small JSON reader for the shared test vectors (host tests only; leaks by design). */
#ifndef JSON_MINI_H
#define JSON_MINI_H

#include <ctype.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef enum { J_NULL, J_BOOL, J_NUM, J_STR, J_ARR, J_OBJ } jtype;

typedef struct jnode {
    jtype t;
    double num;
    char *str;
    struct jnode **items;
    char **keys;
    size_t n;
} jnode;

static const char *j__p;

static void j__fail(const char *why) {
    fprintf(stderr, "json: %s near: %.30s\n", why, j__p);
    exit(2);
}

static void j__ws(void) { while (*j__p && isspace((unsigned char)*j__p)) j__p++; }
static jnode *j__value(void);

static char *j__string(void) {
    if (*j__p != '"') j__fail("expected a string");
    j__p++;
    size_t cap = 16, len = 0;
    char *s = malloc(cap);
    while (*j__p && *j__p != '"') {
        char c = *j__p++;
        if (c == '\\') {
            char e = *j__p++;
            switch (e) {
            case 'n': c = '\n'; break;
            case 't': c = '\t'; break;
            case 'r': c = '\r'; break;
            case 'b': c = '\b'; break;
            case 'f': c = '\f'; break;
            case 'u': c = '?'; j__p += 4; break; /* the vectors are ASCII; keep the shape */
            default: c = e;
            }
        }
        if (len + 2 > cap) s = realloc(s, cap *= 2);
        s[len++] = c;
    }
    if (*j__p != '"') j__fail("unterminated string");
    j__p++;
    s[len] = 0;
    return s;
}

static jnode *j__new(jtype t) {
    jnode *n = calloc(1, sizeof *n);
    n->t = t;
    return n;
}

static void j__push(jnode *n, jnode *item, char *key) {
    n->items = realloc(n->items, (n->n + 1) * sizeof *n->items);
    n->keys = realloc(n->keys, (n->n + 1) * sizeof *n->keys);
    n->items[n->n] = item;
    n->keys[n->n] = key;
    n->n++;
}

static jnode *j__value(void) {
    j__ws();
    jnode *n;
    if (*j__p == '{') {
        n = j__new(J_OBJ);
        j__p++;
        j__ws();
        if (*j__p == '}') { j__p++; return n; }
        for (;;) {
            j__ws();
            char *k = j__string();
            j__ws();
            if (*j__p++ != ':') j__fail("expected ':'");
            j__push(n, j__value(), k);
            j__ws();
            if (*j__p == ',') { j__p++; continue; }
            if (*j__p++ != '}') j__fail("expected '}'");
            return n;
        }
    }
    if (*j__p == '[') {
        n = j__new(J_ARR);
        j__p++;
        j__ws();
        if (*j__p == ']') { j__p++; return n; }
        for (;;) {
            j__push(n, j__value(), NULL);
            j__ws();
            if (*j__p == ',') { j__p++; continue; }
            if (*j__p++ != ']') j__fail("expected ']'");
            return n;
        }
    }
    if (*j__p == '"') { n = j__new(J_STR); n->str = j__string(); return n; }
    if (!strncmp(j__p, "null", 4)) { j__p += 4; return j__new(J_NULL); }
    if (!strncmp(j__p, "true", 4)) { j__p += 4; n = j__new(J_BOOL); n->num = 1; return n; }
    if (!strncmp(j__p, "false", 5)) { j__p += 5; n = j__new(J_BOOL); return n; }
    char *end;
    double d = strtod(j__p, &end);
    if (end == j__p) j__fail("unexpected character");
    j__p = end;
    n = j__new(J_NUM);
    n->num = d;
    return n;
}

static jnode *json_parse(const char *text) {
    j__p = text;
    jnode *n = j__value();
    j__ws();
    if (*j__p) j__fail("trailing characters");
    return n;
}

static jnode *json_get(const jnode *obj, const char *key) {
    if (!obj || obj->t != J_OBJ) return NULL;
    for (size_t i = 0; i < obj->n; i++)
        if (!strcmp(obj->keys[i], key)) return obj->items[i];
    return NULL;
}

static char *json_read_file(const char *path) {
    FILE *f = fopen(path, "rb");
    if (!f) { fprintf(stderr, "cannot open %s\n", path); exit(2); }
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fseek(f, 0, SEEK_SET);
    char *s = malloc((size_t)n + 1);
    if (fread(s, 1, (size_t)n, f) != (size_t)n) { fprintf(stderr, "cannot read %s\n", path); exit(2); }
    s[n] = 0;
    fclose(f);
    return s;
}

/* "a55a01..." -> bytes; returns the count. */
static size_t json_hex(const char *hex, unsigned char *out, size_t max) {
    size_t n = strlen(hex) / 2;
    if (n > max) { fprintf(stderr, "hex string longer than %zu bytes\n", max); exit(2); }
    for (size_t i = 0; i < n; i++) {
        unsigned v;
        sscanf(hex + 2 * i, "%2x", &v);
        out[i] = (unsigned char)v;
    }
    return n;
}

#endif
