/*
 * woa_scr: an SCR-protocol robot module for TORCS 1.3.7 (woa-jax project).
 * Copyright (C) 2026 the woa-jax authors. GPL-2.0-or-later, see COPYING.
 *
 * scr_proto.cpp: parsers for client datagrams (the SCR grammar: groups we do not use are
 * skipped, the values we use are checked), fast number formatting.
 */
#include "scr_proto.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

void scr_default_action(ScrAction *a)
{
    a->accel = 0.0;
    a->brake = 0.0;
    a->gear = 1;
    a->steer = 0.0;
    a->clutch = 0.0;
    a->focus = 360.0;
    a->meta = 0;
}

static int is_digit(char c) { return c >= '0' && c <= '9'; }

/* Scan one number at buf[*i] (grammar in scr_proto.h); on success store it, advance *i. */
static int scan_number(const char *buf, size_t len, size_t *i, double *out)
{
    size_t j = *i, start = *i;
    int digits = 0;
    if (j < len && (buf[j] == '-' || buf[j] == '+')) j++;
    while (j < len && is_digit(buf[j])) { j++; digits++; }
    if (j < len && buf[j] == '.') {
        j++;
        while (j < len && is_digit(buf[j])) { j++; digits++; }
    }
    if (digits == 0) return 0;
    if (j < len && (buf[j] == 'e' || buf[j] == 'E')) {
        size_t k = j + 1;
        int edigits = 0;
        if (k < len && (buf[k] == '-' || buf[k] == '+')) k++;
        while (k < len && is_digit(buf[k])) { k++; edigits++; }
        if (edigits == 0) return 0;
        j = k;
    }
    size_t n = j - start;
    if (n > 40) return 0;
    char tmp[48];
    memcpy(tmp, buf + start, n);
    tmp[n] = '\0';
    double v = strtod(tmp, NULL);
    if (!isfinite(v)) return 0;
    *out = v;
    *i = j;
    return 1;
}

static int is_space(char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\n'; }

static void skip_spaces(const char *buf, size_t len, size_t *i)
{
    while (*i < len && is_space(buf[*i])) (*i)++;
}

/* The length without trailing whitespace and NULs. */
static size_t strip_tail(const char *buf, size_t len)
{
    while (len > 0 && (buf[len - 1] == '\0' || is_space(buf[len - 1]))) len--;
    return len;
}

static int is_alpha(char c) { return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z'); }

static double clip(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

enum { F_ACCEL, F_BRAKE, F_GEAR, F_STEER, F_CLUTCH, F_FOCUS, F_META, F_COUNT };
static const char *FIELD_NAMES[F_COUNT] = {"accel", "brake", "gear", "steer", "clutch", "focus",
                                           "meta"};

static int field_index(const char *name, size_t n)
{
    for (int f = 0; f < F_COUNT; f++) {
        if (strlen(FIELD_NAMES[f]) == n && memcmp(FIELD_NAMES[f], name, n) == 0) return f;
    }
    return -1;
}

/* Skip the body of a group we do not use, up to and including its ')'. */
static int skip_unknown_body(const char *buf, size_t len, size_t *i)
{
    if (*i < len && buf[*i] == ')') {
        (*i)++;
        return 1;
    }
    if (*i >= len || !is_space(buf[*i])) return 0;
    while (*i < len && buf[*i] != ')') {
        if (buf[*i] == '(' || buf[*i] == '\0') return 0;
        (*i)++;
    }
    if (*i >= len) return 0;
    (*i)++;
    return 1;
}

/* Read the numbers of a used group up to and including its ')': 1..max_n values, each
 * preceded by whitespace; the count is stored in *n. */
static int read_values(const char *buf, size_t len, size_t *i, double *vals, int max_n, int *n)
{
    *n = 0;
    for (;;) {
        if (*i >= len) return 0;
        if (buf[*i] == ')') break;
        if (!is_space(buf[*i])) return 0;
        skip_spaces(buf, len, i);
        if (*i < len && buf[*i] == ')') break;
        if (*n == max_n) return 0;
        if (!scan_number(buf, len, i, &vals[*n])) return 0;
        (*n)++;
    }
    (*i)++;
    return *n > 0;
}

/* Store one used field's values into *out; 0 when a value is out of its domain. */
static int apply_field(int f, const double *v, int n, ScrAction *out)
{
    if (n != 1 && !(f == F_FOCUS && n == SCR_N_FOCUS)) return 0;
    switch (f) {
    case F_ACCEL: out->accel = clip(v[0], 0.0, 1.0); break;
    case F_BRAKE: out->brake = clip(v[0], 0.0, 1.0); break;
    case F_STEER: out->steer = clip(v[0], -1.0, 1.0); break;
    case F_CLUTCH: out->clutch = clip(v[0], 0.0, 1.0); break;
    case F_FOCUS: out->focus = v[0]; break;
    case F_GEAR:
        if (v[0] != floor(v[0]) || v[0] < -1.0 || v[0] > 6.0) return 0;
        out->gear = (int)v[0];
        break;
    case F_META:
        if (v[0] != 0.0 && v[0] != 1.0) return 0;
        out->meta = (int)v[0];
        break;
    }
    return 1;
}

int scr_parse_action(const char *buf, size_t len, ScrAction *a)
{
    if (len > SCR_MAX_DGRAM) return 0;
    len = strip_tail(buf, len);
    ScrAction out;
    scr_default_action(&out);
    int seen[F_COUNT] = {0};
    int used = 0;
    size_t i = 0;
    skip_spaces(buf, len, &i);
    while (i < len) {
        if (buf[i] != '(') return 0;
        i++;
        size_t name_start = i;
        if (i >= len || !is_alpha(buf[i])) return 0;
        while (i < len && (is_alpha(buf[i]) || is_digit(buf[i]) || buf[i] == '_')) i++;
        int f = field_index(buf + name_start, i - name_start);
        if (f < 0) {
            if (!skip_unknown_body(buf, len, &i)) return 0;
        } else {
            double vals[SCR_N_FOCUS];
            int n = 0;
            if (seen[f] || !read_values(buf, len, &i, vals, SCR_N_FOCUS, &n)) return 0;
            if (!apply_field(f, vals, n, &out)) return 0;
            seen[f] = 1;
            used++;
        }
        skip_spaces(buf, len, &i);
    }
    if (used == 0) return 0;
    *a = out;
    return 1;
}

static int is_id_char(char c) { return is_alpha(c) || is_digit(c) || c == '_' || c == '-'; }

int scr_parse_init(const char *buf, size_t len, double angles[SCR_N_TRACK])
{
    if (len > SCR_MAX_DGRAM) return 0;
    len = strip_tail(buf, len);
    size_t i = 0;
    while (i < len && is_id_char(buf[i])) i++;
    if (i == 0 || i > 32) return 0;
    if (len - i < 5 || memcmp(buf + i, "(init", 5) != 0) return 0;
    i += 5;
    double tmp[SCR_N_TRACK];
    for (int k = 0; k < SCR_N_TRACK; k++) {
        if (i >= len || !is_space(buf[i])) return 0;
        skip_spaces(buf, len, &i);
        if (!scan_number(buf, len, &i, &tmp[k])) return 0;
        if (tmp[k] < -90.0 || tmp[k] > 90.0) return 0;
    }
    skip_spaces(buf, len, &i);
    if (i + 1 != len || buf[i] != ')') return 0;
    memcpy(angles, tmp, sizeof(tmp));
    return 1;
}

char *scr_put_num(char *p, double v, int decimals)
{
    static const double POW10[] = {1.0, 10.0, 100.0, 1e3, 1e4, 1e5, 1e6, 1e7};
    if (decimals < 0) decimals = 0;
    if (decimals > 7) decimals = 7;
    if (!isfinite(v)) v = 0.0;
    if (v < 0.0) {
        *p++ = '-';
        v = -v;
    }
    double scaled = v * POW10[decimals] + 0.5;
    if (scaled >= 9.0e18) return p + sprintf(p, "%.6e", v);
    unsigned long long n = (unsigned long long)scaled;
    unsigned long long unit = (unsigned long long)POW10[decimals];
    unsigned long long ip = n / unit, frac = n % unit;
    char tmp[24];
    int k = 0;
    do {
        tmp[k++] = (char)('0' + ip % 10);
        ip /= 10;
    } while (ip);
    while (k) *p++ = tmp[--k];
    if (decimals) {
        *p++ = '.';
        for (int d = decimals - 1; d >= 0; d--) {
            p[d] = (char)('0' + frac % 10);
            frac /= 10;
        }
        p += decimals;
    }
    return p;
}
