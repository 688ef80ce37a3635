// Tests of the field profile generators: sine, rotation and the IGRF field along an orbit,
// with the frames the orbit field is expressed in.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <numbers>

#include "coil/model/profile.hpp"
#include "model_test_util.hpp"

namespace coil::model {
namespace {

using ::testing::HasSubstr;
using testing::kDeg;
using testing::kInf;
using testing::kNaN;
using testing::model_error_message;
using testing::vec_near;

constexpr double kProfileEpoch_s = 1742515200.0;  // 2025-03-21T00:00:00Z

SineProfile three_sines() {
  return {Vec3(1000.0, -2000.0, 500.0),
          Vec3(10.0, 20.0, -30.0),
          Vec3(2.0, 5.0, 0.25),
          Vec3(0.0, 0.5, -1.0),
          10.0,
          0.1};
}

TEST(ProfileGenTest, SineValuesAtChosenTimes) {
  const SineProfile p = three_sines();
  const std::vector<ProfilePoint> points = generate(p);
  ASSERT_EQ(points.size(), 101u);
  for (std::size_t i : {0u, 1u, 7u, 50u, 99u, 100u}) {
    const double t = points[i].t_s;
    EXPECT_DOUBLE_EQ(t, std::min(0.1 * static_cast<double>(i), 10.0));
    const Vec3 expected(10.0 + 1000.0 * std::sin(2.0 * std::numbers::pi * t / 2.0),
                        20.0 - 2000.0 * std::sin(2.0 * std::numbers::pi * t / 5.0 + 0.5),
                        -30.0 + 500.0 * std::sin(2.0 * std::numbers::pi * t / 0.25 - 1.0));
    EXPECT_TRUE(vec_near(points[i].B_nT, expected, 1e-9)) << i;
  }
  // A quarter period of the first axis: the crest.
  EXPECT_NEAR(points[5].B_nT.x(), 1010.0, 1e-9);
}

TEST(ProfileGenTest, PointCountsIncludeTheDurationWhenItIsAMultipleOfTheStep) {
  SineProfile p = three_sines();
  p.duration_s = 0.3;  // 0.3 / 0.1 = 2.9999999999999996
  ASSERT_EQ(generate(p).size(), 4u);
  EXPECT_EQ(generate(p).back().t_s, 0.3);
  p.duration_s = 0.35;
  EXPECT_EQ(generate(p).size(), 4u);
  EXPECT_NEAR(generate(p).back().t_s, 0.3, 1e-15);
  p.duration_s = 0.0;
  EXPECT_EQ(generate(p).size(), 1u);
  p.duration_s = 0.1 * (1.0 - 1e-10);  // within 1e-9 of a step: counts as one step
  EXPECT_EQ(generate(p).size(), 2u);
  EXPECT_EQ(generate(p).back().t_s, p.duration_s);
  p.duration_s = 0.1 * (1.0 - 1e-8);
  EXPECT_EQ(generate(p).size(), 1u);
}

TEST(ProfileGenTest, AtMostAMillionPoints) {
  SineProfile p = three_sines();
  p.step_s = 1.0;
  p.duration_s = static_cast<double>(kMaxProfilePoints) - 1.0;
  EXPECT_EQ(generate(p).size(), kMaxProfilePoints);
  p.duration_s += 1.0;
  EXPECT_THAT(model_error_message([&] { generate(p); }),
              HasSubstr("has 1000001 points, more than the 1000000 a profile may have"));
  p.step_s = 1e-300;
  EXPECT_THROW(generate(p), ModelError);
}

TEST(ProfileGenTest, SineRefusesBadInput) {
  const auto message = [](SineProfile p) { return model_error_message([&] { generate(p); }); };
  SineProfile p = three_sines();
  p.step_s = 0.0;
  EXPECT_THAT(message(p), HasSubstr("sine profile step must be > 0 s, got 0"));
  p.step_s = -0.1;
  EXPECT_THAT(message(p), HasSubstr("step must be > 0 s, got -0.1"));
  p = three_sines();
  p.duration_s = -1.0;
  EXPECT_THAT(message(p), HasSubstr("sine profile duration must be ≥ 0 s, got -1"));
  p = three_sines();
  p.period_s.y() = 0.0;
  EXPECT_THAT(message(p), HasSubstr("period of axis 2 must be > 0 s, got 0"));
  p = three_sines();
  p.amplitude_nT.z() = kNaN;
  EXPECT_THAT(message(p), HasSubstr("sine profile amplitude (nT) is not finite"));
  p = three_sines();
  p.duration_s = kInf;
  EXPECT_THAT(message(p), HasSubstr("sine profile duration (s) is not finite"));
  p = three_sines();
  p.phase_rad.x() = kInf;
  EXPECT_THROW(generate(p), ModelError);
}

RotationProfile cone_rotation() {
  // Axis (1, 1, 1); start (1, 0, 0): a cone of half-angle acos(1/√3) about the axis.
  return {50000.0, Vec3(2.0, 2.0, 2.0), Vec3(3.0, 0.0, 0.0), 0.1, 60.0, 0.5};
}

TEST(ProfileGenTest, RotationInThePlaneIsTheClosedForm) {
  const RotationProfile p{30000.0, Vec3(0.0, 0.0, 5.0), Vec3(1.0, 0.0, 0.0), 0.2, 10.0, 0.25};
  const std::vector<ProfilePoint> points = generate(p);
  ASSERT_EQ(points.size(), 41u);
  for (const ProfilePoint& pt : points) {
    const double angle = 0.2 * pt.t_s;
    EXPECT_TRUE(vec_near(pt.B_nT, 30000.0 * Vec3(std::cos(angle), std::sin(angle), 0.0), 1e-9))
        << pt.t_s;
  }
}

TEST(ProfileGenTest, RotationKeepsTheMagnitudeAndTheAxialComponent) {
  const RotationProfile p = cone_rotation();
  const std::vector<ProfilePoint> points = generate(p);
  ASSERT_EQ(points.size(), 121u);
  const Vec3 axis = Vec3::Ones().normalized();
  EXPECT_TRUE(vec_near(points[0].B_nT, Vec3(50000.0, 0.0, 0.0), 1e-9));
  const Vec3 across0 = points[0].B_nT - axis * axis.dot(points[0].B_nT);
  for (const ProfilePoint& pt : points) {
    EXPECT_NEAR(pt.B_nT.norm(), 50000.0, 1e-8) << pt.t_s;
    EXPECT_NEAR(axis.dot(pt.B_nT), 50000.0 / std::sqrt(3.0), 1e-8) << pt.t_s;
    // The angle turned about the axis (right-handed) is rate·t.
    const Vec3 across = pt.B_nT - axis * axis.dot(pt.B_nT);
    const double turned = std::atan2(axis.dot(across0.cross(across)), across0.dot(across));
    EXPECT_NEAR(std::remainder(turned - 0.1 * pt.t_s, 2.0 * std::numbers::pi), 0.0, 1e-12)
        << pt.t_s;
  }
  // Against an independent rotation.
  EXPECT_TRUE(vec_near(points[37].B_nT,
                       Eigen::AngleAxisd(0.1 * points[37].t_s, axis) * Vec3(50000.0, 0.0, 0.0),
                       1e-9));
}

TEST(ProfileGenTest, RotationRefusesBadInput) {
  const auto message = [](RotationProfile p) { return model_error_message([&] { generate(p); }); };
  RotationProfile p = cone_rotation();
  p.axis = Vec3::Zero();
  EXPECT_THAT(message(p), HasSubstr("rotation profile axis is zero"));
  p = cone_rotation();
  p.start = Vec3::Zero();
  EXPECT_THAT(message(p), HasSubstr("rotation profile start is zero"));
  p = cone_rotation();
  p.start = Vec3(-1.0, -1.0, -1.0);
  EXPECT_THAT(message(p), HasSubstr("start is parallel to the axis"));
  p = cone_rotation();
  p.magnitude_nT = 0.0;
  EXPECT_THAT(message(p), HasSubstr("magnitude must be > 0 nT, got 0"));
  p = cone_rotation();
  p.rate_rad_s = kNaN;
  EXPECT_THAT(message(p), HasSubstr("rotation profile rate (rad/s) is not finite"));
  p = cone_rotation();
  p.step_s = 0.0;
  EXPECT_THAT(message(p), HasSubstr("rotation profile step must be > 0 s"));
  p = cone_rotation();
  p.duration_s = 2e6;
  EXPECT_THAT(message(p), HasSubstr("has 4000001 points"));
}

TEST(ProfileGenTest, FieldFrameNames) {
  for (FieldFrame f : {FieldFrame::ned, FieldFrame::lvlh, FieldFrame::eci}) {
    EXPECT_EQ(parse_field_frame(to_string(f)), f);
  }
  EXPECT_EQ(parse_field_frame("NED"), std::nullopt);
  EXPECT_EQ(parse_field_frame("ecef"), std::nullopt);
  EXPECT_EQ(parse_field_frame(""), std::nullopt);
}

OrbitProfile polar_orbit(FieldFrame frame, double duration_s, double step_s) {
  const KeplerElements el{kEarthEquatorialRadius_km + 500.0, 0.0, 90.0 * kDeg, 0.0, 0.0, 0.0};
  return {el, kProfileEpoch_s, duration_s, step_s, false, frame, 1.0};
}

TEST(ProfileGenTest, FieldAlongAPolarOrbitAt500km) {
  const OrbitProfile p = polar_orbit(FieldFrame::ned, 5700.0, 10.0);
  const std::vector<ProfilePoint> points = generate(p, Igrf::igrf14());
  ASSERT_EQ(points.size(), 571u);
  double low = kInf;
  double high = 0.0;
  for (const ProfilePoint& pt : points) {
    low = std::min(low, pt.B_nT.norm());
    high = std::max(high, pt.B_nT.norm());
  }
  EXPECT_GT(low, 18000.0);
  EXPECT_LT(low, 25000.0);
  EXPECT_GT(high, 45000.0);
  EXPECT_LT(high, 65000.0);
}

TEST(ProfileGenTest, OrbitPointsAndScale) {
  OrbitProfile p = polar_orbit(FieldFrame::eci, 5400.0, 0.1);
  EXPECT_EQ(generate(p, Igrf::igrf14()).size(), 54001u);
  p.duration_s = 100.0;
  p.step_s = 10.0;
  const std::vector<ProfilePoint> one = generate(p, Igrf::igrf14());
  p.scale = -0.5;
  const std::vector<ProfilePoint> half = generate(p, Igrf::igrf14());
  ASSERT_EQ(one.size(), half.size());
  for (std::size_t i = 0; i < one.size(); ++i) {
    EXPECT_TRUE(vec_near(half[i].B_nT, -0.5 * one[i].B_nT, 1e-9));
  }
}

TEST(ProfileGenTest, OrbitRefusesBadInput) {
  const auto message = [](const OrbitProfile& p) {
    return model_error_message([&] { generate(p, Igrf::igrf14()); });
  };
  OrbitProfile p = polar_orbit(FieldFrame::ned, 100.0, 1.0);
  p.scale = 0.0;
  EXPECT_THAT(message(p), HasSubstr("orbit profile scale is zero"));
  p = polar_orbit(FieldFrame::ned, 100.0, 1.0);
  p.epoch_unix_s = 1893369600.0;  // 2029-12-31: two days of profile run past 2030.0
  p.duration_s = 2.0 * 86400.0;
  p.step_s = 60.0;
  EXPECT_THAT(message(p), HasSubstr("outside the field model's span [1900, 2030]"));
  p = polar_orbit(FieldFrame::ned, 100.0, 0.0);
  EXPECT_THAT(message(p), HasSubstr("orbit profile step must be > 0 s"));
  p = polar_orbit(FieldFrame::ned, 100.0, 1.0);
  p.elements.a_km = 6000.0;
  EXPECT_THAT(message(p), HasSubstr("must exceed the Earth's radius"));
  p = polar_orbit(FieldFrame::ned, 100.0, 1.0);
  p.epoch_unix_s = kNaN;
  EXPECT_THROW(generate(p, Igrf::igrf14()), ModelError);
}

TEST(FrameTest, EveryFramePreservesTheFieldMagnitude) {
  OrbitProfile p = polar_orbit(FieldFrame::ned, 3000.0, 30.0);
  p.elements = {7000.0, 0.05, 63.4 * kDeg, 1.0, 2.0, 3.0};
  p.j2 = true;
  const std::vector<ProfilePoint> ned = generate(p, Igrf::igrf14());
  p.frame = FieldFrame::lvlh;
  const std::vector<ProfilePoint> lvlh = generate(p, Igrf::igrf14());
  p.frame = FieldFrame::eci;
  const std::vector<ProfilePoint> eci = generate(p, Igrf::igrf14());
  ASSERT_EQ(ned.size(), 101u);
  for (std::size_t i = 0; i < ned.size(); ++i) {
    const double b = eci[i].B_nT.norm();
    EXPECT_NEAR(ned[i].B_nT.norm(), b, 1e-9 * b) << i;
    EXPECT_NEAR(lvlh[i].B_nT.norm(), b, 1e-9 * b) << i;
  }
}

TEST(FrameTest, OrbitFieldInEachFrameFromItsParts) {
  OrbitProfile p = polar_orbit(FieldFrame::eci, 600.0, 60.0);
  p.elements = {6900.0, 0.01, 97.5 * kDeg, 0.3, 0.2, 0.1};
  const Igrf& igrf = Igrf::igrf14();
  const std::vector<ProfilePoint> eci = generate(p, igrf);
  p.frame = FieldFrame::ned;
  const std::vector<ProfilePoint> ned = generate(p, igrf);
  p.frame = FieldFrame::lvlh;
  const std::vector<ProfilePoint> lvlh = generate(p, igrf);
  for (std::size_t i = 0; i < eci.size(); ++i) {
    const double t = eci[i].t_s;
    const OrbitState s = propagate(p.elements, t, false);
    const Mat3 to_ecef = eci_to_ecef(kProfileEpoch_s + t);
    const Vec3 r_ecef = to_ecef * s.position_km;
    const Vec3 b_ecef = igrf.field_ecef(decimal_year(kProfileEpoch_s + t), r_ecef);
    EXPECT_TRUE(vec_near(eci[i].B_nT, to_ecef.transpose() * b_ecef, 1e-9)) << i;
    EXPECT_TRUE(vec_near(ned[i].B_nT, ecef_to_ned(r_ecef) * b_ecef, 1e-9)) << i;
    EXPECT_TRUE(vec_near(lvlh[i].B_nT, eci_to_lvlh(s) * eci[i].B_nT, 1e-9)) << i;
    // The nadir component in LVLH is the down component in NED (both −r̂).
    EXPECT_NEAR(lvlh[i].B_nT.z(), ned[i].B_nT.z(), 1e-8) << i;
  }
}

}  // namespace
}  // namespace coil::model
