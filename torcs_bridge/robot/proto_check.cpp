/*
 * woa_scr: an SCR-protocol robot module for TORCS 1.3.7 (woa-jax project).
 * Copyright (C) 2026 the woa-jax authors. GPL-2.0-or-later, see COPYING.
 *
 * proto_check: runs the robot's datagram parsers on framed input, for the fuzz tests.
 * stdin: records of a 4-byte little-endian length followed by that many bytes.
 * stdout: one line per record: "A accel brake gear steer clutch focus meta" for a valid
 * action, "I a1 ... a19" for a valid identification, "X" for a rejected datagram.
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

#include <vector>

#include "scr_proto.h"

int main()
{
    std::vector<char> buf;
    for (;;) {
        unsigned char hdr[4];
        if (fread(hdr, 1, 4, stdin) != 4) break;
        uint32_t n = hdr[0] | (hdr[1] << 8) | (hdr[2] << 16) | ((uint32_t)hdr[3] << 24);
        buf.resize(n + 1);
        if (n && fread(buf.data(), 1, n, stdin) != n) return 2;
        ScrAction a;
        double ang[SCR_N_TRACK];
        if (scr_parse_action(buf.data(), n, &a)) {
            printf("A %.17g %.17g %d %.17g %.17g %.17g %d\n", a.accel, a.brake, a.gear, a.steer,
                   a.clutch, a.focus, a.meta);
        } else if (scr_parse_init(buf.data(), n, ang)) {
            printf("I");
            for (int i = 0; i < SCR_N_TRACK; i++) printf(" %.17g", ang[i]);
            printf("\n");
        } else {
            printf("X\n");
        }
    }
    return 0;
}
