// Clocks of the simulated facility.
#include "coil/drivers/sim/clock.hpp"

#include <algorithm>
#include <thread>

namespace coil::drivers::sim {

Clock::time_point SteadyClock::now() const { return std::chrono::steady_clock::now(); }

void SteadyClock::sleep_until(time_point t) { std::this_thread::sleep_until(t); }

ManualClock::ManualClock(time_point start) : now_(start) {}

Clock::time_point ManualClock::now() const {
  std::lock_guard lock(mutex_);
  return now_;
}

void ManualClock::sleep_until(time_point t) {
  std::lock_guard lock(mutex_);
  now_ = std::max(now_, t);
}

void ManualClock::advance(duration d) {
  std::lock_guard lock(mutex_);
  if (d > duration::zero()) now_ += d;
}

void ManualClock::advance_s(double seconds) {
  advance(std::chrono::duration_cast<duration>(std::chrono::duration<double>(seconds)));
}

}  // namespace coil::drivers::sim
