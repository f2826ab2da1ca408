/*
 * woa_scr: an SCR-protocol robot module for TORCS 1.3.7 (woa-jax project).
 *
 * Copyright (C) 2026 the woa-jax authors.
 *
 * This program is free software; you can redistribute it and/or modify it under the
 * terms of the GNU General Public License as published by the Free Software Foundation;
 * either version 2 of the License, or (at your option) any later version.
 * See the file COPYING in this directory.
 *
 * scr_proto.h: parsing of client datagrams and fast formatting of the sensor message.
 * Pure functions, no TORCS headers, so they can be unit-tested on their own.
 */
#ifndef WOA_SCR_PROTO_H
#define WOA_SCR_PROTO_H

#include <stddef.h>

#define SCR_MAX_DGRAM 1000   /* longest accepted client datagram, as SCR's UDP_MSGLEN */
#define SCR_N_TRACK 19
#define SCR_N_FOCUS 5
#define SCR_N_OPPONENTS 36

/* One client action. Fields not present in the datagram keep the SCR defaults. */
struct ScrAction {
    double accel;   /* [0, 1] (clipped) */
    double brake;   /* [0, 1] (clipped) */
    int gear;       /* -1 .. 6 */
    double steer;   /* [-1, 1] of the steer lock (clipped) */
    double clutch;  /* [0, 1] (clipped) */
    double focus;   /* deg; outside [-90, 90] means "no focus sensors" */
    int meta;       /* 0 or 1: 1 ends the episode */
};

void scr_default_action(ScrAction *a);

/* Parse an action datagram as the SCR server reads it: groups "(name v ...)" in any order,
 * whitespace (space, tab, CR, LF) around groups and values, trailing whitespace and NULs.
 * Names are [A-Za-z][A-Za-z0-9_]*. Groups other than accel, brake, gear, steer, clutch,
 * focus, meta are skipped (their body may hold anything but parentheses and NUL). The used
 * groups are strict: each at most once, one number each (focus: one or five, the first is
 * used), numbers [-+]?(digits[.digits*]|.digits)([eE][-+]?digits)? and finite, gear an
 * integer in -1..6, meta 0 or 1; continuous fields are clipped. At least one used group.
 * Returns 1 and fills *a when the datagram is valid, 0 otherwise (then *a is untouched). */
int scr_parse_action(const char *buf, size_t len, ScrAction *a);

/* Parse "ID(init a1 ... a19)": ID is 1-32 of [A-Za-z0-9_-], 19 angles in [-90, 90] deg
 * separated by whitespace, trailing whitespace and NULs allowed.
 * Returns 1 and fills angles on success, 0 otherwise. */
int scr_parse_init(const char *buf, size_t len, double angles[SCR_N_TRACK]);

/* Append a number with a fixed number of decimals (0..7); returns the new end. */
char *scr_put_num(char *p, double v, int decimals);

#endif
