// Domain errors → JSON-RPC errors.
#include "api/errors.hpp"

namespace coil::daemon {

using protocol::ErrorCode;

ErrorCode rpc_code(Reason reason) noexcept {
  switch (reason) {
    case Reason::invalid_argument: return ErrorCode::invalid_params;
    case Reason::limit: return ErrorCode::limit;
    case Reason::device_unavailable: return ErrorCode::device_unavailable;
    case Reason::device_fault: return ErrorCode::device_fault;
    case Reason::readback_mismatch: return ErrorCode::readback_mismatch;
    case Reason::timeout: return ErrorCode::timeout;
    case Reason::busy: return ErrorCode::busy;
    case Reason::locked: return ErrorCode::locked;
    case Reason::invalid_state:
    case Reason::superseded:
    case Reason::cancelled:
      return ErrorCode::invalid_state;
  }
  return ErrorCode::internal_error;
}

protocol::RpcError to_rpc(const Error& e) {
  if (e.reason == Reason::invalid_argument) {
    return protocol::RpcError::invalid_params(e.message, e.path.empty() ? "/params" : e.path);
  }
  nlohmann::json data = nlohmann::json::object();
  if (e.reason == Reason::limit) {
    data["limit"] = e.limit;
    data["value"] = e.value;
    data["max"] = e.max;
  }
  if (e.axis) data["axis"] = kAxisNames[*e.axis];
  if (!e.device.empty()) data["device"] = e.device;
  if (e.faults) data["faults"] = e.faults;
  if (e.index) data["index"] = *e.index;
  return protocol::RpcError(rpc_code(e.reason), e.message, std::move(data));
}

}  // namespace coil::daemon
