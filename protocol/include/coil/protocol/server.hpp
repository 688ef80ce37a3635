/// Server: the JSON-RPC 2.0 over NDJSON/TCP listener and its sessions.
#pragma once

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <string_view>

#include <boost/asio/io_context.hpp>
#include <nlohmann/json.hpp>

#include "coil/protocol/dispatcher.hpp"
#include "coil/protocol/jsonrpc.hpp"
#include "coil/protocol/session.hpp"

namespace coil::protocol {

namespace detail {
struct ServerState;
struct HttpState;
class Transport;
}  // namespace detail

/// True for "localhost", 127.0.0.0/8, ::1 and IPv4-mapped 127.x; false for anything else,
/// including unparsable hosts.
bool is_loopback(const std::string& host);

/// Server settings. Durations are wall-clock; every limit is per session unless stated.
struct ServerConfig {
  /// Numeric IPv4/IPv6 address or "localhost".
  std::string host = "127.0.0.1";
  /// 0 binds an ephemeral port; read it back with `Server::port()`.
  std::uint16_t port = 7700;

  /// Sessions beyond this are accepted, sent one -32011 "busy" error (id null) and closed.
  std::size_t max_clients = 32;
  /// A line longer than this (without '\n') gets -32600 reason "request too large", then close.
  std::size_t max_line_bytes = 64 * 1024;
  /// A line started but not finished within this time gets -32600 reason "timeout", then close
  /// (a client that sends half a line and stalls). Counted from the line's first byte.
  std::chrono::milliseconds partial_line_timeout{30'000};
  /// Close sessions that send nothing at all for this long; 0 disables it, the default, since
  /// subscribers legitimately stay silent for hours.
  std::chrono::milliseconds idle_timeout{0};
  /// A write to a client that makes no progress for this long closes the session.
  std::chrono::milliseconds write_timeout{30'000};
  /// Outgoing messages queued per session. When full, notifications are dropped and counted
  /// (`SessionContext::dropped_notifications`); responses are never dropped: the session
  /// instead stops reading requests until the client reads, so a slow reader never blocks
  /// other sessions.
  std::size_t max_queued_messages = 256;
  /// Outgoing bytes queued per session (including a write in progress). A notification that
  /// would exceed it is dropped and counted; a reply that would exceed it closes the session
  /// (logged as a warning with the peer and the bytes), since replies are never dropped. A
  /// reply into an empty queue is always taken, so one reply larger than this still goes out.
  std::size_t max_queued_bytes = 8 * 1024 * 1024;
  /// Request lines handled concurrently per session. A line is started as soon as it is read,
  /// so a reply that waits does not hold up later ones; at this many lines in flight the
  /// session stops reading until one completes (back-pressure). 0 counts as 1.
  std::size_t max_pending_requests = 64;
  /// Limits for parsing each line.
  ParseLimits parse_limits{};

  /// If non-empty, every method but `auth {token}` fails with reason "unauthorized" until the
  /// session authenticates. The server refuses non-loopback hosts when this is empty.
  std::string token;
  /// Each wrong token is answered only after this delay (slows guessing).
  std::chrono::milliseconds auth_failure_delay{250};
  /// The session is closed after this many wrong tokens; the rest of a batch holding the last
  /// one does not run.
  int max_auth_failures = 3;
  /// With a token, a session not authenticated this long after connecting gets one -32001
  /// error (id null) and is closed, so silent connections cannot hold `max_clients` slots.
  /// 0 disables it.
  std::chrono::milliseconds auth_timeout{10'000};
  /// Wrong tokens accepted per minute over all sessions and the HTTP endpoints together, so
  /// that many connections cannot multiply the guessing rate. Beyond it, a token is not even
  /// compared: `auth` fails -32001 with `data.rate_limited` true until the minute has passed.
  /// 0 disables the limit.
  int max_auth_failures_per_minute = 30;

  /// Params of the `hello` notification sent on connect (api version, server version, ...);
  /// the server adds `auth_required` and `session` (the session id) unless present.
  nlohmann::json hello = nlohmann::json::object();
};

/// A token compared under the server's limit on wrong tokens (`max_auth_failures_per_minute`):
/// `limited` when the limit is reached and the token was not even compared.
enum class TokenVerdict { ok, wrong, limited };

/// Counters of a server, as one snapshot (each value read atomically, not all at one instant).
struct ServerStats {
  /// Open sessions.
  std::size_t sessions = 0;
  /// Request lines being handled now, all sessions.
  std::size_t requests_in_flight = 0;
  /// Outgoing bytes queued now, all sessions.
  std::size_t queued_bytes = 0;
  /// The most outgoing bytes any one session had queued at once since start.
  std::size_t peak_queued_bytes = 0;
  /// Notifications dropped since start (slow readers).
  std::uint64_t dropped_notifications = 0;
  /// Sessions closed because their unread replies exceeded `max_queued_bytes`.
  std::uint64_t overflow_closes = 0;
  /// Sessions closed because they did not authenticate within `auth_timeout`.
  std::uint64_t auth_timeouts = 0;
};

/// Listens on one TCP endpoint; each connection is a session that reads '\n'-terminated JSON-RPC
/// messages, dispatches them through the Dispatcher and writes one reply line per request line
/// (batches answered as arrays, notifications not at all), interleaved with notifications.
/// Request lines of a session run concurrently and are answered as they complete, so replies
/// may come in any order: clients match them by id.
///
/// When a session closes (client EOF or reset, a limit, an error, `stop()`), every handler
/// still running for it is cancelled (see `SessionContext`), no entry of a batch starts any
/// more, and the close callback runs at once.
///
/// Runs on the given io_context, which one thread runs (sessions have no strands: the
/// dispatcher's handlers live on that thread). The server never throws or crashes because of
/// client input.
///
/// Built-in method: `auth {token}` -> `{"authenticated": true}`; wrong token -> -32001.
class Server {
 public:
  /// Called on the io thread right after `hello` is queued / right after it closed (for
  /// any reason: client EOF, timeout, error, `stop()`), without waiting for its handlers in
  /// flight, which are cancelled. Exceptions thrown are logged and dropped.
  using SessionCallback = std::function<void(const SessionInfo&)>;

  /// `dispatcher` is borrowed and must outlive the io_context's run.
  Server(asio::io_context& io, ServerConfig config, const Dispatcher& dispatcher);
  /// Calls `stop()`.
  ~Server();
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  /// Set before `start()`.
  void on_session_open(SessionCallback callback);
  void on_session_close(SessionCallback callback);

  /// Binds and listens synchronously (so `port()` is valid on return), without accepting yet:
  /// connections wait in the backlog until start(). Throws std::runtime_error naming the address
  /// if the bind fails, std::invalid_argument for an unparsable host or a non-loopback host
  /// without a token. Idempotent.
  void listen();
  /// listen() unless done, then accepts on the io_context.
  void start();

  /// Closes the listener and every session (pending replies are discarded). Thread-safe,
  /// idempotent; close callbacks run on the io_context afterwards.
  void stop();

  /// The bound port (the ephemeral one when configured with 0); 0 before `start()`.
  std::uint16_t port() const noexcept;

  /// Queues a notification to one session. Thread-safe (e.g. from a publisher thread); the send
  /// itself happens on the io thread. Returns false if no such session is open.
  bool notify(std::uint64_t session_id, std::string_view method, const nlohmann::json& params);

  /// Queues a notification to every session subscribed to `topic` (serialised once). Thread-safe.
  /// Returns the number of sessions it was queued for.
  std::size_t publish(std::string_view topic, std::string_view method,
                      const nlohmann::json& params);

  /// True if some open session subscribes to `topic`, so that a publisher can skip building a
  /// notification nobody would get. Thread-safe.
  bool has_subscribers(std::string_view topic) const;

  /// Queues a notification to every open session. Thread-safe. Returns the number of sessions.
  std::size_t broadcast(std::string_view method, const nlohmann::json& params);

  /// Open sessions right now. Thread-safe.
  std::size_t session_count() const;
  /// Notifications dropped across all sessions since start (slow readers). Thread-safe.
  std::uint64_t dropped_notifications() const noexcept;
  /// Counters for status and tests. Thread-safe.
  ServerStats stats() const;

 private:
  friend struct detail::HttpState;
  /// Takes a connection that another transport frames (a WebSocket) as a session, or refuses
  /// it like a TCP client when `max_clients` are open. Thread-safe.
  void admit(std::unique_ptr<detail::Transport> transport);
  const ServerConfig& config() const noexcept;
  /// Compares `guess` (a bearer token of the HTTP side) with `token`, under the same global
  /// limit on wrong tokens as `auth`; an empty `token` accepts anything. Thread-safe.
  TokenVerdict check_token(std::string_view guess, std::string_view token);

  // Shared with the sessions and the accept loop, which may outlive this object briefly.
  std::shared_ptr<detail::ServerState> state_;
};

}  // namespace coil::protocol
