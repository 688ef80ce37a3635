// The calibration fits (issue 5 "Fitting"; calibration.md §10 A1, A2, A5, A6, A8, A9, A12).
#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <algorithm>
#include <array>
#include <cmath>
#include <numeric>
#include <random>
#include <vector>

#include "coil/model/directions.hpp"
#include "coil/model/fit.hpp"
#include "coil/model/sensor.hpp"
#include "coil/model/spherical_harmonics.hpp"
#include "model_test_util.hpp"

namespace coil::model {
namespace {

using testing::kArcsecPerRad;
using testing::kDeg;

constexpr double kF = 50000.0;
// Issue 5 tolerances (RMS over seeds).
constexpr double kScalePpm = 0.3;
constexpr double kOffsetNt = 0.012;
constexpr double kAngleArcsec = 0.1;

using testing::kTable1Offset;
using testing::kTable1P;
using testing::kTable1Skew;

// Large skew: degrees, 5 % scales, 1000 nT offsets.
const Vec3 kLargeP(0.95, 1.05, 1.02);
const SkewAngles kLargeSkew{1.0 * kDeg, -0.5 * kDeg, 0.7 * kDeg};
const Vec3 kLargeOffset(500.0, -300.0, 1000.0);

std::vector<FitPoint> simulate(const SensorResponse& sensor, const std::vector<Vec3>& fields,
                               double noise, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> n(0.0, noise > 0.0 ? noise : 1.0);
  std::vector<FitPoint> out;
  out.reserve(fields.size());
  for (const Vec3& b : fields) {
    Vec3 e = sensor.output_for_field(b);
    if (noise > 0.0) e += Vec3(n(rng), n(rng), n(rng));
    out.push_back({b, e});
  }
  return out;
}

std::vector<Vec3> shell(int count, double f) {
  std::vector<Vec3> d = fibonacci_directions(count);
  for (Vec3& v : d) v *= f;
  return d;
}

double rel_err(const Mat3& a, const Mat3& b) { return (a - b).cwiseAbs().maxCoeff() / b.cwiseAbs().maxCoeff(); }

struct Case {
  const char* name;
  SensorResponse sensor;
};

std::vector<Case> noiseless_cases() {
  const Mat3 mount = rotation_from_vector(Vec3(0.3, -0.2, 0.5));
  Mat3 f = Mat3::Zero();
  f(0, 1) = 0.002;
  f(1, 0) = -0.001;
  f(2, 0) = 0.0015;
  f(1, 2) = 0.0008;
  std::vector<Case> cases;
  for (const bool large : {false, true}) {
    const Vec3 p = large ? kLargeP : kTable1P;
    const SkewAngles s = large ? kLargeSkew : kTable1Skew;
    const Vec3 o = large ? kLargeOffset : kTable1Offset;
    cases.push_back({"lower", lower_sensor(p, s, o)});
    cases.push_back({"upper", upper_sensor(p, s, o)});
    cases.push_back({"cross-talk", lower_sensor_with_cross_talk(p, s, f, o)});
    SensorResponse mounted = lower_sensor(p, s, o);
    mounted.matrix = mount * mounted.matrix;
    cases.push_back({"mounted", mounted});
  }
  return cases;
}

TEST(FitVectorTest, NoiselessRecoversEverySensorModelTo1e9) {
  for (const Case& c : noiseless_cases()) {
    SCOPED_TRACE(c.name);
    const FitReport r = fit_vector(simulate(c.sensor, shell(26, kF), 0.0, 1), {});
    EXPECT_LE(rel_err(r.linear.response, c.sensor.matrix), 1e-9);
    EXPECT_LE((r.linear.offset_EU - c.sensor.offset).cwiseAbs().maxCoeff(),
              1e-9 * c.sensor.offset.cwiseAbs().maxCoeff());
    const TriangularDecomposition lo = decompose_lower(c.sensor.matrix);
    const TriangularDecomposition up = decompose_upper(c.sensor.matrix);
    EXPECT_LE((r.linear.lower.p - lo.p).cwiseAbs().maxCoeff(), 1e-9);
    EXPECT_NEAR(r.linear.lower.skew.gamma1, lo.skew.gamma1, 1e-9);
    EXPECT_NEAR(r.linear.lower.skew.xi1, lo.skew.xi1, 1e-9);
    EXPECT_NEAR(r.linear.lower.skew.xi2, lo.skew.xi2, 1e-9);
    EXPECT_LE((r.linear.upper.p - up.p).cwiseAbs().maxCoeff(), 1e-9);
    EXPECT_NEAR(r.linear.upper.skew.gamma1, up.skew.gamma1, 1e-9);
    EXPECT_TRUE(testing::mat_near(r.linear.lower.rotation, lo.rotation, 1e-9));
    EXPECT_LE(r.scalar_residual_rms_nT, 1e-6);
  }
}

TEST(FitVectorTest, Table1LowerSensorGivesTable1Parameters) {
  const FitReport r =
      fit_vector(simulate(lower_sensor(kTable1P, kTable1Skew, kTable1Offset), shell(100, kF), 0.0, 1));
  EXPECT_TRUE(testing::vec_near(r.linear.lower.p, kTable1P, 1e-12));
  EXPECT_NEAR(r.linear.lower.skew.gamma1, kTable1Skew.gamma1, 1e-12);
  EXPECT_NEAR(r.linear.lower.gamma2, 1.0000010529, 1e-10);
  EXPECT_NEAR(r.linear.lower.xi3, 1.0000001991, 1e-10);
  EXPECT_NEAR(r.linear.psi_rad * kArcsecPerRad, 326.4, 0.05);
  EXPECT_LE(r.linear.facility_to_sensor_rad.norm(), 1e-12);
  EXPECT_NEAR(r.linear.olsen.s[0], 1.0 / kTable1P[0], 1e-12);
  // olsen1999: n12 = −sin u1 with n12 = −γ1/γ2 of the triad.
  EXPECT_NEAR(std::sin(r.linear.olsen.u[0]), kTable1Skew.gamma1 / 1.0000010529, 1e-10);
  EXPECT_EQ(r.linear.conventions[4].convention, Convention::olsen1999);
}

TEST(FitVectorTest, MountingRotationIsReportedFacilityToSensor) {
  const Vec3 rv(0.01, -0.02, 0.03);
  SensorResponse s = lower_sensor(kTable1P, kTable1Skew, kTable1Offset);
  s.matrix = rotation_from_vector(rv) * s.matrix;
  const FitReport r = fit_vector(simulate(s, shell(50, kF), 0.0, 1));
  EXPECT_TRUE(testing::vec_near(r.linear.facility_to_sensor_rad, -rv, 1e-12));
}

struct Errors {
  std::vector<double> scale_ppm, offset_nT, angle_arcsec;
};

double rms(const std::vector<double>& v) {
  return std::sqrt(std::inner_product(v.begin(), v.end(), v.begin(), 0.0) /
                   static_cast<double>(v.size()));
}

// Per-parameter errors and reported 1σ over seeds; checks RMS tolerances (× factor) and
// (if check_sigma) reported 1σ against the scatter within 25 %. Returns false if any RMS
// exceeds its tolerance (so a caller can assert failure).
bool monte_carlo(const SensorResponse& sensor, FitMethod method, bool robust, double outliers,
                 int seeds, double factor, bool check_sigma, int* max_iterations = nullptr) {
  // Orientation is compared only where the fit can see it.
  const TriangularDecomposition truth = decompose_lower(sensor.matrix);
  const int kParams = 12;
  std::vector<std::vector<double>> err(kParams), sig(kParams);
  for (int seed = 0; seed < seeds; ++seed) {
    std::vector<FitPoint> pts = simulate(sensor, shell(500, kF), 0.1, 1000 + static_cast<std::uint64_t>(seed));
    const int n_out = static_cast<int>(std::lround(outliers * static_cast<double>(pts.size())));
    std::mt19937_64 pick(static_cast<std::uint64_t>(seed));
    for (int i = 0; i < n_out; ++i) {
      FitPoint& p = pts[static_cast<std::size_t>(pick() % pts.size())];
      // +50 nT along the field: |B| seen by the sensor is 50 nT too large.
      p.output_EU = sensor.output_for_field(p.field_nT * (1.0 + 50.0 / kF)) +
                    (p.output_EU - sensor.output_for_field(p.field_nT));
    }
    FitOptions opt;
    opt.robust = robust;
    const FitReport r = fit(method, pts, 4, opt);
    if (max_iterations) *max_iterations = std::max(*max_iterations, r.iterations);
    const LinearCalibration& l = r.linear;
    for (int k = 0; k < 3; ++k) {
      err[k].push_back((l.lower.p[k] - truth.p[k]) / truth.p[k] * 1e6);
      sig[k].push_back(l.p_sigma[k] / truth.p[k] * 1e6);
      err[3 + k].push_back(l.offset_EU[k] - sensor.offset[k]);
      sig[3 + k].push_back(l.offset_sigma_EU[k]);
    }
    const Vec3 skew(l.lower.skew.gamma1 - truth.skew.gamma1, l.lower.skew.xi1 - truth.skew.xi1,
                    l.lower.skew.xi2 - truth.skew.xi2);
    const Vec3 rot = rotation_vector(l.lower.rotation * truth.rotation.transpose());
    for (int k = 0; k < 3; ++k) {
      err[6 + k].push_back(skew[k] * kArcsecPerRad);
      sig[6 + k].push_back(l.skew_sigma[k] * kArcsecPerRad);
      err[9 + k].push_back(rot[k] * kArcsecPerRad);
      sig[9 + k].push_back(l.rotation_sigma_rad[k] * kArcsecPerRad);
    }
  }
  const int n_checked = method == FitMethod::scalar ? 9 : 12;
  bool ok = true;
  for (int j = 0; j < n_checked; ++j) {
    const double tol = factor * (j < 3 ? kScalePpm : j < 6 ? kOffsetNt : kAngleArcsec);
    const double e = rms(err[static_cast<std::size_t>(j)]);
    if (e > tol) ok = false;
    if (check_sigma) {
      EXPECT_LE(e, tol) << "parameter " << j;
      const double mean_sigma =
          std::accumulate(sig[static_cast<std::size_t>(j)].begin(), sig[static_cast<std::size_t>(j)].end(), 0.0) / seeds;
      EXPECT_NEAR(mean_sigma / e, 1.0, 0.25) << "parameter " << j << ": reported 1σ " << mean_sigma
                                             << ", scatter " << e;
    }
  }
  return ok;
}

SensorResponse mounted_table1() {
  SensorResponse s = lower_sensor(kTable1P, kTable1Skew, kTable1Offset);
  s.matrix = rotation_from_vector(Vec3(0.002, 0.004, -0.003)) * s.matrix;
  return s;
}

TEST(FitVectorTest, NoiseMeetsToleranceAndSigmaMatchesScatter) {
  EXPECT_TRUE(monte_carlo(mounted_table1(), FitMethod::vector, true, 0.0, 100, 1.0, true));
}

TEST(FitVectorTest, PlainLeastSquaresAlsoMeetsTolerance) {
  EXPECT_TRUE(monte_carlo(mounted_table1(), FitMethod::vector, false, 0.0, 60, 1.0, true));
}

TEST(FitVectorTest, OutliersRobustWithinOneAndAHalfTolerancesPlainFails) {
  EXPECT_TRUE(monte_carlo(mounted_table1(), FitMethod::vector, true, 0.02, 40, 1.5, false));
  EXPECT_FALSE(monte_carlo(mounted_table1(), FitMethod::vector, false, 0.02, 40, 1.5, false));
}

TEST(FitVectorTest, CleanDataDownWeightThirteenPercentOfEachChannel) {
  // MATH.md §7.3. Each channel has its own Huber weights: on Gaussian noise each clips
  // P(|r| > 1.5σ) = 13.4 % of its residuals, and a point is down-weighted when any channel
  // clips it, 1 − 0.866³ = 35 % of the points. downweighted_points used to add the three
  // channels' counts: "38 of 100 points" for 3 × 13 %.
  const SensorResponse s = mounted_table1();
  constexpr int kRuns = 100;
  constexpr int kPoints = 100;
  double fraction = 0.0;
  double points = 0.0;
  for (int run = 0; run < kRuns; ++run) {
    const auto pts = simulate(s, shell(kPoints, kF), 0.1, 7000 + static_cast<std::uint64_t>(run));
    const FitReport r = fit_vector(pts);
    ASSERT_EQ(r.downweighted.size(), static_cast<std::size_t>(r.downweighted_points));
    ASSERT_TRUE(std::is_sorted(r.downweighted.begin(), r.downweighted.end()));
    fraction += r.downweighted_fraction / kRuns;
    points += static_cast<double>(r.downweighted_points) / (kRuns * kPoints);
    FitOptions plain;
    plain.robust = false;
    const FitReport p = fit_vector(pts, plain);
    EXPECT_EQ(p.downweighted_points, 0);
    EXPECT_EQ(p.downweighted_fraction, 0.0);
  }
  EXPECT_NEAR(fraction, 0.134, 0.015);
  EXPECT_NEAR(points, 1.0 - std::pow(1.0 - 0.134, 3), 0.03);

  // Outliers are among the down-weighted points.
  std::vector<FitPoint> pts = simulate(s, shell(kPoints, kF), 0.1, 7);
  const std::vector<std::size_t> bad{5, 40, 77};
  for (const std::size_t i : bad) pts[i].output_EU += Vec3(20.0, -20.0, 20.0);
  const FitReport r = fit_vector(pts);
  for (const std::size_t i : bad) {
    EXPECT_TRUE(std::binary_search(r.downweighted.begin(), r.downweighted.end(), i)) << i;
  }
}

TEST(FitScalarTest, RobustFitConvergesForEverySeedAt26Points) {
  // Issue 28: 0.4 % of the seeds did not converge in 50 iterations at 26 points: the Huber
  // weights of points near the threshold flipped from one iteration to the next (7 of these
  // 2000 seeds of truth set T1, σ = 0.1 nT).
  const SensorResponse s = lower_sensor(kTable1P, kTable1Skew, kTable1Offset);
  int refused = 0, most_iterations = 0;
  for (std::uint64_t seed = 1; seed <= 2000; ++seed) {
    try {
      const FitReport r = fit_scalar(simulate(s, shell(26, kF), 0.1, 50000 + seed));
      most_iterations = std::max(most_iterations, r.iterations);
      EXPECT_LE(rel_err(r.linear.response, s.matrix), 2e-5) << "seed " << seed;
    } catch (const FitRefused& e) {
      ++refused;
    }
  }
  std::printf("robust scalar fit, 26 points, 2000 seeds: %d refused, at most %d iterations\n",
              refused, most_iterations);
  EXPECT_EQ(refused, 0);
}

TEST(FitScalarTest, NoiselessConvergesFromIdentityTo1e9) {
  const SensorResponse s = lower_sensor(kLargeP, kLargeSkew, kLargeOffset);
  const FitReport r = fit_scalar(simulate(s, shell(26, kF), 0.0, 1));
  EXPECT_LE(r.iterations, 10);
  EXPECT_LE(rel_err(r.linear.response, s.matrix), 1e-9);
  EXPECT_LE((r.linear.offset_EU - kLargeOffset).cwiseAbs().maxCoeff(), 1e-9 * 1000.0);
  EXPECT_LE(r.scalar_residual_rms_nT, 1e-6);
  EXPECT_FALSE(r.linear.orientation_observable);
}

TEST(FitScalarTest, FivePercentScaleThousandNtOffsetOneDegreeSkewWithinTenIterations) {
  // calibration.md A5: from identity, to the A2 tolerances; 1σ against the scatter.
  const SensorResponse s = lower_sensor(kLargeP, {1.0 * kDeg, -0.6 * kDeg, 0.8 * kDeg}, kLargeOffset);
  int iterations = 0;
  EXPECT_TRUE(monte_carlo(s, FitMethod::scalar, true, 0.0, 50, 1.0, true, &iterations));
  EXPECT_LE(iterations, 10);
  EXPECT_GE(iterations, 3);
}

TEST(FitScalarTest, RotatedSensorGivesTheTriangularFactor) {
  SensorResponse s = mounted_table1();
  const FitReport r = fit_scalar(simulate(s, shell(40, kF), 0.0, 1));
  const TriangularDecomposition lo = decompose_lower(s.matrix);
  EXPECT_LE((r.linear.lower.p - lo.p).cwiseAbs().maxCoeff(), 1e-10);
  EXPECT_NEAR(r.linear.lower.skew.xi2, lo.skew.xi2, 1e-10);
  EXPECT_TRUE(testing::mat_near(r.linear.lower.rotation, Mat3::Identity(), 1e-12));
}

TEST(FitScalarTest, ReportsTheFullCovariance) {
  const SensorResponse s = lower_sensor(kTable1P, kTable1Skew, kTable1Offset);
  const FitReport r = fit_scalar(simulate(s, shell(500, kF), 0.1, 11));
  ASSERT_EQ(r.covariance.rows(), 9);
  ASSERT_EQ(r.covariance.cols(), 9);
  ASSERT_EQ(r.covariance_parameters.size(), 9U);
  EXPECT_EQ(r.covariance_parameters[0], "O1");
  EXPECT_EQ(r.covariance_parameters[3], "s1");
  EXPECT_EQ(r.covariance_parameters[8], "u3");
  EXPECT_LE((r.covariance - r.covariance.transpose()).cwiseAbs().maxCoeff(),
            1e-12 * r.covariance.cwiseAbs().maxCoeff());
  EXPECT_EQ(Eigen::LLT<Eigen::MatrixXd>(r.covariance).info(), Eigen::Success);
  // Its diagonal is the reported 1σ of O, s and u (the §1.1 convention).
  for (int k = 0; k < 3; ++k) {
    EXPECT_NEAR(std::sqrt(r.covariance(k, k)) / r.linear.offset_sigma_EU[k], 1.0, 1e-6);
    EXPECT_NEAR(std::sqrt(r.covariance(3 + k, 3 + k)) / r.linear.olsen.s_sigma[k], 1.0, 1e-4);
    EXPECT_NEAR(std::sqrt(r.covariance(6 + k, 6 + k)) / r.linear.olsen.u_sigma[k], 1.0, 1e-4);
  }
  const auto values = report_values(r);
  const auto cov = std::find_if(values.begin(), values.end(),
                                [](const ReportValue& v) { return v.name == "covariance"; });
  ASSERT_NE(cov, values.end());
  EXPECT_EQ(cov->values.size(), 81U);
  EXPECT_DOUBLE_EQ(cov->values[3 * 9 + 3], r.covariance(3, 3));

  // The vector fit's, per channel (O_k, M_k1..3), block-diagonal.
  const FitReport v = fit_vector(simulate(s, shell(100, kF), 0.1, 12));
  ASSERT_EQ(v.covariance.rows(), 12);
  EXPECT_EQ(v.covariance_parameters[1], "M11");
  EXPECT_NEAR(std::sqrt(v.covariance(4, 4)) / v.linear.offset_sigma_EU[1], 1.0, 1e-6);
  EXPECT_EQ(v.covariance(0, 4), 0.0);
}

TEST(FitScalarTest, ReportedSigmaMatchesMonteCarloScatterPlainAndRobust) {
  // MATH.md §7.3: 300 runs of 100 points, σ = 0.1 nT, Gaussian. Pooled over the three offsets
  // (and, separately, over all nine parameters) the mean reported 1σ matches the RMS scatter
  // to ±5 %; one parameter alone scatters by 1/√600 ≈ 4 % over 300 runs, which is how a single
  // offset could appear 8 % low. Before Huber's K factor the robust fit's pooled ratio was 0.98
  // (10 000 runs: 0.987 on the offsets, plain LS 1.004); now 1.00.
  const SensorResponse s = lower_sensor(kTable1P, kTable1Skew, kTable1Offset);
  const TriangularDecomposition truth = decompose_lower(s.matrix);
  const Vec3 u_true = convention_parameters(Convention::olsen1999, truth.triad());
  constexpr int kRuns = 300;
  constexpr int kPoints = 100;
  for (const bool robust : {false, true}) {
    SCOPED_TRACE(robust ? "robust" : "plain");
    std::array<double, 9> err2{};
    std::array<double, 9> sigma{};
    int downweighted = 0;
    for (int run = 0; run < kRuns; ++run) {
      FitOptions opt;
      opt.robust = robust;
      const FitReport r = fit_scalar(
          simulate(s, shell(kPoints, kF), 0.1, 5000 + static_cast<std::uint64_t>(run)), opt);
      downweighted += r.downweighted_points;
      const OlsenParameters& o = r.linear.olsen;
      for (std::size_t k = 0; k < 3; ++k) {
        const auto c = static_cast<Eigen::Index>(k);
        const std::array<double, 3> e{r.linear.offset_EU[c] - kTable1Offset[c],
                                      o.s[c] - 1.0 / truth.p[c], o.u[c] - u_true[c]};
        const std::array<double, 3> sg{r.linear.offset_sigma_EU[c], o.s_sigma[c], o.u_sigma[c]};
        for (std::size_t t = 0; t < 3; ++t) {
          err2[3 * t + k] += e[t] * e[t] / kRuns;
          sigma[3 * t + k] += sg[t] / kRuns;
        }
      }
    }
    const double offsets =
        (sigma[0] + sigma[1] + sigma[2]) / 3.0 / std::sqrt((err2[0] + err2[1] + err2[2]) / 3.0);
    double z2 = 0.0;
    for (std::size_t j = 0; j < 9; ++j) z2 += err2[j] / (sigma[j] * sigma[j]) / 9.0;
    EXPECT_NEAR(offsets, 1.0, 0.05);
    EXPECT_NEAR(1.0 / std::sqrt(z2), 1.0, 0.05);
    // Clean Gaussian data: P(|r| > 1.5σ) = 13.4 %.
    const double fraction = static_cast<double>(downweighted) / (kRuns * kPoints);
    if (robust) {
      EXPECT_NEAR(fraction, 0.134, 0.02);
    } else {
      EXPECT_EQ(downweighted, 0);
    }
  }
}

TEST(FitScalarTest, OutliersRobustWithinOneAndAHalfTolerancesPlainFails) {
  const SensorResponse s = lower_sensor(kTable1P, kTable1Skew, kTable1Offset);
  EXPECT_TRUE(monte_carlo(s, FitMethod::scalar, true, 0.02, 30, 1.5, false));
  EXPECT_FALSE(monte_carlo(s, FitMethod::scalar, false, 0.02, 30, 1.5, false));
}

// E_k = O_k + M_k·B + Bᵀ Q_k B.
std::vector<FitPoint> quadratic_points(const SensorResponse& s, const std::array<Mat3, 3>& q,
                                       const std::vector<Vec3>& fields) {
  std::vector<FitPoint> pts = simulate(s, fields, 0.0, 1);
  for (FitPoint& p : pts) {
    for (int k = 0; k < 3; ++k) p.output_EU[k] += p.field_nT.dot(q[k] * p.field_nT);
  }
  return pts;
}

std::array<Mat3, 3> injected_q() {
  std::array<Mat3, 3> q;
  q[0] << 1.0, 0.3, -0.2, 0.3, 0.5, 0.1, -0.2, 0.1, 0.8;
  q[1] << -0.4, 0.2, 0.0, 0.2, 0.9, -0.3, 0.0, -0.3, 0.6;
  q[2] << 0.7, -0.1, 0.4, -0.1, 0.2, 0.2, 0.4, 0.2, -0.5;
  for (Mat3& m : q) m *= 1e-9;  // 1e-9 /nT: 2.5 nT at 50 µT
  return q;
}

TEST(FitThinShellTest, LinearSensorNoiselessTo1e9) {
  const SensorResponse s = lower_sensor(kLargeP, kLargeSkew, kLargeOffset);
  std::vector<Vec3> fields;
  for (const Vec3& d : gauss_legendre_directions(4)) fields.push_back(d * kF);
  const FitReport r = fit_thin_shell(simulate(s, fields, 0.0, 1), 4);
  EXPECT_LE(rel_err(r.linear.response, s.matrix), 1e-9);
  EXPECT_LE((r.linear.offset_EU - kLargeOffset).cwiseAbs().maxCoeff(), 1e-6);
  ASSERT_TRUE(r.thin_shell);
  EXPECT_FALSE(r.thin_shell->separated);
  EXPECT_LE(r.thin_shell->shells[0].rms_by_degree[2].maxCoeff(), 1e-6);
}

TEST(FitThinShellTest, TwoShellsSeparateQuadraticNonLinearityOneShellIsBiased) {
  const SensorResponse s = lower_sensor(kTable1P, kTable1Skew, kTable1Offset);
  const auto q = injected_q();
  std::vector<Vec3> fields = shell(90, kF);
  for (const Vec3& b : shell(90, kF / 2.0)) fields.push_back(b);
  const FitReport two = fit_thin_shell(quadratic_points(s, q, fields), 4);
  ASSERT_TRUE(two.thin_shell && two.thin_shell->separated);
  EXPECT_LE((two.linear.offset_EU - kTable1Offset).cwiseAbs().maxCoeff(), 1e-6);
  EXPECT_LE(rel_err(two.linear.response, s.matrix), 1e-9);
  for (int k = 0; k < 3; ++k) {
    EXPECT_NEAR(two.thin_shell->even_nonlinearity[k], q[static_cast<std::size_t>(k)].trace() / 3.0, 1e-15);
    // The whole Q_k: trace from the two shells' a00, the rest from the degree-2 coefficients.
    EXPECT_TRUE(
        testing::mat_near(two.thin_shell->quadratic_nonlinearity[static_cast<std::size_t>(k)],
                          q[static_cast<std::size_t>(k)], 1e-15));
  }
  EXPECT_GT(two.thin_shell->shells[1].rms_by_degree[2].minCoeff(), 0.1);

  const FitReport one = fit_thin_shell(quadratic_points(s, q, shell(90, kF)), 4);
  for (int k = 0; k < 3; ++k) {
    const double bias = kF * kF * q[static_cast<std::size_t>(k)].trace() / 3.0;
    EXPECT_GT(std::abs(bias), 0.3);
    EXPECT_NEAR(one.linear.offset_EU[k] - kTable1Offset[k], bias, 1e-6);
  }
}

// calibration.md A12 with outliers: Table 1 sensor plus E_k += Bᵀ Q_k B (|Q| ≈ 1e-9 /nT) and a
// cubic E_k += κ_k B_k³ (up to 2.5 nT), σ = 0.05 nT, two shells of 90 Fibonacci directions (the
// 45-point degree-4 grid oversampled twice) at 20 000 and 50 000 nT, and 4 of the 180 points
// 20 nT off in one or all channels. Returns the worst channel's ‖Q̂_k − Q_k‖/‖Q_k‖.
double a12_quadratic_error(bool robust, std::uint64_t seed, FitReport* out = nullptr,
                           std::vector<std::size_t>* outliers = nullptr) {
  const SensorResponse s = lower_sensor(kTable1P, kTable1Skew, kTable1Offset);
  const auto q = injected_q();
  const Vec3 kappa(2e-14, -1e-14, 1.5e-14);
  std::vector<Vec3> fields = shell(90, 20000.0);
  for (const Vec3& b : shell(90, kF)) fields.push_back(b);
  std::vector<FitPoint> pts = quadratic_points(s, q, fields);
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> n(0.0, 0.05);
  for (FitPoint& p : pts) {
    for (int k = 0; k < 3; ++k) p.output_EU[k] += kappa[k] * std::pow(p.field_nT[k], 3);
    p.output_EU += Vec3(n(rng), n(rng), n(rng));
  }
  const std::vector<std::size_t> bad{3, 61, 100, 157};
  pts[3].output_EU += Vec3(20.0, 20.0, 20.0);
  pts[61].output_EU[2] -= 20.0;
  pts[100].output_EU[0] += 20.0;
  pts[157].output_EU += Vec3(-20.0, 20.0, -20.0);
  FitOptions opt;
  opt.robust = robust;
  const FitReport r = fit_thin_shell(pts, 4, opt);
  double worst = 0.0;
  for (std::size_t k = 0; k < 3; ++k) {
    worst = std::max(worst, (r.thin_shell->quadratic_nonlinearity[k] - q[k]).norm() / q[k].norm());
  }
  if (out) *out = r;
  if (outliers) *outliers = bad;
  return worst;
}

TEST(FitThinShellTest, RobustTwoShellsRecoverQuadraticWithinFivePercentDespiteOutliers) {
  FitReport r;
  std::vector<std::size_t> bad;
  const double err = a12_quadratic_error(true, 21, &r, &bad);
  EXPECT_LE(err, 0.05);
  ASSERT_TRUE(r.thin_shell && r.thin_shell->separated);
  for (const std::size_t i : bad) {
    EXPECT_TRUE(std::binary_search(r.downweighted.begin(), r.downweighted.end(), i)) << i;
  }
  EXPECT_GT(r.iterations, 1);
  EXPECT_NEAR(r.downweighted_fraction, 0.134, 0.03);
  // The degree-0/1 part stays at the noise floor.
  EXPECT_LE((r.linear.offset_EU - kTable1Offset).cwiseAbs().maxCoeff(), 0.03);
  EXPECT_LE(rel_err(r.linear.response, lower_sensor(kTable1P, kTable1Skew, kTable1Offset).matrix),
            2e-6);
  // Plain least squares is pulled off by the same outliers (guards the reweighting).
  EXPECT_GT(a12_quadratic_error(false, 21), 0.05);
  // Over seeds, the robust fit holds.
  for (std::uint64_t seed = 22; seed < 27; ++seed) EXPECT_LE(a12_quadratic_error(true, seed), 0.05);
}

TEST(FitThinShellTest, QuadraticNonLinearityCarriesA1SigmaThatMatchesItsScatter) {
  // Issue 28: Q with its 1σ. Table 1 sensor with the injected Q, σ = 0.05 nT, two shells of 90
  // directions at 20 000 and 50 000 nT, 200 seeds: per element of every Q_k, the RMS error
  // against the mean reported 1σ.
  const SensorResponse s = lower_sensor(kTable1P, kTable1Skew, kTable1Offset);
  const auto q = injected_q();
  std::vector<Vec3> fields = shell(90, 20000.0);
  for (const Vec3& b : shell(90, kF)) fields.push_back(b);
  std::array<Mat3, 3> sum_e2{Mat3::Zero(), Mat3::Zero(), Mat3::Zero()};
  std::array<Mat3, 3> sum_sigma{Mat3::Zero(), Mat3::Zero(), Mat3::Zero()};
  constexpr int kRuns = 200;
  for (int run = 0; run < kRuns; ++run) {
    std::vector<FitPoint> pts = quadratic_points(s, q, fields);
    std::mt19937_64 rng(90000 + static_cast<std::uint64_t>(run));
    std::normal_distribution<double> n(0.0, 0.05);
    for (FitPoint& p : pts) p.output_EU += Vec3(n(rng), n(rng), n(rng));
    const FitReport r = fit_thin_shell(pts, 4);
    for (std::size_t k = 0; k < 3; ++k) {
      sum_e2[k] += (r.thin_shell->quadratic_nonlinearity[k] - q[k]).cwiseAbs2();
      sum_sigma[k] += r.thin_shell->quadratic_nonlinearity_sigma[k];
    }
  }
  double lo = 1e9, hi = 0.0;
  for (std::size_t k = 0; k < 3; ++k) {
    const Mat3 ratio = (sum_sigma[k] / kRuns).cwiseQuotient((sum_e2[k] / kRuns).cwiseSqrt());
    lo = std::min(lo, ratio.minCoeff());
    hi = std::max(hi, ratio.maxCoeff());
  }
  std::printf("thin-shell Q, %d runs: reported 1σ / scatter %.2f .. %.2f over the 27 elements\n",
              kRuns, lo, hi);
  EXPECT_GT(lo, 0.75);
  EXPECT_LT(hi, 1.33);
}

TEST(FitThinShellTest, NoiseOnTwoShellsMeetsTwiceTheTolerance) {
  // Two shells cost precision (calibration.md §6.2); the linear part stays unbiased.
  const SensorResponse s = lower_sensor(kTable1P, kTable1Skew, kTable1Offset);
  const auto q = injected_q();
  std::vector<double> off;
  for (int seed = 0; seed < 20; ++seed) {
    std::vector<Vec3> fields = shell(500, kF);
    for (const Vec3& b : shell(500, kF / 2.0)) fields.push_back(b);
    std::vector<FitPoint> pts = quadratic_points(s, q, fields);
    std::mt19937_64 rng(static_cast<std::uint64_t>(seed));
    std::normal_distribution<double> n(0.0, 0.1);
    for (FitPoint& p : pts) p.output_EU += Vec3(n(rng), n(rng), n(rng));
    const FitReport r = fit_thin_shell(pts, 4);
    for (int k = 0; k < 3; ++k) off.push_back(r.linear.offset_EU[k] - kTable1Offset[k]);
  }
  EXPECT_LE(rms(off), 2.0 * kOffsetNt);
}

TEST(FitThinShellTest, DefaultDegreeFollowsWhatTheDirectionsSupport) {
  // A Gauss–Legendre grid of degree 3 (28 points) cannot separate degree 4: with the field as
  // read back (here 0.5 nT off the grid) its design is not exactly singular (condition number
  // 4.6e4), and a degree-4 fit used to report rms_degree4 of hundreds of EU without a warning. Without a degree the fit takes 3 and says why.
  const SensorResponse s = lower_sensor(kTable1P, kTable1Skew, kTable1Offset);
  std::mt19937_64 rng(7);
  std::normal_distribution<double> n(0.0, 0.5);
  std::vector<Vec3> fields;
  for (const Vec3& d : gauss_legendre_directions(3)) fields.push_back(d * kF + Vec3(n(rng), n(rng), n(rng)));
  const std::vector<FitPoint> pts = simulate(s, fields, 0.05, 3);
  const FitReport r = fit(FitMethod::thin_shell, pts);
  ASSERT_TRUE(r.thin_shell);
  EXPECT_EQ(r.thin_shell->degree, 3);
  EXPECT_FALSE(r.thin_shell->requested_degree);
  EXPECT_NE(r.thin_shell->degree_note.find("not 4"), std::string::npos) << r.thin_shell->degree_note;
  EXPECT_NE(r.thin_shell->degree_note.find("condition number"), std::string::npos);
  EXPECT_EQ(r.thin_shell->shells[0].rms_by_degree.size(), 4U);
  EXPECT_LE(r.thin_shell->shells[0].rms_by_degree[3].maxCoeff(), 0.1);
  EXPECT_LE(r.thin_shell->shells[0].condition_number, 2.0);
  EXPECT_LE(rel_err(r.linear.response, s.matrix), 1e-5);

  // Asked for degree 4, it refuses and names the degree these directions support.
  try {
    fit_thin_shell(pts, 4);
    ADD_FAILURE() << "degree 4 on a degree-3 grid was not refused";
  } catch (const FitRefused& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("condition number"), std::string::npos) << what;
    EXPECT_NE(what.find("support degree 3"), std::string::npos) << what;
  }
  EXPECT_NO_THROW(fit_thin_shell(pts, 3));

  // Too few points for degree 4 (26 needed): the default takes 3, a request for 4 is refused.
  const auto few = simulate(s, shell(20, kF), 0.05, 1);
  const FitReport r3 = fit_thin_shell(few, std::nullopt);
  EXPECT_EQ(r3.thin_shell->degree, 3);
  EXPECT_NE(r3.thin_shell->degree_note.find("fewer than the 26 points"), std::string::npos)
      << r3.thin_shell->degree_note;
  EXPECT_THROW(fit_thin_shell(few, 4), FitRefused);

  // A good design keeps degree 4, with no note.
  std::vector<Vec3> gl4;
  for (const Vec3& d : gauss_legendre_directions(4)) gl4.push_back(d * kF);
  const FitReport r4 = fit(FitMethod::thin_shell, simulate(s, gl4, 0.05, 1));
  EXPECT_EQ(r4.thin_shell->degree, 4);
  EXPECT_TRUE(r4.thin_shell->degree_note.empty());
  EXPECT_LE(r4.thin_shell->shells[0].condition_number, kMaxHarmonicCondition);
}

TEST(FitThinShellTest, HemisphereIsRefusedAtDegreeFourAndFittedLower) {
  // A hemisphere's design: condition number 390 at degree 4, 77 at degree 3.
  std::vector<Vec3> fields;
  for (const Vec3& d : fibonacci_directions(1000)) {
    if (d.z() >= 0.0) fields.push_back(d * kF);
  }
  const auto pts = simulate(lower_sensor(kTable1P, kTable1Skew, kTable1Offset), fields, 0.05, 1);
  EXPECT_THROW(fit_thin_shell(pts, 4), FitRefused);
  const FitReport r = fit_thin_shell(pts, std::nullopt);
  EXPECT_EQ(r.thin_shell->degree, 3);
  EXPECT_GT(r.thin_shell->shells[0].condition_number, 50.0);
}

TEST(FitRefusalTest, PlanarSweepIsRefused) {
  std::vector<Vec3> fields;
  for (int i = 0; i < 60; ++i) {
    const double a = 2.0 * 3.141592653589793 * i / 60.0;
    fields.emplace_back(kF * std::cos(a), kF * std::sin(a), 0.0);
  }
  const auto pts = simulate(lower_sensor(kTable1P, kTable1Skew, kTable1Offset), fields, 0.1, 1);
  EXPECT_THROW(fit_vector(pts), FitRefused);
  EXPECT_THROW(fit_scalar(pts), FitRefused);
  EXPECT_THROW(fit_thin_shell(pts, 2), FitRefused);
}

TEST(FitRefusalTest, FiveDegreeCapIsRefusedThirtyDegreeCapAccepted) {
  auto cap = [](double half_angle) {
    std::vector<Vec3> f;
    for (const Vec3& d : fibonacci_directions(20000)) {
      if (d.z() >= std::cos(half_angle)) f.push_back(d * kF);
    }
    return f;
  };
  const SensorResponse s = lower_sensor(kTable1P, kTable1Skew, kTable1Offset);
  const auto small = simulate(s, cap(5.0 * kDeg), 0.1, 1);
  ASSERT_GE(small.size(), 13U);
  EXPECT_THROW(fit_vector(small), FitRefused);
  EXPECT_THROW(fit_scalar(small), FitRefused);
  EXPECT_NO_THROW(fit_vector(simulate(s, cap(30.0 * kDeg), 0.1, 1)));
}

TEST(FitRefusalTest, TooFewPointsAreRefused) {
  const SensorResponse s = lower_sensor(kTable1P, kTable1Skew, kTable1Offset);
  EXPECT_THROW(fit_vector(simulate(s, shell(11, kF), 0.0, 1)), FitRefused);
  EXPECT_THROW(fit_scalar(simulate(s, shell(9, kF), 0.0, 1)), FitRefused);
  EXPECT_THROW(fit_thin_shell(simulate(s, shell(25, kF), 0.0, 1), 4), FitRefused);
  EXPECT_THROW(fit_thin_shell(simulate(s, shell(40, kF), 0.0, 1), 5), ModelError);
}

TEST(FitRefusalTest, ReversedChannelIsRefused) {
  SensorResponse s = lower_sensor(kTable1P, kTable1Skew, kTable1Offset);
  s.matrix.col(1) *= -1.0;
  EXPECT_THROW(fit_vector(simulate(s, shell(40, kF), 0.0, 1)), FitRefused);
}

TEST(FitReportTest, ValuesNameEveryConventionInArcsec) {
  const FitReport r = fit(FitMethod::vector,
                          simulate(lower_sensor(kTable1P, kTable1Skew, kTable1Offset), shell(40, kF), 0.0, 1));
  const auto values = report_values(r);
  auto find = [&](const std::string& name) {
    return std::find_if(values.begin(), values.end(), [&](const ReportValue& v) { return v.name == name; });
  };
  ASSERT_NE(find("lower.p"), values.end());
  EXPECT_NEAR(find("lower.p")->values[1], kTable1P[1], 1e-12);
  ASSERT_NE(find("conventions.olsen1999"), values.end());
  EXPECT_EQ(find("conventions.olsen1999")->unit, "arcsec");
  EXPECT_NEAR(find("psi")->values[0], 326.4, 0.05);
  EXPECT_EQ(to_string(FitMethod::thin_shell), "thin-shell");
}

TEST(DirectionsTest, FibonacciAndGaussLegendreSets) {
  const auto fib = fibonacci_directions(500);
  ASSERT_EQ(fib.size(), 500U);
  for (const Vec3& d : fib) EXPECT_NEAR(d.norm(), 1.0, 1e-15);
  EXPECT_NEAR(fib[0].z(), 1.0 - 1.0 / 500.0, 1e-15);
  const auto gl = gauss_legendre_directions(4);
  ASSERT_EQ(gl.size(), 45U);
  // The 5 GL colatitudes: z = 0 is the middle node for an odd count.
  EXPECT_NEAR(gl[2 * 9].z(), 0.0, 1e-15);
  EXPECT_NEAR(gl[0].z(), 0.9061798459386640, 1e-14);
  EXPECT_THROW(fibonacci_directions(0), ModelError);
}

TEST(DirectionsTest, SphericalHarmonicsAreOrthonormalOnTheSphere) {
  const int l = 4;
  const int n = harmonic_count(l);
  Eigen::MatrixXd gram = Eigen::MatrixXd::Zero(n, n);
  std::vector<double> y(static_cast<std::size_t>(n));
  const auto dirs = fibonacci_directions(20000);
  for (const Vec3& d : dirs) {
    real_spherical_harmonics(d, l, y);
    const Eigen::Map<Eigen::VectorXd> v(y.data(), n);
    gram += v * v.transpose();
  }
  gram /= static_cast<double>(dirs.size());
  EXPECT_LE((gram - Eigen::MatrixXd::Identity(n, n)).cwiseAbs().maxCoeff(), 2e-3);
  real_spherical_harmonics(Vec3(0.6, 0.0, 0.8), 1, y);
  EXPECT_NEAR(y[static_cast<std::size_t>(harmonic_index(1, 1))], std::sqrt(3.0) * 0.6, 1e-15);
}

TEST(DirectionsTest, SerpentineOrderIsAPermutationWithShortSteps) {
  std::vector<Vec3> pts = shell(500, kF);
  for (const Vec3& b : shell(200, kF / 2.0)) pts.push_back(b);
  const auto order = serpentine_order(pts);
  std::vector<std::size_t> sorted = order;
  std::sort(sorted.begin(), sorted.end());
  std::vector<std::size_t> ident(pts.size());
  std::iota(ident.begin(), ident.end(), std::size_t{0});
  EXPECT_EQ(sorted, ident);
  EXPECT_GE(pts[order.front()].norm(), 0.0);
  EXPECT_NEAR(pts[order.front()].norm(), kF / 2.0, 1e-6);  // the smaller shell first
  const double natural = path_length(pts, ident);
  const double serp = path_length(pts, order);
  EXPECT_LT(serp, 0.2 * natural) << serp << " vs " << natural;
}

}  // namespace
}  // namespace coil::model
