// bench_daemon: API latency and fan-out of coild, in-process on the simulated facility.
//
// 1. field.set round trip (p50/p99) against a bare TCP echo of the same bytes, same run;
// 2. pipelined facility.status requests per second;
// 3. readings at 1 kHz delivered to 50 subscribers: every sequence number must arrive;
// 4. sweep overhead per point with settle 0 (1 sample per point, instant coil response);
// 5. profile.seal of a 10^6-point profile: every point and segment validated, and hashed.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <map>
#include <string>
#include <thread>
#include <vector>

#include <boost/asio.hpp>
#include <fmt/format.h>
#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include "coil/config/load.hpp"
#include "coil/daemon/application.hpp"

namespace asio = boost::asio;
using asio::ip::tcp;
using Clock = std::chrono::steady_clock;

namespace {

struct LineClient {
  asio::io_context io;
  tcp::socket socket{io};
  asio::streambuf buffer;

  explicit LineClient(std::uint16_t port, bool read_hello = true) {
    socket.connect({asio::ip::make_address("127.0.0.1"), port});
    socket.set_option(tcp::no_delay(true));
    if (read_hello) read_line();
  }
  void send(const std::string& line) { asio::write(socket, asio::buffer(line)); }
  std::string read_line() {
    std::size_t n = asio::read_until(socket, buffer, '\n');
    std::string line(asio::buffers_begin(buffer.data()), asio::buffers_begin(buffer.data()) + n);
    buffer.consume(n);
    return line;
  }
};

double percentile(std::vector<double> v, double q) {
  std::sort(v.begin(), v.end());
  return v[static_cast<std::size_t>(q * static_cast<double>(v.size() - 1))];
}

std::vector<double> time_round_trips(LineClient& c, const std::string& line, int count) {
  std::vector<double> us;
  us.reserve(count);
  for (int i = 0; i < count; ++i) {
    auto t0 = Clock::now();
    c.send(line);
    c.read_line();
    us.push_back(std::chrono::duration<double, std::micro>(Clock::now() - t0).count());
  }
  return us;
}

/// A bare echo server on its own thread and io_context: reads a line, writes it back.
class EchoServer {
 public:
  EchoServer() : acceptor_(io_, {asio::ip::make_address("127.0.0.1"), 0}) {
    thread_ = std::thread([this] {
      tcp::socket s(io_);
      acceptor_.accept(s);
      s.set_option(tcp::no_delay(true));
      std::string buffer;
      boost::system::error_code ec;
      for (;;) {
        std::size_t n = asio::read_until(s, asio::dynamic_buffer(buffer), '\n', ec);
        if (ec) return;
        asio::write(s, asio::buffer(buffer.data(), n), ec);
        buffer.erase(0, n);
        if (ec) return;
      }
    });
  }
  ~EchoServer() { thread_.join(); }
  std::uint16_t port() const { return acceptor_.local_endpoint().port(); }

 private:
  asio::io_context io_;
  tcp::acceptor acceptor_;
  std::thread thread_;
};

}  // namespace

int main() {
  spdlog::set_level(spdlog::level::warn);
  auto text = std::string(coil::config::builtin_sim_json());
  auto json = nlohmann::json::parse(text, nullptr, true, true);
  json["coil"]["limits"]["slew_A_per_s"] = 0.0;
  json["simulation"]["coil_time_constant_s"] = 0.0;
  json["control"]["tick_s"] = 0.005;
  json["simulation"]["magnetometers"]["dut"]["rate_hz"] = 1000.0;
  json["simulation"]["magnetometers"].erase("reference");
  json["magnetometers"].erase(1);
  json["control"].erase("loop");  // it closes on the reference, removed above
  json["api"]["max_clients"] = 64;
  json["data_dir"] = "/tmp/coild-bench";
  auto config = coil::config::parse(json.dump(), "bench");
  coil::daemon::ApplicationOptions options;
  options.listen = "127.0.0.1:0";
  coil::daemon::Application app(std::move(config), options);
  std::thread server([&] { app.run(); });
  const std::uint16_t port = app.port();

  const std::string set_line =
      R"({"jsonrpc":"2.0","id":1,"method":"field.set","params":{"B_nT":[1000.0,-2000.0,3000.0]}})"
      "\n";
  constexpr int kRounds = 5000;
  LineClient api(port);
  time_round_trips(api, set_line, 500);  // warm up
  auto rpc = time_round_trips(api, set_line, kRounds);

  std::vector<double> bare;
  {
    EchoServer echo_server;
    LineClient echo(echo_server.port(), false);
    time_round_trips(echo, set_line, 500);
    bare = time_round_trips(echo, set_line, kRounds);
  }
  std::printf("field.set round trip: p50 %.1f us, p99 %.1f us\n", percentile(rpc, 0.5), percentile(rpc, 0.99));
  std::printf("bare TCP echo:        p50 %.1f us, p99 %.1f us  (field.set/echo p50 = %.2fx)\n",
              percentile(bare, 0.5), percentile(bare, 0.99), percentile(rpc, 0.5) / percentile(bare, 0.5));

  constexpr int kPipelined = 20000;
  constexpr int kWindow = 32;
  const std::string status_line = R"({"jsonrpc":"2.0","id":2,"method":"field.get"})" "\n";
  auto t0 = Clock::now();
  int sent = 0, received = 0;
  while (received < kPipelined) {
    while (sent < kPipelined && sent - received < kWindow) {
      api.send(status_line);
      ++sent;
    }
    api.read_line();
    ++received;
  }
  double secs = std::chrono::duration<double>(Clock::now() - t0).count();
  std::printf("pipelined field.get:  %.0f requests/s (window %d)\n", kPipelined / secs, kWindow);

  constexpr int kSubscribers = 50;
  constexpr auto kListen = std::chrono::seconds(3);
  std::vector<std::unique_ptr<LineClient>> subs;
  for (int i = 0; i < kSubscribers; ++i) {
    subs.push_back(std::make_unique<LineClient>(port));
    subs.back()->send(R"({"jsonrpc":"2.0","id":1,"method":"subscribe","params":{"topics":["readings"]}})" "\n");
  }
  std::vector<std::thread> readers;
  std::vector<std::uint64_t> counts(kSubscribers, 0), gaps(kSubscribers, 0);
  for (int i = 0; i < kSubscribers; ++i) {
    readers.emplace_back([&, i] {
      auto& c = *subs[i];
      std::uint64_t last = 0;
      auto end = Clock::now() + kListen;
      while (Clock::now() < end) {
        auto msg = nlohmann::json::parse(c.read_line());
        if (msg.value("method", "") != "readings") continue;
        std::uint64_t seq = msg["params"]["sequence"];
        if (last && seq != last + 1) gaps[i] += seq - last - 1;
        last = seq;
        ++counts[i];
      }
    });
  }
  for (auto& t : readers) t.join();
  std::uint64_t total = 0, lost = 0, min_count = counts[0];
  for (int i = 0; i < kSubscribers; ++i) {
    total += counts[i];
    lost += gaps[i];
    min_count = std::min(min_count, counts[i]);
  }
  std::printf("readings fan-out:     %d subscribers, %.0f readings/s each (min %.0f), %llu lost\n",
              kSubscribers, static_cast<double>(total) / kSubscribers / 3.0,
              static_cast<double>(min_count) / 3.0, static_cast<unsigned long long>(lost));

  constexpr int kSweepPoints = 200;
  // The end of the sweep arrives as a sweep.progress notification: no status polling.
  api.send(R"({"jsonrpc":"2.0","id":5,"method":"subscribe","params":{"topics":["sweep"]}})" "\n");
  api.read_line();
  auto sweep_start = Clock::now();
  api.send(R"({"jsonrpc":"2.0","id":3,"method":"sweep.start","params":{"shells_nT":[30000],)"
           R"("directions":{"kind":"fibonacci","count":200},"settle_s":0,"samples":1,"magnetometer":"dut"}})" "\n");
  for (;;) {
    auto msg = nlohmann::json::parse(api.read_line());
    if (msg.value("method", "") == "sweep.progress" && msg["params"]["state"] != "running") break;
  }
  double sweep_s = std::chrono::duration<double>(Clock::now() - sweep_start).count();
  std::printf("sweep overhead:       %.1f ms per point (%d points, settle 0, 1 sample, tick 5 ms)\n",
              1000.0 * sweep_s / kSweepPoints, kSweepPoints);
  // A profile of 10^6 points (100 Hz for 2.8 h, a slow circle well inside every limit), sent in
  // chunks of whole lines; profile.seal validates every point and segment and hashes the list.
  constexpr int kProfilePoints = 1'000'000;
  constexpr int kChunk = 1000;
  auto csv_line = [](int k) {
    const double t = k / 100.0, phase = t / 600.0;
    return fmt::format("{},{:.3f},{:.3f},-5000\n", t, 10000 + 2000 * std::cos(phase), 2000 * std::sin(phase));
  };
  for (int k = 0; k < kProfilePoints; k += kChunk) {
    std::string csv;
    for (int i = k; i < k + kChunk; ++i) csv += csv_line(i);
    nlohmann::json params{{"csv", csv}};
    if (k == 0) params["sealed"] = false;
    else params["profile_id"] = 1;
    nlohmann::json request{{"jsonrpc", "2.0"}, {"id", 6}, {"method", k == 0 ? "profile.load" : "profile.append"},
                           {"params", params}};
    api.send(request.dump() + "\n");
    api.read_line();
  }
  auto seal_start = Clock::now();
  api.send(R"({"jsonrpc":"2.0","id":7,"method":"profile.seal","params":{"profile_id":1}})" "\n");
  const auto sealed = nlohmann::json::parse(api.read_line());
  const double seal_s = std::chrono::duration<double>(Clock::now() - seal_start).count();
  std::printf("profile.seal:         %.0f ms for %d points (validation and SHA-256), %s\n", 1000.0 * seal_s,
              kProfilePoints, sealed.contains("result") ? "sealed" : sealed.dump().c_str());
  app.stop();
  server.join();
  return lost == 0 && sealed.contains("result") ? 0 : 1;
}
