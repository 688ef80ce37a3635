// HttpServer over real loopback sockets, against Beast's own HTTP and WebSocket clients: routes,
// the token on endpoints, request limits, and JSON-RPC over /ws sharing the TCP server's
// sessions (auth, notifications, max_clients, Origin check, frame limit).
#include <gtest/gtest.h>

#include <chrono>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <thread>

#include <boost/asio/connect.hpp>
#include <boost/asio/executor_work_guard.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>
#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include "coil/protocol/dispatcher.hpp"
#include "coil/protocol/http_server.hpp"
#include "coil/protocol/params.hpp"
#include "coil/protocol/server.hpp"
#include "line_client.hpp"

namespace coil::protocol {
namespace {

namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
using nlohmann::json;
using namespace std::chrono_literals;

constexpr std::string_view kPage = "<!DOCTYPE html><title>coild</title>";

/// Runs the client's own io_context until `done` or the timeout, so no test hangs.
void run_until(asio::io_context& io, const bool& done, std::chrono::milliseconds timeout) {
  io.restart();
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (!done && std::chrono::steady_clock::now() < deadline) io.run_one_until(deadline);
  if (!done) throw std::runtime_error("client operation timed out");
}

/// One HTTP/1.1 request on a fresh connection.
/// `from` is the local address to connect from (any of 127/8 reaches a 127.0.0.1 listener).
http::response<http::string_body> fetch(
    std::uint16_t port, http::verb verb, std::string target,
    std::vector<std::pair<std::string, std::string>> headers = {}, const char* from = "127.0.0.1") {
  asio::io_context io;
  beast::tcp_stream stream(io);
  stream.socket().open(asio::ip::tcp::v4());
  stream.socket().bind(asio::ip::tcp::endpoint(asio::ip::make_address(from), 0));
  stream.connect(asio::ip::tcp::endpoint(asio::ip::make_address("127.0.0.1"), port));
  http::request<http::empty_body> request{verb, target, 11};
  request.set(http::field::host, "127.0.0.1:" + std::to_string(port));
  for (const auto& [name, value] : headers) request.set(name, value);
  http::write(stream, request);
  beast::flat_buffer buffer;
  http::response_parser<http::string_body> parser;
  if (verb == http::verb::head) parser.skip(true);
  bool done = false;
  beast::error_code ec;
  http::async_read(stream, buffer, parser, [&](beast::error_code e, std::size_t) {
    ec = e;
    done = true;
  });
  run_until(io, done, 2s);
  if (ec) throw beast::system_error(ec);
  return parser.release();
}

/// A WebSocket client speaking JSON-RPC, one message per text frame.
class WsClient {
 public:
  explicit WsClient(std::uint16_t port, std::optional<std::string> origin = std::nullopt,
                    const std::string& target = "/ws",
                    std::optional<std::string> host = std::nullopt)
      : ws_(io_) {
    beast::get_lowest_layer(ws_).connect(
        asio::ip::tcp::endpoint(asio::ip::make_address("127.0.0.1"), port));
    ws_.set_option(websocket::stream_base::decorator([origin](websocket::request_type& request) {
      if (origin) request.set(http::field::origin, *origin);
    }));
    bool done = false;
    ws_.async_handshake(response_, host.value_or("127.0.0.1:" + std::to_string(port)), target,
                        [&](beast::error_code e) {
                          error_ = e;
                          done = true;
                        });
    run_until(io_, done, 2s);
    ws_.text(true);
  }

  /// The handshake's outcome and the server's HTTP answer to it.
  beast::error_code handshake_error() const { return error_; }
  unsigned handshake_status() const { return response_.result_int(); }

  void send(const std::string& text) { ws_.write(asio::buffer(text)); }
  void send_binary(const std::string& bytes) {
    ws_.binary(true);
    ws_.write(asio::buffer(bytes));
    ws_.binary(false);
  }

  /// The next frame, parsed; throws on a read error (e.g. the server closed).
  json read(std::chrono::milliseconds timeout = 2s) {
    beast::flat_buffer buffer;
    bool done = false;
    beast::error_code ec;
    ws_.async_read(buffer, [&](beast::error_code e, std::size_t) {
      ec = e;
      done = true;
    });
    run_until(io_, done, timeout);
    if (ec) throw beast::system_error(ec);
    return json::parse(beast::buffers_to_string(buffer.data()));
  }

  /// The first frame carrying `id`, keeping notifications that come before it.
  json call(const json& id, const std::string& method, json params = nullptr) {
    json request{{"jsonrpc", "2.0"}, {"id", id}, {"method", method}};
    if (!params.is_null()) request["params"] = std::move(params);
    send(request.dump());
    for (;;) {
      json message = read();
      if (message.contains("id") && message["id"] == id) return message;
      notifications.push_back(std::move(message));
    }
  }

  /// The close code the server sent, after reading until the connection ends.
  websocket::close_code read_until_closed() {
    for (;;) {
      try {
        (void)read();
      } catch (const beast::system_error&) {
        return static_cast<websocket::close_code>(ws_.reason().code);
      }
    }
  }

  std::vector<json> notifications;

 private:
  asio::io_context io_;
  websocket::stream<beast::tcp_stream> ws_;
  websocket::response_type response_;
  beast::error_code error_;
};

class HttpServerTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() { spdlog::set_level(spdlog::level::err); }

  HttpServerTest() {
    dispatcher_.add("echo", [](SessionContext&, const json& params) { return params; });
    dispatcher_.add("whoami", [](SessionContext& s, const json&) {
      return json{{"id", s.info().id}, {"peer", s.info().peer}};
    });
    dispatcher_.add("subscribe", [](SessionContext& s, const json& params) {
      Params p(params);
      for (auto& topic : p.require_string_array("topics")) s.subscribe(topic);
      p.finish();
      return json{{"topics", s.topics()}};
    });
  }

  ~HttpServerTest() override {
    if (http_) http_->stop();
    if (rpc_) rpc_->stop();
    work_.reset();
    io_.stop();
    if (thread_.joinable()) thread_.join();
  }

  void start(ServerConfig rpc_config = {}, HttpConfig http_config = {}) {
    rpc_config.host = "127.0.0.1";
    rpc_config.port = 0;
    rpc_config.auth_failure_delay = 0ms;
    rpc_config.hello = json{{"api", "coild-test"}};
    rpc_ = std::make_unique<Server>(io_, std::move(rpc_config), dispatcher_);
    http_config.host = "127.0.0.1";
    http_config.port = 0;
    http_ = std::make_unique<HttpServer>(io_, std::move(http_config), *rpc_);
    http_->add_static("/", "text/html; charset=utf-8", kPage);
    http_->add_file("/vendor/missing.js", "text/javascript", "/nonexistent/chart.min.js");
    http_->add_dynamic("/metrics", [this] {
      ++scrapes_;
      return HttpResponse{200, "text/plain; version=0.0.4", "coild_up 1\n"};
    }, true);
    rpc_->start();
    http_->start();
    thread_ = std::thread([this] { io_.run(); });
  }

  std::uint16_t port() const { return http_->port(); }

  Dispatcher dispatcher_;
  asio::io_context io_;
  asio::executor_work_guard<asio::io_context::executor_type> work_ = asio::make_work_guard(io_);
  std::unique_ptr<Server> rpc_;
  std::unique_ptr<HttpServer> http_;
  std::thread thread_;
  std::atomic<int> scrapes_{0};
};

TEST_F(HttpServerTest, ServesRoutesAndRefusesTheRest) {
  start();
  auto page = fetch(port(), http::verb::get, "/");
  EXPECT_EQ(page.result_int(), 200u);
  EXPECT_EQ(page.body(), kPage);
  EXPECT_EQ(page[http::field::content_type], "text/html; charset=utf-8");
  EXPECT_EQ(page["X-Frame-Options"], "DENY");

  auto head = fetch(port(), http::verb::head, "/?reload=1");
  EXPECT_EQ(head.result_int(), 200u);
  EXPECT_EQ(head[http::field::content_length], std::to_string(kPage.size()));
  EXPECT_TRUE(head.body().empty());

  EXPECT_EQ(fetch(port(), http::verb::get, "/nothing-here").result_int(), 404u);
  EXPECT_EQ(fetch(port(), http::verb::get, "/vendor/missing.js").result_int(), 404u);
  auto post = fetch(port(), http::verb::post, "/");
  EXPECT_EQ(post.result_int(), 405u);
  EXPECT_EQ(post[http::field::allow], "GET, HEAD");
  // A WebSocket upgrade anywhere but /ws is refused.
  WsClient elsewhere(port(), std::nullopt, "/api");
  EXPECT_EQ(elsewhere.handshake_error(), websocket::error::upgrade_declined);
  EXPECT_EQ(elsewhere.handshake_status(), 404u);

  auto metrics = fetch(port(), http::verb::get, "/metrics");
  EXPECT_EQ(metrics.result_int(), 200u);
  EXPECT_EQ(metrics.body(), "coild_up 1\n");
  EXPECT_EQ(metrics[http::field::cache_control], "no-store");
}

TEST_F(HttpServerTest, TokenGuardsMarkedEndpointsOnly) {
  HttpConfig config;
  config.token = "s3cret";
  start({}, config);
  EXPECT_EQ(fetch(port(), http::verb::get, "/metrics").result_int(), 401u);
  EXPECT_EQ(fetch(port(), http::verb::get, "/metrics", {{"Authorization", "Bearer wrong"}}).result_int(), 401u);
  EXPECT_EQ(scrapes_, 0) << "a refused scrape must not build the metrics";
  auto ok = fetch(port(), http::verb::get, "/metrics", {{"Authorization", "Bearer s3cret"}});
  EXPECT_EQ(ok.result_int(), 200u);
  EXPECT_EQ(scrapes_, 1);
  // The page holds no data; the API behind it asks for the token itself.
  EXPECT_EQ(fetch(port(), http::verb::get, "/").result_int(), 200u);
}

TEST_F(HttpServerTest, OversizedHeadersAre431) {
  HttpConfig config;
  config.max_header_bytes = 1024;
  start({}, config);
  auto response = fetch(port(), http::verb::get, "/", {{"X-Padding", std::string(4000, 'p')}});
  EXPECT_EQ(response.result_int(), 431u);
}

TEST_F(HttpServerTest, ConnectionsBeyondTheLimitGet503) {
  HttpConfig config;
  config.max_connections = 1;
  start({}, config);
  // A keep-alive connection that holds the only slot.
  test::LineClient holder(port());
  holder.send("GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n");
  ASSERT_TRUE(holder.read_line(2s));  // the status line: the connection is being served
  EXPECT_EQ(fetch(port(), http::verb::get, "/").result_int(), 503u);
}

TEST_F(HttpServerTest, WebSocketCarriesTheSameJsonRpcAsTcp) {
  start();
  WsClient ws(port());
  ASSERT_FALSE(ws.handshake_error()) << ws.handshake_error().message();
  const json hello = ws.read();
  EXPECT_EQ(hello["method"], "hello");
  EXPECT_EQ(hello["params"]["api"], "coild-test");
  EXPECT_EQ(hello["params"]["auth_required"], false);

  const json reply = ws.call(1, "echo", json{{"B_nT", {1, 2, 3}}});
  EXPECT_EQ(reply["result"], (json{{"B_nT", {1, 2, 3}}}));
  const json me = ws.call("w", "whoami");
  EXPECT_EQ(me["result"]["id"], hello["params"]["session"]);
  EXPECT_EQ(me["result"]["peer"].get<std::string>().rfind("127.0.0.1:", 0), 0u);
  EXPECT_EQ(ws.call(2, "no.such")["error"]["code"], -32601);

  // A batch in one frame is answered as one array frame.
  ws.send(R"([{"jsonrpc":"2.0","id":3,"method":"echo","params":[3]},)"
          R"({"jsonrpc":"2.0","id":4,"method":"echo","params":[4]}])");
  const json batch = ws.read();
  ASSERT_TRUE(batch.is_array());
  EXPECT_EQ(batch.size(), 2u);
  ws.send("{not json");
  EXPECT_EQ(ws.read()["error"]["code"], -32700);

  // One registry: a TCP client and the WebSocket client are both sessions of the server, and a
  // publish reaches the subscribed WebSocket.
  test::LineClient tcp(rpc_->port());
  ASSERT_TRUE(tcp.read_line(2s));  // hello
  EXPECT_EQ(rpc_->session_count(), 2u);
  ws.call(5, "subscribe", json{{"topics", {"status"}}});
  EXPECT_EQ(rpc_->publish("status", "status", json{{"state", "holding"}}), 1u);
  const json notification = ws.read();
  EXPECT_EQ(notification["method"], "status");
  EXPECT_EQ(notification["params"]["state"], "holding");
}

TEST_F(HttpServerTest, WebSocketSessionsAuthenticateLikeTcp) {
  ServerConfig config;
  config.token = "s3cret";
  config.max_auth_failures = 2;
  start(config);
  WsClient ws(port());
  EXPECT_EQ(ws.read()["params"]["auth_required"], true);
  const json refused = ws.call(1, "echo", json::array({1}));
  EXPECT_EQ(refused["error"]["code"], -32001);
  const json wrong = ws.call(2, "auth", json{{"token", "guess"}});
  EXPECT_EQ(wrong["error"]["data"]["attempts_left"], 1);
  EXPECT_EQ(ws.call(3, "auth", json{{"token", "s3cret"}})["result"]["authenticated"], true);
  EXPECT_EQ(ws.call(4, "echo", json::array({4}))["result"], json::array({4}));
}

TEST_F(HttpServerTest, CrossOriginUpgradeIsRefused) {
  start();
  WsClient foreign(port(), "http://evil.example");
  EXPECT_EQ(foreign.handshake_error(), websocket::error::upgrade_declined);
  EXPECT_EQ(foreign.handshake_status(), 403u);
  EXPECT_EQ(rpc_->session_count(), 0u);

  WsClient same(port(), "http://127.0.0.1:" + std::to_string(port()));
  ASSERT_FALSE(same.handshake_error());
  EXPECT_EQ(same.read()["method"], "hello");
}

TEST_F(HttpServerTest, FramesOverMaxLineBytesCloseTheSession) {
  ServerConfig config;
  config.max_line_bytes = 256;
  start(config);
  WsClient ws(port());
  (void)ws.read();  // hello
  ws.send(json{{"jsonrpc", "2.0"}, {"id", 1}, {"method", "echo"}, {"params", {std::string(1000, 'x')}}}.dump());
  EXPECT_EQ(ws.read_until_closed(), websocket::close_code::too_big);
}

TEST_F(HttpServerTest, MaxClientsCountsBothTransports) {
  ServerConfig config;
  config.max_clients = 1;
  start(config);
  test::LineClient tcp(rpc_->port());
  ASSERT_TRUE(tcp.read_line(2s));  // hello: the only slot is taken
  WsClient ws(port());
  ASSERT_FALSE(ws.handshake_error());
  const json busy = ws.read();
  EXPECT_EQ(busy["error"]["code"], -32011);
  EXPECT_EQ(busy["error"]["data"]["reason"], "busy");
  EXPECT_EQ(ws.read_until_closed(), websocket::close_code::normal);
}

TEST_F(HttpServerTest, RebindingHostIsMisdirected) {
  HttpConfig config;
  config.allowed_hosts = {"lab.example"};
  start({}, config);
  const std::string p = ":" + std::to_string(port());
  // A page of attacker.example whose name now resolves to 127.0.0.1: Host and Origin agree,
  // so only the Host check stands between it and a session.
  WsClient rebound(port(), "http://attacker.example" + p, "/ws", "attacker.example" + p);
  EXPECT_EQ(rebound.handshake_error(), websocket::error::upgrade_declined);
  EXPECT_EQ(rebound.handshake_status(), 421u);
  EXPECT_EQ(rpc_->session_count(), 0u);
  EXPECT_EQ(fetch(port(), http::verb::get, "/", {{"Host", "attacker.example" + p}}).result_int(),
            421u);
  EXPECT_EQ(fetch(port(), http::verb::get, "/metrics", {{"Host", "attacker.example"}}).result_int(),
            421u);
  EXPECT_EQ(scrapes_, 0);
  for (const std::string& host : {"127.0.0.1" + p, "localhost" + p, "[::1]" + p, "LAB.example" + p,
                                  std::string("lab.example")}) {
    EXPECT_EQ(fetch(port(), http::verb::get, "/", {{"Host", host}}).result_int(), 200u) << host;
  }
  WsClient listed(port(), "http://lab.example" + p, "/ws", "lab.example" + p);
  ASSERT_FALSE(listed.handshake_error());
  EXPECT_EQ(listed.read()["method"], "hello");
}

TEST_F(HttpServerTest, OneHostHeaderOnly) {
  start();
  test::LineClient twice(port());
  twice.send("GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nHost: attacker.example\r\n\r\n");
  EXPECT_EQ(twice.read_line(2s).value_or(""), "HTTP/1.1 400 Bad Request\r");
  test::LineClient none(port());
  none.send("GET / HTTP/1.0\r\n\r\n");
  EXPECT_EQ(none.read_line(2s).value_or(""), "HTTP/1.0 400 Bad Request\r");
}

TEST_F(HttpServerTest, BinaryFramesAreRefusedWith1003) {
  start();
  WsClient ws(port());
  (void)ws.read();  // hello
  ws.send_binary(R"({"jsonrpc":"2.0","id":1,"method":"echo","params":[1]})");
  const json refused = ws.read();
  EXPECT_EQ(refused["error"]["code"], -32600);
  EXPECT_EQ(refused["error"]["data"]["reason"], "unsupported frame");
  EXPECT_EQ(ws.read_until_closed(), websocket::close_code::unknown_data);
}

TEST_F(HttpServerTest, OnePeerCannotTakeEveryConnection) {
  HttpConfig config;
  config.max_connections = 8;
  config.max_connections_per_peer = 2;
  start({}, config);
  std::vector<std::unique_ptr<test::LineClient>> holders;
  for (int i = 0; i < 2; ++i) {
    holders.push_back(std::make_unique<test::LineClient>(port()));
    holders.back()->send("GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n");
    ASSERT_TRUE(holders.back()->read_line(2s));  // served: the connection is counted
  }
  const auto third = fetch(port(), http::verb::get, "/");
  EXPECT_EQ(third.result_int(), 503u);
  EXPECT_NE(third.body().find("from 127.0.0.1 (limit 2 a peer)"), std::string::npos)
      << third.body();
  // Another peer is still served, although fewer than max_connections are open.
  EXPECT_EQ(fetch(port(), http::verb::get, "/", {}, "127.0.0.2").result_int(), 200u);
}

TEST_F(HttpServerTest, WrongTokensAreLimitedAcrossConnections) {
  ServerConfig rpc_config;
  rpc_config.token = "s3cret";
  rpc_config.max_auth_failures_per_minute = 3;
  HttpConfig http_config;
  http_config.token = "s3cret";
  start(rpc_config, http_config);
  // One guess per connection, on three connections: each under its own limit of 3.
  for (int i = 0; i < 2; ++i) {
    WsClient guesser(port());
    (void)guesser.read();
    EXPECT_EQ(guesser.call(
                  1, "auth",
                  json{{"token", "guess" + std::to_string(i)}})["error"]["data"]["attempts_left"],
              2);
  }
  EXPECT_EQ(
      fetch(port(), http::verb::get, "/metrics", {{"Authorization", "Bearer guess"}}).result_int(),
      401u);
  // The server-wide budget is spent: not even the right token is compared now.
  WsClient next(port());
  (void)next.read();
  const json limited = next.call(1, "auth", json{{"token", "s3cret"}});
  EXPECT_EQ(limited["error"]["code"], -32001);
  EXPECT_EQ(limited["error"]["data"]["rate_limited"], true);
  const auto scrape =
      fetch(port(), http::verb::get, "/metrics", {{"Authorization", "Bearer s3cret"}});
  EXPECT_EQ(scrape.result_int(), 429u);
  EXPECT_EQ(scrape[http::field::retry_after], "60");
  EXPECT_EQ(scrapes_, 0);
}

}  // namespace
}  // namespace coil::protocol
