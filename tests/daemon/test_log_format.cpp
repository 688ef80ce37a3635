// coild's log formatter: whatever a message carries, each entry is one line of plain text.
#include "coil/daemon/log_format.hpp"

#include <gtest/gtest.h>

#include <sstream>
#include <string>

#include <spdlog/sinks/ostream_sink.h>

namespace coil::daemon {
namespace {

TEST(LogFormat, AClientsStringCannotForgeALineOrDriveTheTerminal) {
  std::ostringstream out;
  spdlog::logger logger("coild", std::make_shared<spdlog::sinks::ostream_sink_st>(out));
  use_escaped_messages(logger);
  const std::string owner = "mallory\n[2026-12-22 12:00:00.000] [coild] [warning] audit: forged";
  logger.info("control taken by {}", owner);
  logger.warn("identity {}", std::string("BOP\x1b[2J\r\t\x7f\xc2\x9b"
                                         "31m J\xc3\xbcrgen"));
  const std::string text = out.str();
  std::istringstream lines(text);
  std::string first, second, third;
  std::getline(lines, first);
  std::getline(lines, second);
  EXPECT_FALSE(std::getline(lines, third));  // two entries, two lines
  EXPECT_TRUE(first.starts_with("[")) << first;
  EXPECT_TRUE(
      first.ends_with("] [coild] [info] control taken by mallory\\n[2026-12-22 "
                      "12:00:00.000] [coild] [warning] audit: forged"))
      << first;
  EXPECT_TRUE(second.ends_with("[warning] identity BOP\\x1B[2J\\r\\t\\x7F\\u009B31m J\xc3\xbcrgen"))
      << second;
}

}  // namespace
}  // namespace coil::daemon
