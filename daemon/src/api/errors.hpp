// Domain errors → JSON-RPC errors: the one mapping.
#pragma once

#include "coil/daemon/error.hpp"
#include "coil/protocol/errors.hpp"

namespace coil::daemon {

protocol::ErrorCode rpc_code(Reason reason) noexcept;
protocol::RpcError to_rpc(const Error& error);

/// The value, or the error thrown as the RpcError the server answers with.
template <class T>
T unwrap(Outcome<T> outcome) {
  if (!outcome) throw to_rpc(outcome.error());
  return std::move(outcome).value();
}
inline void unwrap(const Outcome<>& outcome) {
  if (!outcome) throw to_rpc(outcome.error());
}

}  // namespace coil::daemon
