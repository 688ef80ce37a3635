// Error-code vocabulary and RpcError.
#include "coil/protocol/errors.hpp"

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
  if (text.size() <= max_bytes) return "'" + std::string(text) + "'";
  std::size_t cut = max_bytes;
  // Back off continuation bytes so the cut never splits a UTF-8 sequence.
  while (cut > 0 && (static_cast<unsigned char>(text[cut]) & 0xC0) == 0x80) --cut;
  return "'" + std::string(text.substr(0, cut)) + "...'";
}

}  // namespace coil::protocol
