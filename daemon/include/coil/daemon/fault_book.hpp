// The latched faults, and what each new one means for the output.
#pragma once

#include <chrono>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "coil/daemon/error.hpp"

namespace coil::daemon {

/// What the other channels do when a device faults, or all of them on SIGTERM / client loss.
enum class Policy { hold, ramp_to_zero };

/// A latched fault; it stays in the list until fault.clear succeeds.
struct Fault {
  std::uint64_t id = 0;
  std::string device;
  Reason reason = Reason::device_fault;
  std::string message;
  std::chrono::system_clock::time_point time;
};

/// The faults latched since the last fault.clear, one per device and reason. It decides; the
/// controller acts.
class FaultBook {
 public:
  /// What the output does about a new fault.
  enum class Decision { hold, ramp_to_zero };

  explicit FaultBook(Policy on_fault) : on_fault_(on_fault) {}

  /// Latches the fault unless one of the same device and reason is latched already; the new
  /// fault, or nothing.
  std::optional<Fault> latch(std::string device, Reason reason, std::string message,
                             std::chrono::system_clock::time_point time);
  /// What a new fault means: ramp the healthy axes to zero by policy.on_fault (not while a stop
  /// that holds runs), or by a stop that ramps to zero whatever the policy; else hold them
  /// where they are. Nothing moves before the devices have been adopted.
  Decision decide(bool adopted, bool stopping, bool stop_ramps_down) const;

  /// A fault of `device` that makes it unwritable: any but a limit fault, which leaves the
  /// device healthy so that the way down stays open.
  bool device_faulted(std::string_view device) const;
  bool any_device_fault() const;
  bool empty() const { return faults_.empty(); }
  const std::vector<Fault>& all() const { return faults_; }
  /// Unlatches all; how many there were.
  std::size_t clear();

 private:
  Policy on_fault_;
  std::vector<Fault> faults_;
  std::uint64_t next_id_ = 1;
};

}  // namespace coil::daemon
