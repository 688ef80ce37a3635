// HttpServer: Beast HTTP/1.1 for pages and metrics; `/ws` upgrades hand the connection to the
// JSON-RPC server as a WebSocket transport, so both transports share one session implementation.
#include "coil/protocol/http_server.hpp"

#include <algorithm>
#include <atomic>
#include <cctype>
#include <fstream>
#include <map>
#include <mutex>
#include <sstream>
#include <stdexcept>
#include <utility>

#include <boost/asio/as_tuple.hpp>
#include <boost/asio/co_spawn.hpp>
#include <boost/asio/detached.hpp>
#include <boost/asio/experimental/awaitable_operators.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/use_awaitable.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>
#include <spdlog/spdlog.h>

#include "coil/protocol/errors.hpp"
#include "transport.hpp"

namespace coil::protocol {

namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
using boost::system::error_code;
using tcp = asio::ip::tcp;
using namespace asio::experimental::awaitable_operators;
using detail::kAcceptBackoff;
using detail::kUseTuple;

namespace {

constexpr std::chrono::seconds kHandshakeTimeout{10};

/// JSON-RPC over WebSocket text frames. Beast allows one read and one write (close counts as a
/// write) in flight at once, which is exactly what a session does: its reader and its writer.
class WebSocketTransport final : public detail::Transport {
 public:
  WebSocketTransport(websocket::stream<beast::tcp_stream> ws, const ServerConfig& config,
                     std::string peer)
      : ws_(std::move(ws)), config_(config), peer_(std::move(peer)), deadline_(ws_.get_executor()) {
    ws_.text(true);
  }

  asio::any_io_executor executor() override { return ws_.get_executor(); }
  std::string peer() const override { return peer_; }

  asio::awaitable<detail::Inbound> read(bool discarding) override {
    using Kind = detail::Inbound::Kind;
    for (;;) {
      buffer_.clear();
      error_code ec;
      if (!discarding && config_.idle_timeout.count() > 0) {
        deadline_.expires_after(config_.idle_timeout);
        auto result = co_await (ws_.async_read(buffer_, kUseTuple) || deadline_.async_wait(kUseTuple));
        if (result.index() == 1) co_return detail::Inbound{Kind::timeout, {}, false, {}};
        ec = std::get<0>(std::get<0>(result));
      } else {
        ec = std::get<0>(co_await ws_.async_read(buffer_, kUseTuple));
      }
      if (ec == websocket::error::closed) co_return detail::Inbound{Kind::closed, {}, false, ec};
      if (ec == websocket::error::message_too_big) co_return detail::Inbound{Kind::too_large, {}, false, ec};
      if (ec) co_return detail::Inbound{Kind::failed, {}, false, ec};
      if (discarding) continue;
      if (ws_.got_binary()) {
        close_code_ = websocket::close_code::unknown_data;
        co_return detail::Inbound{
            Kind::unsupported, "binary frame: JSON-RPC travels in text frames", false, {}};
      }
      std::string text = beast::buffers_to_string(buffer_.data());
      if (text.find_first_not_of(" \t\r\n") == std::string::npos) continue;
      co_return detail::Inbound{Kind::message, std::move(text), false, {}};
    }
  }

  asio::awaitable<error_code> write(std::span<const std::shared_ptr<const std::string>> lines) override {
    for (const auto& line : lines) {
      // A frame is one message: the line framing's '\n' is not part of it.
      const std::size_t size = line->empty() || line->back() != '\n' ? line->size() : line->size() - 1;
      auto [ec, n] = co_await ws_.async_write(asio::buffer(line->data(), size), kUseTuple);
      if (ec) co_return ec;
    }
    co_return error_code{};
  }

  asio::awaitable<void> shutdown_send() override {
    co_await ws_.async_close(close_code_, kUseTuple);
  }

  void close() override {
    deadline_.cancel();
    beast::get_lowest_layer(ws_).close();
  }

 private:
  websocket::stream<beast::tcp_stream> ws_;
  const ServerConfig& config_;
  const std::string peer_;
  asio::steady_timer deadline_;
  beast::flat_buffer buffer_;
  websocket::close_code close_code_ = websocket::close_code::normal;
};

std::string lower(std::string_view text) {
  std::string out(text);
  std::transform(out.begin(), out.end(), out.begin(), [](unsigned char c) { return std::tolower(c); });
  return out;
}

/// True when the request has no Origin (not a browser) or its Origin's authority is the Host
/// the request was sent to.
bool same_origin(const http::request<http::empty_body>& request) {
  const auto origin = request.find(http::field::origin);
  if (origin == request.end()) return true;
  const std::string value = lower(origin->value());
  const auto scheme_end = value.find("://");
  if (scheme_end == std::string::npos) return false;  // "null" (file:, sandboxed frames)
  const std::string authority = value.substr(scheme_end + 3);
  return authority == lower(request[http::field::host]);
}

/// The host part of a Host header value ("name:port", "[v6]:port", "name"), lower case.
std::string host_name(std::string_view value) {
  if (value.starts_with('[')) {
    const auto end = value.find(']');
    return end == std::string_view::npos ? std::string() : lower(value.substr(1, end - 1));
  }
  const auto colon = value.rfind(':');
  if (colon != std::string_view::npos && value.find(':') == colon) value = value.substr(0, colon);
  return lower(value);
}

/// True when `name` is a host this server answers to: a loopback literal, the address it
/// listens on, or a name the configuration lists. A browser sends the name of the page's
/// origin, so a rebound name ("attacker.example") is none of these.
bool allowed_host(const std::string& name, const HttpConfig& config) {
  if (name.empty()) return false;
  if (is_loopback(name) || name == lower(config.host)) return true;
  return std::any_of(config.allowed_hosts.begin(), config.allowed_hosts.end(),
                     [&](const std::string& allowed) { return lower(allowed) == name; });
}

/// The address part of a peer, the key of the per-peer connection count.
std::string peer_address(const tcp::socket& socket) {
  error_code ec;
  const auto endpoint = socket.remote_endpoint(ec);
  return ec ? std::string("unknown") : endpoint.address().to_string();
}

}  // namespace

namespace detail {

struct StaticRoute {
  std::string content_type;
  std::string_view body;
};
struct FileRoute {
  std::string content_type;
  std::string file;
};
struct DynamicRoute {
  HttpServer::Handler handler;
  bool needs_token = false;
};

struct HttpState : std::enable_shared_from_this<HttpState> {
  HttpState(asio::io_context& io_context, HttpConfig cfg, Server& server)
      : io(io_context), config(std::move(cfg)), rpc(server), acceptor(io) {}

  asio::awaitable<void> accept_loop();
  asio::awaitable<void> serve(std::shared_ptr<beast::tcp_stream> stream);
  http::response<http::string_body> respond(const http::request<http::empty_body>& request);
  void upgrade(std::shared_ptr<beast::tcp_stream> stream, http::request<http::empty_body> request);
  void closed(std::uint64_t id, std::exception_ptr e);

  asio::io_context& io;
  const HttpConfig config;
  Server& rpc;
  tcp::acceptor acceptor;
  std::atomic<std::uint16_t> port{0};
  std::map<std::string, StaticRoute, std::less<>> statics;
  std::map<std::string, FileRoute, std::less<>> files;
  std::map<std::string, DynamicRoute, std::less<>> dynamics;

  std::mutex mutex;
  bool stopped = false;  // guarded by mutex
  std::uint64_t next_connection = 1;  // guarded by mutex
  struct Connection {
    std::weak_ptr<beast::tcp_stream> stream;  // weak: kept alive by its own coroutine
    std::string peer_address;
  };
  std::map<std::uint64_t, Connection> connections;  // guarded by mutex
};

namespace {

http::response<http::string_body> plain(unsigned status, std::string body, unsigned version) {
  http::response<http::string_body> response{static_cast<http::status>(status), version};
  response.set(http::field::content_type, "text/plain; charset=utf-8");
  response.body() = std::move(body);
  if (!response.body().empty() && response.body().back() != '\n') response.body().push_back('\n');
  return response;
}

/// Sends a response that ends the connection.
asio::awaitable<void> send_final(beast::tcp_stream& stream, http::response<http::string_body> response) {
  response.set(http::field::server, "coild");
  response.keep_alive(false);
  response.prepare_payload();
  co_await http::async_write(stream, response, kUseTuple);
}

std::string read_file(const std::string& path, bool& found) {
  std::ifstream in(path, std::ios::binary);
  found = static_cast<bool>(in);
  std::ostringstream text;
  if (found) text << in.rdbuf();
  return text.str();
}

}  // namespace

http::response<http::string_body> HttpState::respond(const http::request<http::empty_body>& request) {
  const unsigned version = request.version();
  if (request.method() != http::verb::get && request.method() != http::verb::head) {
    auto response = plain(405, "method not allowed: only GET and HEAD", version);
    response.set(http::field::allow, "GET, HEAD");
    return response;
  }
  std::string_view target = request.target();
  target = target.substr(0, target.find('?'));
  http::response<http::string_body> response{http::status::ok, version};
  if (auto it = statics.find(target); it != statics.end()) {
    response.set(http::field::content_type, it->second.content_type);
    response.set(http::field::cache_control, "no-cache");
    response.body() = std::string(it->second.body);
  } else if (auto file = files.find(target); file != files.end()) {
    bool found = false;
    response.body() = read_file(file->second.file, found);
    if (!found) return plain(404, "not installed: " + file->second.file, version);
    response.set(http::field::content_type, file->second.content_type);
    response.set(http::field::cache_control, "max-age=3600");
  } else if (auto dynamic = dynamics.find(target); dynamic != dynamics.end()) {
    if (dynamic->second.needs_token && !config.token.empty()) {
      const std::string_view authorization = request[http::field::authorization];
      constexpr std::string_view kBearer = "Bearer ";
      const auto verdict = authorization.starts_with(kBearer)
                               ? rpc.check_token(authorization.substr(kBearer.size()), config.token)
                               : TokenVerdict::wrong;
      if (verdict == TokenVerdict::limited) {
        auto refused = plain(429, "too many wrong tokens on this server; try again later", version);
        refused.set(http::field::retry_after, "60");
        return refused;
      }
      if (verdict != TokenVerdict::ok) {
        auto refused = plain(401, "unauthorized: send 'Authorization: Bearer <api.token>'", version);
        refused.set(http::field::www_authenticate, "Bearer");
        return refused;
      }
    }
    HttpResponse r = dynamic->second.handler();
    response.result(static_cast<http::status>(r.status));
    response.set(http::field::content_type, r.content_type);
    response.set(http::field::cache_control, "no-store");
    response.body() = std::move(r.body);
  } else {
    return plain(404, "not found", version);
  }
  return response;
}

void HttpState::upgrade(std::shared_ptr<beast::tcp_stream> stream, http::request<http::empty_body> request) {
  const std::string peer = peer_string(stream->socket());
  // The WebSocket layer keeps its own time limits; the stream's would cut live sessions off.
  stream->expires_never();
  auto ws = std::make_shared<websocket::stream<beast::tcp_stream>>(std::move(*stream));
  websocket::stream_base::timeout timeout{};
  timeout.handshake_timeout = kHandshakeTimeout;
  // Pings at half of this and closes a peer that answers nothing for the whole of it, so a
  // browser tab that vanished without a close frame frees its session.
  timeout.idle_timeout = rpc.config().partial_line_timeout;
  timeout.keep_alive_pings = true;
  ws->set_option(timeout);
  ws->set_option(websocket::stream_base::decorator(
      [](websocket::response_type& response) { response.set(http::field::server, "coild"); }));
  ws->read_message_max(rpc.config().max_line_bytes);
  asio::co_spawn(
      ws->get_executor(),
      [self = shared_from_this(), ws, peer, request = std::move(request)]() -> asio::awaitable<void> {
        auto [ec] = co_await ws->async_accept(request, kUseTuple);
        if (ec) {
          spdlog::info("http {}: WebSocket handshake failed: {}", peer, ec.message());
          co_return;
        }
        spdlog::debug("http {}: WebSocket open", peer);
        self->rpc.admit(std::make_unique<WebSocketTransport>(std::move(*ws), self->rpc.config(), peer));
      },
      boost::asio::detached);
}

asio::awaitable<void> HttpState::serve(std::shared_ptr<beast::tcp_stream> stream) {
  beast::flat_buffer buffer;
  for (;;) {
    http::request_parser<http::empty_body> parser;
    parser.header_limit(static_cast<std::uint32_t>(config.max_header_bytes));
    stream->expires_after(config.idle_timeout);
    auto [ec, n] = co_await http::async_read(*stream, buffer, parser, kUseTuple);
    if (ec) {
      // Timeouts, resets and a close between requests end quietly; a malformed request is told.
      const bool malformed = ec.category() == make_error_code(http::error::end_of_stream).category() &&
                             ec != http::error::end_of_stream && ec != http::error::partial_message;
      if (ec == http::error::header_limit) {
        co_await send_final(*stream, plain(431, "request headers larger than " +
                                                    std::to_string(config.max_header_bytes) + " bytes", 11));
      } else if (malformed) {
        co_await send_final(*stream, plain(400, "bad request: " + ec.message(), 11));
      }
      break;
    }
    auto request = parser.release();
    // Checked before any route or session: a page whose name was rebound to this address
    // reaches here with its own name as Host and must not get a dashboard or a /ws session.
    if (request.count(http::field::host) != 1) {
      co_await send_final(
          *stream, plain(400, "bad request: exactly one Host header required", request.version()));
      break;
    }
    const std::string host = host_name(request[http::field::host]);
    if (!allowed_host(host, config)) {
      spdlog::warn("http {}: refused Host {} (not loopback, {} or in api.http_hosts)",
                   peer_string(stream->socket()), quote_bounded(request[http::field::host]),
                   config.host);
      co_await send_final(
          *stream, plain(421,
                         "misdirected request: Host " + quote_bounded(request[http::field::host]) +
                             " is not a name of this server (api.http_hosts)",
                         request.version()));
      break;
    }
    if (websocket::is_upgrade(request)) {
      if (request.target() != "/ws" || !same_origin(request)) {
        const bool wrong_path = request.target() != "/ws";
        auto response = plain(wrong_path ? 404 : 403,
                              wrong_path ? "WebSocket only at /ws"
                                         : "cross-origin WebSocket refused: Origin is not this host",
                              request.version());
        if (!wrong_path) {
          spdlog::warn("http {}: refused WebSocket from Origin {}", peer_string(stream->socket()),
                       quote_bounded(request[http::field::origin]));
        }
        co_await send_final(*stream, std::move(response));
        break;
      }
      upgrade(stream, std::move(request));
      co_return;
    }
    auto response = respond(request);
    response.set(http::field::server, "coild");
    response.set("X-Content-Type-Options", "nosniff");
    response.set("X-Frame-Options", "DENY");
    response.set("Content-Security-Policy",
                 "default-src 'self'; connect-src 'self' ws: wss:; img-src 'self' data:");
    response.keep_alive(request.keep_alive());
    response.prepare_payload();
    if (request.method() == http::verb::head) response.body().clear();
    auto [wec, written] = co_await http::async_write(*stream, response, kUseTuple);
    if (wec || !request.keep_alive()) break;
  }
  error_code ignored;
  stream->socket().shutdown(tcp::socket::shutdown_send, ignored);
  stream->close();
}

void HttpState::closed(std::uint64_t id, std::exception_ptr e) {
  if (e) {
    try {
      std::rethrow_exception(e);
    } catch (const std::exception& x) {
      spdlog::error("http: connection failed: {}", x.what());
    } catch (...) {
      spdlog::error("http: connection failed");
    }
  }
  std::lock_guard lock(mutex);
  connections.erase(id);
}

asio::awaitable<void> HttpState::accept_loop() {
  for (;;) {
    tcp::socket socket(io);
    const auto [ec] = co_await acceptor.async_accept(socket, kUseTuple);
    if (ec) {
      if (ec == asio::error::operation_aborted || !acceptor.is_open()) co_return;
      spdlog::warn("http: accept failed: {}", ec.message());
      asio::steady_timer backoff(acceptor.get_executor(), kAcceptBackoff);
      co_await backoff.async_wait(kUseTuple);
      continue;
    }
    error_code ignored;
    socket.set_option(tcp::no_delay(true), ignored);
    std::string address = peer_address(socket);
    auto stream = std::make_shared<beast::tcp_stream>(std::move(socket));
    std::uint64_t id = 0;
    std::string busy;
    {
      std::lock_guard lock(mutex);
      if (stopped) co_return;
      const auto from_peer = static_cast<std::size_t>(
          std::count_if(connections.begin(), connections.end(),
                        [&](const auto& c) { return c.second.peer_address == address; }));
      if (connections.size() >= config.max_connections) {
        busy = "too many connections (limit " + std::to_string(config.max_connections) + ")";
      } else if (from_peer >= config.max_connections_per_peer) {
        busy = "too many connections from " + address + " (limit " +
               std::to_string(config.max_connections_per_peer) + " a peer)";
      } else {
        id = next_connection++;
        connections.emplace(id, Connection{stream, address});
      }
    }
    if (!busy.empty()) {
      spdlog::warn("http: refusing {}: {}", peer_string(stream->socket()), busy);
      asio::co_spawn(
          stream->get_executor(),
          [stream, busy]() -> asio::awaitable<void> {
            stream->expires_after(std::chrono::seconds(1));
            co_await send_final(*stream, plain(503, busy, 11));
            stream->close();
          },
          boost::asio::detached);
      continue;
    }
    asio::co_spawn(stream->get_executor(), serve(stream),
                   [self = shared_from_this(), id](std::exception_ptr e) { self->closed(id, e); });
  }
}

}  // namespace detail

HttpServer::HttpServer(asio::io_context& io, HttpConfig config, Server& rpc)
    : state_(std::make_shared<detail::HttpState>(io, std::move(config), rpc)) {}

HttpServer::~HttpServer() { stop(); }

void HttpServer::add_static(std::string path, std::string content_type, std::string_view body) {
  state_->statics.insert_or_assign(std::move(path), detail::StaticRoute{std::move(content_type), body});
}

void HttpServer::add_file(std::string path, std::string content_type, std::string file) {
  state_->files.insert_or_assign(std::move(path), detail::FileRoute{std::move(content_type), std::move(file)});
}

void HttpServer::add_dynamic(std::string path, Handler handler, bool needs_token) {
  state_->dynamics.insert_or_assign(std::move(path), detail::DynamicRoute{std::move(handler), needs_token});
}

void HttpServer::listen() {
  const auto& config = state_->config;
  if (state_->acceptor.is_open()) return;
  state_->port = detail::bind_and_listen(state_->acceptor, config.host, config.port,
                                         !config.token.empty(), "HTTP");
}

void HttpServer::start() {
  listen();
  auto& acceptor = state_->acceptor;
  asio::co_spawn(acceptor.get_executor(), state_->accept_loop(), [](std::exception_ptr e) {
    if (e) spdlog::error("http: accept loop ended with an exception");
  });
}

void HttpServer::stop() {
  std::vector<std::shared_ptr<beast::tcp_stream>> open;
  {
    std::lock_guard lock(state_->mutex);
    if (state_->stopped) return;
    state_->stopped = true;
    for (const auto& [id, connection] : state_->connections) {
      if (auto stream = connection.stream.lock()) open.push_back(std::move(stream));
    }
  }
  asio::post(state_->acceptor.get_executor(), [state = state_] {
    error_code ignored;
    state->acceptor.close(ignored);
  });
  for (const auto& stream : open) {
    asio::post(stream->get_executor(), [stream] { stream->close(); });
  }
}

std::uint16_t HttpServer::port() const noexcept { return state_->port; }

}  // namespace coil::protocol
