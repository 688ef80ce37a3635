// Result<T>: the value-or-error return of every driver I/O call (no exceptions on the hot path).
#pragma once

#include <cassert>
#include <string>
#include <string_view>
#include <utility>
#include <variant>

namespace coil::drivers {

/// What went wrong in a driver call; the daemon maps each onto an API error reason.
enum class Errc {
  timeout,           ///< the device did not answer within its response timeout
  not_connected,     ///< the link is down (and the reconnect back-off has not elapsed)
  io_error,          ///< the link failed mid-transaction (reset, EOF, serial error)
  protocol_error,    ///< a reply that could not be parsed (bad CRC, garbage, wrong length)
  device_exception,  ///< the device refused the request (Modbus exception, SCPI error queue)
  device_fault,      ///< the device reports a latched fault (status bits)
  invalid_argument,  ///< a request the driver cannot express (channel out of range, NaN)
  out_of_range,      ///< a value outside what the register/encoding can hold
};

std::string_view to_string(Errc code) noexcept;

/// An error with a message that names the device and what failed.
struct Error {
  Errc code;
  std::string message;
};

/// Either a value or an error (a driver Error unless `E` says otherwise; the daemon uses its
/// own domain error). `[[nodiscard]]` because ignoring a device error is a defect.
template <class T, class E = Error>
class [[nodiscard]] Result {
 public:
  Result(T value) : v_(std::move(value)) {}  // NOLINT(google-explicit-constructor)
  Result(E error) : v_(std::move(error)) {}  // NOLINT(google-explicit-constructor)

  bool ok() const noexcept { return v_.index() == 0; }
  explicit operator bool() const noexcept { return ok(); }
  const T& value() const& { assert(ok()); return std::get<0>(v_); }
  T&& value() && { assert(ok()); return std::get<0>(std::move(v_)); }
  const E& error() const& { assert(!ok()); return std::get<1>(v_); }

 private:
  std::variant<T, E> v_;
};

template <class E>
class [[nodiscard]] Result<void, E> {
 public:
  Result() = default;
  Result(E error) : error_(std::move(error)), ok_(false) {}  // NOLINT(google-explicit-constructor)

  bool ok() const noexcept { return ok_; }
  explicit operator bool() const noexcept { return ok_; }
  const E& error() const& { assert(!ok_); return error_; }

 private:
  E error_{};
  bool ok_ = true;
};

/// Shorthand for building an error result.
inline Error make_error(Errc code, std::string message) { return Error{code, std::move(message)}; }

}  // namespace coil::drivers
