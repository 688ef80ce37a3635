// LineMagnetometer: the line parser, and the driver streaming over TCP and a pty and in SCPI
// query mode, with garbage, partial lines, wrong column counts, NaN text and overload.
#include <chrono>
#include <cmath>
#include <thread>

#include <unistd.h>

#include <gtest/gtest.h>

#include "coil/drivers/line_magnetometer.hpp"
#include "peers.hpp"

namespace coil::drivers {
namespace {

using namespace std::chrono_literals;

LineMagnetometerSettings magnetometer_settings(Link link) {
  LineMagnetometerSettings s;
  s.link = std::move(link);
  s.reconnect_min_s = 0.2;
  s.reconnect_max_s = 1.0;
  return s;
}

TEST(MagnetometerLineParser, ValidLinesWithScaleAndTemperature) {
  auto s = magnetometer_settings(TcpEndpoint{});
  s.columns.xyz = {2, 0, 1};
  s.columns.scale = {10.0, 1.0, -1.0};
  s.columns.temperature = 3;
  s.columns.temperature_scale = 0.1;
  const auto p = parse_magnetometer_line("1.5, -2e3 ,+3,215", s);
  ASSERT_EQ(p.quality, SampleQuality::valid) << p.problem;
  EXPECT_EQ(p.eu[0], 30.0);
  EXPECT_EQ(p.eu[1], 1.5);
  EXPECT_EQ(p.eu[2], 2000.0);
  EXPECT_DOUBLE_EQ(*p.temperature_C, 21.5);
}

TEST(MagnetometerLineParser, ScalarLinesGiveTheTotalFieldAndHonourTheQuality) {
  // A GSM-19-like Overhauser line: time, |B| in pT, signal quality 0..99.
  auto s = magnetometer_settings(TcpEndpoint{});
  s.separator = " ";
  s.columns.total = 1;
  s.columns.quality = 2;
  s.columns.min_quality = 50;
  s.columns.scale = {1e-3, 1.0, 1.0};
  s.columns.column_count = 3;
  auto p = parse_magnetometer_line("120000.0 48213456.7 99", s);
  ASSERT_EQ(p.quality, SampleQuality::valid) << p.problem;
  EXPECT_EQ(p.eu, (std::array<double, 3>{48213.4567, 0.0, 0.0}));
  p = parse_magnetometer_line("120000.1 48213456.7 12", s);
  EXPECT_EQ(p.quality, SampleQuality::invalid);
  EXPECT_NE(p.problem.find("quality 12 is below min_quality"), std::string::npos) << p.problem;
  EXPECT_TRUE(std::isnan(p.eu[0]));
  p = parse_magnetometer_line("120000.2 4821x 99", s);
  EXPECT_EQ(p.quality, SampleQuality::invalid);
  EXPECT_EQ(parse_magnetometer_line("120000.2 48213456.7", s).quality, SampleQuality::invalid);
}

TEST(MagnetometerLineParser, BlankSeparatorSplitsOnRuns) {
  auto s = magnetometer_settings(TcpEndpoint{});
  s.separator = " ";
  const auto p = parse_magnetometer_line("  12.5 \t -3.25   1e2 ", s);
  ASSERT_EQ(p.quality, SampleQuality::valid) << p.problem;
  EXPECT_EQ(p.eu, (std::array<double, 3>{12.5, -3.25, 100.0}));
}

TEST(MagnetometerLineParser, MalformedLinesAreInvalidNeverNumbers) {
  const auto s = magnetometer_settings(TcpEndpoint{});
  for (const char* bad : {"", "garbage", "1.0,2.0", "1.0,2.0,3.0,4.0", "1.0,2.0,3.0\x01",
                          "1.0,,3.0", "NaN,1,2", "1,nan,2", "1,2,inf", "1,2,3x", "0x10,1,2",
                          "1,2,3.0.0", "1.0,2.0,3.01.0,2.0,3.0", "\xff\xfe,1,2", "1 2 3"}) {
    const auto p = parse_magnetometer_line(bad, s);
    EXPECT_EQ(p.quality, SampleQuality::invalid) << '"' << bad << '"';
    EXPECT_TRUE(std::isnan(p.eu[0]) && std::isnan(p.eu[1]) && std::isnan(p.eu[2])) << bad;
    EXPECT_FALSE(p.problem.empty());
  }
}

TEST(MagnetometerLineParser, ExplicitColumnCountAndRange) {
  auto s = magnetometer_settings(TcpEndpoint{});
  s.columns.column_count = 5;
  s.range_nT = 100000.0;
  EXPECT_EQ(parse_magnetometer_line("1,2,3", s).quality, SampleQuality::invalid);
  EXPECT_EQ(parse_magnetometer_line("1,2,3,x,OK", s).quality, SampleQuality::valid);
  const auto over = parse_magnetometer_line("1,-100001,3,0,0", s);
  EXPECT_EQ(over.quality, SampleQuality::overload);
  EXPECT_EQ(over.eu[1], -100001.0);  // an overload keeps the (saturated) numbers
}

TEST(MagnetometerLineParser, AColumnBeyondTheCountIsInvalidNotARead) {
  // fuzz_line_magnetometer found this reading past the fields: the constructor refuses such
  // settings, but the parser is public and must stay within the line for any settings.
  auto s = magnetometer_settings(TcpEndpoint{});
  s.columns.column_count = 2;
  s.columns.xyz = {0, 1, 4};
  const auto p = parse_magnetometer_line("1,2", s);
  EXPECT_EQ(p.quality, SampleQuality::invalid);
  EXPECT_EQ(p.problem, "column 4 is beyond the line's fields");
  s.columns.xyz = {0, 1, 0};
  s.columns.temperature = 3;
  EXPECT_EQ(parse_magnetometer_line("1,2", s).problem, "column 3 is beyond the line's fields");
}

TEST(LineMagnetometer, TcpStreamCountsMalformedLines) {
  test::LineServer server([](const std::string&) { return std::nullopt; });
  LineMagnetometer mag("mag_tcp", magnetometer_settings(TcpEndpoint{"127.0.0.1", server.port()}));
  ASSERT_TRUE(mag.connect());
  EXPECT_EQ(mag.identity(), "tcp 127.0.0.1:" + std::to_string(server.port()));
  for (int i = 0; i < 100 && !server.has_peer(); ++i) std::this_thread::sleep_for(5ms);
  server.send("10.5,-20.25,30\r\nthis is garbage\n1.0,2.0\n4,5,6,7\nNaN,1,2\n7,8,9\n");
  const SampleQuality want[] = {SampleQuality::valid, SampleQuality::invalid,
                                SampleQuality::invalid, SampleQuality::invalid,
                                SampleQuality::invalid, SampleQuality::valid};
  std::chrono::steady_clock::time_point last{};
  for (std::size_t i = 0; i < std::size(want); ++i) {
    auto s = mag.read_sample(500ms);
    ASSERT_TRUE(s) << s.error().message;
    EXPECT_EQ(s.value().quality, want[i]) << "line " << i;
    EXPECT_EQ(s.value().sequence, i + 1);
    EXPECT_GE(s.value().monotonic, last);
    last = s.value().monotonic;
    if (want[i] == SampleQuality::invalid) {
      EXPECT_TRUE(std::isnan(s.value().eu[0]));
    }
    if (i == 0) {
      EXPECT_EQ(s.value().eu, (std::array<double, 3>{10.5, -20.25, 30.0}));
    }
  }
  EXPECT_EQ(mag.stats().errors, 4u);
  EXPECT_EQ(mag.stats().ok, 3u);  // the connect and two lines
  EXPECT_NE(mag.stats().last_error.find("malformed"), std::string::npos);

  const auto t0 = std::chrono::steady_clock::now();
  auto none = mag.read_sample(100ms);
  ASSERT_FALSE(none);
  EXPECT_EQ(none.error().code, Errc::timeout);
  EXPECT_LT(std::chrono::steady_clock::now() - t0, 250ms);
}

TEST(LineMagnetometer, PartialLineThenPeerGone) {
  test::LineServer server([](const std::string&) { return std::nullopt; });
  auto s = magnetometer_settings(TcpEndpoint{"127.0.0.1", server.port()});
  s.range_nT = 50.0;
  LineMagnetometer mag("mag_part", s);
  ASSERT_TRUE(mag.connect());
  for (int i = 0; i < 100 && !server.has_peer(); ++i) std::this_thread::sleep_for(5ms);
  server.send("1,2,");
  auto partial = mag.read_sample(100ms);
  ASSERT_FALSE(partial);
  EXPECT_EQ(partial.error().code, Errc::timeout);
  server.send("3\n60,0,0\n");  // the partial line completes; the next one is over range
  auto s1 = mag.read_sample(200ms);
  ASSERT_TRUE(s1);
  EXPECT_EQ(s1.value().quality, SampleQuality::valid);
  EXPECT_EQ(s1.value().eu[2], 3.0);
  EXPECT_EQ(mag.read_sample(200ms).value().quality, SampleQuality::overload);
}

TEST(LineMagnetometer, SerialStreamOverPtyDropsTheFirstPartialLine) {
  test::PtyPair pty;
  auto s = magnetometer_settings(SerialLine{pty.slave_path(), 115200, 'N', 8, 1});
  s.separator = " ";
  s.columns.temperature = 3;
  LineMagnetometer mag("mag_pty", s);
  ASSERT_TRUE(mag.connect());
  const std::string bytes = "5 6 7 20.5\n1 2 3 21.0\n1 2\n";  // "5 6 7 20.5" may be a tail
  ASSERT_EQ(::write(pty.master_fd(), bytes.data(), bytes.size()), static_cast<ssize_t>(bytes.size()));
  auto a = mag.read_sample(300ms);
  ASSERT_TRUE(a) << a.error().message;
  EXPECT_EQ(a.value().quality, SampleQuality::valid);
  EXPECT_EQ(a.value().eu, (std::array<double, 3>{1.0, 2.0, 3.0}));
  EXPECT_EQ(*a.value().temperature_C, 21.0);
  EXPECT_EQ(mag.read_sample(300ms).value().quality, SampleQuality::invalid);

  pty.close_master();
  auto gone = mag.read_sample(300ms);
  ASSERT_FALSE(gone);
  EXPECT_EQ(gone.error().code, Errc::io_error) << gone.error().message;
  EXPECT_EQ(mag.read_sample(100ms).error().code, Errc::not_connected);
}

TEST(LineMagnetometer, ScpiQueryModeOverTcp) {
  int n = 0;
  test::LineServer server([&](const std::string& l) -> std::optional<std::string> {
    if (l == "*IDN?") return "ACME,MAG3,42,2.0";
    if (l == "FETC?") return ++n == 2 ? "OVL,OVL,OVL" : "100.0,200.0,300.0";
    return std::nullopt;
  });
  auto s = magnetometer_settings(TcpEndpoint{"127.0.0.1", server.port()});
  s.query = "FETC?";
  LineMagnetometer mag("mag_scpi", s);
  ASSERT_TRUE(mag.connect());
  EXPECT_EQ(mag.identity(), "ACME,MAG3,42,2.0");
  auto a = mag.read_sample(200ms);
  ASSERT_TRUE(a);
  EXPECT_EQ(a.value().quality, SampleQuality::valid);
  EXPECT_EQ(a.value().eu[1], 200.0);
  EXPECT_EQ(mag.read_sample(200ms).value().quality, SampleQuality::invalid);
  EXPECT_EQ(mag.read_sample(200ms).value().quality, SampleQuality::valid);
  const auto got = server.received();
  EXPECT_EQ(got, (std::vector<std::string>{"*IDN?", "FETC?", "FETC?", "FETC?"}));
}

}  // namespace
}  // namespace coil::drivers
