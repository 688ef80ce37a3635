// The limit refusal's text: the value shows the digits by which it exceeds the limit.
#include <gtest/gtest.h>

#include <cmath>

#include "coil/daemon/limit_message.hpp"

namespace coil::daemon {
namespace {

TEST(LimitMessage, AHairAboveTheLimitShowsTheDigitsThatExceedIt) {
  // The case: 10.000000055 A read "|I_z| = 10 A exceeds the current limit 10 A".
  EXPECT_EQ(limit_message("|I_z|", 10.000000055, "the current limit", 10.0, "A"),
            "|I_z| = 10.000000055 A exceeds the current limit 10 A by 5.5e-08 A");
}

TEST(LimitMessage, AClearExcessKeepsSixDigitsAndTheLimitAsConfigured) {
  EXPECT_EQ(limit_message("|B_x|", 1e9, "the field limit", 200000.0, "nT"),
            "|B_x| = 1e+09 nT exceeds the field limit 200000 nT by 1e+09 nT");
  EXPECT_EQ(limit_message("R·I_y", 30.123456789, "the compliance", 30.0, "V"),
            "R·I_y = 30.1235 V exceeds the compliance 30 V by 0.12 V");
  EXPECT_EQ(limit_message("|I_x|", 12.5, "the current limit", 12.25, "A"),
            "|I_x| = 12.5 A exceeds the current limit 12.25 A by 0.25 A");
}

TEST(LimitMessage, TheNextDoubleAboveTheLimitIsStillAbove) {
  const double limit = 10.0;
  const double next = std::nextafter(limit, 20.0);
  std::string text = limit_message("|I_z|", next, "the current limit", limit, "A");
  EXPECT_EQ(text, "|I_z| = 10.000000000000002 A exceeds the current limit 10 A by 1.8e-15 A");
}

}  // namespace
}  // namespace coil::daemon
