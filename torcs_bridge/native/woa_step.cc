// SPDX-License-Identifier: MIT (the project's own code; it uses no TORCS code or headers)
//
// The per-step UDP exchange of the batched TORCS env as an XLA FFI handler.
//
// torcs_bridge/native.py loads this library, registers the handler "woa_torcs_step" and keeps
// each pool's slots (socket, last core values, counters, the episode's actions) in a Bridge
// here. One call sends the N actions, receives and decodes the N replies and applies the
// episode rules, writing the same f32 rows as TorcsPool.step_packed. Anything unusual (a
// reply that is late, a control message, a message the fast decoder does not take, an
// episode that ends) is only reported in the status row; TorcsPool.finish_native then does
// what its Python step does for those cars. The decoder accepts a subset of what
// protocol.decode_core accepts, with the same values; everything else is left to Python.

#include <poll.h>
#include <sys/socket.h>

#include <cerrno>
#include <chrono>
#include <clocale>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <locale.h>
#include <mutex>
#include <string>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

constexpr int kCoreLen = 31;   // protocol.CORE_LEN
constexpr int kDist = 29;      // protocol.CORE_DIST
constexpr int kTimeouts = 30;  // protocol.CORE_TIMEOUTS
constexpr int kFlags = 10;     // pool.FLAGS
constexpr int kPacked = 2 * kCoreLen + kFlags;
constexpr int kSpeedX = 21, kTrackPos = 20, kAngle = 0;
constexpr double kMaxValue = 1e30;  // larger values are left to Python

enum Status : int32_t { kOk = 0, kDone = 1, kPending = 2, kOver = 3, kUndecoded = 4,
                        kNotReady = 5 };

struct Slot {
  int fd = -1;
  double core[kCoreLen] = {};
  int32_t t = 0, no_progress = 0;
  int32_t gear = 1;                  // the gear last requested (the gearbox's hysteresis)
  std::vector<std::string> history;  // the episode's action datagrams
  std::string raw;                   // the last datagram, when status is kUndecoded
};

struct Bridge {
  std::vector<Slot> slots;
  double max_steps = 10000, min_progress_kmh = 5, no_progress_steps = 100, max_timeouts = 0;
  bool offroad_ends = true;  // |trackPos| > 1 ends the episode (sim_track.rules)
  double lo[3] = {-1, 0, 0}, hi[3] = {1, 1, 1};
  double gear_up[5] = {50, 80, 110, 140, 170};
  double gear_margin = 0;  // sim_track.gearbox: down only below a threshold minus this
  double wait_s = 0.05;
  int64_t config = -1;  // the (track, rules) the pool was reset with
};

std::mutex g_mu;
std::vector<Bridge*> g_bridges;

Bridge* find(int64_t h) {
  std::lock_guard<std::mutex> lock(g_mu);
  if (h < 0 || h >= static_cast<int64_t>(g_bridges.size())) return nullptr;
  return g_bridges[h];
}

Slot* find_slot(int64_t h, int i) {
  Bridge* b = find(h);
  if (b == nullptr || i < 0 || i >= static_cast<int>(b->slots.size())) return nullptr;
  return &b->slots[i];
}

locale_t c_locale() {
  static locale_t loc = newlocale(LC_NUMERIC_MASK, "C", static_cast<locale_t>(0));
  return loc;
}

// -?digits[.digits*][(e|E)[+-]digits]: numbers Python's float() reads the same way
bool plain_number(const char* s, size_t n) {
  size_t i = 0;
  if (i < n && s[i] == '-') ++i;
  size_t d0 = i;
  while (i < n && s[i] >= '0' && s[i] <= '9') ++i;
  if (i == d0) return false;
  if (i < n && s[i] == '.') {
    ++i;
    while (i < n && s[i] >= '0' && s[i] <= '9') ++i;
  }
  if (i < n && (s[i] == 'e' || s[i] == 'E')) {
    ++i;
    if (i < n && (s[i] == '+' || s[i] == '-')) ++i;
    size_t e0 = i;
    while (i < n && s[i] >= '0' && s[i] <= '9') ++i;
    if (i == e0) return false;
  }
  return i == n;
}

struct Token {
  const char* p;
  size_t n;
};

// protocol.decode_core's positional fast path: tokens of data[1:-1] split at ")(" and " "
bool decode_core(const char* d, size_t len, double* out) {
  static const char* kNames[] = {"angle", "track", "trackPos", "speedX", "speedY", "speedZ",
                                 "wheelSpinVel", "rpm", "distRaced", "scrTimeouts"};
  static const int kArity[] = {1, 19, 1, 1, 1, 1, 4, 1, 1, 1};
  constexpr int kTokens = 41;  // the last core value is token 40
  if (len < 2 || d[0] != '(' || d[len - 1] != ')') return false;
  if (std::memchr(d, '_', len) != nullptr) return false;
  Token tok[kTokens];
  int nt = 0;
  size_t start = 1, end = len - 1, i = 1;
  while (i < end && nt < kTokens) {
    if (d[i] == ' ') {
      tok[nt++] = {d + start, i - start};
      start = ++i;
    } else if (d[i] == ')' && i + 1 < end && d[i + 1] == '(') {
      tok[nt++] = {d + start, i - start};
      i += 2;
      start = i;
    } else {
      ++i;
    }
  }
  if (nt < kTokens && i >= end) tok[nt++] = {d + start, end - start};
  if (nt < kTokens) return false;
  int pos = 0, k = 0;
  char buf[64];
  for (int g = 0; g < 10; ++g) {
    size_t nl = std::strlen(kNames[g]);
    if (tok[pos].n != nl || std::memcmp(tok[pos].p, kNames[g], nl) != 0) return false;
    for (int j = 1; j <= kArity[g]; ++j) {
      const Token& t = tok[pos + j];
      if (t.n == 0 || t.n >= sizeof(buf) || !plain_number(t.p, t.n)) return false;
      std::memcpy(buf, t.p, t.n);
      buf[t.n] = '\0';
      double v = strtod_l(buf, nullptr, c_locale());
      if (!(std::fabs(v) <= kMaxValue)) return false;
      out[k++] = v;
    }
    pos += kArity[g] + 1;
  }
  return true;
}

int encode_action(double steer, double accel, double brake, int gear, char* out, size_t cap) {
  return std::snprintf(out, cap,
                       "(accel %.6f)(brake %.6f)(gear %d)(steer %.6f)(clutch %.6f)(meta %d)",
                       accel, brake, gear, steer, 0.0, 0);
}

int gear_for(const Bridge& b, double speed_x, int current) {  // sim_track.gearbox.gear_for
  int up = 1, down = 1;
  for (double t : b.gear_up) {
    up += speed_x > t ? 1 : 0;
    down += speed_x > t - b.gear_margin ? 1 : 0;
  }
  int g = current > up ? current : up;
  return g < down ? g : down;
}

double clip(double v, double lo, double hi) {  // Python's min(max(v, lo), hi)
  double m = lo > v ? lo : v;
  return hi < m ? hi : m;
}

bool equals(const char* d, ssize_t n, const char* s) {
  return static_cast<size_t>(n) == std::strlen(s) && std::memcmp(d, s, n) == 0;
}

// The slot's next message within b.wait_s; its status, with s->core updated when kOk.
Status receive(const Bridge& b, Slot* s, std::vector<char>& buf) {
  using clock = std::chrono::steady_clock;
  const auto deadline = clock::now() + std::chrono::duration<double>(b.wait_s);
  while (true) {
    auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - clock::now());
    pollfd p{s->fd, POLLIN, 0};
    int r = poll(&p, 1, left.count() > 0 ? static_cast<int>(left.count()) : 0);
    if (r < 0 && errno == EINTR) continue;
    if (r <= 0) return kPending;
    ssize_t n = recv(s->fd, buf.data(), buf.size(), 0);
    if (n < 0) {
      if (errno == ECONNREFUSED || errno == EAGAIN || errno == EINTR) {
        if (clock::now() >= deadline) return kPending;
        continue;
      }
      return kPending;  // Python's client sees the same error and decides
    }
    const char* d = buf.data();
    if (equals(d, n, "***identified***")) continue;
    if (equals(d, n, "***shutdown***") || equals(d, n, "***restart***")) return kOver;
    double core[kCoreLen];
    if (!decode_core(d, static_cast<size_t>(n), core)) {
      s->raw.assign(d, static_cast<size_t>(n));
      return kUndecoded;
    }
    std::memcpy(s->core, core, sizeof core);
    return kOk;
  }
}

// TorcsPool._row for a received message: counters, rules (sim_track.rules.check) and the
// f32 row; true when done.
bool write_row(const Bridge& b, Slot* s, double prev_dist, float* row) {
  const double* c = s->core;
  double cos_a = std::cos(c[kAngle]);
  s->no_progress = c[kSpeedX] * cos_a < b.min_progress_kmh ? s->no_progress + 1 : 0;
  s->t += 1;
  bool off = std::fabs(c[kTrackPos]) > 1.0, back = cos_a < 0.0;
  bool stuck = b.no_progress_steps > 0 && s->no_progress >= b.no_progress_steps;
  bool term = (off && b.offroad_ends) || back || stuck;
  bool invalid = c[kTimeouts] > b.max_timeouts;
  bool trunc = (s->t >= b.max_steps || invalid) && !term;
  for (int j = 0; j < kCoreLen; ++j) row[j] = row[kCoreLen + j] = static_cast<float>(c[j]);
  float* f = row + 2 * kCoreLen;
  f[0] = term;
  f[1] = trunc;
  f[2] = static_cast<float>(s->t);
  f[3] = static_cast<float>(s->no_progress);
  f[4] = static_cast<float>(c[kDist] - prev_dist);
  f[5] = off;
  f[6] = back;
  f[7] = stuck;
  f[8] = 0.0f;  // fault: only Python's recovery cuts an episode
  f[9] = invalid;
  return term || trunc;
}

ffi::Error step_impl(int64_t handle, int64_t config, ffi::Buffer<ffi::F32> actions, ffi::Buffer<ffi::S32> dep,
                     ffi::ResultBuffer<ffi::F32> packed, ffi::ResultBuffer<ffi::S32> status) {
  (void)dep;  // only orders this call after the previous step's results
  Bridge* b = find(handle);
  if (b == nullptr) return ffi::Error::InvalidArgument("woa_torcs_step: unknown pool handle");
  const size_t n = b->slots.size();
  if (actions.element_count() != 3 * n || packed->element_count() != kPacked * n ||
      status->element_count() != n) {
    return ffi::Error::InvalidArgument("woa_torcs_step: shapes do not match the pool's cars");
  }
  const float* a = actions.typed_data();
  float* out = packed->typed_data();
  int32_t* st = status->typed_data();
  std::memset(out, 0, sizeof(float) * kPacked * n);
  bool ready = config == b->config;  // else Python raises its error for the mismatch
  for (size_t i = 0; i < n; ++i) {
    ready = ready && b->slots[i].fd >= 0 && std::isfinite(a[3 * i]) &&
            std::isfinite(a[3 * i + 1]) && std::isfinite(a[3 * i + 2]);
  }
  if (!ready) {  // Python runs the whole step (and raises what it raises)
    for (size_t i = 0; i < n; ++i) st[i] = kNotReady;
    return ffi::Error::Success();
  }
  char msg[256];
  for (size_t i = 0; i < n; ++i) {
    Slot& s = b->slots[i];
    int len = encode_action(clip(a[3 * i], b->lo[0], b->hi[0]),
                            clip(a[3 * i + 1], b->lo[1], b->hi[1]),
                            clip(a[3 * i + 2], b->lo[2], b->hi[2]),
                            s.gear = gear_for(*b, s.core[kSpeedX], s.gear), msg, sizeof msg);
    s.history.emplace_back(msg, static_cast<size_t>(len));
    (void)send(s.fd, msg, static_cast<size_t>(len), 0);  // refused sends are ignored
  }
  std::vector<char> buf(65536);
  for (size_t i = 0; i < n; ++i) {
    Slot& s = b->slots[i];
    double prev = s.core[kDist];
    Status code = receive(*b, &s, buf);
    if (code == kOk && write_row(*b, &s, prev, out + kPacked * i)) code = kDone;
    st[i] = code;
  }
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(WoaTorcsStep, step_impl,
                              ffi::Ffi::Bind()
                                  .Attr<int64_t>("handle")
                                  .Attr<int64_t>("config")
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::S32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::S32>>());

// ---- the C API torcs_bridge/native.py calls through ctypes ---------------------------------
extern "C" {

int64_t woa_bridge_new(int n) {
  std::lock_guard<std::mutex> lock(g_mu);
  auto* b = new Bridge;
  b->slots.resize(n > 0 ? n : 0);
  g_bridges.push_back(b);
  return static_cast<int64_t>(g_bridges.size()) - 1;
}

void woa_bridge_free(int64_t h) {
  std::lock_guard<std::mutex> lock(g_mu);
  if (h >= 0 && h < static_cast<int64_t>(g_bridges.size())) {
    delete g_bridges[h];
    g_bridges[h] = nullptr;
  }
}

int woa_bridge_configure(int64_t h, const double* rules, const double* lo, const double* hi,
                         const double* gear_up, double gear_margin, double wait_s,
                         int64_t config) {
  Bridge* b = find(h);
  if (b == nullptr) return -1;
  b->max_steps = rules[0];
  b->min_progress_kmh = rules[1];
  b->no_progress_steps = rules[2];
  b->max_timeouts = rules[3];
  b->offroad_ends = rules[4] != 0.0;
  for (int j = 0; j < 3; ++j) b->lo[j] = lo[j], b->hi[j] = hi[j];
  for (int j = 0; j < 5; ++j) b->gear_up[j] = gear_up[j];
  b->gear_margin = gear_margin;
  b->wait_s = wait_s;
  b->config = config;
  return 0;
}

int woa_bridge_set_slot(int64_t h, int i, int fd, const double* core, int t, int no_progress,
                        int gear) {
  Slot* s = find_slot(h, i);
  if (s == nullptr) return -1;
  s->fd = fd;
  if (core != nullptr) std::memcpy(s->core, core, sizeof s->core);
  s->t = t;
  s->no_progress = no_progress;
  s->gear = gear;
  return 0;
}

int woa_bridge_get_slot(int64_t h, int i, double* core, int* t, int* no_progress, int* gear) {
  Slot* s = find_slot(h, i);
  if (s == nullptr) return -1;
  std::memcpy(core, s->core, sizeof s->core);
  *t = s->t;
  *no_progress = s->no_progress;
  *gear = s->gear;
  return s->fd;
}

// The episode's actions joined by '\n' into out (cap bytes); returns the length needed.
int64_t woa_bridge_history(int64_t h, int i, char* out, int64_t cap) {
  Slot* s = find_slot(h, i);
  if (s == nullptr) return -1;
  std::string joined;
  for (size_t k = 0; k < s->history.size(); ++k) {
    if (k) joined += '\n';
    joined += s->history[k];
  }
  if (out != nullptr && static_cast<int64_t>(joined.size()) <= cap) {
    std::memcpy(out, joined.data(), joined.size());
  }
  return static_cast<int64_t>(joined.size());
}

int woa_bridge_set_history(int64_t h, int i, const char* joined, int64_t len) {
  Slot* s = find_slot(h, i);
  if (s == nullptr) return -1;
  s->history.clear();
  int64_t start = 0;
  for (int64_t k = 0; k <= len && len > 0; ++k) {
    if (k == len || joined[k] == '\n') {
      s->history.emplace_back(joined + start, static_cast<size_t>(k - start));
      start = k + 1;
    }
  }
  return 0;
}

int64_t woa_bridge_raw(int64_t h, int i, char* out, int64_t cap) {
  Slot* s = find_slot(h, i);
  if (s == nullptr) return -1;
  if (out != nullptr && static_cast<int64_t>(s->raw.size()) <= cap) {
    std::memcpy(out, s->raw.data(), s->raw.size());
  }
  return static_cast<int64_t>(s->raw.size());
}

int woa_decode_core(const char* data, int64_t len, double* out) {
  return decode_core(data, static_cast<size_t>(len), out) ? 1 : 0;
}

int woa_encode_action(double steer, double accel, double brake, int gear, char* out, int cap) {
  return encode_action(steer, accel, brake, gear, out, static_cast<size_t>(cap));
}

}  // extern "C"
