// Limits and ramps alone: pure values, each number computed here by hand.
#include <cmath>
#include <string>

#include <gtest/gtest.h>

#include "coil/daemon/limits.hpp"
#include "coil/model/triad.hpp"

namespace coil::daemon {
namespace {

// 10 A, 20 A/s, 50 V into 0.5 H and 2 Ω on every axis; |B| ≤ 200 µT.
Limits lab() {
  const AxisLimits axis{10.0, 20.0, 50.0, 0.5, 2.0};
  return Limits({axis, axis, axis}, Vec3::Constant(200000));
}

TEST(TowardZero, EndsNearerZeroOnTheSameSideOrAtZero) {
  EXPECT_TRUE(toward_zero(10.4, 10.0));
  EXPECT_TRUE(toward_zero(-12.0, -0.5));
  EXPECT_TRUE(toward_zero(-12.0, 0.0));
  EXPECT_TRUE(toward_zero(3.0, 3.0));
  EXPECT_FALSE(toward_zero(10.4, 10.5));
  EXPECT_FALSE(toward_zero(10.4, -0.1)) << "crosses zero";
  EXPECT_FALSE(toward_zero(0.0, 0.1));
}

TEST(LimitsCheck, NamesTheFirstLimitTheAxisTheValueAndTheLimit) {
  const Limits l = lab();
  const auto current = l.check(Vec3::Zero(), Vec3(0, 10.5, 0), Vec3::Zero());
  ASSERT_FALSE(current);
  EXPECT_EQ(current.error().reason, Reason::limit);
  EXPECT_EQ(current.error().limit, "current_A");
  EXPECT_EQ(current.error().axis, 1);
  EXPECT_EQ(current.error().value, 10.5);
  EXPECT_EQ(current.error().max, 10.0);
  EXPECT_EQ(current.error().message, "|I_y| = 10.5 A exceeds the current limit 10 A by 0.5 A");
  const auto field = l.check(Vec3::Zero(), Vec3(1, 0, 0), Vec3(0, 0, -200001));
  ASSERT_FALSE(field);
  EXPECT_EQ(field.error().limit, "field_nT");
  EXPECT_EQ(field.error().axis, 2);
  // R·I = 2 Ω × 9 A = 18 V under 50 V; a 4 V compliance refuses it.
  const Limits tight({AxisLimits{10, 20, 4, 0.5, 2}, AxisLimits{10, 20, 4, 0.5, 2},
                      AxisLimits{10, 20, 4, 0.5, 2}},
                     Vec3::Zero());
  const auto compliance = tight.check(Vec3::Zero(), Vec3(9, 0, 0), Vec3::Zero());
  ASSERT_FALSE(compliance);
  EXPECT_EQ(compliance.error().limit, "compliance_V");
  EXPECT_DOUBLE_EQ(compliance.error().value, 18.0);
  EXPECT_EQ(l.check(Vec3::Zero(), Vec3(NAN, 0, 0), Vec3::Zero()).error().reason,
            Reason::invalid_argument);
}

TEST(LimitsCheck, TheWayDownFromBeyondALimitIsOpenAndNoOtherWay) {
  const Limits l = lab();
  const Vec3 held(10.4, -12.0, 0.5);
  const Vec3 far_field = Vec3::Constant(300000);  // beyond the field limit too
  EXPECT_TRUE(l.check(held, Vec3(10.1, -11.0, 0.5), far_field));
  EXPECT_TRUE(l.check(held, Vec3::Zero(), far_field));
  EXPECT_EQ(l.check(held, Vec3(10.5, -11.0, 0.5), Vec3::Zero()).error().limit, "current_A");
  // One axis away from zero: the field is checked again.
  EXPECT_EQ(l.check(held, Vec3(10.1, -11.0, 0.6), far_field).error().limit, "field_nT");
}

TEST(LimitsRamp, TheDurationIsTheSlowestAxisAtItsFastestRate) {
  const Limits l = lab();
  // Up 0 → 4 A: L·dI/dt + R·I ≤ V at 4 A leaves (50 − 8)/0.5 = 84 A/s, so the slew's 20 A/s
  // rules: 0.2 s. Without a slew limit, up 0 → 9 A with 30 V: (30 − 18)/0.5 = 24 A/s.
  EXPECT_NEAR(l.ramp_duration(Vec3::Zero(), Vec3(4, 1, 0)).value(), 0.2, 1e-15);
  const AxisLimits soft{10.0, 0.0, 30.0, 0.5, 2.0};  // no slew limit: compliance alone
  const Limits compliance({soft, soft, soft}, Vec3::Zero());
  EXPECT_NEAR(compliance.ramp_duration(Vec3::Zero(), Vec3(9, 0, 0)).value(), 9.0 / 24.0, 1e-15);
  // Down 9 → 1 A: |R·I − L·dI/dt| ≤ V is tightest at 1 A: (30 + 2)/0.5 = 64 A/s.
  EXPECT_NEAR(compliance.ramp_duration(Vec3(9, 0, 0), Vec3(1, 0, 0)).value(), 8.0 / 64.0, 1e-15);
  // At 15 A (beyond 30 V / 2 Ω) no ramp up is planned; a safety ramp falls back to the slew.
  EXPECT_EQ(compliance.ramp_duration(Vec3::Zero(), Vec3(15, 0, 0)).error().limit, "compliance_V");
  EXPECT_NEAR(lab().safety_ramp_duration(Vec3(10.4, -12, 0), Vec3::Zero()), 12.0 / 20.0, 1e-15);
}

TEST(LimitsRamp, AStepWithinItsTimeAndTheFurthestOneAllowed) {
  const Limits l = lab();
  EXPECT_TRUE(l.check_step(Vec3::Zero(), Vec3(0.1, 0, 0), 0.005));  // 20 A/s exactly
  const auto fast = l.check_step(Vec3::Zero(), Vec3(0.2, 0, 0), 0.005);
  ASSERT_FALSE(fast);
  EXPECT_EQ(fast.error().limit, "slew_A_per_s");
  EXPECT_DOUBLE_EQ(fast.error().value, 40.0);
  const model::CoilSystem coil(model::Triad::from_skew({0, 0, 0}), Vec3::Constant(10000), Vec3::Zero());
  std::string limit;
  const Vec3 to = l.furthest_step(coil, Vec3(1, 0, 0), Vec3(2, 0, 0), 0.005, limit);
  EXPECT_EQ(limit, "slew_A_per_s");
  EXPECT_NEAR(to[0], 1.1, 1e-11);  // 20 A/s × 5 ms, to 2^-40 of the step
  limit.clear();
  EXPECT_EQ(l.furthest_step(coil, Vec3(1, 0, 0), Vec3(1.05, 0, 0), 0.005, limit), Vec3(1.05, 0, 0));
  EXPECT_TRUE(limit.empty());
}

TEST(Ramp, ProgressesLinearlyAndAOneTickMoveIsOneStep) {
  const drivers::Clock::time_point t0{};
  const Ramp ramp{Vec3::Zero(), Vec3(2, -4, 6), t0, 0.5};
  EXPECT_EQ(ramp.progress(t0 + std::chrono::milliseconds(125), 0.02), 0.25);
  EXPECT_EQ(ramp.at(0.25), Vec3(0.5, -1, 1.5));
  EXPECT_EQ(ramp.progress(t0 + std::chrono::seconds(1), 0.02), 1.0);
  EXPECT_EQ((Ramp{Vec3::Zero(), Vec3::Ones(), t0, 0.01}.progress(t0, 0.02)), 1.0);
}

TEST(ValidateProfile, NamesTheFirstPointAndStepBeyondALimit) {
  const Limits l = lab();
  const model::CoilSystem coil(model::Triad::from_skew({0, 0, 0}), Vec3::Constant(10000), Vec3::Zero());
  // 10 000 nT/A: 1 A a second is within 20 A/s; 1 A in 10 ms is 100 A/s.
  std::vector<model::ProfilePoint> points{{0.0, Vec3(0, 0, 0)}, {1.0, Vec3(10000, 0, 0)},
                                          {1.01, Vec3(20000, 0, 0)}};
  const auto r = validate_profile(l, coil, Vec3::Zero(), points, 1.0, false);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().index, 2u);
  EXPECT_EQ(r.error().limit, "slew_A_per_s");
  EXPECT_TRUE(validate_profile(l, coil, Vec3::Zero(), std::span(points).first(2), 1.0, false));
  // At a tenth of the speed the step takes 0.1 s: 10 A/s.
  EXPECT_TRUE(validate_profile(l, coil, Vec3::Zero(), points, 0.1, false));
  EXPECT_EQ(validate_field(l, coil, Vec3(110000, 0, 0)).error().limit, "current_A");
}

}  // namespace
}  // namespace coil::daemon
