/// SessionContext: what a method handler and the application see of one client connection.
#pragma once

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

namespace coil::protocol {

/// Identity of a session, copyable and safe to keep after the session has closed.
struct SessionInfo {
  /// Unique per server run, starting at 1, never reused.
  std::uint64_t id = 0;
  /// "127.0.0.1:53012" (IPv6 as "[::1]:53012").
  std::string peer;
};

/// One connected client as seen by handlers. Owned by the server; a reference passed to a
/// handler is valid until that handler (including all its co_awaits) completes, even if the
/// client disconnects meanwhile. Keep only `info().id` beyond that.
///
/// When the session closes, the handlers still running for it are cancelled: the co_await
/// they are suspended in completes with an error (`asio::error::operation_aborted` for timers
/// and sockets, `asio::experimental::error::channel_cancelled` for channels; thrown as
/// `boost::system::system_error` with `use_awaitable`), and so does any later co_await of the
/// coroutine. A handler that catches it, or that
/// waits on something not bound to its cancellation slot, must check `open()` after each
/// co_await and before any side effect (a set-point, taking control), and not act once it is
/// false.
/// Thread-safety: `info`, `open`, `subscribe`, `unsubscribe`, `subscribed`, `topics`, `notify`
/// and `dropped_notifications` may be called from any thread; the others only from the handler.
class SessionContext {
 public:
  virtual ~SessionContext() = default;
  SessionContext(const SessionContext&) = delete;
  SessionContext& operator=(const SessionContext&) = delete;

  virtual const SessionInfo& info() const noexcept = 0;
  /// True once `auth` succeeded, or always when the server has no token.
  virtual bool authenticated() const noexcept = 0;
  /// False once the session has closed (the close callback has run or is running): nobody will
  /// receive the reply, so the handler must not act for this client any more.
  virtual bool open() const noexcept = 0;

  /// Adds `topic` to the topics `Server::publish` delivers to this session. Idempotent.
  virtual void subscribe(std::string topic) = 0;
  /// Removes `topic`; unknown topics are ignored.
  virtual void unsubscribe(std::string_view topic) = 0;
  virtual bool subscribed(std::string_view topic) const = 0;
  /// The subscribed topics, sorted.
  virtual std::vector<std::string> topics() const = 0;

  /// Queues a notification to this session only (e.g. progress of a long `field.set`).
  /// Dropped and counted if the session's outgoing queue is full; no-op once closed.
  virtual void notify(std::string_view method, nlohmann::json params) = 0;
  /// Notifications dropped so far because this client did not read fast enough.
  virtual std::uint64_t dropped_notifications() const noexcept = 0;

 protected:
  SessionContext() = default;
};

}  // namespace coil::protocol
