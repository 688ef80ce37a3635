// The daemon's domain errors: what the controller, sweeps, magnetometers and the data log
// report. The API maps them onto JSON-RPC codes in one place (daemon/src/api/errors.cpp).
#pragma once

#include <cstddef>
#include <optional>
#include <string>
#include <string_view>

#include "coil/drivers/result.hpp"

namespace coil::daemon {

enum class Reason {
  invalid_argument,    ///< a request the facility cannot carry out as given (`path` names it)
  limit,               ///< a current, field, slew or compliance limit (`limit`, `value`, `max`)
  device_unavailable,  ///< a device is not connected or has not been read yet
  device_fault,        ///< a device reports a fault, or a fault is latched
  readback_mismatch,   ///< a read-back did not come within tolerance in time
  timeout,             ///< an operation did not complete in time
  invalid_state,       ///< not allowed in the present state
  busy,                ///< another operation (a sweep, a profile) is in progress
  superseded,          ///< a newer write replaced the one waited for
  cancelled,           ///< the waiter went away, or the operation was cancelled
  locked,              ///< another owner holds control
};
std::string_view to_string(Reason r) noexcept;

/// What went wrong, with the facts a client needs to act on it.
struct Error {
  Reason reason = Reason::invalid_state;
  std::string message;
  std::string device;       ///< the device concerned, if any
  std::optional<int> axis;  ///< the coil axis concerned (0..2), if any
  std::string limit;        ///< for Reason::limit: "current_A", "field_nT" or "compliance_V"
  double value = 0.0;       ///< for Reason::limit: the value that exceeded it
  double max = 0.0;         ///< for Reason::limit: the limit
  std::string path;         ///< for Reason::invalid_argument: the parameter, as "/params/..."
  std::size_t faults = 0;   ///< for a refusal because faults are latched: how many
  std::optional<std::size_t> index;  ///< the point (of a profile) concerned, if any
};

/// A value or a domain Error.
template <class T = void>
using Outcome = drivers::Result<T, Error>;

inline Error make_error(Reason reason, std::string message) {
  return Error{reason, std::move(message), {}, {}, {}, 0.0, 0.0, {}, 0, {}};
}

/// Axis names in messages and in error data.
inline constexpr const char* kAxisNames[3] = {"x", "y", "z"};

}  // namespace coil::daemon
