/// Dispatcher: the method table the application hands to the server.
#pragma once

#include <chrono>
#include <functional>
#include <map>
#include <string>
#include <string_view>
#include <vector>

#include <boost/asio/awaitable.hpp>
#include <nlohmann/json.hpp>

#include "coil/protocol/jsonrpc.hpp"
#include "coil/protocol/session.hpp"

namespace coil::protocol {

namespace asio = boost::asio;

/// Maps method names to handlers. Handlers run on the calling session's executor (the server's
/// io thread); they return the `result` value or throw `RpcError` (any other exception becomes
/// -32603 and is logged). Request lines of one session run concurrently (interleaved on the
/// io thread: each runs until its next co_await), and each reply is sent as soon as it
/// is ready, so a waiting handler holds up neither its session nor others. Entries of one
/// batch run one after another. A handler of a closed session is cancelled; see
/// `SessionContext::open()`.
///
/// Register all methods before `Server::start()`; the table is then read concurrently and must
/// not change. The dispatcher (and whatever its handlers capture) must outlive the io_context's
/// run, because a handler coroutine may still be suspended when the server stops.
class Dispatcher {
 public:
  /// A handler that answers at once. `params` is an object, an array or null (absent).
  using SyncHandler = std::function<nlohmann::json(SessionContext&, const nlohmann::json& params)>;
  /// A handler that may wait without blocking the io thread: co_await a timer, a channel, or
  /// work posted to another executor (`co_await asio::co_spawn(ex, ..., asio::use_awaitable)`).
  /// `params` stays valid until the coroutine completes.
  using AsyncHandler =
      std::function<asio::awaitable<nlohmann::json>(SessionContext&, const nlohmann::json& params)>;

  /// Registers a synchronous method; replaces an existing one of that name.
  void add(std::string method, SyncHandler handler);
  /// Registers an asynchronous method; replaces an existing one of that name.
  void add_async(std::string method, AsyncHandler handler);
  /// Runs `hook` before the handler of every request for a registered method (e.g. to note
  /// that the session is alive); it may throw RpcError to refuse the request.
  void before_each(std::function<void(SessionContext&, const Request&)> hook) { before_ = std::move(hook); }
  /// Runs `hook` after the handler of every request that returned a result (not after an
  /// error or a cancellation): e.g. to renew what only an accepted request may renew.
  void after_each(std::function<void(SessionContext&, const Request&)> hook) {
    after_ = std::move(hook);
  }
  /// Runs `observer` as the handler of each request for a registered method ends (a result, an
  /// error or a cancellation), with the method and its wall-clock duration: request metrics.
  /// It must not throw.
  using Observer = std::function<void(std::string_view method, std::chrono::steady_clock::duration)>;
  void on_complete(Observer observer) { observer_ = std::move(observer); }

  bool has(std::string_view method) const;
  /// Registered method names, sorted (for introspection).
  std::vector<std::string> methods() const;

  /// Runs the handler for `request`; throws RpcError -32601 if there is none.
  asio::awaitable<nlohmann::json> call(SessionContext& session, const Request& request) const;

 private:
  std::map<std::string, AsyncHandler, std::less<>> handlers_;
  std::function<void(SessionContext&, const Request&)> before_;
  std::function<void(SessionContext&, const Request&)> after_;
  Observer observer_;
};

}  // namespace coil::protocol
