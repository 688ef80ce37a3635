// Error-code vocabulary and RpcError.
#include "coil/protocol/errors.hpp"

#include <cstdio>

#include <array>
#include <utility>

namespace coil::protocol {
namespace {

constexpr std::array<std::pair<ErrorCode, std::string_view>, 14> kNames{{
    {ErrorCode::parse_error, "Parse error"},
    {ErrorCode::invalid_request, "Invalid Request"},
    {ErrorCode::method_not_found, "Method not found"},
    {ErrorCode::invalid_params, "Invalid params"},
    {ErrorCode::internal_error, "Internal error"},
    {ErrorCode::unauthorized, "unauthorized"},
    {ErrorCode::locked, "locked"},
    {ErrorCode::limit, "limit"},
    {ErrorCode::device_fault, "device fault"},
    {ErrorCode::device_unavailable, "device unavailable"},
    {ErrorCode::timeout, "timeout"},
    {ErrorCode::readback_mismatch, "readback mismatch"},
    {ErrorCode::busy, "busy"},
    {ErrorCode::invalid_state, "invalid state"},
}};

}  // namespace

std::string_view to_string(ErrorCode code) noexcept {
  for (const auto& [c, name] : kNames) {
    if (c == code) return name;
  }
  return "unknown error";
}

std::optional<ErrorCode> code_from_reason(std::string_view reason) noexcept {
  for (const auto& [c, name] : kNames) {
    if (is_application_code(c) && name == reason) return c;
  }
  return std::nullopt;
}

RpcError::RpcError(ErrorCode error_code, std::string error_message, nlohmann::json error_data)
    : RpcError(to_int(error_code), std::move(error_message), std::move(error_data)) {
  if (is_application_code(error_code)) {
    if (!data.is_object()) data = nlohmann::json::object();
    data["reason"] = std::string(to_string(error_code));
  }
}

RpcError::RpcError(int error_code, std::string error_message, nlohmann::json error_data)
    : code(error_code), message(std::move(error_message)), data(std::move(error_data)) {}

RpcError RpcError::invalid_params(std::string message, std::string path) {
  return RpcError(ErrorCode::invalid_params, std::move(message),
                  nlohmann::json{{"path", std::move(path)}});
}

RpcError RpcError::invalid_request(std::string message) {
  return RpcError(ErrorCode::invalid_request, std::move(message));
}

RpcError RpcError::method_not_found(std::string_view method) {
  return RpcError(ErrorCode::method_not_found, "Method not found: " + quote_bounded(method));
}

std::string quote_bounded(std::string_view text, std::size_t max_bytes) {
  std::string out = "'";
  std::size_t i = 0;
  while (i < text.size() && i < max_bytes) {
    const auto c = static_cast<unsigned char>(text[i]);
    const std::size_t length = c < 0x80           ? 1
                               : (c >> 5) == 0x6  ? 2
                               : (c >> 4) == 0xE  ? 3
                               : (c >> 3) == 0x1E ? 4
                                                  : 0;
    bool valid = length > 0 && i + length <= text.size();
    for (std::size_t k = 1; valid && k < length; ++k) {
      valid = (static_cast<unsigned char>(text[i + k]) & 0xC0) == 0x80;
    }
    // C1 controls (U+0080..U+009F) are valid UTF-8 but terminal commands all the same.
    const bool c1 =
        valid && length == 2 && c == 0xC2 && static_cast<unsigned char>(text[i + 1]) < 0xA0;
    if (c1) {
      char escaped[8];
      std::snprintf(escaped, sizeof escaped, "\\u%04X", static_cast<unsigned char>(text[i + 1]));
      out += escaped;
      i += 2;
      continue;
    }
    if (valid && length > 1) {
      // A sequence that would run past the cut is left out whole, never split.
      if (i + length > max_bytes) break;
      out.append(text.substr(i, length));
      i += length;
      continue;
    }
    // A control byte or a broken sequence is written as an escape, so that a client's string
    // can neither start a line of its own in a log nor move a terminal's cursor.
    if (c == '\n') {
      out += "\\n";
    } else if (c == '\r') {
      out += "\\r";
    } else if (c == '\t') {
      out += "\\t";
    } else if (!valid || c < 0x20 || c == 0x7F) {
      char escaped[5];
      std::snprintf(escaped, sizeof escaped, "\\x%02X", c);
      out += escaped;
    } else {
      out += static_cast<char>(c);
    }
    ++i;
  }
  if (i < text.size()) out += "...";
  return out + "'";
}

}  // namespace coil::protocol
