// EventLog: ids in order across a restart, acknowledgements that record who and survive it,
// since/limit paging and a torn last line of the file skipped.
#include "coil/daemon/events.hpp"

#include <gtest/gtest.h>

#include <fstream>
#include <string>
#include <vector>

#include <unistd.h>

#include "coil/drivers/clock.hpp"

namespace coil::daemon {
namespace {

namespace fs = std::filesystem;

class EventLogTest : public ::testing::Test {
 protected:
  EventLogTest()
      : dir_(fs::temp_directory_path() / ("coild-events-" + std::to_string(::getpid()))) {
    fs::remove_all(dir_);
  }
  ~EventLogTest() override { fs::remove_all(dir_); }

  const fs::path dir_;
  drivers::ManualClock clock_;
};

TEST_F(EventLogTest, EventsAndAcknowledgementsSurviveARestart) {
  std::vector<std::uint64_t> heard;
  {
    EventLog log(dir_ / "events.jsonl", clock_);
    log.on_event([&](const Event& e) { heard.push_back(e.id); });
    EXPECT_EQ(log.post(Severity::info, "controller", "state", "state: ramping"), 1u);
    EXPECT_EQ(log.post(Severity::major, "datalog", "write_failed", "No space left on device"), 2u);
    EXPECT_EQ(log.post(Severity::minor, "control", std::nullopt, "control taken by force"), 3u);
    const Event acked = log.ack(2, "alice@lab (session 3, 127.0.0.1:4711)").value();
    EXPECT_EQ(acked.acknowledged_by, "alice@lab (session 3, 127.0.0.1:4711)");
    EXPECT_EQ(log.ack(2, "bob").value().acknowledged_by, "alice@lab (session 3, 127.0.0.1:4711)");
    EXPECT_EQ(log.ack(99, "bob").error().path, "/params/id");
  }
  EXPECT_EQ(heard, (std::vector<std::uint64_t>{1, 2, 3, 2}));  // each post, and the first ack
  std::ofstream(dir_ / "events.jsonl", std::ios::app) << R"({"id":4,"time":"2026-12)";  // torn

  EventLog again(dir_ / "events.jsonl", clock_);
  const auto all = again.list(std::nullopt, 100);
  ASSERT_EQ(all.size(), 3u);
  EXPECT_EQ(all[1].source, "datalog");
  EXPECT_EQ(all[1].code, "write_failed");
  EXPECT_EQ(all[1].severity, Severity::major);
  EXPECT_EQ(all[1].acknowledged_by, "alice@lab (session 3, 127.0.0.1:4711)");
  EXPECT_FALSE(all[2].code);
  EXPECT_EQ(again.totals(), (std::array<std::uint64_t, 3>{1, 1, 1}));
  EXPECT_EQ(again.post(Severity::info, "controller", "state", "state: holding"), 4u);  // ids go on
  const auto after = again.list(2, 1);
  ASSERT_EQ(after.size(), 1u);
  EXPECT_EQ(after[0].id, 3u);
}

}  // namespace
}  // namespace coil::daemon
