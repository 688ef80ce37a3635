// Domain errors → JSON-RPC errors: the one mapping; and the params' vectors as Vec3.
#pragma once

#include <array>

#include "coil/daemon/controller.hpp"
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

/// A params vector (Params::require_vec3) as the Vec3 the daemon computes with.
inline Vec3 vec(const std::array<double, 3>& a) { return {a[0], a[1], a[2]}; }

}  // namespace coil::daemon
