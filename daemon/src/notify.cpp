// SystemdNotifier over libsystemd.
#include "coil/daemon/notify.hpp"

#include <systemd/sd-daemon.h>

#include <cstdint>
#include <string>

namespace coil::daemon {

SystemdNotifier::SystemdNotifier() {
  std::uint64_t usec = 0;
  if (sd_watchdog_enabled(0, &usec) > 0 && usec > 0) {
    interval_ = std::chrono::microseconds(usec / 2);
  }
}

void SystemdNotifier::ready() const { sd_notify(0, "READY=1"); }

void SystemdNotifier::status(std::string_view text) const {
  std::string msg = "STATUS=";
  msg += text;
  sd_notify(0, msg.c_str());
}

void SystemdNotifier::watchdog() const { sd_notify(0, "WATCHDOG=1"); }

void SystemdNotifier::stopping() const { sd_notify(0, "STOPPING=1"); }

}  // namespace coil::daemon
