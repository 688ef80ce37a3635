// The coil-sim executable end to end: a config file in, the real drivers, mbpoll and the backdoor
// against what it serves, SIGTERM out. The binary is named by $COIL_SIM or, in builds that know
// the target, the COIL_SIM_BINARY definition; without either the test is skipped.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "../peers.hpp"

#include "coil/drivers/factory.hpp"

namespace coil::drivers::sim::test {
namespace {

using namespace std::chrono_literals;

std::optional<std::string> coil_sim_binary() {
  if (const char* env = std::getenv("COIL_SIM"); env && *env) return std::string(env);
#ifdef COIL_SIM_BINARY
  return std::string(COIL_SIM_BINARY);
#else
  return std::nullopt;
#endif
}

std::uint16_t free_port() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  ::bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr);
  socklen_t len = sizeof addr;
  ::getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len);
  ::close(fd);
  return ntohs(addr.sin_port);
}

/// coil-sim as a child with its stdout on a pipe; SIGKILLed on destruction if still running.
class CoilSimProcess {
 public:
  CoilSimProcess(const std::string& binary, const std::vector<std::string>& args) {
    int out[2];
    if (::pipe(out) != 0) throw std::runtime_error("pipe");
    pid_ = ::fork();
    if (pid_ == 0) {
      ::dup2(out[1], STDOUT_FILENO);
      ::close(out[0]);
      ::close(out[1]);
      std::vector<char*> argv{const_cast<char*>(binary.c_str())};
      for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
      argv.push_back(nullptr);
      ::execv(binary.c_str(), argv.data());
      ::_exit(127);
    }
    ::close(out[1]);
    out_ = out[0];
  }
  ~CoilSimProcess() {
    if (pid_ > 0) {
      ::kill(pid_, SIGKILL);
      ::waitpid(pid_, nullptr, 0);
    }
    ::close(out_);
  }

  /// The stdout lines up to "ready", or nullopt on EOF or timeout.
  std::optional<std::vector<std::string>> wait_ready(std::chrono::milliseconds timeout) {
    std::vector<std::string> lines;
    std::string line;
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < deadline) {
      pollfd p{out_, POLLIN, 0};
      if (::poll(&p, 1, 50) <= 0) continue;
      char c;
      if (::read(out_, &c, 1) != 1) return std::nullopt;
      if (c != '\n') {
        line += c;
        continue;
      }
      if (line == "ready") return lines;
      lines.push_back(line);
      line.clear();
    }
    return std::nullopt;
  }

  /// SIGTERM, then the exit status (−1 if it did not exit within `timeout`).
  int terminate(std::chrono::milliseconds timeout) {
    ::kill(pid_, SIGTERM);
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < deadline) {
      int status = 0;
      if (::waitpid(pid_, &status, WNOHANG) == pid_) {
        pid_ = -1;
        return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
      }
      std::this_thread::sleep_for(10ms);
    }
    return -1;
  }

 private:
  pid_t pid_ = -1;
  int out_ = -1;
};

std::string config_json(std::uint16_t modbus, std::uint16_t scpi, std::uint16_t stream) {
  return R"({
  "api": { "listen": "127.0.0.1:7700" },
  "coil": {
    "scale_nT_per_A": [10000.0, 10000.0, 10000.0],
    "axes": { "convention": "merayo2000", "gamma1": 25.0, "xi1": -12.0, "xi2": 18.0, "unit": "arcsec" },
    "background_nT": [18000.0, 1500.0, 44000.0],
    "limits": { "current_A": 10.0, "field_nT": 100000.0, "slew_A_per_s": 2.0 }
  },
  "current_sources": [
    { "name": "mb-xy", "driver": "modbus-tcp", "host": "127.0.0.1", "port": )" +
         std::to_string(modbus) + R"(, "unit": 3,
      "response_timeout_s": 0.2,
      "channels": [
        { "axis": "x",
          "setpoint": { "table": "holding", "address": 100, "type": "float32", "word_order": "big" },
          "measured": { "table": "input", "address": 200, "type": "float32", "word_order": "big" },
          "output": { "table": "coil", "address": 0 } },
        { "axis": "y",
          "setpoint": { "table": "holding", "address": 102, "type": "int16", "scale": 0.001 },
          "status": { "table": "input", "address": 300, "type": "uint16" } }
      ] },
    { "name": "bop-z", "axis": "z", "driver": "scpi-tcp", "host": "127.0.0.1", "port": )" +
         std::to_string(scpi) + R"(,
      "reply_timeout_s": 0.3, "commands": { "on_connect": "FUNC:MODE CURR;:VOLT 20" } }
  ],
  "magnetometers": [
    { "name": "dut", "driver": "stream-tcp", "role": "dut", "host": "127.0.0.1", "port": )" +
         std::to_string(stream) + R"(,
      "separator": ",", "columns": { "x": 0, "y": 1, "z": 2, "temperature": 3 }, "range_nT": 100000.0 }
  ],
  "simulation": {
    "seed": 5,
    "background_nT": [18012.0, 1496.5, 44003.0],
    "sources": { "range_A": 10.5, "resolution_A": 1e-5 },
    "magnetometers": {
      "dut": { "model": "lower", "p": [1.00123, 0.99874, 1.00052],
               "gamma1": -300.0, "xi1": 100.0, "xi2": 85.0, "unit": "arcsec",
               "offsets_nT": [-14.9, 1.3, -31.1], "rotation_arcsec": [120.0, -60.0, 200.0],
               "rate_hz": 100.0, "range_nT": 100000.0 }
    }
  }
})";
}

TEST(CoilSimBinary, ServesAConfigToTheRealDriversAndStopsOnSigterm) {
  const auto binary = coil_sim_binary();
  if (!binary) GTEST_SKIP() << "coil-sim not built here (set COIL_SIM=path to run this test)";
  const std::uint16_t modbus = free_port(), scpi = free_port(), stream = free_port(),
                      door = free_port();
  const auto dir = std::filesystem::temp_directory_path() /
                   ("coil-sim-test-" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  const auto config = dir / "facility.json";
  std::ofstream(config) << config_json(modbus, scpi, stream);

  CoilSimProcess sim(*binary, {"--config", config.string(), "--backdoor",
                               "127.0.0.1:" + std::to_string(door)});
  const auto served = sim.wait_ready(5s);
  std::filesystem::remove_all(dir);
  ASSERT_TRUE(served) << "coil-sim did not become ready";
  ASSERT_EQ(served->size(), 4u);  // three devices and the backdoor

  ModbusSettings mb;
  mb.link = TcpEndpoint{"127.0.0.1", modbus};
  mb.unit = 3;
  mb.response_timeout_s = 0.2;
  mb.reconnect_min_s = 0.05;
  ModbusChannel x;
  x.setpoint = RegisterSpec{RegisterTable::holding, 100, RegisterType::float32, WordOrder::big};
  x.measured = RegisterSpec{RegisterTable::input, 200, RegisterType::float32, WordOrder::big};
  ModbusChannel y;
  y.setpoint = RegisterSpec{RegisterTable::holding, 102, RegisterType::int16, WordOrder::big, 0.001};
  y.status = RegisterSpec{RegisterTable::input, 300, RegisterType::uint16};
  mb.channels = {x, y};
  auto source =
      make_current_source({"mb-xy", CurrentSourceDriver::modbus_tcp, {0, 1}, mb}, nullptr);
  ASSERT_TRUE(source->connect());
  ASSERT_TRUE(source->set_current(0, 1.25));
  ASSERT_TRUE(source->set_current(1, -0.375));
  EXPECT_NEAR(*source->read_channel(0).value().measured_A, 1.25, 1e-4);

  const std::string state = drivers::test::exchange_line(door, R"({"get":"state"})");
  EXPECT_NE(state.find(R"("setpoint_A":1.25)"), std::string::npos) << state;
  EXPECT_NE(state.find(R"("setpoint_A":-0.375)"), std::string::npos) << state;

  EXPECT_EQ(drivers::test::exchange_line(door, R"({"source":"mb-xy","fault":{"modbus_exception":2}})"), R"({"ok":true})");
  auto refused = source->read_channel(1);
  ASSERT_FALSE(refused);
  EXPECT_EQ(refused.error().code, Errc::device_exception);
  EXPECT_EQ(drivers::test::exchange_line(door, R"({"clear":true})"), R"({"ok":true})");
  EXPECT_TRUE(source->read_channel(1));

  FILE* p = ::popen(("mbpoll -m tcp -a 3 -r 103 -c 1 -t 4 -1 -o 1 -p " + std::to_string(modbus) +
                     " 127.0.0.1 2>&1").c_str(), "r");
  std::string mbpoll;
  char buf[256];
  while (p && std::fgets(buf, sizeof buf, p)) mbpoll += buf;
  if (p) ::pclose(p);
  EXPECT_NE(mbpoll.find("[103]: \t65161 (-375)"), std::string::npos) << mbpoll;  // −375 mA

  ScpiSettings bop;
  bop.link = TcpEndpoint{"127.0.0.1", scpi};
  bop.commands.on_connect = "FUNC:MODE CURR;:VOLT 20";
  bop.reply_timeout_s = 0.3;
  auto z = make_current_source({"bop-z", CurrentSourceDriver::scpi_tcp, {2}, bop}, nullptr);
  ASSERT_TRUE(z->connect());
  ASSERT_TRUE(z->set_current(0, 0.5));
  EXPECT_NEAR(z->read_channel(0).value().setpoint_A, 0.5, 1e-9);

  LineMagnetometerSettings line;
  line.link = TcpEndpoint{"127.0.0.1", stream};
  line.columns.temperature = 3;
  line.range_nT = 100000.0;
  auto dut = make_magnetometer({"dut", MagnetometerDriver::stream_tcp, line}, nullptr);
  ASSERT_TRUE(dut->connect());
  auto sample = dut->read_sample(500ms);
  ASSERT_TRUE(sample) << sample.error().message;
  EXPECT_EQ(sample.value().quality, SampleQuality::valid);
  EXPECT_GT(std::abs(sample.value().eu[2]), 40000.0);  // the Earth's field is there

  EXPECT_EQ(sim.terminate(3s), 0);
}

}  // namespace
}  // namespace coil::drivers::sim::test
