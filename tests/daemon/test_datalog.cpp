// DataLog against a disk that fills up (an injected writer that stops taking bytes, as write(2)
// does on ENOSPC) and against a file a crash left with a torn last row: rows are written whole,
// every row lost is counted, and the status counts the rows in the file.
#include "coil/daemon/datalog.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cerrno>
#include <fstream>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <fmt/format.h>
#include <unistd.h>

#include "coil/drivers/clock.hpp"

namespace coil::daemon {
namespace {

namespace fs = std::filesystem;

std::string read_all(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

std::vector<std::string> lines_of(const std::string& text) {
  std::vector<std::string> lines;
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);) lines.push_back(line);
  return lines;
}

std::vector<std::string> data_rows(const std::string& text) {
  std::vector<std::string> rows;
  for (auto& line : lines_of(text)) {
    if (!line.starts_with("#") && !line.starts_with("utc_us")) rows.push_back(line);
  }
  return rows;
}

LogRow row(std::uint64_t sequence) {
  LogRow r;
  r.magnetometer = "dut";
  r.sample.sequence = sequence;
  r.sample.quality = drivers::SampleQuality::valid;
  r.sample.eu = {12345.678 + sequence, -2345.5, 40000.25};
  r.calibrated_nT = std::array<double, 3>{1.0, 2.0, 3.0};
  return r;
}

class DataLogTest : public ::testing::Test {
 protected:
  DataLogTest()
      : dir_(fs::temp_directory_path() / ("coild-datalog-" + std::to_string(::getpid()))) {
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  ~DataLogTest() override { fs::remove_all(dir_); }

  /// A disk with room for `room` more bytes once armed: beyond it, a write takes what fits (a
  /// short write) and the next one fails with ENOSPC.
  DataLog::Writer disk() {
    return [this](int fd, const char* data, std::size_t size) -> long {
      if (!armed_) return static_cast<long>(::write(fd, data, size));
      if (room_ == 0) {
        errno = ENOSPC;
        return -1;
      }
      const std::size_t n = std::min(size, room_);
      room_ -= n;
      return static_cast<long>(::write(fd, data, n));
    };
  }

  const fs::path dir_;
  drivers::ManualClock clock_;
  bool armed_ = false;
  std::size_t room_ = 0;
};

TEST_F(DataLogTest, AFullDiskDropsWholeRowsCountsThemAndStopSaysSo) {
  DataLog log(dir_, "# meta: test\n", clock_, disk());
  const auto path = log.start("full").value();
  room_ = 1000;  // a few rows of ~150 bytes, then the disk is full
  armed_ = true;
  for (std::uint64_t i = 0; i < 50; ++i) log.push(row(i));
  const LogStatus s = log.stop().value();
  EXPECT_EQ(s.rows + s.dropped, 50u);
  EXPECT_GT(s.rows, 0u);
  EXPECT_EQ(s.error, "No space left on device");

  const std::string text = read_all(path);
  ASSERT_EQ(text.back(), '\n');  // the short write's torn row was cut
  const auto rows = data_rows(text);
  EXPECT_EQ(rows.size(), s.rows);  // the status counted what is in the file
  std::size_t bytes = 0, longest = 0;
  for (const auto& r : rows) {
    EXPECT_EQ(std::count(r.begin(), r.end(), ','), 34) << r;  // 35 columns: whole rows only
    bytes += r.size() + 1;
    longest = std::max(longest, r.size() + 1);
  }
  // The disk took 1000 bytes: every whole row of them is kept, only the torn one is cut.
  EXPECT_LE(bytes, 1000u);
  EXPECT_GT(bytes, 1000u - longest);
  EXPECT_NE(text.find(fmt::format("# end: stopped ")), std::string::npos);
  EXPECT_NE(text.find(fmt::format("{} rows, {} dropped; last write error: No space left on device",
                                  s.rows, s.dropped)),
            std::string::npos)
      << text.substr(0, 400);
}

TEST_F(DataLogTest, ShortWritesThatProgressLoseNothing) {
  DataLog log(dir_, "", clock_, [](int fd, const char* data, std::size_t size) {
    return static_cast<long>(::write(fd, data, std::min<std::size_t>(size, 7)));
  });
  const auto path = log.start("short").value();
  for (std::uint64_t i = 0; i < 20; ++i) log.push(row(i));
  const LogStatus s = log.stop().value();
  EXPECT_EQ(s.rows, 20u);
  EXPECT_EQ(s.dropped, 0u);
  EXPECT_EQ(data_rows(read_all(path)).size(), 20u);
}

TEST_F(DataLogTest, StartRefusesWhenTheHeaderCannotBeWritten) {
  DataLog log(dir_, "# meta: test\n", clock_, disk());
  armed_ = true;  // no room at all
  auto refused = log.start("nothing");
  ASSERT_FALSE(refused.ok());
  EXPECT_EQ(refused.error().reason, Reason::invalid_state);
  EXPECT_NE(refused.error().message.find("No space left on device"), std::string::npos);
  EXPECT_FALSE(fs::exists(dir_ / "nothing.csv"));  // no half-written log is left behind
  EXPECT_FALSE(log.status().active);
}

TEST_F(DataLogTest, ATornLastRowOfACrashIsCutAtTheNextStart) {
  fs::path path;
  {
    DataLog log(dir_, "", clock_);
    path = log.start("crashed").value();
    for (std::uint64_t i = 0; i < 5; ++i) log.push(row(i));
    // No stop(): destroyed the way a killed coild leaves the file, "# end: open".
    while (log.status().rows < 5) std::this_thread::yield();
  }
  std::ofstream(path, std::ios::app) << "1766400000000000,12.5,dut,5,val";  // torn by the crash
  ASSERT_EQ(data_rows(read_all(path)).size(), 6u);

  DataLog next(dir_, "", clock_);
  const std::string text = read_all(path);
  EXPECT_EQ(text.back(), '\n');
  EXPECT_EQ(data_rows(text).size(), 5u);
  EXPECT_NE(text.find("# end: not closed (coild stopped without closing it); a torn last row of "
                      "31 bytes cut at the next start"),
            std::string::npos)
      << text.substr(0, 400);
  EXPECT_EQ(text.find("# end: open"), std::string::npos);
  const auto size = fs::file_size(path);
  DataLog again(dir_, "", clock_);  // a repaired file is left alone from then on
  EXPECT_EQ(fs::file_size(path), size);
}

}  // namespace
}  // namespace coil::daemon
