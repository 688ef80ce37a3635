// ReconnectBackoff: when a driver may try to re-open a lost link (bounded exponential back-off).
#pragma once

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <string>

#include "coil/drivers/io_stats.hpp"
#include "coil/drivers/result.hpp"

namespace coil::drivers {

/// Exponential back-off between reconnect attempts: the first attempt after a loss is due
/// `min_s` after it, each failed attempt doubles the wait up to `max_s`, a success resets it.
/// Between attempts callers fail fast (Errc::not_connected) instead of blocking, so a dead
/// device costs its thread at most one connect timeout per back-off period.
/// \note Not thread-safe: owned by the device thread.
class ReconnectBackoff {
 public:
  using Clock = std::chrono::steady_clock;

  ReconnectBackoff(double min_s, double max_s)
      : min_(std::max(min_s, 0.0)), max_(std::max(max_s, min_)), delay_(min_) {}

  /// connect() was called: reconnect automatically from now on.
  void enable() noexcept { enabled_ = true; }
  /// disconnect() was called: no automatic reconnects until the next connect().
  void disable() noexcept { enabled_ = false; }
  bool enabled() const noexcept { return enabled_; }

  /// The link was lost (or the first connect failed): next attempt `delay` from now.
  void lost(Clock::time_point now = Clock::now()) noexcept { next_ = now + as_duration(delay_); }
  /// An attempt failed: double the delay (capped) and wait that long.
  void attempt_failed(Clock::time_point now = Clock::now()) noexcept {
    delay_ = std::min(delay_ * 2.0, max_);
    next_ = now + as_duration(delay_);
  }
  void connected() noexcept { delay_ = min_; }

  bool due(Clock::time_point now = Clock::now()) const noexcept { return now >= next_; }
  /// Seconds until the next attempt may be made (0 when due).
  double wait_s(Clock::time_point now = Clock::now()) const noexcept {
    return std::max(0.0, std::chrono::duration<double>(next_ - now).count());
  }
  /// The wait the next failure will start from, in seconds.
  double delay_s() const noexcept { return delay_; }

 private:
  static Clock::duration as_duration(double s) {
    return std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s));
  }

  double min_;
  double max_;
  double delay_;
  Clock::time_point next_{};
  bool enabled_ = false;
};

/// What every driver does before I/O on a link that may be down: nothing when it is open; fail
/// fast with Errc::not_connected while reconnects are off or the back-off has not elapsed;
/// otherwise one attempt with `open()` (closing the link again when it fails), counted as a
/// reconnect when it succeeds. Never re-sends anything: `open()` only (re-)identifies.
template <class Link, class Open>
Result<void> reopen_if_due(Link& link, ReconnectBackoff& backoff, IoStatsRecorder& stats,
                           const std::string& name, Open&& open) {
  if (link.is_open()) return {};
  if (!backoff.enabled()) return make_error(Errc::not_connected, name + ": not connected");
  if (!backoff.due()) {
    // The back-off, not the time left: the message changes only with an attempt, so a caller
    // that logs each new message logs once per attempt rather than once per call.
    char delay[32];
    std::snprintf(delay, sizeof delay, "%.2f", backoff.delay_s());
    return make_error(Errc::not_connected,
                      name + ": not connected (reconnect attempts every " + delay + " s)");
  }
  if (auto r = open(); !r) {
    link.close();
    backoff.attempt_failed();
    return make_error(Errc::not_connected, name + ": reconnect failed: " + r.error().message);
  }
  backoff.connected();
  stats.record_reconnect();
  stats.set_connected(true);
  return {};
}

}  // namespace coil::drivers
