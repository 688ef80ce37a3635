// Round-trip latency of a trivial method against a bare Asio echo of the same bytes, and
// pipelined throughput, all over loopback in one run.
#include <benchmark/benchmark.h>

#include <algorithm>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include <boost/asio/as_tuple.hpp>
#include <boost/asio/co_spawn.hpp>
#include <boost/asio/detached.hpp>
#include <boost/asio/executor_work_guard.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/read_until.hpp>
#include <boost/asio/streambuf.hpp>
#include <boost/asio/use_awaitable.hpp>
#include <boost/asio/write.hpp>
#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include "coil/protocol/dispatcher.hpp"
#include "coil/protocol/server.hpp"

namespace {

namespace asio = boost::asio;
using tcp = asio::ip::tcp;
using coil::protocol::Dispatcher;
using coil::protocol::Server;
using coil::protocol::ServerConfig;
using coil::protocol::SessionContext;

const std::string kRequest = R"({"jsonrpc":"2.0","id":1,"method":"ping"})"
                             "\n";

asio::awaitable<void> echo_session(tcp::socket socket) {
  std::string buf;
  for (;;) {
    auto [ec, n] = co_await asio::async_read_until(socket, asio::dynamic_buffer(buf), '\n',
                                                   asio::as_tuple(asio::use_awaitable));
    if (ec) co_return;
    auto [wec, wn] = co_await asio::async_write(socket, asio::buffer(buf.data(), n),
                                                asio::as_tuple(asio::use_awaitable));
    if (wec) co_return;
    buf.erase(0, n);
  }
}

asio::awaitable<void> echo_accept(tcp::acceptor& acceptor) {
  for (;;) {
    auto [ec, socket] = co_await acceptor.async_accept(asio::as_tuple(asio::use_awaitable));
    if (ec) co_return;
    socket.set_option(tcp::no_delay(true));
    asio::co_spawn(acceptor.get_executor(), echo_session(std::move(socket)), asio::detached);
  }
}

/// The coil server and a bare echo server, each on its own io thread, for the whole run.
struct Fixture {
  Fixture() {
    spdlog::set_level(spdlog::level::warn);
    dispatcher.add("ping",
                   [](SessionContext&, const nlohmann::json&) { return nlohmann::json::object(); });
    ServerConfig config;
    config.port = 0;
    config.max_queued_messages = 4096;
    server = std::make_unique<Server>(server_io, config, dispatcher);
    server->start();
    echo_acceptor.open(tcp::v4());
    echo_acceptor.bind({asio::ip::make_address("127.0.0.1"), 0});
    echo_acceptor.listen();
    asio::co_spawn(echo_io, echo_accept(echo_acceptor), asio::detached);
    server_thread = std::thread([this] { server_io.run(); });
    echo_thread = std::thread([this] { echo_io.run(); });
  }
  ~Fixture() {
    server->stop();
    server_guard.reset();
    echo_guard.reset();
    server_io.stop();
    echo_io.stop();
    server_thread.join();
    echo_thread.join();
  }

  Dispatcher dispatcher;
  asio::io_context server_io;
  asio::io_context echo_io;
  asio::executor_work_guard<asio::io_context::executor_type> server_guard{server_io.get_executor()};
  asio::executor_work_guard<asio::io_context::executor_type> echo_guard{echo_io.get_executor()};
  std::unique_ptr<Server> server;
  tcp::acceptor echo_acceptor{echo_io};
  std::thread server_thread;
  std::thread echo_thread;
};

Fixture& fixture() {
  static Fixture f;
  return f;
}

/// A blocking client; `skip_hello` consumes the coil server's greeting.
struct Client {
  Client(std::uint16_t port, bool skip_hello) : socket(io) {
    socket.connect({asio::ip::make_address("127.0.0.1"), port});
    socket.set_option(tcp::no_delay(true));
    if (skip_hello) read_line();
  }
  void read_line() {
    const std::size_t n = asio::read_until(socket, asio::dynamic_buffer(buf), '\n');
    buf.erase(0, n);
  }
  asio::io_context io;
  tcp::socket socket;
  std::string buf;
};

void report_percentiles(benchmark::State& state, std::vector<double>& ns) {
  if (ns.empty()) return;
  std::sort(ns.begin(), ns.end());
  auto at = [&](double q) { return ns[static_cast<std::size_t>(q * (ns.size() - 1))] / 1000.0; };
  state.counters["p50_us"] = at(0.50);
  state.counters["p99_us"] = at(0.99);
}

void round_trip(benchmark::State& state, std::uint16_t port, bool coil) {
  Client client(port, coil);
  std::vector<double> ns;
  ns.reserve(200000);
  for (auto _ : state) {
    const auto t0 = std::chrono::steady_clock::now();
    asio::write(client.socket, asio::buffer(kRequest));
    client.read_line();
    ns.push_back(
        std::chrono::duration<double, std::nano>(std::chrono::steady_clock::now() - t0).count());
  }
  report_percentiles(state, ns);
}

void BM_RoundTrip_CoilPing(benchmark::State& state) {
  round_trip(state, fixture().server->port(), true);
}
void BM_RoundTrip_BareEcho(benchmark::State& state) {
  round_trip(state, fixture().echo_acceptor.local_endpoint().port(), false);
}

/// Keeps `window` requests in flight; items/s is requests answered per second.
void pipelined(benchmark::State& state, std::uint16_t port, bool coil) {
  Client client(port, coil);
  const auto window = static_cast<std::size_t>(state.range(0));
  std::string burst;
  for (std::size_t i = 0; i < window; ++i) burst += kRequest;
  for (auto _ : state) {
    asio::write(client.socket, asio::buffer(burst));
    for (std::size_t i = 0; i < window; ++i) client.read_line();
  }
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations() * window));
}

void BM_Pipelined_CoilPing(benchmark::State& state) {
  pipelined(state, fixture().server->port(), true);
}
void BM_Pipelined_BareEcho(benchmark::State& state) {
  pipelined(state, fixture().echo_acceptor.local_endpoint().port(), false);
}

BENCHMARK(BM_RoundTrip_BareEcho)->UseRealTime()->MinTime(1.0);
BENCHMARK(BM_RoundTrip_CoilPing)->UseRealTime()->MinTime(1.0);
BENCHMARK(BM_Pipelined_BareEcho)->Arg(64)->UseRealTime()->MinTime(1.0);
BENCHMARK(BM_Pipelined_CoilPing)->Arg(64)->UseRealTime()->MinTime(1.0);

}  // namespace

BENCHMARK_MAIN();
