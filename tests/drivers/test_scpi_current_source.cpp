// ScpiCurrentSource against a fake Kepco-BOP-like instrument on TCP, on an openpty pty and on a
// socat pty pair.
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <deque>
#include <mutex>
#include <thread>

#include <fcntl.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include "coil/drivers/scpi_current_source.hpp"
#include "peers.hpp"

namespace coil::drivers {
namespace {

using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;

/// The instrument: ±5 A, an error queue, optional silence on one query.
struct FakeBop {
  std::mutex m;
  double setpoint = 0.0;
  bool output = false;
  std::deque<std::string> errors;
  std::atomic<bool> mute_curr_query{false};

  std::optional<std::string> handle(const std::string& line) {
    std::lock_guard lock(m);
    char buf[64];
    if (line == "*IDN?") return "KEPCO,BOP 20-5M,E1234,1.0";
    if (line == "FUNC:MODE CURR") return std::nullopt;
    if (line.rfind("CURR ", 0) == 0) {
      const double v = std::stod(line.substr(5));
      if (std::fabs(v) > 5.0) {
        errors.push_back("-222,\"Data out of range\"");
      } else {
        setpoint = v;
      }
      return std::nullopt;
    }
    if (line == "CURR?") {
      if (mute_curr_query) return std::nullopt;
      std::snprintf(buf, sizeof buf, "%.4E", setpoint);
      return std::string(buf);
    }
    if (line == "MEAS:CURR?") {
      std::snprintf(buf, sizeof buf, "+%.3E", std::fabs(setpoint) * 0.999);
      return std::string(buf);
    }
    if (line == "OUTP ON") output = true;
    if (line == "OUTP OFF") output = false;
    if (line == "OUTP ON" || line == "OUTP OFF") return std::nullopt;
    if (line == "OUTP?") return output ? "ON" : "0";
    if (line == "SYST:ERR?") {
      if (errors.empty()) return "0,\"No error\"";
      std::string e = errors.front();
      errors.pop_front();
      return e;
    }
    errors.push_back("-100,\"Command error\"");
    return std::nullopt;
  }
};

// A generous reply timeout by default, so a loaded machine (a clean-room build beside the tests)
// does not turn a slow pty into a failure; the timeout test sets its own short one.
ScpiSettings scpi_settings(Link link, double reply_timeout_s = 1.0) {
  ScpiSettings s;
  s.link = std::move(link);
  s.reply_timeout_s = reply_timeout_s;
  s.reconnect_min_s = 0.2;
  s.reconnect_max_s = 1.0;
  return s;
}

void exercise(ScpiCurrentSource& source, test::LineServer& server, FakeBop& bop) {
  auto c = source.connect();
  ASSERT_TRUE(c) << c.error().message;
  EXPECT_EQ(source.identity(), "KEPCO,BOP 20-5M,E1234,1.0");
  auto w = source.set_current(0, 2.71);
  ASSERT_TRUE(w) << w.error().message;
  {
    std::lock_guard lock(bop.m);
    EXPECT_DOUBLE_EQ(bop.setpoint, 2.71);
  }
  ASSERT_TRUE(source.set_output(0, true));
  auto st = source.read_channel(0);
  ASSERT_TRUE(st) << st.error().message;
  EXPECT_DOUBLE_EQ(st.value().setpoint_A, 2.71);  // "2.7100E+00"
  EXPECT_NEAR(*st.value().measured_A, 2.71 * 0.999, 1e-3);
  EXPECT_TRUE(*st.value().output_on);
  ASSERT_TRUE(source.set_output(0, false));
  EXPECT_FALSE(*source.read_channel(0).value().output_on);
  const std::vector<std::string> head{"*IDN?", "FUNC:MODE CURR", "SYST:ERR?", "CURR 2.71",
                                      "SYST:ERR?", "OUTP ON", "SYST:ERR?"};
  const auto got = server.received();
  ASSERT_GE(got.size(), head.size());
  EXPECT_EQ(std::vector<std::string>(got.begin(), got.begin() + 7), head);
}

TEST(ScpiCurrentSource, TcpSessionCommandsAndReplies) {
  FakeBop bop;
  test::LineServer server([&](const std::string& l) { return bop.handle(l); });
  ScpiCurrentSource source("bop_tcp", scpi_settings(TcpEndpoint{"127.0.0.1", server.port()}));
  exercise(source, server, bop);
}

TEST(ScpiCurrentSource, SerialOverOpenpty) {
  FakeBop bop;
  test::PtyPair pty;
  test::LineServer server(pty.master_fd(), [&](const std::string& l) { return bop.handle(l); });
  ScpiCurrentSource source("bop_pty", scpi_settings(SerialLine{pty.slave_path(), 9600, 'N', 8, 1}));
  exercise(source, server, bop);
}

TEST(ScpiCurrentSource, SerialOverSocatPtyPair) {
  FakeBop bop;
  test::SocatPtyPair pty;
  const int fd = ::open(pty.a().c_str(), O_RDWR | O_NOCTTY | O_CLOEXEC);
  ASSERT_GE(fd, 0);
  {
    test::LineServer server(fd, [&](const std::string& l) { return bop.handle(l); });
    ScpiCurrentSource source("bop_socat", scpi_settings(SerialLine{pty.b(), 115200, 'N', 8, 1}));
    exercise(source, server, bop);
  }
  ::close(fd);
}

TEST(ScpiCurrentSource, ErrorQueueBecomesDeviceException) {
  FakeBop bop;
  test::LineServer server([&](const std::string& l) { return bop.handle(l); });
  ScpiCurrentSource source("bop_err", scpi_settings(TcpEndpoint{"127.0.0.1", server.port()}));
  ASSERT_TRUE(source.connect());
  auto r = source.set_current(0, 99.0);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::device_exception);
  EXPECT_NE(r.error().message.find("bop_err"), std::string::npos) << r.error().message;
  EXPECT_NE(r.error().message.find("-222,\"Data out of range\""), std::string::npos)
      << r.error().message;
  EXPECT_NE(r.error().message.find("CURR 99"), std::string::npos) << r.error().message;
  EXPECT_TRUE(source.set_current(0, 1.0)) << "the queue was drained";
}

TEST(ScpiCurrentSource, ReplyTimeoutThenBackOffReconnectWithoutResend) {
  FakeBop bop;
  test::LineServer server([&](const std::string& l) { return bop.handle(l); });
  ScpiCurrentSource source("bop_to", scpi_settings(TcpEndpoint{"127.0.0.1", server.port()}, 0.15));
  ASSERT_TRUE(source.connect());
  ASSERT_TRUE(source.set_current(0, 1.5));
  bop.mute_curr_query = true;
  auto t0 = Clock::now();
  auto r = source.read_channel(0);
  const double took = std::chrono::duration<double>(Clock::now() - t0).count();
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::timeout);
  EXPECT_GT(took, 0.14);
  EXPECT_LT(took, 0.3);
  EXPECT_EQ(source.read_channel(0).error().code, Errc::not_connected);

  bop.mute_curr_query = false;
  {
    std::lock_guard lock(bop.m);
    bop.setpoint = 0.5;  // changed at the front panel while we were away
  }
  std::this_thread::sleep_for(250ms);
  const auto before = server.received().size();
  auto st = source.read_channel(0);
  ASSERT_TRUE(st) << st.error().message;
  EXPECT_DOUBLE_EQ(st.value().setpoint_A, 0.5);
  EXPECT_EQ(source.stats().reconnects, 1u);
  const auto after = server.received();
  for (std::size_t i = before; i < after.size(); ++i) {
    EXPECT_NE(after[i].rfind("CURR ", 0), 0u) << "set-point re-sent: " << after[i];
  }
  EXPECT_EQ(after[before], "*IDN?");
}

TEST(ScpiParsing, NumbersAndStates) {
  EXPECT_DOUBLE_EQ(parse_scpi_number("2.71E1").value(), 27.1);
  EXPECT_DOUBLE_EQ(parse_scpi_number("+1.000E+00").value(), 1.0);
  EXPECT_DOUBLE_EQ(parse_scpi_number(" -0.5 ").value(), -0.5);
  for (const char* bad : {"", "abc", "1.0abc", "1,2", "nan", "inf", "--1", "1.0 2.0"}) {
    EXPECT_FALSE(parse_scpi_number(bad)) << bad;
  }
  EXPECT_TRUE(parse_scpi_bool("1").value());
  EXPECT_TRUE(parse_scpi_bool("ON").value());
  EXPECT_TRUE(parse_scpi_bool(" on ").value());
  EXPECT_FALSE(parse_scpi_bool("0").value());
  EXPECT_FALSE(parse_scpi_bool("OFF").value());
  EXPECT_FALSE(parse_scpi_bool("2"));
  EXPECT_EQ(format_scpi_current("CURR {A}", 0.1), "CURR 0.1");
  EXPECT_EQ(format_scpi_current("CURR {A};CURR {A}", -1.23456789012), "CURR -1.23456789;CURR -1.23456789");
}

}  // namespace
}  // namespace coil::drivers
