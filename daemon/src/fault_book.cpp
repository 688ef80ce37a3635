// FaultBook (see fault_book.hpp).
#include "coil/daemon/fault_book.hpp"

#include <algorithm>

namespace coil::daemon {

std::optional<Fault> FaultBook::latch(std::string device, Reason reason, std::string message,
                                      std::chrono::system_clock::time_point time) {
  for (const auto& f : faults_) {
    if (f.device == device && f.reason == reason) return std::nullopt;  // one entry per cause
  }
  faults_.push_back(Fault{next_id_++, std::move(device), reason, std::move(message), time});
  return faults_.back();
}

FaultBook::Decision FaultBook::decide(bool adopted, bool stopping, bool stop_ramps_down) const {
  if (!adopted) return Decision::hold;
  // A stop ramp goes on without the faulted device, whatever the fault policy says.
  if (stop_ramps_down) return Decision::ramp_to_zero;
  return on_fault_ == Policy::ramp_to_zero && !stopping ? Decision::ramp_to_zero : Decision::hold;
}

bool FaultBook::device_faulted(std::string_view device) const {
  return std::any_of(faults_.begin(), faults_.end(), [&](const Fault& f) {
    return f.device == device && f.reason != Reason::limit;
  });
}

bool FaultBook::any_device_fault() const {
  return std::any_of(faults_.begin(), faults_.end(),
                     [](const Fault& f) { return f.reason != Reason::limit; });
}

std::size_t FaultBook::clear() {
  const std::size_t n = faults_.size();
  faults_.clear();
  return n;
}

}  // namespace coil::daemon
