// Background drift from a sweep's zero-field points (MATH.md §7.9).
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>
#include <vector>

#include "coil/model/directions.hpp"
#include "coil/model/drift.hpp"
#include "coil/model/fit.hpp"
#include "coil/model/sensor.hpp"
#include "model_test_util.hpp"

namespace coil::model {
namespace {

using testing::kTable1Offset;
using testing::kTable1P;
using testing::kTable1Skew;

TEST(DriftTest, WithoutZeroPointsOrWithOneTheCorrectionIsTheIdentity) {
  std::vector<FitPoint> points{{Vec3(50000.0, 0.0, 0.0), Vec3(49990.0, 3.0, -4.0)},
                               {Vec3(0.0, 50000.0, 0.0), Vec3(1.0, 50010.0, 2.0)}};
  const std::vector<FitPoint> before = points;
  const std::vector<double> times{1.0, 2.0};
  const DriftCorrection none = correct_drift({}, times, points);
  EXPECT_EQ(none.zero_points, 0);
  EXPECT_EQ(none.max_abs_drift_EU, 0.0);
  EXPECT_TRUE(none.drift_EU.empty());
  ASSERT_EQ(none.subtracted_EU.size(), 2U);
  for (std::size_t i = 0; i < points.size(); ++i) {
    EXPECT_EQ(points[i].output_EU, before[i].output_EU);
    EXPECT_EQ(points[i].field_nT, before[i].field_nT);
    EXPECT_EQ(none.subtracted_EU[i], Vec3::Zero());
  }
  for (const DriftReference ref : {DriftReference::first, DriftReference::mean}) {
    const std::vector<TimedZero> one{{5.0, Vec3(-14.0, 1.0, -31.0)}};
    const DriftCorrection c = correct_drift(one, times, points, ref);
    EXPECT_EQ(c.zero_points, 1);
    EXPECT_EQ(c.reference_EU, one[0].output_EU);
    EXPECT_EQ(c.max_abs_drift_EU, 0.0);
    for (std::size_t i = 0; i < points.size(); ++i)
      EXPECT_EQ(points[i].output_EU, before[i].output_EU);
  }
}

TEST(DriftTest, LinearBetweenZeroPointsHeldAtTheEnds) {
  // Given out of time order; the drift is reported in the order given.
  const std::vector<TimedZero> zeros{
      {30.0, Vec3(10.0, 2.0, 0.0)}, {10.0, Vec3(10.0, 0.0, 0.0)}, {20.0, Vec3(11.0, -1.0, 0.0)}};
  std::vector<FitPoint> points(6, FitPoint{Vec3(50000.0, 0.0, 0.0), Vec3(100.0, 100.0, 100.0)});
  const std::vector<double> times{0.0, 10.0, 15.0, 25.0, 30.0, 40.0};
  const DriftCorrection c = correct_drift(zeros, times, points);
  EXPECT_EQ(c.reference, DriftReference::first);
  EXPECT_EQ(c.reference_EU, Vec3(10.0, 0.0, 0.0));  // the earliest, t = 10 s
  ASSERT_EQ(c.drift_EU.size(), 3U);
  EXPECT_EQ(c.drift_EU[0], Vec3(0.0, 2.0, 0.0));
  EXPECT_EQ(c.drift_EU[1], Vec3(0.0, 0.0, 0.0));
  EXPECT_EQ(c.drift_EU[2], Vec3(1.0, -1.0, 0.0));
  EXPECT_EQ(c.max_abs_drift_per_channel_EU, Vec3(1.0, 2.0, 0.0));
  EXPECT_EQ(c.max_abs_drift_EU, 2.0);
  const std::vector<Vec3> expected{Vec3(0.0, 0.0, 0.0), Vec3(0.0, 0.0, 0.0), Vec3(0.5, -0.5, 0.0),
                                   Vec3(0.5, 0.5, 0.0), Vec3(0.0, 2.0, 0.0), Vec3(0.0, 2.0, 0.0)};
  for (std::size_t i = 0; i < points.size(); ++i) {
    EXPECT_TRUE(testing::vec_near(c.subtracted_EU[i], expected[i], 1e-15)) << i;
    EXPECT_TRUE(
        testing::vec_near(points[i].output_EU, Vec3(100.0, 100.0, 100.0) - expected[i], 1e-13))
        << i;
    EXPECT_TRUE(testing::vec_near(drift_at(zeros, times[i]), expected[i], 1e-15)) << i;
  }
  // Relative to the mean of the zero points, (10.333, 0.333, 0).
  const Vec3 mean(31.0 / 3.0, 1.0 / 3.0, 0.0);
  EXPECT_TRUE(testing::vec_near(drift_at(zeros, 15.0, DriftReference::mean),
                                Vec3(10.5, -0.5, 0.0) - mean, 1e-14));
}

TEST(DriftTest, RefusesMismatchedOrNonFiniteInput) {
  std::vector<FitPoint> points(2);
  const std::vector<double> one_time{1.0};
  EXPECT_THROW(correct_drift({}, one_time, points), ModelError);
  const std::vector<double> times{1.0, std::numeric_limits<double>::quiet_NaN()};
  EXPECT_THROW(correct_drift({}, times, points), ModelError);
  const std::vector<double> good{1.0, 2.0};
  const std::vector<TimedZero> bad{{0.0, Vec3(std::numeric_limits<double>::infinity(), 0.0, 0.0)}};
  EXPECT_THROW(correct_drift(bad, good, points), ModelError);
}

// A sweep of 500 Fibonacci directions at 50 000 nT in serpentine order, 3 s a point, a zero
// point first and after every 25 shell points (21 in all), under a background drift that ramps
// linearly by (2, −1.5, 1) nT over the sweep; σ = 0.05 nT on every point, zero points included.
struct DriftSweep {
  std::vector<TimedZero> zeros;
  std::vector<double> times;
  std::vector<FitPoint> points;
  SensorResponse sensor;
};

DriftSweep drift_sweep(std::uint64_t seed) {
  DriftSweep s;
  s.sensor = lower_sensor(kTable1P, kTable1Skew, kTable1Offset);
  std::vector<Vec3> fields = fibonacci_directions(500);
  for (Vec3& b : fields) b *= 50000.0;
  const std::vector<std::size_t> order = serpentine_order(fields);
  constexpr double kStep = 3.0;
  constexpr int kEvery = 25;
  const double duration = kStep * (500 + 500 / kEvery + 1);
  const Vec3 ramp(2.0, -1.5, 1.0);
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> n(0.0, 0.05);
  auto noise = [&] { return Vec3(n(rng), n(rng), n(rng)); };
  double t = 0.0;
  auto measure = [&](const Vec3& b) {
    const Vec3 e = s.sensor.output_for_field(b + ramp * (t / duration)) + noise();
    t += kStep;
    return e;
  };
  for (std::size_t i = 0; i < order.size(); ++i) {
    if (i % kEvery == 0) s.zeros.push_back({t, measure(Vec3::Zero())});
    const Vec3 b = fields[order[i]];
    s.times.push_back(t);
    s.points.push_back({b, measure(b)});
  }
  s.zeros.push_back({t, measure(Vec3::Zero())});
  return s;
}

TEST(DriftTest, LinearDriftIsRemovedFromTheVectorFit) {
  // 20 seeds: uncorrected, the offsets are biased by the mean drift (≈ 1, −0.75, 0.5 nT) and
  // the response by 2e-5; corrected, the offsets come back to the first zero point's noise
  // (0.05 nT; the fit's own floor is 0.0024 nT) and the response to 5e-7 (floor 1.5e-7).
  double err2_plain = 0.0;
  double err2_first = 0.0;
  for (std::uint64_t seed = 0; seed < 20; ++seed) {
    DriftSweep s = drift_sweep(seed);
    const FitReport plain = fit_vector(s.points);
    const DriftCorrection c = correct_drift(s.zeros, s.times, s.points);
    const FitReport corrected = fit_vector(s.points);
    EXPECT_EQ(c.zero_points, 21);
    EXPECT_EQ(c.drift_EU.size(), 21U);
    EXPECT_NEAR(c.max_abs_drift_EU, 2.0, 0.2);
    const Vec3 d_plain = plain.linear.offset_EU - kTable1Offset;
    const Vec3 d_first = corrected.linear.offset_EU - kTable1Offset;
    err2_plain += d_plain.squaredNorm() / 60.0;
    err2_first += d_first.squaredNorm() / 60.0;
    EXPECT_GT(d_plain.cwiseAbs().maxCoeff(), 0.8);
    EXPECT_LE(d_first.cwiseAbs().maxCoeff(), 0.2);  // 4σ of one zero point
    const double m_plain = (plain.linear.response - s.sensor.matrix).cwiseAbs().maxCoeff();
    const double m_first = (corrected.linear.response - s.sensor.matrix).cwiseAbs().maxCoeff();
    EXPECT_GT(m_plain, 1e-5);
    EXPECT_LE(m_first, 2e-6);
  }
  EXPECT_GT(std::sqrt(err2_plain), 0.6);
  EXPECT_LE(std::sqrt(err2_first), 0.075);
}

TEST(DriftTest, MeanReferenceKeepsTheMeanBackgroundInTheOffsets) {
  DriftSweep s = drift_sweep(3);
  const DriftCorrection c = correct_drift(s.zeros, s.times, s.points, DriftReference::mean);
  const FitReport r = fit_vector(s.points);
  // Offsets = the zero points' mean output: the sensor offset plus the mean drift.
  EXPECT_TRUE(testing::vec_near(r.linear.offset_EU, c.reference_EU, 0.02));
  EXPECT_GT((r.linear.offset_EU - kTable1Offset).cwiseAbs().maxCoeff(), 0.8);
  EXPECT_LE((r.linear.response - s.sensor.matrix).cwiseAbs().maxCoeff(), 2e-6);
}

}  // namespace
}  // namespace coil::model
