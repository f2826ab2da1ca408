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
 * The robot serves the SCR protocol over UDP from rbDrive. Options come from the
 * environment of the torcs-bin process (set by torcs_bridge.launcher):
 *   WOA_SCR_ADDR          bind address (default 127.0.0.1)
 *   WOA_SCR_PORT          UDP port (default 3001)
 *   WOA_SCR_MODE          "lockstep" (default) or "scr"
 *   WOA_SCR_STEP_MS       lockstep: deadline for each action (default 60000), after which
 *                         the process exits with status 3; scr: wait per step (default 10),
 *                         after which the last action is reused and counted
 *   WOA_SCR_IDENT_MS      deadline for the client's identification (default 30000), after
 *                         which the process exits with status 4; scr mode: also the wait
 *                         for the client's first action (timeouts count from its answer)
 *   WOA_SCR_BIND_WAIT_MS  how long to retry a bind to a port in use (default 0: fail at
 *                         once, status 5); a spare started ahead on the port of a running
 *                         race binds as soon as that race lets the port go
 *   WOA_SCR_PARENT_FD     read end of a pipe whose write end the launching process holds:
 *                         when it closes (the launcher died), the process exits with status 6
 *   WOA_SCR_WARN_STEPS    scr mode: warn on stderr when every datagram of the client was
 *                         rejected for this many steps in a row (default 50)
 *   WOA_SCR_REUSEPORT     "1": bind with SO_REUSEPORT and, once identified, connect to the
 *                         client, so that races of one server share the port: the client's
 *                         datagrams reach its race, any other sender's the race still waiting
 *                         for a client (torcs_bridge.server)
 * The robot prints "woa_scr: listening on ADDR:PORT" once bound and "woa_scr: identified
 * ADDR:PORT" (the client) once identified.
 * Steps before the race start (simulated time < 0, gear forced to neutral) are driven
 * internally and not sent. meta = 1 marks the car finished: the race ends within ~2 s of
 * simulated time (driven internally, braking). Lockstep mode: rbShutdown then sends
 * ***shutdown***. Scr mode: the robot answers ***restart*** at once and lets the port go, so
 * that the next race (torcs_bridge.server starts it) binds the same port.
 */
#include <arpa/inet.h>
#include <errno.h>
#include <math.h>
#include <netinet/in.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include <algorithm>
#include <vector>

#include <car.h>
#include <raceman.h>
#include <robot.h>
#include <robottools.h>
#include <tgf.h>
#include <track.h>

#include "rangefinder.h"
#include "scr_proto.h"

#define EXIT_STEP_DEADLINE 3
#define EXIT_IDENT_DEADLINE 4
#define EXIT_SOCKET 5
#define EXIT_ORPHAN 6
#define SENSOR_RANGE 200.0

namespace {

struct Robot {
    tTrack *track = nullptr;
    BorderGrid grid;
    int fd = -1;
    sockaddr_in client{};
    bool identified = false;
    bool lockstep = true;
    int step_ms = 60000;
    int ident_ms = 30000;
    double angles[SCR_N_TRACK];
    ScrAction action{};
    bool finished = false;
    double prev_from_start = -1.0;
    double dist_raced = 0.0;
    long steps = 0, timeouts = 0, ignored = 0;
    int parent_fd = -1;      /* watchdog pipe (WOA_SCR_PARENT_FD), -1 when not given */
    int bind_wait_ms = 0;
    int warn_steps = 50;
    bool reuse_port = false;
    bool live = false;       /* scr mode: the client has answered once, deadlines apply */
    long rejected_streak = 0; /* steps in a row whose client datagrams were all rejected */
    long rejected_now = 0;   /* client datagrams rejected while waiting for this step */
    char last_rejected[64] = "";
};

Robot R;

int env_int(const char *name, int fallback)
{
    const char *v = getenv(name);
    if (!v || !*v) return fallback;
    char *end = nullptr;
    long x = strtol(v, &end, 10);
    if (*end != '\0' || x < 0 || x > 100000000) {
        fprintf(stderr, "woa_scr: bad %s=%s (want a non-negative integer)\n", name, v);
        exit(EXIT_SOCKET);
    }
    return (int)x;
}

double now_ms()
{
    timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec * 1e3 + ts.tv_nsec * 1e-6;
}

/* Sample both borders of the main track into short edges. */
void build_borders(tTrack *track)
{
    std::vector<BorderEdge> edges;
    tTrackSeg *seg = track->seg->next;  /* track->seg is the last segment */
    for (int k = 0; k < track->nseg; k++, seg = seg->next) {
        double len = seg->length, extent = seg->length;
        double step = 2.0;
        if (seg->type != TR_STR) {
            extent = seg->arc;
            double rmin = std::min(seg->radiusl, seg->radiusr);
            if (rmin > 0.5) step = std::min(2.0, sqrt(0.08 * rmin));
            len = seg->arc * std::max(seg->radiusl, seg->radiusr);
        }
        int n = (int)ceil(len / step);
        if (n < 1) n = 1;
        for (int side = 0; side < 2; side++) {
            float px = 0, py = 0;
            for (int i = 0; i <= n; i++) {
                double frac = (double)i / n;
                tTrkLocPos p;
                p.seg = seg;
                p.type = TR_LPOS_MAIN;
                p.toStart = (tdble)(frac * extent);
                p.toRight = side == 0 ? 0.0f
                                      : (tdble)(seg->startWidth +
                                                (seg->endWidth - seg->startWidth) * frac);
                tdble x, y;
                RtTrackLocal2Global(&p, &x, &y, TR_TORIGHT);
                if (i > 0) {
                    /* stretch each edge by 1 mm at both ends: no gaps at the joints */
                    double ex = x - px, ey = y - py, el = sqrt(ex * ex + ey * ey);
                    double ux = el > 0 ? ex / el * 1e-3 : 0, uy = el > 0 ? ey / el * 1e-3 : 0;
                    BorderEdge e;
                    e.x0 = (float)(px - ux);
                    e.y0 = (float)(py - uy);
                    e.x1 = (float)(x + ux);
                    e.y1 = (float)(y + uy);
                    e.s = (float)(seg->lgfromstart + (frac - 0.5 / n) * seg->length);
                    edges.push_back(e);
                }
                px = x;
                py = y;
            }
        }
    }
    R.grid.build(edges, track->length, 4.0);
}

/* Exit when the launching process has gone (its end of the watchdog pipe closed). */
void check_parent(short revents)
{
    if (revents & (POLLIN | POLLHUP | POLLERR)) {
        fprintf(stderr, "woa_scr: the launching process ended; exiting\n");
        _exit(EXIT_ORPHAN);
    }
}

/* Sleep up to ms, returning early (and exiting) when the launching process has gone. */
void nap(int ms)
{
    if (R.parent_fd < 0) {
        poll(nullptr, 0, ms);
        return;
    }
    pollfd pfd{R.parent_fd, POLLIN, 0};
    if (poll(&pfd, 1, ms) > 0) check_parent(pfd.revents);
}

/* bind, retrying while the port is in use for up to R.bind_wait_ms. */
int bind_port(const sockaddr_in &sa)
{
    double deadline = now_ms() + R.bind_wait_ms;
    for (;;) {
        if (bind(R.fd, (const sockaddr *)&sa, sizeof(sa)) == 0) return 0;
        if (errno != EADDRINUSE || now_ms() >= deadline) return -1;
        nap(2);
    }
}

void open_socket()
{
    const char *addr = getenv("WOA_SCR_ADDR");
    if (!addr || !*addr) addr = "127.0.0.1";
    int port = env_int("WOA_SCR_PORT", 3001);
    const char *mode = getenv("WOA_SCR_MODE");
    if (!mode || !*mode || strcmp(mode, "lockstep") == 0) {
        R.lockstep = true;
    } else if (strcmp(mode, "scr") == 0) {
        R.lockstep = false;
    } else {
        fprintf(stderr, "woa_scr: bad WOA_SCR_MODE=%s (want lockstep or scr)\n", mode);
        exit(EXIT_SOCKET);
    }
    R.step_ms = env_int("WOA_SCR_STEP_MS", R.lockstep ? 60000 : 10);
    R.ident_ms = env_int("WOA_SCR_IDENT_MS", 30000);
    R.bind_wait_ms = env_int("WOA_SCR_BIND_WAIT_MS", 0);
    R.warn_steps = env_int("WOA_SCR_WARN_STEPS", 50);
    R.reuse_port = env_int("WOA_SCR_REUSEPORT", 0) == 1;
    const char *pfd = getenv("WOA_SCR_PARENT_FD");
    R.parent_fd = pfd && *pfd ? env_int("WOA_SCR_PARENT_FD", -1) : -1;
    R.fd = socket(AF_INET, SOCK_DGRAM, 0);
    if (R.fd < 0) {
        perror("woa_scr: socket");
        exit(EXIT_SOCKET);
    }
    int rcvbuf = 4 << 20;
    setsockopt(R.fd, SOL_SOCKET, SO_RCVBUF, &rcvbuf, sizeof(rcvbuf));
    int one = 1;
    if (R.reuse_port && setsockopt(R.fd, SOL_SOCKET, SO_REUSEPORT, &one, sizeof(one)) != 0) {
        perror("woa_scr: SO_REUSEPORT");
        exit(EXIT_SOCKET);
    }
    sockaddr_in sa{};
    sa.sin_family = AF_INET;
    sa.sin_port = htons((uint16_t)port);
    if (inet_pton(AF_INET, addr, &sa.sin_addr) != 1) {
        fprintf(stderr, "woa_scr: bad WOA_SCR_ADDR=%s (want an IPv4 address)\n", addr);
        exit(EXIT_SOCKET);
    }
    if (bind_port(sa) != 0) {
        fprintf(stderr, "woa_scr: bind %s:%d: %s (UDP port taken by another program?)\n",
                addr, port, strerror(errno));
        exit(EXIT_SOCKET);
    }
    fprintf(stderr, "woa_scr: listening on %s:%d\n", addr, port);
}

/* Receive one datagram within timeout_ms; returns its length (0 for an empty datagram),
 * -1 on timeout, -2 when nothing could be read after all; sets *trunc when it was longer
 * than the buffer. */
ssize_t recv_within(char *buf, size_t cap, double timeout_ms, sockaddr_in *from, bool *trunc)
{
    pollfd pfd[2] = {{R.fd, POLLIN, 0}, {R.parent_fd, POLLIN, 0}};
    int ms = timeout_ms <= 0 ? 0 : (int)ceil(timeout_ms);
    int rc = poll(pfd, R.parent_fd >= 0 ? 2 : 1, ms);
    if (rc <= 0) return -1;
    if (R.parent_fd >= 0) check_parent(pfd[1].revents);
    /* POLLERR: a connected socket's pending ICMP error, cleared by the recvfrom below */
    if (!(pfd[0].revents & (POLLIN | POLLERR))) return -2;
    socklen_t fl = sizeof(*from);
    ssize_t n = recvfrom(R.fd, buf, cap, MSG_TRUNC | MSG_DONTWAIT, (sockaddr *)from, &fl);
    if (n < 0) return -2;
    *trunc = (size_t)n > cap;
    return (size_t)n > cap ? (ssize_t)cap : n;
}

void send_str(const char *s, size_t n)
{
    sendto(R.fd, s, n, 0, (sockaddr *)&R.client, sizeof(R.client));
}

bool same_client(const sockaddr_in &a)
{
    return a.sin_addr.s_addr == R.client.sin_addr.s_addr && a.sin_port == R.client.sin_port;
}

void wait_identification()
{
    char buf[SCR_MAX_DGRAM + 8];
    double deadline = now_ms() + R.ident_ms;
    while (!R.identified) {
        double left = deadline - now_ms();
        if (left <= 0) {
            fprintf(stderr, "woa_scr: no identification within %d ms\n", R.ident_ms);
            _exit(EXIT_IDENT_DEADLINE);
        }
        sockaddr_in from{};
        bool trunc = false;
        ssize_t n = recv_within(buf, SCR_MAX_DGRAM + 1, left, &from, &trunc);
        if (n == -1 || n == -2) continue;
        if (!trunc && n <= SCR_MAX_DGRAM && scr_parse_init(buf, (size_t)n, R.angles)) {
            R.client = from;
            R.identified = true;
            /* sharing the port: from now on only this client's datagrams come here */
            if (R.reuse_port && connect(R.fd, (sockaddr *)&from, sizeof(from)) != 0)
                perror("woa_scr: connect");
            static const char ok[] = "***identified***";
            send_str(ok, sizeof(ok) - 1);
            char ip[INET_ADDRSTRLEN] = "?";
            inet_ntop(AF_INET, &from.sin_addr, ip, sizeof(ip));
            fprintf(stderr, "woa_scr: identified %s:%d\n", ip, ntohs(from.sin_port));
        } else {
            R.ignored++;
        }
    }
}

/* Remember a rejected datagram of the client (printable excerpt) for the warnings. */
void note_rejected(const char *buf, ssize_t n)
{
    R.rejected_now++;
    size_t k = 0;
    for (ssize_t j = 0; j < n && k + 5 < sizeof(R.last_rejected); j++) {
        unsigned char c = (unsigned char)buf[j];
        if (c >= 32 && c < 127 && c != '\\') {
            R.last_rejected[k++] = (char)c;
        } else {
            k += snprintf(R.last_rejected + k, sizeof(R.last_rejected) - k, "\\x%02x", c);
        }
    }
    R.last_rejected[k] = '\0';
}

/* After a step without a valid action: count the streak, warn once when it reaches N. */
void step_without_action()
{
    if (R.rejected_now == 0) return;
    R.rejected_streak++;
    if (R.rejected_streak == R.warn_steps) {
        fprintf(stderr,
                "woa_scr: warning: every datagram of the client was rejected for %ld steps "
                "(scrIgnored=%ld; last: \"%s\"); see the action grammar in scr_proto.h\n",
                R.rejected_streak, R.ignored, R.last_rejected);
    }
}

/* Wait for the client's action (lockstep: until the deadline; scr: a short wait, except
 * for the first one, which may take up to the identification deadline unless the client
 * sends something else first). */
void receive_action()
{
    char buf[SCR_MAX_DGRAM + 8];
    int wait_ms = R.lockstep || R.live ? R.step_ms : std::max(R.step_ms, R.ident_ms);
    double deadline = now_ms() + wait_ms;
    R.rejected_now = 0;
    for (;;) {
        double left = deadline - now_ms();
        sockaddr_in from{};
        bool trunc = false;
        ssize_t n = left > 0 ? recv_within(buf, SCR_MAX_DGRAM + 1, left, &from, &trunc) : -1;
        if (n == -2) continue;
        if (n == -1) {
            if (R.lockstep) {
                fprintf(stderr, "woa_scr: no action within %d ms at step %ld", R.step_ms,
                        R.steps);
                if (R.rejected_now)
                    fprintf(stderr, " (%ld datagrams of the client rejected; last: \"%s\")",
                            R.rejected_now, R.last_rejected);
                fprintf(stderr, "\n");
                _exit(EXIT_STEP_DEADLINE);
            }
            R.timeouts++;
            R.live = true;
            step_without_action();
            return; /* scr mode: reuse the last action */
        }
        double dummy[SCR_N_TRACK];
        if (same_client(from) && !trunc && scr_parse_init(buf, (size_t)n, dummy)) {
            continue; /* a repeated identification: already answered */
        }
        if (!same_client(from)) {
            R.ignored++;
            continue;
        }
        if (trunc || !scr_parse_action(buf, (size_t)n, &R.action)) {
            R.ignored++;
            note_rejected(buf, n);
            if (!R.live) {  /* the client answers, wrongly: real-time deadlines from now */
                R.live = true;
                deadline = std::min(deadline, now_ms() + R.step_ms);
            }
            continue;
        }
        R.live = true;
        R.rejected_streak = 0;
        return;
    }
}

double ray(tCarElt *car, double deg)
{
    /* SCR convention: a positive sensor angle points to the right of the car axis. */
    double th = car->_yaw - deg * PI / 180.0;
    return R.grid.cast(car->_pos_X, car->_pos_Y, cos(th), sin(th), SENSOR_RANGE,
                       car->_distFromStartLine);
}

char *put_group(char *p, const char *name, const double *v, int n, int decimals)
{
    *p++ = '(';
    size_t ln = strlen(name);
    memcpy(p, name, ln);
    p += ln;
    for (int i = 0; i < n; i++) {
        *p++ = ' ';
        p = scr_put_num(p, v[i], decimals);
    }
    *p++ = ')';
    return p;
}

char *put1(char *p, const char *name, double v, int decimals)
{
    return put_group(p, name, &v, 1, decimals);
}

void opponents(tCarElt *car, tSituation *s, double out[SCR_N_OPPONENTS])
{
    for (int i = 0; i < SCR_N_OPPONENTS; i++) out[i] = SENSOR_RANGE;
    for (int j = 0; j < s->_ncars; j++) {
        tCarElt *o = s->cars[j];
        if (o == car) continue;
        double dx = o->_pos_X - car->_pos_X, dy = o->_pos_Y - car->_pos_Y;
        double d = sqrt(dx * dx + dy * dy);
        if (d >= SENSOR_RANGE) continue;
        /* clockwise angle from the car axis, in [-pi, pi): sector 0 starts at -180 deg */
        double a = car->_yaw - atan2(dy, dx);
        NORM_PI_PI(a);
        int k = (int)floor((a + PI) / (2 * PI) * SCR_N_OPPONENTS);
        if (k < 0) k = 0;
        if (k >= SCR_N_OPPONENTS) k = SCR_N_OPPONENTS - 1;
        if (d < out[k]) out[k] = d;
    }
}

size_t build_message(tCarElt *car, tSituation *s, char *buf)
{
    char *p = buf;
    double angle = RtTrackSideTgAngleL(&car->_trkPos) - car->_yaw;
    NORM_PI_PI(angle);
    double half = car->_trkPos.seg->width / 2.0;
    double track_pos = car->_trkPos.toMiddle / half;
    double track[SCR_N_TRACK], focus[SCR_N_FOCUS], opp[SCR_N_OPPONENTS], wheels[4];
    bool on_track = fabs(track_pos) <= 1.0;
    for (int i = 0; i < SCR_N_TRACK; i++) track[i] = on_track ? ray(car, R.angles[i]) : -1.0;
    bool want_focus = on_track && R.action.focus >= -90.0 && R.action.focus <= 90.0;
    for (int i = 0; i < SCR_N_FOCUS; i++)
        focus[i] = want_focus ? ray(car, R.action.focus + (i - 2)) : -1.0;
    opponents(car, s, opp);
    for (int i = 0; i < 4; i++) wheels[i] = car->_wheelSpinVel(i);
    /* the groups of the observation first, in its order (the client's fast path) */
    p = put1(p, "angle", angle, 6);
    p = put_group(p, "track", track, SCR_N_TRACK, 4);
    p = put1(p, "trackPos", track_pos, 6);
    p = put1(p, "speedX", car->_speed_x * 3.6, 4);
    p = put1(p, "speedY", car->_speed_y * 3.6, 4);
    p = put1(p, "speedZ", car->_speed_z * 3.6, 4);
    p = put_group(p, "wheelSpinVel", wheels, 4, 4);
    p = put1(p, "rpm", car->_enginerpm * 10.0, 2);
    p = put1(p, "distRaced", R.dist_raced, 4);
    p = put1(p, "scrTimeouts", (double)R.timeouts, 0);
    p = put1(p, "scrIgnored", (double)R.ignored, 0);
    p = put1(p, "curLapTime", car->_curLapTime, 3);
    p = put1(p, "damage", car->_dammage, 0);
    p = put1(p, "distFromStart", car->_distFromStartLine, 3);
    p = put1(p, "fuel", car->_fuel, 3);
    p = put1(p, "gear", car->_gear, 0);
    p = put1(p, "lastLapTime", car->_lastLapTime, 3);
    p = put_group(p, "opponents", opp, SCR_N_OPPONENTS, 1);
    p = put1(p, "racePos", car->_pos, 0);
    p = put1(p, "z", car->_pos_Z - RtTrackHeightL(&car->_trkPos), 4);
    p = put_group(p, "focus", focus, SCR_N_FOCUS, 4);
    *p = '\0';
    return (size_t)(p - buf);
}

/* scr mode, meta = 1: answer ***restart*** and let the port go for the next race. */
void release_port()
{
    static const char restart[] = "***restart***";
    send_str(restart, sizeof(restart) - 1);
    close(R.fd);
    R.fd = -1;
}

void track_distance(tCarElt *car)
{
    double d = car->_distFromStartLine;
    if (R.prev_from_start >= 0.0) {
        double delta = d - R.prev_from_start;
        double len = R.track->length;
        if (delta > len / 2) delta -= len;
        if (delta < -len / 2) delta += len;
        R.dist_raced += delta;
    }
    R.prev_from_start = d;
}

void init_track(int, tTrack *track, void *, void **car_parm_handle, tSituation *)
{
    R.track = track;
    *car_parm_handle = nullptr;
}

void new_race(int, tCarElt *, tSituation *)
{
    scr_default_action(&R.action);
    build_borders(R.track);
    open_socket();
    wait_identification();
}

void drive(int, tCarElt *car, tSituation *s)
{
    memset(&car->ctrl, 0, sizeof(tCarCtrl));
    track_distance(car);
    if (s->currentTime < 0.0) {
        car->_gearCmd = 0;
        return;
    }
    if (R.finished) {
        car->_brakeCmd = 1.0;
        car->_gearCmd = 0;
        return;
    }
    char buf[4096];
    size_t n = build_message(car, s, buf);
    send_str(buf, n);
    R.steps++;
    receive_action();
    car->_accelCmd = (tdble)R.action.accel;
    car->_brakeCmd = (tdble)R.action.brake;
    car->_gearCmd = R.action.gear;
    car->_steerCmd = (tdble)R.action.steer;
    car->_clutchCmd = (tdble)R.action.clutch;
    if (R.action.meta == 1) {
        R.finished = true;
        car->_state |= RM_CAR_STATE_FINISH;
        if (!R.lockstep) release_port();
    }
}

int pit_cmd(int, tCarElt *, tSituation *) { return ROB_PIT_IM; }

void end_race(int, tCarElt *, tSituation *) {}

void shutdown(int)
{
    if (R.fd >= 0) {
        if (R.identified) {
            static const char bye[] = "***shutdown***";
            send_str(bye, sizeof(bye) - 1);
        }
        close(R.fd);
        R.fd = -1;
    }
    fprintf(stderr, "woa_scr: steps=%ld timeouts=%ld ignored=%ld\n", R.steps, R.timeouts,
            R.ignored);
}

int init_itf(int index, void *pt)
{
    tRobotItf *itf = (tRobotItf *)pt;
    itf->rbNewTrack = init_track;
    itf->rbNewRace = new_race;
    itf->rbDrive = drive;
    itf->rbPitCmd = pit_cmd;
    itf->rbEndRace = end_race;
    itf->rbShutdown = shutdown;
    itf->index = index;
    return 0;
}

}  // namespace

extern "C" int woa_scr(tModInfo *mod_info)
{
    memset(mod_info, 0, 10 * sizeof(tModInfo));
    mod_info[0].name = strdup("woa_scr");
    mod_info[0].desc = strdup("SCR protocol server for woa-jax (lockstep or SCR timing)");
    mod_info[0].fctInit = init_itf;
    mod_info[0].gfId = ROB_IDENT;
    mod_info[0].index = 0;
    return 0;
}
