// Server over real loopback sockets: framing, limits, timeouts, auth, notifications, lifecycle,
// concurrency and cancellation of request lines.
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <future>
#include <memory>
#include <mutex>
#include <set>
#include <stdexcept>
#include <thread>
#include <vector>

#include <boost/asio/executor_work_guard.hpp>
#include <boost/asio/experimental/channel.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/this_coro.hpp>
#include <boost/asio/use_awaitable.hpp>
#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include "coil/protocol/dispatcher.hpp"
#include "coil/protocol/errors.hpp"
#include "coil/protocol/params.hpp"
#include "coil/protocol/server.hpp"
#include "line_client.hpp"

namespace coil::protocol {
namespace {

using nlohmann::json;
using test::LineClient;
using namespace std::chrono_literals;

json request(const json& id, const std::string& method, json params = nullptr) {
  json r{{"jsonrpc", "2.0"}, {"id", id}, {"method", method}};
  if (!params.is_null()) r["params"] = std::move(params);
  return r;
}

/// Records session ids (opened or closed) so a test can wait for one without sleeping.
class SessionLog {
 public:
  void add(std::uint64_t id) {
    std::lock_guard lock(mutex_);
    closed_.push_back(id);
    cv_.notify_all();
  }
  bool wait_for(std::uint64_t id, std::chrono::milliseconds timeout) {
    std::unique_lock lock(mutex_);
    return cv_.wait_for(lock, timeout, [&] {
      return std::find(closed_.begin(), closed_.end(), id) != closed_.end();
    });
  }

 private:
  std::mutex mutex_;
  std::condition_variable cv_;
  std::vector<std::uint64_t> closed_;
};

/// Named events in the order they happened, so a test can wait for one and check what came
/// before it, without sleeping.
class Probe {
 public:
  void hit(std::string what) {
    std::lock_guard lock(mutex_);
    events_.push_back(std::move(what));
    cv_.notify_all();
  }
  bool wait_for(const std::string& what, int n, std::chrono::milliseconds timeout) {
    std::unique_lock lock(mutex_);
    return cv_.wait_for(lock, timeout, [&] { return count_locked(what) >= n; });
  }
  int count(const std::string& what) {
    std::lock_guard lock(mutex_);
    return count_locked(what);
  }
  std::vector<std::string> events() {
    std::lock_guard lock(mutex_);
    return events_;
  }

 private:
  int count_locked(const std::string& what) const {
    return static_cast<int>(std::count(events_.begin(), events_.end(), what));
  }
  std::mutex mutex_;
  std::condition_variable cv_;
  std::vector<std::string> events_;
};

class ServerTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() { spdlog::set_level(spdlog::level::err); }

  ServerTest() {
    dispatcher_.add("echo", [](SessionContext&, const json& params) { return params; });
    dispatcher_.add("whoami", [](SessionContext& s, const json&) {
      return json{{"id", s.info().id}, {"peer", s.info().peer}};
    });
    dispatcher_.add("field.set", [](SessionContext&, const json& params) {
      Params p(params);
      const auto b = p.require_vec3("B_nT");
      p.optional_bool("wait");
      p.finish();
      return json{{"B_nT", b}};
    });
    dispatcher_.add("subscribe", [](SessionContext& s, const json& params) {
      Params p(params);
      for (auto& topic : p.require_string_array("topics")) s.subscribe(topic);
      p.finish();
      return json{{"topics", s.topics()}};
    });
    dispatcher_.add("boom", [](SessionContext&, const json&) -> json {
      throw std::runtime_error("secret internal detail");
    });
    dispatcher_.add("fail", [](SessionContext&, const json&) -> json {
      throw RpcError(ErrorCode::locked, "control is held by session 3", json{{"holder", 3}});
    });
    dispatcher_.add_async("sleep",
                          [](SessionContext&, const json& params) -> asio::awaitable<json> {
                            Params p(params);
                            const auto ms = p.require_int("ms", 0, 5000);
                            p.finish();
                            asio::steady_timer timer(co_await asio::this_coro::executor,
                                                     std::chrono::milliseconds(ms));
                            co_await timer.async_wait(asio::use_awaitable);
                            co_return json{{"slept_ms", ms}};
                          });
    // Waits until the test opens the gate. Swallows the cancellation, as a careless handler
    // might, so only the server can keep the rest of a batch from running.
    dispatcher_.add_async("wait", [this](SessionContext& s, const json&) -> asio::awaitable<json> {
      probe_.hit("wait started");
      try {
        co_await gate_.async_receive(asio::use_awaitable);
      } catch (const boost::system::system_error& e) {
        // A channel reports its cancellation with its own code; timers and sockets use
        // operation_aborted.
        if (e.code() != asio::experimental::error::channel_cancelled) throw;
        probe_.hit(s.open() ? "wait cancelled while open" : "wait cancelled");
        co_return json{{"cancelled", true}};
      }
      co_return json{{"waited", true}};
    });
    dispatcher_.add("mark", [this](SessionContext&, const json&) {
      probe_.hit("mark");
      return json{{"marked", true}};
    });
    dispatcher_.add("blob", [](SessionContext&, const json& params) {
      Params p(params);
      const auto bytes = p.require_int("bytes", 0, 1 << 24);
      p.finish();
      return json{{"blob", std::string(static_cast<std::size_t>(bytes), 'b')}};
    });
  }

  ~ServerTest() override {
    if (server_) server_->stop();
    work_.reset();
    io_.stop();
    if (thread_.joinable()) thread_.join();
  }

  void start(ServerConfig config = {}) {
    config.host = "127.0.0.1";
    config.port = 0;
    config.hello = json{{"api", "coild"}, {"api_version", "1.0"}, {"server_version", "0.1.0"}};
    server_ = std::make_unique<Server>(io_, std::move(config), dispatcher_);
    server_->on_session_open([this](const SessionInfo& info) { opens_.add(info.id); });
    server_->on_session_close([this](const SessionInfo& info) {
      closes_.add(info.id);
      probe_.hit("closed");
    });
    server_->start();
    thread_ = std::thread([this] { io_.run(); });
  }

  /// Lets one `wait` handler complete.
  void open_gate() {
    asio::post(io_, [this] { EXPECT_TRUE(gate_.try_send(boost::system::error_code{})); });
  }

  /// Returns once the io thread has run what was ready before the call, e.g. the rest of a
  /// coroutine that just hit the probe.
  void settle() {
    std::promise<void> done;
    asio::post(io_, [&] { done.set_value(); });
    ASSERT_EQ(done.get_future().wait_for(2s), std::future_status::ready);
  }

  /// A subscriber that never reads and one that does get 12 MB of notifications: far more than
  /// the kernel buffers of the slow client, so only the server's queue bound protects it.
  void expect_slow_subscriber_dropped(ServerConfig config) {
    start(std::move(config));
    auto slow = connect(4096);  // subscribes, then never reads
    auto fast = connect();
    EXPECT_EQ(slow->call(request(1, "subscribe", {{"topics", {"readings"}}}))["id"], 1);
    EXPECT_EQ(fast->call(request(1, "subscribe", {{"topics", {"readings"}}}))["id"], 1);

    const json payload{{"blob", std::string(100'000, 'r')}};
    constexpr int kCount = 120;
    // Lock-step with the fast client, so only the slow one can fall behind.
    std::atomic<int> received{0};
    std::thread publisher([&] {
      for (int i = 0; i < kCount; ++i) {
        json params = payload;
        params["seq"] = i;
        server_->publish("readings", "readings", params);
        while (received.load() <= i) received.wait(received.load());
      }
    });
    int last_seq = -1;
    while (received < kCount) {
      const json n = fast->read_json(3s);
      if (n.is_discarded()) {
        received = kCount + 1;  // releases the publisher; the count check below fails
        received.notify_all();
        break;
      }
      EXPECT_EQ(n["method"], "readings");
      EXPECT_EQ(n["params"]["seq"].get<int>(), last_seq + 1);
      last_seq = n["params"]["seq"];
      ++received;
      received.notify_all();
    }
    publisher.join();
    EXPECT_EQ(received, kCount);
    EXPECT_EQ(last_seq, kCount - 1);
    EXPECT_EQ(fast->call(request(2, "echo"))["id"], 2);
    EXPECT_GT(server_->dropped_notifications(), 0u);
    EXPECT_EQ(server_->stats().dropped_notifications, server_->dropped_notifications());
    EXPECT_EQ(server_->session_count(), 2u);
  }

  /// A connected client whose hello has been read.
  std::unique_ptr<LineClient> connect(int receive_buffer_bytes = 0) {
    auto client = std::make_unique<LineClient>(server_->port(), receive_buffer_bytes);
    const json hello = client->read_json();
    EXPECT_EQ(hello["method"], "hello");
    return client;
  }

  Dispatcher dispatcher_;
  asio::io_context io_;
  asio::executor_work_guard<asio::io_context::executor_type> work_{io_.get_executor()};
  std::unique_ptr<Server> server_;
  std::thread thread_;
  SessionLog opens_;
  SessionLog closes_;
  Probe probe_;
  asio::experimental::channel<void(boost::system::error_code)> gate_{io_, 16};
};

TEST_F(ServerTest, HelloOnConnect) {
  start();
  EXPECT_NE(server_->port(), 0);
  LineClient client(server_->port());
  const json hello = client.read_json();
  EXPECT_EQ(hello["jsonrpc"], "2.0");
  EXPECT_EQ(hello["method"], "hello");
  EXPECT_FALSE(hello.contains("id"));
  EXPECT_EQ(hello["params"]["api_version"], "1.0");
  EXPECT_EQ(hello["params"]["server_version"], "0.1.0");
  EXPECT_EQ(hello["params"]["auth_required"], false);
  EXPECT_EQ(hello["params"]["session"], 1);
}

TEST_F(ServerTest, RoundTripEchoesIdsAndShowsIdentity) {
  start();
  auto client = connect();
  for (const json& id : {json("a-1"), json(17), json(nullptr)}) {
    const json reply = client->call(request(id, "echo", {{"x", 1}}));
    EXPECT_EQ(reply, json({{"jsonrpc", "2.0"}, {"id", id}, {"result", {{"x", 1}}}}));
  }
  const json me = client->call(request(1, "whoami"))["result"];
  EXPECT_EQ(me["id"], 1);
  EXPECT_EQ(me["peer"].get<std::string>().rfind("127.0.0.1:", 0), 0u);
}

TEST_F(ServerTest, ErrorsOverTheWire) {
  start();
  auto client = connect();
  json r = client->call(request(1, "nope"));
  EXPECT_EQ(r["error"]["code"], -32601);
  EXPECT_EQ(r["error"]["message"], "Method not found: 'nope'");

  r = client->call(request(2, "field.set", {{"B_nT", {1, "NaN", 3}}}));
  EXPECT_EQ(r["error"]["code"], -32602);
  EXPECT_EQ(r["error"]["data"]["path"], "/params/B_nT/1");
  EXPECT_EQ(r["id"], 2);

  r = client->call(request(3, "field.set", {{"B_nT", {0, 0, 0}}, {"extra", 1}}));
  EXPECT_EQ(r["error"]["message"], "unknown parameter 'extra'; allowed: B_nT, wait");

  r = client->call(request(4, "boom"));
  EXPECT_EQ(r["error"], json({{"code", -32603}, {"message", "Internal error"}}));

  r = client->call(request(5, "fail"));
  EXPECT_EQ(r["error"]["code"], -32003);
  EXPECT_EQ(r["error"]["data"]["reason"], "locked");
  EXPECT_EQ(r["error"]["data"]["holder"], 3);

  client->send("this is not json\n");
  r = client->read_json();
  EXPECT_EQ(r["error"]["code"], -32700);
  EXPECT_TRUE(r["id"].is_null());

  client->send(std::string("\x00\xff\xfe garbage \x80\n", 14));
  EXPECT_EQ(client->read_json()["error"]["code"], -32700);

  client->send(R"({"jsonrpc":"1.0","id":9,"method":"echo"})"
               "\n");
  r = client->read_json();
  EXPECT_EQ(r["error"]["code"], -32600);
  EXPECT_EQ(r["id"], 9);

  // None of that closed the connection.
  EXPECT_EQ(client->call(request(10, "echo"))["id"], 10);
}

TEST_F(ServerTest, NotificationsGetNoReply) {
  start();
  auto client = connect();
  client->send(R"({"jsonrpc":"2.0","method":"echo"})"
               "\n"
               R"({"jsonrpc":"2.0","method":"nope"})"
               "\n"
               R"({"jsonrpc":"2.0","method":"boom"})"
               "\n");
  EXPECT_EQ(client->call(request(2, "echo"))["id"], 2);
}

TEST_F(ServerTest, BatchAnsweredAsArrayWithoutNotifications) {
  start();
  auto client = connect();
  client->send(R"([{"jsonrpc":"2.0","id":1,"method":"echo","params":[1]},)"
               R"({"jsonrpc":"2.0","method":"echo"},)"
               R"({"jsonrpc":"2.0","id":"b","method":"nope"},)"
               R"(7])"
               "\n");
  const json r = client->read_json();
  ASSERT_TRUE(r.is_array());
  ASSERT_EQ(r.size(), 3u);
  EXPECT_EQ(r[0]["result"], json::array({1}));
  EXPECT_EQ(r[1]["id"], "b");
  EXPECT_EQ(r[1]["error"]["code"], -32601);
  EXPECT_EQ(r[2]["error"]["code"], -32600);

  client->send(R"([{"jsonrpc":"2.0","method":"echo"}])"
               "\n");  // only notifications: no reply
  client->send("[]\n");
  const json empty = client->read_json();
  EXPECT_TRUE(empty.is_object());
  EXPECT_EQ(empty["error"]["message"], "Invalid Request: empty batch");
}

TEST_F(ServerTest, PipelinedRequestsAllAnsweredWithCrLfAndBlankLines) {
  start();
  auto client = connect();
  std::string burst;
  for (int i = 0; i < 200; ++i) {
    burst +=
        request(i, i % 10 == 0 ? "sleep" : "echo", i % 10 == 0 ? json{{"ms", 1}} : json()).dump() +
        (i % 2 ? "\r\n" : "\n\n");
  }
  client->send(burst);
  std::set<int> ids;
  for (int i = 0; i < 200; ++i) ids.insert(client->read_json()["id"].get<int>());
  EXPECT_EQ(ids.size(), 200u);
  EXPECT_EQ(*ids.rbegin(), 199);
}

TEST_F(ServerTest, WaitingRequestDoesNotHoldUpLaterOnesOnItsConnection) {
  start();
  auto client = connect();
  client->send(request(1, "wait").dump() + "\n" + request(2, "echo", {{"x", 2}}).dump() + "\n");
  const json fast = client->read_json();
  EXPECT_EQ(fast["id"], 2);
  EXPECT_EQ(fast["result"]["x"], 2);
  EXPECT_EQ(probe_.count("wait started"), 1);

  open_gate();
  const json slow = client->read_json();
  EXPECT_EQ(slow["id"], 1);
  EXPECT_EQ(slow["result"]["waited"], true);
}

TEST_F(ServerTest, AtMaxPendingRequestsTheSessionStopsReading) {
  ServerConfig config;
  config.max_pending_requests = 2;
  start(config);
  auto client = connect();
  client->send(request(1, "wait").dump() + "\n" + request(2, "wait").dump() + "\n" +
               request(3, "echo").dump() + "\n");
  ASSERT_TRUE(probe_.wait_for("wait started", 2, 2s));
  // Had the echo been read, it would have been answered by now, before either wait.
  settle();
  open_gate();
  const json first = client->read_json();
  EXPECT_EQ(first["result"]["waited"], true);
  EXPECT_EQ(client->read_json()["id"], 3);
  open_gate();
  const json last = client->read_json();
  EXPECT_EQ(last["result"]["waited"], true);
  EXPECT_EQ(std::set<json>({first["id"], last["id"]}), std::set<json>({1, 2}));
}

TEST_F(ServerTest, FramingViolationIsAnsweredAfterTheRequestsBeforeIt) {
  ServerConfig config;
  config.max_line_bytes = 1024;
  start(config);
  auto client = connect();
  // One write, so the server reads all three lines at once.
  client->send(request(1, "wait").dump() + "\n" + request(2, "mark").dump() + "\n" +
               std::string(2000, 'x') + "\n");
  ASSERT_TRUE(probe_.wait_for("mark", 1, 2s));
  settle();
  EXPECT_EQ(client->read_json()["id"], 2);
  open_gate();
  EXPECT_EQ(client->read_json()["id"], 1);
  EXPECT_EQ(client->read_json()["error"]["data"]["reason"], "request too large");
  EXPECT_TRUE(client->closed_within(2s));
}

TEST_F(ServerTest, OversizedLineGetsErrorThenClose) {
  ServerConfig config;
  config.max_line_bytes = 1024;
  start(config);
  auto client = connect();
  client->send(request(1, "echo", {{"s", std::string(900, 'a')}}).dump() + "\n");
  EXPECT_EQ(client->read_json()["id"], 1);
  client->send(std::string(5000, 'x'));  // no newline at all
  const json r = client->read_json();
  EXPECT_EQ(r["error"]["code"], -32600);
  EXPECT_EQ(r["error"]["message"], "Invalid Request: line longer than 1024 bytes");
  EXPECT_EQ(r["error"]["data"]["reason"], "request too large");
  EXPECT_TRUE(r["id"].is_null());
  EXPECT_TRUE(client->closed_within(2s));
}

TEST_F(ServerTest, OversizedCompleteLineIsAlsoRejected) {
  ServerConfig config;
  config.max_line_bytes = 1024;
  start(config);
  auto client = connect();
  client->send(request(1, "echo", {{"s", std::string(2000, 'a')}}).dump() + "\n" +
               request(2, "echo").dump() + "\n");
  EXPECT_EQ(client->read_json()["error"]["data"]["reason"], "request too large");
  EXPECT_TRUE(client->closed_within(2s));
}

TEST_F(ServerTest, StalledClientIsClosedAndOthersAreUnaffected) {
  ServerConfig config;
  config.partial_line_timeout = 300ms;
  start(config);
  auto stalled = connect();
  auto healthy = connect();
  const auto t0 = std::chrono::steady_clock::now();
  stalled->send(R"({"jsonrpc":"2.0","id":1,"meth)");
  for (int i = 0; i < 20; ++i) EXPECT_EQ(healthy->call(request(i, "echo"))["id"], i);

  const json r = stalled->read_json(3s);
  const auto elapsed = std::chrono::steady_clock::now() - t0;
  EXPECT_EQ(r["error"]["code"], -32600);
  EXPECT_EQ(r["error"]["message"], "incomplete line not finished within 0.3 s");
  EXPECT_EQ(r["error"]["data"]["reason"], "timeout");
  EXPECT_GE(elapsed, 300ms);
  EXPECT_TRUE(stalled->closed_within(2s));
  EXPECT_TRUE(closes_.wait_for(1, 2s));
  EXPECT_EQ(healthy->call(request("after", "echo"))["id"], "after");
}

TEST_F(ServerTest, TricklingBytesDoNotExtendTheLineDeadline) {
  ServerConfig config;
  config.partial_line_timeout = 200ms;
  start(config);
  auto client = connect();
  const auto t0 = std::chrono::steady_clock::now();
  bool closed = false;
  for (int i = 0; i < 40 && !closed; ++i) {
    boost::system::error_code ec;
    asio::write(client->socket(), asio::buffer("x", 1), ec);
    if (ec) break;
    auto line = client->read_line(25ms);
    if (line) {
      EXPECT_EQ(json::parse(*line)["error"]["data"]["reason"], "timeout");
      closed = true;
    }
  }
  EXPECT_TRUE(closed);
  EXPECT_LT(std::chrono::steady_clock::now() - t0, 900ms);
}

TEST_F(ServerTest, IdleTimeoutWhenEnabled) {
  ServerConfig config;
  config.idle_timeout = 150ms;
  start(config);
  auto client = connect();
  EXPECT_EQ(client->call(request(1, "echo"))["id"], 1);
  const json r = client->read_json(2s);
  EXPECT_EQ(r["error"]["message"], "no request within 0.15 s");
  EXPECT_EQ(r["error"]["data"]["reason"], "timeout");
  EXPECT_TRUE(client->closed_within(2s));
}

TEST_F(ServerTest, ConnectionsBeyondMaxClientsAreRejectedCleanly) {
  ServerConfig config;
  config.max_clients = 4;
  start(config);
  std::vector<std::unique_ptr<LineClient>> admitted;
  for (int i = 0; i < 4; ++i) admitted.push_back(connect());

  std::vector<std::unique_ptr<LineClient>> extra;
  for (int i = 0; i < 300; ++i) extra.push_back(std::make_unique<LineClient>(server_->port()));
  for (auto& client : extra) {
    const json r = client->read_json(3s);
    EXPECT_EQ(r["error"]["code"], -32011);
    EXPECT_EQ(r["error"]["message"], "too many clients (limit 4)");
    EXPECT_EQ(r["error"]["data"]["reason"], "busy");
    EXPECT_TRUE(client->closed_within(2s));
  }
  EXPECT_EQ(server_->session_count(), 4u);
  for (std::size_t i = 0; i < admitted.size(); ++i) {
    EXPECT_EQ(admitted[i]->call(request(static_cast<int>(i), "echo"))["id"], i);
  }
  // A freed slot is usable again. It is freed when the socket closes, which may be just after
  // the close callback while already-written output is still being retired.
  admitted.pop_back();
  EXPECT_TRUE(closes_.wait_for(4, 2s));
  const auto until = std::chrono::steady_clock::now() + 2s;
  while (server_->session_count() > 3 && std::chrono::steady_clock::now() < until) {
    std::this_thread::yield();
  }
  auto again = connect();
  EXPECT_EQ(again->call(request(1, "echo"))["id"], 1);
}

TEST_F(ServerTest, SlowNotificationReaderDoesNotBlockOthers) {
  ServerConfig config;
  config.max_queued_messages = 8;
  expect_slow_subscriber_dropped(config);
}

TEST_F(ServerTest, NotificationsBeyondTheByteBoundAreDropped) {
  ServerConfig config;
  config.max_queued_messages = 100'000;
  config.max_queued_bytes = 1024 * 1024;
  expect_slow_subscriber_dropped(config);
  EXPECT_LE(server_->stats().peak_queued_bytes, config.max_queued_bytes);
}

TEST_F(ServerTest, ClientNotReadingLargeRepliesIsClosedWithBoundedMemory) {
  ServerConfig config;
  config.max_queued_bytes = 256 * 1024;
  start(config);
  auto client = connect(4096);  // pipelines, then never reads
  const auto id = client->call(request(0, "whoami"))["result"]["id"].get<std::uint64_t>();
  // 6.5 MB of replies: far more than the bound plus the kernel buffers.
  std::string burst;
  for (int i = 1; i <= 200; ++i) burst += request(i, "blob", {{"bytes", 32 * 1024}}).dump() + "\n";
  client->send(burst);
  ASSERT_TRUE(closes_.wait_for(id, 5s));
  // Lets the requests cancelled by the close finish.
  settle();
  settle();
  const ServerStats stats = server_->stats();
  EXPECT_EQ(stats.requests_in_flight, 0u);
  EXPECT_EQ(stats.overflow_closes, 1u);
  EXPECT_LE(stats.peak_queued_bytes, config.max_queued_bytes);
  EXPECT_EQ(stats.queued_bytes, 0u);  // released with the session
  EXPECT_TRUE(client->closed_within(2s));
}

TEST_F(ServerTest, AReplyTheSocketTakesOnlyInPartArrivesWholeAndInOrder) {
  ServerConfig config;
  config.max_queued_bytes = 32u << 20;  // the blob's remainder and the reply behind it both fit
  start(config);
  auto client = connect(4096);
  // A round trip, and the io thread's queue run dry: the writer is idle, waiting, when the next
  // line comes in.
  EXPECT_EQ(client->call(request(0, "whoami"))["id"], 0);
  settle();
  settle();
  // 8 MiB of reply, more than the kernel's largest send buffer (4 MiB by default), then a small
  // one, pipelined. The first goes out at once as far as the socket takes it; only its remainder
  // queues, and the second queues behind it.
  constexpr std::size_t kBlob = 8u << 20;
  client->send(request(1, "blob", {{"bytes", kBlob}}).dump() + "\n" + request(2, "whoami").dump() + "\n");
  const json big = client->read_json(10s);
  EXPECT_EQ(big["id"], 1);
  EXPECT_EQ(big["result"]["blob"].get<std::string>(), std::string(kBlob, 'b'));
  EXPECT_EQ(client->read_json()["id"], 2);
  const ServerStats stats = server_->stats();
  EXPECT_GT(stats.peak_queued_bytes, 0u);
  EXPECT_LT(stats.peak_queued_bytes, kBlob);  // not the whole line: part of it went at once
  EXPECT_EQ(stats.queued_bytes, 0u);
}

TEST_F(ServerTest, AsyncHandlerDoesNotBlockOtherSessions) {
  start();
  auto waiting = connect();
  auto other = connect();
  waiting->send(request(1, "wait").dump() + "\n");
  ASSERT_TRUE(probe_.wait_for("wait started", 1, 2s));
  EXPECT_EQ(other->call(request(7, "echo"))["id"], 7);
  open_gate();
  EXPECT_EQ(waiting->read_json()["result"]["waited"], true);
}

TEST_F(ServerTest, ResetDuringABatchCancelsItAndStartsNothingMore) {
  start();
  auto client = connect();
  const auto id = client->call(request(0, "whoami"))["result"]["id"].get<std::uint64_t>();
  client->send(json::array({request(1, "wait"), request(2, "mark")}).dump() + "\n");
  ASSERT_TRUE(probe_.wait_for("wait started", 1, 2s));
  client->socket().set_option(asio::socket_base::linger(true, 0));  // close sends RST
  client->socket().close();

  ASSERT_TRUE(probe_.wait_for("wait cancelled", 1, 2s));
  settle();
  EXPECT_TRUE(closes_.wait_for(id, 2s));
  // The callback ran on close, not after the handler it cancelled; the batch went no further.
  EXPECT_EQ(probe_.events(), (std::vector<std::string>{"wait started", "closed", "wait cancelled"}));
  EXPECT_EQ(server_->stats().requests_in_flight, 0u);
}

TEST_F(ServerTest, HalfCloseCancelsPendingHandlersAndDeliversReadyReplies) {
  start();
  auto client = connect();
  client->send(request(1, "echo").dump() + "\n" + request(2, "wait").dump() + "\n");
  ASSERT_TRUE(probe_.wait_for("wait started", 1, 2s));
  client->socket().shutdown(asio::ip::tcp::socket::shutdown_send);
  EXPECT_EQ(client->read_json()["id"], 1);
  EXPECT_TRUE(client->closed_within(2s));
  EXPECT_TRUE(probe_.wait_for("wait cancelled", 1, 2s));
  EXPECT_EQ(probe_.count("wait cancelled while open"), 0);
}

TEST_F(ServerTest, PublishAndNotifyFromAnotherThread) {
  start();
  auto subscriber = connect();
  auto bystander = connect();
  const json sub = subscriber->call(request(1, "subscribe", {{"topics", {"status", "faults"}}}));
  EXPECT_EQ(sub["result"]["topics"], json::array({"faults", "status"}));

  std::size_t delivered = 0;
  std::thread([&] {
    delivered = server_->publish("status", "status", {{"state", "idle"}});
  }).join();
  EXPECT_EQ(delivered, 1u);
  EXPECT_EQ(subscriber->read_json(),
            json::parse(R"({"jsonrpc":"2.0","method":"status","params":{"state":"idle"}})"));
  // The bystander's next line is its own reply, not the notification.
  EXPECT_EQ(bystander->call(request(5, "echo"))["id"], 5);

  const auto id = bystander->call(request(6, "whoami"))["result"]["id"].get<std::uint64_t>();
  EXPECT_TRUE(server_->notify(id, "event.lock", {{"owner", 1}}));
  EXPECT_EQ(bystander->read_json()["method"], "event.lock");
  EXPECT_FALSE(server_->notify(9999, "event.lock", {}));
  EXPECT_EQ(server_->broadcast("bye", nullptr), 2u);
  EXPECT_EQ(subscriber->read_json()["method"], "bye");
}

TEST_F(ServerTest, AuthGatesEverythingUntilTheTokenIsGiven) {
  ServerConfig config;
  config.token = "s3cret-token";
  config.auth_failure_delay = 20ms;
  start(config);
  LineClient client(server_->port());
  EXPECT_EQ(client.read_json()["params"]["auth_required"], true);

  json r = client.call(request(1, "echo"));
  EXPECT_EQ(r["error"]["code"], -32001);
  EXPECT_EQ(r["error"]["message"], "authentication required: call 'auth' with the token first");
  EXPECT_EQ(r["error"]["data"]["reason"], "unauthorized");
  EXPECT_EQ(client.call(request(2, "nope"))["error"]["code"], -32001);  // no method probing

  const auto t0 = std::chrono::steady_clock::now();
  r = client.call(request(3, "auth", {{"token", "wrong"}}));
  EXPECT_GE(std::chrono::steady_clock::now() - t0, 20ms);
  EXPECT_EQ(r["error"]["code"], -32001);
  EXPECT_EQ(r["error"]["message"], "invalid token");
  EXPECT_EQ(r["error"]["data"]["attempts_left"], 2);

  EXPECT_EQ(client.call(request(4, "auth", {{"token", 5}}))["error"]["code"], -32602);
  r = client.call(request(5, "auth", {{"token", "s3cret-token"}}));
  EXPECT_EQ(r["result"], json({{"authenticated", true}}));
  EXPECT_EQ(client.call(request(6, "echo", {{"a", 1}}))["result"]["a"], 1);
}

TEST_F(ServerTest, RepeatedWrongTokensCloseTheSession) {
  ServerConfig config;
  config.token = "s3cret-token";
  config.auth_failure_delay = 1ms;
  config.max_auth_failures = 2;
  start(config);
  LineClient client(server_->port());
  client.read_json();
  EXPECT_EQ(client.call(request(1, "auth", {{"token", "a"}}))["error"]["data"]["attempts_left"], 1);
  const json r = client.call(request(2, "auth", {{"token", "b"}}));
  EXPECT_EQ(r["error"]["message"], "invalid token; closing the connection");
  EXPECT_TRUE(client.closed_within(2s));
}

TEST_F(ServerTest, PipelinedWrongTokensAreStillTriedOnePerDelay) {
  ServerConfig config;
  config.token = "s3cret-token";
  config.auth_failure_delay = 100ms;
  start(config);
  LineClient client(server_->port());
  client.read_json();
  const auto t0 = std::chrono::steady_clock::now();
  client.send(request(1, "auth", {{"token", "a"}}).dump() + "\n" +
              request(2, "auth", {{"token", "b"}}).dump() + "\n" +
              request(3, "auth", {{"token", "c"}}).dump() + "\n");
  for (int i = 1; i <= 3; ++i) {
    const json r = client.read_json();
    EXPECT_EQ(r["id"], i);
    EXPECT_GE(std::chrono::steady_clock::now() - t0, i * 100ms);
  }
  EXPECT_TRUE(client.closed_within(2s));
}

TEST_F(ServerTest, BatchStopsAtTheWrongTokenThatClosesTheSession) {
  ServerConfig config;
  config.token = "s3cret-token";
  config.auth_failure_delay = 1ms;
  config.max_auth_failures = 3;
  start(config);
  LineClient client(server_->port());
  client.read_json();
  json batch = json::array();
  for (int i = 1; i <= 6; ++i) batch.push_back(request(i, "auth", {{"token", "wrong"}}));
  batch.push_back(request(7, "auth", {{"token", "s3cret-token"}}));
  batch.push_back(request(8, "mark"));
  client.send(batch.dump() + "\n");
  const json r = client.read_json();
  ASSERT_TRUE(r.is_array());
  ASSERT_EQ(r.size(), 3u);
  EXPECT_EQ(r[2]["id"], 3);
  EXPECT_EQ(r[2]["error"]["message"], "invalid token; closing the connection");
  EXPECT_TRUE(client.closed_within(2s));
  EXPECT_EQ(probe_.count("mark"), 0);
}

TEST_F(ServerTest, UnauthenticatedConnectionIsClosedAfterTheAuthTimeout) {
  ServerConfig config;
  config.token = "s3cret-token";
  config.auth_timeout = 100ms;
  config.max_clients = 2;
  start(config);
  LineClient authed(server_->port());
  authed.read_json();
  EXPECT_EQ(authed.call(request(1, "auth", {{"token", "s3cret-token"}}))["result"]["authenticated"],
            true);

  const auto t0 = std::chrono::steady_clock::now();
  LineClient silent(server_->port());
  silent.read_json();
  const json r = silent.read_json(3s);
  EXPECT_GE(std::chrono::steady_clock::now() - t0, 100ms);
  EXPECT_TRUE(r["id"].is_null());
  EXPECT_EQ(r["error"]["code"], -32001);
  EXPECT_EQ(r["error"]["message"], "not authenticated within 0.1 s; closing the connection");
  EXPECT_TRUE(silent.closed_within(2s));
  EXPECT_EQ(server_->stats().auth_timeouts, 1u);
  // Connected before the silent one, and still served.
  EXPECT_EQ(authed.call(request(2, "echo"))["id"], 2);
}

TEST_F(ServerTest, OpenAndCloseCallbacksFireOnDisconnectAndStop) {
  start();
  auto a = connect();
  auto b = connect();
  const auto id_a = a->call(request(1, "whoami"))["result"]["id"].get<std::uint64_t>();
  const auto id_b = b->call(request(1, "whoami"))["result"]["id"].get<std::uint64_t>();
  EXPECT_TRUE(opens_.wait_for(id_a, 1s));
  EXPECT_TRUE(opens_.wait_for(id_b, 1s));
  a.reset();
  EXPECT_TRUE(closes_.wait_for(id_a, 2s));
  b->send(request(2, "wait").dump() + "\n");
  ASSERT_TRUE(probe_.wait_for("wait started", 1, 2s));
  server_->stop();
  EXPECT_TRUE(closes_.wait_for(id_b, 2s));
  EXPECT_TRUE(probe_.wait_for("wait cancelled", 1, 2s));
  EXPECT_TRUE(b->closed_within(2s));
  EXPECT_EQ(server_->session_count(), 0u);
}

TEST(ServerConfigTest, LoopbackDetection) {
  for (const char* host : {"localhost", "127.0.0.1", "127.8.9.10", "::1", "::ffff:127.0.0.1"}) {
    EXPECT_TRUE(is_loopback(host)) << host;
  }
  for (const char* host : {"0.0.0.0", "192.168.1.5", "::", "example.org", "", "127.0.0.1x"}) {
    EXPECT_FALSE(is_loopback(host)) << host;
  }
}

TEST(ServerConfigTest, RefusesNonLoopbackWithoutToken) {
  asio::io_context io;
  Dispatcher dispatcher;
  ServerConfig config;
  config.host = "0.0.0.0";
  config.port = 0;
  Server server(io, config, dispatcher);
  EXPECT_THROW(server.start(), std::invalid_argument);

  config.token = "t";
  Server with_token(io, config, dispatcher);
  EXPECT_NO_THROW(with_token.start());
  EXPECT_NE(with_token.port(), 0);
}

}  // namespace
}  // namespace coil::protocol
