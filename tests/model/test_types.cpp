// Tests of the angle units.
#include <gtest/gtest.h>

#include <numbers>

#include "coil/model/types.hpp"

namespace coil::model {
namespace {

TEST(AngleUnitTest, ConvertsToAndFromRad) {
  EXPECT_DOUBLE_EQ(to_rad(180.0, AngleUnit::deg), std::numbers::pi);
  EXPECT_DOUBLE_EQ(to_rad(648000.0, AngleUnit::arcsec), std::numbers::pi);
  EXPECT_DOUBLE_EQ(to_rad(0.25, AngleUnit::rad), 0.25);
  EXPECT_DOUBLE_EQ(from_rad(std::numbers::pi / 2, AngleUnit::deg), 90.0);
  EXPECT_DOUBLE_EQ(from_rad(1.0, AngleUnit::arcsec), 206264.80624709636);
  EXPECT_DOUBLE_EQ(from_rad(to_rad(299.3, AngleUnit::arcsec), AngleUnit::arcsec), 299.3);
}

TEST(AngleUnitTest, ParsesItsOwnNamesOnly) {
  for (AngleUnit u : {AngleUnit::rad, AngleUnit::deg, AngleUnit::arcsec}) {
    EXPECT_EQ(parse_angle_unit(to_string(u)), u);
  }
  EXPECT_EQ(parse_angle_unit("degrees"), std::nullopt);
  EXPECT_EQ(parse_angle_unit(""), std::nullopt);
  EXPECT_EQ(parse_angle_unit("DEG"), std::nullopt);
}

}  // namespace
}  // namespace coil::model
