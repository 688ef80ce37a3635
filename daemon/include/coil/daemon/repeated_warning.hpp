// RepeatedWarning: a condition that persists (a device that stays down) logged once per change.
#pragma once

#include <cstdint>
#include <string>
#include <string_view>

namespace coil::daemon {

/// Logs a warning when it differs from the previous one and only counts its repeats, so a
/// device that stays down logs once per state change or reconnect attempt (the driver's
/// message changes with each attempt) instead of once per poll. When the message changes or
/// the condition ends, one line says how often the previous one repeated.
/// \note Not thread-safe: owned by one device thread.
class RepeatedWarning {
 public:
  void warn(std::string_view message);
  /// The condition is over (the device answered): report the repeats and forget the message.
  void clear();

 private:
  void report_repeats();

  std::string last_;
  std::uint64_t repeats_ = 0;
};

}  // namespace coil::daemon
