// The clock the simulated facility runs on: the real steady clock, or a manual one for tests.
#pragma once

#include <chrono>
#include <mutex>

namespace coil::drivers::sim {

/// A monotonic time source that can also wait. The simulated physics (coil time constant,
/// drift) and the magnetometer pacing read time only through this interface, so tests can run
/// them in virtual time without sleeping.
/// \note Implementations are thread-safe.
class Clock {
 public:
  using time_point = std::chrono::steady_clock::time_point;
  using duration = std::chrono::steady_clock::duration;

  virtual ~Clock() = default;
  Clock(const Clock&) = delete;
  Clock& operator=(const Clock&) = delete;

  /// The current time.
  virtual time_point now() const = 0;
  /// Block until now() ≥ `t` (returns at once if it already is).
  virtual void sleep_until(time_point t) = 0;

 protected:
  Clock() = default;
};

/// std::chrono::steady_clock; sleep_until really sleeps.
class SteadyClock final : public Clock {
 public:
  time_point now() const override;
  void sleep_until(time_point t) override;
};

/// Virtual time for tests: now() only moves when told to. sleep_until(t) moves the time
/// forward to `t` instead of waiting, so a paced reader "waits" without any real delay.
class ManualClock final : public Clock {
 public:
  /// Starts at `start` (default: one hour after the steady clock's epoch, so that
  /// time_point arithmetic in tests never goes below the epoch).
  explicit ManualClock(time_point start = time_point{} + std::chrono::hours(1));

  time_point now() const override;
  /// Advances the time to `t` if it is later than now(); never waits.
  void sleep_until(time_point t) override;
  /// Moves the time forward by `d` (≥ 0).
  void advance(duration d);
  /// Moves the time forward by `seconds` (≥ 0).
  void advance_s(double seconds);

 private:
  mutable std::mutex mutex_;
  time_point now_;
};

}  // namespace coil::drivers::sim
