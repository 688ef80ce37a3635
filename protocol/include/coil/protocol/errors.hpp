/// JSON-RPC error codes, the symbolic `data.reason` vocabulary and the RpcError exception.
#pragma once

#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>

#include <nlohmann/json.hpp>

namespace coil::protocol {

/// Every error code coild puts on the wire. The five standard JSON-RPC 2.0 codes come first; the
/// application codes (-32000..-32099) each have exactly one symbolic reason, sent as `data.reason`.
/// The numbers and reason strings are public contract: never renumber, only add.
enum class ErrorCode : int {
  parse_error = -32700,       ///< Not valid JSON (also invalid UTF-8 and binary data).
  invalid_request = -32600,   ///< Valid JSON but not a JSON-RPC 2.0 request (or line too long).
  method_not_found = -32601,  ///< No such method.
  invalid_params = -32602,    ///< Wrong, missing, extra or out-of-range params; see `data.path`.
  internal_error = -32603,    ///< A handler failed unexpectedly; details only in the server log.

  unauthorized = -32001,        ///< reason "unauthorized": `auth` required or the token was wrong.
  locked = -32003,              ///< reason "locked": another session holds control (`data.holder`).
  limit = -32004,               ///< reason "limit": a current/field/slew/compliance limit was hit.
  device_fault = -32006,        ///< reason "device fault": a latched fault needs `fault.clear`.
  device_unavailable = -32007,  ///< reason "device unavailable": device disconnected/reconnecting.
  timeout = -32008,             ///< reason "timeout": an operation did not complete in time.
  readback_mismatch = -32009,   ///< reason "readback mismatch": readback not within tolerance.
  busy = -32011,                ///< reason "busy": an operation is in progress / server is full.
  invalid_state = -32012,       ///< reason "invalid state": not allowed in the current state.
};

/// The numeric value sent in `error.code`.
constexpr int to_int(ErrorCode code) noexcept { return static_cast<int>(code); }

/// True for the application codes, which carry a `data.reason`.
constexpr bool is_application_code(ErrorCode code) noexcept {
  return to_int(code) >= -32099 && to_int(code) <= -32000;
}

/// For an application code its wire reason ("device fault"); for a standard code its standard
/// message ("Parse error", "Invalid Request", ...).
std::string_view to_string(ErrorCode code) noexcept;

/// The application code whose reason is `reason` ("locked" -> ErrorCode::locked), if any.
std::optional<ErrorCode> code_from_reason(std::string_view reason) noexcept;

/// The error a method handler throws; the server turns it into a JSON-RPC error response.
/// `data` is null or an object; for application codes it always holds `reason`.
/// Never put unbounded client input into `message` or `data` (use `quote_bounded`).
struct RpcError : std::exception {
  /// Error with an application or standard code. For application codes `data.reason` is set
  /// from the code (any `reason` already in `data` is overwritten); `data` must be null or an
  /// object.
  RpcError(ErrorCode code, std::string message, nlohmann::json data = nullptr);
  /// Error with a raw numeric code, used as is (no reason is added).
  RpcError(int code, std::string message, nlohmann::json data = nullptr);

  /// -32602 with `data.path` = `path`, a JSON pointer such as "/params/B_nT/1".
  static RpcError invalid_params(std::string message, std::string path);
  /// -32600 with the given message.
  static RpcError invalid_request(std::string message);
  /// -32601 naming the (bounded) method.
  static RpcError method_not_found(std::string_view method);

  /// The message, so that logs of a stray RpcError are readable.
  const char* what() const noexcept override { return message.c_str(); }

  int code;
  std::string message;
  nlohmann::json data;
};

/// `text` in single quotes, cut at `max_bytes` (on a UTF-8 boundary, with "..." appended), so
/// that error messages never echo unbounded client input.
std::string quote_bounded(std::string_view text, std::size_t max_bytes = 64);

}  // namespace coil::protocol
