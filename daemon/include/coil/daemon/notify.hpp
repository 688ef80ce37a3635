// systemd notification (sd_notify): READY, STATUS, WATCHDOG, STOPPING.
#pragma once

#include <chrono>
#include <optional>
#include <string_view>

namespace coil::daemon {

/// Thin wrapper over libsystemd's sd_notify; every call is a no-op without NOTIFY_SOCKET.
class SystemdNotifier {
 public:
  SystemdNotifier();
  void ready() const;
  void status(std::string_view text) const;
  void watchdog() const;
  void stopping() const;
  /// Half the watchdog period systemd asked for (WATCHDOG_USEC), if it asked.
  std::optional<std::chrono::microseconds> watchdog_interval() const { return interval_; }

 private:
  std::optional<std::chrono::microseconds> interval_;
};

}  // namespace coil::daemon
