// One coild per facility: locks on the data directory and on every device endpoint, taken
// before coild binds a port or opens a device, and held until it exits.
#pragma once

#include <filesystem>
#include <stdexcept>
#include <string>
#include <vector>

#include "coil/config/facility_config.hpp"

namespace coil::daemon {

/// Another coild holds the data directory or a device endpoint (or its lock cannot be taken).
class InstanceLockError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// The endpoints of `config`'s devices that two programs cannot share: every current source's
/// link ("modbus-tcp 127.0.0.1:502 unit 1", "serial /dev/ttyUSB0", "tcp 10.0.0.5:5025") and
/// every magnetometer's serial line. Simulated devices have none.
std::vector<std::string> device_endpoints(const config::FacilityConfig& config);

/// The directory of the endpoint locks, shared by every coild on the machine: $COILD_LOCK_DIR,
/// else /run/lock where it exists, else the temporary directory.
std::filesystem::path lock_directory();

/// flock()ed files, one per thing held: `DATA_DIR/coild.lock` and, in lock_directory(), one per
/// device endpoint. Each names the PID of its holder; the kernel releases them when the process
/// ends, however it ends, so a crash leaves nothing to clean up.
class InstanceLocks {
 public:
  /// Takes every lock, or none: throws InstanceLockError naming the file, what it guards and
  /// the PID of the coild that holds it.
  explicit InstanceLocks(const config::FacilityConfig& config);
  ~InstanceLocks();
  InstanceLocks(const InstanceLocks&) = delete;
  InstanceLocks& operator=(const InstanceLocks&) = delete;

 private:
  void take(const std::filesystem::path& file, const std::string& what);

  std::vector<int> fds_;
};

}  // namespace coil::daemon
