/// HttpServer: static pages, text endpoints (Prometheus) and JSON-RPC over WebSocket (`/ws`).
#pragma once

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include <boost/asio/io_context.hpp>

#include "coil/protocol/server.hpp"

namespace coil::protocol {

namespace detail {
struct HttpState;
}  // namespace detail

struct HttpConfig {
  /// Numeric IPv4/IPv6 address or "localhost". A non-loopback host needs `token`.
  std::string host = "127.0.0.1";
  /// 0 binds an ephemeral port; read it back with `HttpServer::port()`.
  std::uint16_t port = 8080;
  /// Plain HTTP connections open at once; more are answered 503 and closed. WebSocket sessions
  /// count against the JSON-RPC server's `max_clients` instead, once upgraded.
  std::size_t max_connections = 32;
  /// Plain HTTP connections open at once from one peer address, below `max_connections`, so
  /// one client (a slowloris) cannot lock the others out; more get 503 and a close.
  std::size_t max_connections_per_peer = 8;
  /// Host names (without port, matched case-insensitively) a request's `Host` may carry besides
  /// a loopback literal and `host` itself. Any other Host is answered 421 before a route or a
  /// WebSocket session exists: a page whose name was rebound to 127.0.0.1 reaches the daemon
  /// with its own name as Host.
  std::vector<std::string> allowed_hosts;
  /// Request line and headers together; a larger request gets 431 and a close.
  std::size_t max_header_bytes = 8 * 1024;
  /// A connection that sends no complete request for this long is closed (slow clients too).
  std::chrono::milliseconds idle_timeout{30'000};
  /// If non-empty, endpoints marked `needs_token` answer 401 unless the request carries
  /// `Authorization: Bearer <token>`. WebSocket sessions authenticate as TCP ones do (`auth`
  /// with the JSON-RPC server's token).
  std::string token;
};

/// What a dynamic endpoint returns.
struct HttpResponse {
  unsigned status = 200;
  std::string content_type = "text/plain; charset=utf-8";
  std::string body;
};

/// One listener; each connection is served HTTP/1.1 GET and HEAD requests, with keep-alive.
/// `GET /ws` with a WebSocket upgrade becomes a session of `rpc`: the same dispatcher, auth,
/// control lock, limits and notifications as a TCP client, one JSON-RPC message (or batch)
/// per text frame, `max_line_bytes` as the frame size limit. An upgrade whose `Origin` names
/// another host than `Host` is refused (403), so a web page from elsewhere that the operator
/// happens to open cannot drive the facility through the operator's browser. Every request
/// must carry exactly one `Host` (else 400) naming this server (else 421, see
/// `allowed_hosts`). A wrong bearer token counts against the JSON-RPC server's global limit on
/// failed tokens (`ServerConfig::max_auth_failures_per_minute`), as a wrong `auth` does.
///
/// Runs on the given io_context, like `Server`; never throws or crashes because of client input.
class HttpServer {
 public:
  using Handler = std::function<HttpResponse()>;

  /// `rpc` is borrowed and must outlive the io_context's run.
  HttpServer(boost::asio::io_context& io, HttpConfig config, Server& rpc);
  ~HttpServer();
  HttpServer(const HttpServer&) = delete;
  HttpServer& operator=(const HttpServer&) = delete;

  /// Serves `body` (borrowed: static storage, e.g. an embedded file) at `path`. Before start().
  void add_static(std::string path, std::string content_type, std::string_view body);
  /// Serves the file at `file` (read per request; 404 if missing) at `path`. Before start().
  void add_file(std::string path, std::string content_type, std::string file);
  /// Serves what `handler` returns, built per request on the io thread. Before start().
  void add_dynamic(std::string path, Handler handler, bool needs_token);

  /// Binds and listens synchronously, then accepts on the io_context. Throws like
  /// `Server::start()`.
  void start();
  /// Binds and listens without accepting yet, as Server::listen(). Idempotent.
  void listen();
  /// Closes the listener and every plain HTTP connection; WebSocket sessions belong to `rpc`
  /// and close with it. Thread-safe, idempotent.
  void stop();
  std::uint16_t port() const noexcept;

 private:
  std::shared_ptr<detail::HttpState> state_;
};

}  // namespace coil::protocol
