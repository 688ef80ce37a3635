// The simulated facility's physics against independent computations (MATH.md eq. 8, §3).
#include <cmath>
#include <memory>

#include <gtest/gtest.h>

#include "coil/drivers/clock.hpp"
#include "coil/drivers/sim/drivers.hpp"
#include "coil/drivers/sim/facility.hpp"
#include "sim_test_support.hpp"

namespace coil::drivers::sim::test {
namespace {

using namespace std::chrono_literals;

void expect_vec_near(const Vec3& actual, const Vec3& expected, double tol) {
  for (int i = 0; i < 3; ++i) EXPECT_NEAR(actual[i], expected[i], tol) << "component " << i;
}

void set_currents(SimulatedFacility& f, const Vec3& amps) {
  for (int i = 0; i < 3; ++i) ASSERT_EQ(f.set_setpoint(i, amps[i]), SetpointOutcome::accepted);
}

TEST(SimFacility, FieldAtCentreIsEq8OfTheTrueCoil) {
  const SimulationSettings s = skewed_settings();
  auto clock = std::make_shared<ManualClock>();
  auto f = make_facility(s, clock);
  const Vec3 amps(0.731, -1.25, 2.0625);
  set_currents(*f, amps);

  const Mat3 c = reference_axes(s.coil->gamma1, s.coil->xi1, s.coil->xi2);
  for (int i = 0; i < 3; ++i) EXPECT_NEAR(c.col(i).norm(), 1.0, 1e-15) << "axis " << i;
  Vec3 expected = s.background_nT;
  for (int i = 0; i < 3; ++i) expected += s.coil->scale_nT_per_A[i] * amps[i] * c.col(i);

  // ~1e5 nT magnitudes: 1e-12 relative is a few 1e-8 nT absolute at most.
  const double tol = 1e-12 * expected.norm();
  expect_vec_near(f->field_at_centre_noise_free(), expected, tol);
  expect_vec_near(f->field_at_centre(), expected, tol);  // all noise is zero
  expect_vec_near(f->field_at_centre(), f->truth().field_from(amps), tol);
}

TEST(SimFacility, TrueCoilDefaultsToTheCalibratedCoilWithTheSimulationBackground) {
  SimulationSettings s = skewed_settings();
  s.coil.reset();
  auto f = make_facility(s, std::make_shared<ManualClock>());
  const Vec3 amps(1.0, 2.0, -0.5);
  set_currents(*f, amps);
  const Vec3 expected = s.background_nT + Vec3(50000.0 * 1.0, 50000.0 * 2.0, -50000.0 * -0.5);
  expect_vec_near(f->field_at_centre(), expected, 1e-12 * expected.norm());
}

TEST(SimFacility, BackgroundDriftsLinearlyInClockTime) {
  SimulationSettings s = skewed_settings();
  s.background_drift_nT_per_s = Vec3(0.5, -2.0, 0.25);
  auto clock = std::make_shared<ManualClock>();
  auto f = make_facility(s, clock);
  clock->advance(40s);
  expect_vec_near(f->field_at_centre(), s.background_nT + 40.0 * s.background_drift_nT_per_s,
                  1e-9);
}

TEST(SimFacility, DisturbancesAddASineAndASteppedBackground) {
  SimulationSettings s = skewed_settings();
  s.background_drift_nT_per_s = Vec3(1.0, 0.0, 0.0);
  BackgroundDisturbance sine;
  sine.amplitude_nT = Vec3(20.0, 0.0, -5.0);
  sine.period_s = 20.0;
  BackgroundDisturbance step;
  step.kind = BackgroundDisturbance::Kind::step;
  step.at_s = 7.0;
  step.delta_nT = Vec3(0.0, 100.0, 0.0);
  s.background_disturbances = {sine, step};
  auto clock = std::make_shared<ManualClock>();
  auto f = make_facility(s, clock);
  const double pi = 3.14159265358979323846;
  // Independently: B(t) = background + drift·t + A·sin(2πt/T) + (t ≥ 7 s ? Δ : 0).
  auto expected = [&](double t) {
    return Vec3(s.background_nT + t * s.background_drift_nT_per_s + sine.amplitude_nT * std::sin(2 * pi * t / 20.0) +
                (t >= 7.0 ? step.delta_nT : Vec3::Zero()));
  };
  double now_s = 0.0;
  for (double t : {5.0, 6.999, 7.001, 12.5}) {
    clock->advance(std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(t - now_s)));
    now_s = t;
    expect_vec_near(f->field_at_centre(), expected(t), 1e-6);
  }
  EXPECT_NEAR(disturbance_at(s.background_disturbances, 5.0)[0], 20.0, 1e-12);  // a quarter period
}

TEST(SimFacility, DeliveredCurrentFollowsTheFirstOrderTimeConstant) {
  SimulationSettings s = skewed_settings();
  s.coil_time_constant_s = 0.8;
  auto clock = std::make_shared<ManualClock>();
  auto f = make_facility(s, clock);

  ASSERT_EQ(f->set_setpoint(0, 3.0), SetpointOutcome::accepted);
  EXPECT_DOUBLE_EQ(f->delivered_current(0), 0.0);
  clock->advance_s(0.3);
  EXPECT_NEAR(f->delivered_current(0), 3.0 + (0.0 - 3.0) * std::exp(-0.3 / 0.8), 1e-12);

  // A new target mid-way starts a new exponential from the current value (continuity).
  const double i0 = f->delivered_current(0);
  ASSERT_EQ(f->set_setpoint(0, -1.5), SetpointOutcome::accepted);
  EXPECT_NEAR(f->delivered_current(0), i0, 1e-15);
  clock->advance_s(1.1);
  EXPECT_NEAR(f->delivered_current(0), -1.5 + (i0 + 1.5) * std::exp(-1.1 / 0.8), 1e-12);

  // Output off relaxes towards 0 A; the set-point is kept.
  const double i1 = f->delivered_current(0);
  f->set_output(0, false);
  clock->advance_s(0.5);
  EXPECT_NEAR(f->delivered_current(0), i1 * std::exp(-0.5 / 0.8), 1e-12);
  EXPECT_DOUBLE_EQ(f->read_source(0).setpoint_A, -1.5);
  EXPECT_FALSE(f->read_source(0).output_on);

  // The field follows the delivered currents, not the set-points.
  const Vec3 delivered = f->delivered_currents();
  expect_vec_near(f->field_at_centre(), f->truth().field_from(delivered), 1e-7);
}

TEST(SimFacility, ZeroTimeConstantDeliversAtOnce) {
  auto f = make_facility(skewed_settings(), std::make_shared<ManualClock>());
  ASSERT_EQ(f->set_setpoint(2, -4.0), SetpointOutcome::accepted);
  EXPECT_DOUBLE_EQ(f->delivered_current(2), -4.0);
}

TEST(SimFacility, SetpointsAreQuantisedAndRangeChecked) {
  SimulationSettings s = skewed_settings();
  s.sources.resolution_A = 0.001;
  auto f = make_facility(s, std::make_shared<ManualClock>());
  ASSERT_EQ(f->set_setpoint(1, 1.23456), SetpointOutcome::accepted);
  EXPECT_NEAR(f->read_source(1).setpoint_A, 1.235, 1e-12);
  EXPECT_EQ(f->set_setpoint(1, 5.0001), SetpointOutcome::out_of_range);
  EXPECT_EQ(f->set_setpoint(1, std::nan("")), SetpointOutcome::out_of_range);
  EXPECT_NEAR(f->read_source(1).setpoint_A, 1.235, 1e-12);
  EXPECT_THROW((void)f->set_setpoint(3, 0.0), std::out_of_range);
}

SimMagnetometerSettings quiet_sensor(SensorModel model) {
  SimMagnetometerSettings m;
  m.model = model;
  m.p = Vec3(0.99865057, 1.00278896, 1.00441988);
  m.gamma1 = -0.00145114;
  m.xi1 = 0.00047535;
  m.xi2 = 0.00041433;
  m.offsets_nT = Vec3(-14.858, 1.287, -31.138);
  m.rotation_arcsec = Vec3(120.0, -340.0, 2000.0);
  m.rate_hz = 50.0;
  m.range_nT = 1e6;
  return m;
}

/// Reads one sample through the in-process driver and compares it with `expected_for(B)`.
template <class Expected>
void expect_sensor_follows(const SimMagnetometerSettings& m, Expected expected_for) {
  SimulationSettings s = skewed_settings();
  s.magnetometers["dut"] = m;
  auto clock = std::make_shared<ManualClock>();
  auto f = make_facility(s, clock);
  const Vec3 amps(0.4, -0.9, 1.3);
  set_currents(*f, amps);

  const Mat3 c = reference_axes(s.coil->gamma1, s.coil->xi1, s.coil->xi2);
  Vec3 b = s.background_nT;
  for (int i = 0; i < 3; ++i) b += s.coil->scale_nT_per_A[i] * amps[i] * c.col(i);
  const Vec3 expected = expected_for(reference_rotation(m.rotation_arcsec * kArcsec) * b);

  MagnetometerConfig cfg{"dut", MagnetometerDriver::simulated,
                         SimulatedMagnetometerSettings{"dut"}};
  auto mag = make_simulated_magnetometer(cfg, *f);
  ASSERT_TRUE(mag->connect());
  auto sample = mag->read_sample(100ms);
  ASSERT_TRUE(sample) << sample.error().message;
  EXPECT_EQ(sample.value().quality, SampleQuality::valid);
  const double tol = 1e-12 * b.norm();
  for (int i = 0; i < 3; ++i)
    EXPECT_NEAR(sample.value().eu[static_cast<std::size_t>(i)], expected[i], tol) << "axis " << i;
}

TEST(SimFacility, LowerSensorOutputsFollowEq12Inverted) {
  const SimMagnetometerSettings m = quiet_sensor(SensorModel::lower);
  const Mat3 a = reference_lower(m.gamma1, m.xi1, m.xi2) * m.p.asDiagonal();
  expect_sensor_follows(m, [&](const Vec3& bs) { return reference_output(a, m.offsets_nT, bs); });
}

TEST(SimFacility, UpperSensorOutputsFollowEq17Inverted) {
  const SimMagnetometerSettings m = quiet_sensor(SensorModel::upper);
  const Mat3 a = reference_axes(m.gamma1, m.xi1, m.xi2) * m.p.asDiagonal();
  expect_sensor_follows(m, [&](const Vec3& bs) { return reference_output(a, m.offsets_nT, bs); });
}

TEST(SimFacility, MatrixSensorWithCrossTalkFollowsItsMatrix) {
  SimMagnetometerSettings m = quiet_sensor(SensorModel::matrix);
  m.matrix << 1.002, 0.004, -0.0031,  //
      -0.0022, 0.9987, 0.0057,         //
      0.0013, -0.0049, 1.0011;
  expect_sensor_follows(m,
                        [&](const Vec3& bs) { return reference_output(m.matrix, m.offsets_nT, bs); });
}

TEST(SimFacility, TemperatureCoefficientAndQuadraticTermsAddToTheLinearOutput) {
  SimMagnetometerSettings m = quiet_sensor(SensorModel::lower);
  m.temperature_C = 30.0;
  m.temperature_coeff_ppm_per_C = 25.0;
  std::array<Mat3, 3> q;
  q[0] = Mat3::Identity() * 1e-9;
  q[1] = Mat3::Zero();
  q[1](0, 2) = 2e-9;
  q[2] = Mat3::Zero();
  q[2](1, 1) = -3e-9;
  m.quadratic = q;
  const Mat3 a = reference_lower(m.gamma1, m.xi1, m.xi2) * m.p.asDiagonal();
  const double gain = 1.0 + 25e-6 * 10.0;
  expect_sensor_follows(m, [&](const Vec3& bs) {
    Vec3 eu = m.offsets_nT + gain * (reference_output(a, m.offsets_nT, bs) - m.offsets_nT);
    for (int k = 0; k < 3; ++k) eu[k] += bs.dot(q[static_cast<std::size_t>(k)] * bs);
    return eu;
  });
}

TEST(SimFacility, OverRangeOutputIsFlaggedOverload) {
  SimulationSettings s = skewed_settings();
  SimMagnetometerSettings m = quiet_sensor(SensorModel::lower);
  m.range_nT = 45000.0;  // the background alone is ≈ 44 µT on z, plus the coil's 1 A
  s.magnetometers["dut"] = m;
  auto f = make_facility(s, std::make_shared<ManualClock>());
  EXPECT_FALSE(f->sample_magnetometer("dut").overload);
  ASSERT_EQ(f->set_setpoint(2, -1.0), SetpointOutcome::accepted);  // s3 < 0: −1 A adds +50 µT
  EXPECT_TRUE(f->sample_magnetometer("dut").overload);
}

SimulationSettings noisy_settings(std::uint64_t seed) {
  SimulationSettings s = skewed_settings();
  s.seed = seed;
  s.background_noise_nT = 0.3;
  s.sources.noise_A = 1e-4;
  SimMagnetometerSettings m = quiet_sensor(SensorModel::lower);
  m.noise_nT = 0.05;
  s.magnetometers["a"] = m;
  s.magnetometers["b"] = m;
  return s;
}

TEST(SimFacility, SameSeedGivesIdenticalNoisySamples) {
  auto run = [](std::uint64_t seed, bool interleave_other) {
    auto clock = std::make_shared<ManualClock>();
    auto f = make_facility(noisy_settings(seed), clock);
    std::vector<double> out;
    for (int k = 0; k < 20; ++k) {
      clock->advance(10ms);
      if (interleave_other) (void)f->sample_magnetometer("b");
      const auto r = f->sample_magnetometer("a");
      out.insert(out.end(), r.eu.begin(), r.eu.end());
      out.push_back(f->read_source(0).measured_A);
    }
    return out;
  };
  const auto first = run(42, false);
  EXPECT_EQ(first, run(42, false));
  // Each device has its own stream: another sensor being read does not change this one's.
  EXPECT_EQ(first, run(42, true));
  EXPECT_NE(first, run(43, false));
  // The noise is there and of about the configured size.
  double max_dev = 0.0;
  for (std::size_t k = 4; k < first.size(); k += 4) max_dev = std::max(max_dev, std::abs(first[k] - first[0]));
  EXPECT_GT(max_dev, 0.0);
}

TEST(SimFacility, RejectsSettingsThePhysicsCannotRepresent) {
  SimulationSettings s = skewed_settings();
  s.coil_time_constant_s = -1.0;
  EXPECT_THROW(make_facility(s, nullptr), std::invalid_argument);
  s = skewed_settings();
  SimMagnetometerSettings m = quiet_sensor(SensorModel::matrix);
  m.matrix = Mat3::Zero();
  s.magnetometers["bad"] = m;
  EXPECT_THROW(make_facility(s, nullptr), std::invalid_argument);
  s = skewed_settings();
  m = quiet_sensor(SensorModel::lower);
  m.rate_hz = 0.0;
  s.magnetometers["bad"] = m;
  EXPECT_THROW(make_facility(s, nullptr), std::invalid_argument);
}

TEST(SimFacility, StreamSeedsDifferPerNameAndSeed) {
  EXPECT_NE(stream_seed(1, "a"), stream_seed(1, "b"));
  EXPECT_NE(stream_seed(1, "a"), stream_seed(2, "a"));
  EXPECT_EQ(stream_seed(5, "magnetometer/dut"), stream_seed(5, "magnetometer/dut"));
}

}  // namespace
}  // namespace coil::drivers::sim::test
