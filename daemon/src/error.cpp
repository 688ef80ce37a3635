// Names of the domain error reasons (log lines and tests).
#include "coil/daemon/error.hpp"

namespace coil::daemon {

std::string_view to_string(Reason r) noexcept {
  switch (r) {
    case Reason::invalid_argument: return "invalid argument";
    case Reason::limit: return "limit";
    case Reason::device_unavailable: return "device unavailable";
    case Reason::device_fault: return "device fault";
    case Reason::readback_mismatch: return "readback mismatch";
    case Reason::timeout: return "timeout";
    case Reason::invalid_state: return "invalid state";
    case Reason::busy: return "busy";
    case Reason::superseded: return "superseded";
    case Reason::cancelled: return "cancelled";
    case Reason::locked: return "locked";
  }
  return "unknown";
}

}  // namespace coil::daemon
