// The coil fits under background drift and poor designs (issue 28; MATH.md §7.10): the drift
// polynomial, the sweep's zero-field points and two-pass order, the χ² and floor warnings.
// Each scene has a hidden coil truth drawn per seed, as on the simulated facility.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numbers>
#include <random>
#include <string>
#include <vector>

#include "coil/model/coil_fit.hpp"
#include "coil/model/coil_system.hpp"
#include "coil/model/directions.hpp"
#include "coil/model/sensor.hpp"
#include "model_test_util.hpp"

// A namespace of its own: the unity build compiles this file in one unit with the others.
namespace coil::model::coil_drift_test {
namespace {

constexpr double kAs = 1.0 / testing::kArcsecPerRad;
constexpr double kF = 50000.0;   // total field on the shell, nT
constexpr double kSigma = 0.05;  // noise of one point's mean, nT
constexpr int kN = 400;          // shell points
constexpr int kZeroEvery = 20;   // a zero-field point after every 20 shell points
constexpr double kPointS = 1.0;  // one point every second

// The coil-scalar floors of MATH.md §7.8 for N points, σ, F: relative scale √(6/N)·σ/F (exact
// on a sphere; calibration.md §6.1's √(5/N) is its 10 % approximation), angles √(15/N)·σ/F
// (rad), and the background's coupled floor.
const double kScaleFloor = std::sqrt(6.0 / kN) * kSigma / kF;
const double kAngleFloor = std::sqrt(15.0 / kN) * kSigma / kF;

double background_floor(int i, const Vec3& background_nT) {
  const Vec3 b = background_nT / kF;
  double v = 3.0 + 6.0 * b[i] * b[i];
  for (int j = i + 1; j < 3; ++j) v += 15.0 * b[j] * b[j];
  return std::sqrt(v / kN) * kSigma;
}

// config/sim.json's coil.
CoilSystem configured_coil() {
  return CoilSystem(Triad::from_skew({25.0 * kAs, -12.0 * kAs, 18.0 * kAs}),
                    Vec3(10000.0, 10000.0, 10000.0), Vec3(18000.0, 1500.0, 44000.0));
}

struct Truth {
  CoilSystem coil;
  Vec3 drift_nT_per_s;
};

// Scales 0.1–0.3 % off, each skew term 50–300″ off, the background up to 5 nT off, a drift of
// `rate` nT/s in a random direction: drawn from the seed, unknown to the fit.
Truth hidden_truth(std::uint64_t seed, double rate) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  auto signed_in = [&](double lo, double hi) {
    const double v = lo + (hi - lo) * u(rng);
    return u(rng) < 0.5 ? -v : v;
  };
  const CoilSystem c = configured_coil();
  Vec3 scale;
  for (int i = 0; i < 3; ++i) scale[i] = c.scale_nT_per_A()[i] * (1.0 + signed_in(1e-3, 3e-3));
  const SkewAngles s = c.triad().skew();
  const SkewAngles skew{s.gamma1 + signed_in(50, 300) * kAs, s.xi1 + signed_in(50, 300) * kAs,
                        s.xi2 + signed_in(50, 300) * kAs};
  const Vec3 background = c.background_nT() + testing::random_vec(rng, 5.0);
  const Vec3 dir = testing::random_vec(rng, 1.0).normalized();
  return {CoilSystem(Triad::from_skew(skew), scale, background), rate * dir};
}

// A sweep's plan as the daemon makes it: a zero point, the shell in `passes` interleaved
// passes with a zero point after every kZeroEvery, a zero point at the end; kPointS apart.
struct Planned {
  Vec3 target_nT;
  double t_s;
};

std::vector<Planned> plan(const std::vector<Vec3>& fields, int passes, bool zeros) {
  std::vector<Planned> out;
  auto add = [&out](const Vec3& b) {
    out.push_back({b, kPointS * static_cast<double>(out.size())});
  };
  if (zeros) add(Vec3::Zero());
  int since = 0;
  for (std::size_t k : interleaved_order(fields, passes)) {
    add(fields[k]);
    if (zeros && ++since == kZeroEvery) {
      add(Vec3::Zero());
      since = 0;
    }
  }
  if (zeros && since != 0) add(Vec3::Zero());
  return out;
}

std::vector<Vec3> sphere(int n) {
  std::vector<Vec3> out;
  for (const Vec3& d : fibonacci_directions(n)) out.push_back(d * kF);
  return out;
}

// The field at the coil centre: the true coil's, plus the drift since the sweep started.
Vec3 true_field(const Truth& truth, const Vec3& currents, double t_s) {
  return truth.coil.field_from(currents) + truth.drift_nT_per_s * t_s;
}

// The shell points only: at a zero-field point |B| is a few nT, on the cone point of |B| where
// the model is not differentiable (the configured coil models exactly 0 there), and it would
// see one component of the drift only (MATH.md §7.10).
std::vector<CoilScalarPoint> scalar_sweep(const Truth& truth, const std::vector<Planned>& p,
                                          std::uint64_t seed) {
  std::mt19937_64 rng(seed * 7919 + 1);
  std::normal_distribution<double> n(0.0, kSigma);
  std::vector<CoilScalarPoint> out;
  for (const Planned& q : p) {
    if (q.target_nT.isZero()) continue;
    const Vec3 current = configured_coil().currents_for(q.target_nT);
    out.push_back({current, true_field(truth, current, q.t_s).norm() + n(rng), q.t_s, kSigma});
  }
  return out;
}

// |error|/floor per parameter (kCoilScalarParameters order); the background is the true one
// at the fit's reference time.
Eigen::Matrix<double, 9, 1> floor_ratios(const CoilScalarFit& f, const Truth& truth) {
  Eigen::Matrix<double, 9, 1> r;
  const Vec3 bg = truth.coil.background_nT() + truth.drift_nT_per_s * f.drift.reference_t_s;
  const SkewAngles t = truth.coil.triad().skew();
  for (int i = 0; i < 3; ++i) {
    r[i] = std::abs(f.scale_nT_per_A[i] / truth.coil.scale_nT_per_A()[i] - 1.0) / kScaleFloor;
    r[6 + i] = std::abs(f.background_nT[i] - bg[i]) / background_floor(i, bg);
  }
  r[3] = std::abs(f.axes.skew.gamma1 - t.gamma1) / kAngleFloor;
  r[4] = std::abs(f.axes.skew.xi1 - t.xi1) / kAngleFloor;
  r[5] = std::abs(f.axes.skew.xi2 - t.xi2) / kAngleFloor;
  return r;
}

std::string joined(const std::vector<std::string>& w) {
  std::string s;
  for (const auto& x : w) s += x + "\n";
  return s;
}

TEST(CoilScalarDriftTest, DriftModelAndZeroPointsKeepEveryParameterWithinThreeFloors) {
  for (const double rate : {0.05, 0.5}) {
    Eigen::Matrix<double, 9, 1> worst = Eigen::Matrix<double, 9, 1>::Zero();
    double worst_drift_sigmas = 0.0;
    for (std::uint64_t seed = 1; seed <= 5; ++seed) {
      const Truth truth = hidden_truth(seed, rate);
      auto points = scalar_sweep(truth, plan(sphere(kN), 2, true), seed);
      // Each point's 1σ as the daemon has it, from 4 samples: σ·√(χ²₃/3), 3 degrees of freedom.
      std::mt19937_64 rng(seed);
      std::chi_squared_distribution<double> chi3(3.0);
      for (auto& p : points) p.sigma_nT = kSigma * std::sqrt(chi3(rng) / 3.0);
      const CoilScalarFit f = fit_coil_scalar(points, configured_coil(), {}, 1);
      const auto r = floor_ratios(f, truth);
      for (int j = 0; j < 9; ++j) {
        worst[j] = std::max(worst[j], r[j]);
        EXPECT_LE(r[j], 3.0) << kCoilScalarParameters[static_cast<std::size_t>(j)] << ", " << rate
                             << " nT/s, seed " << seed;
      }
      ASSERT_EQ(f.drift.coefficients.size(), 1u);
      const Vec3 drift_error = f.drift.coefficients[0] - truth.drift_nT_per_s;
      for (int i = 0; i < 3; ++i) {
        const double z = std::abs(drift_error[i]) / f.drift.coefficients_sigma[0][i];
        worst_drift_sigmas = std::max(worst_drift_sigmas, z);
        EXPECT_LE(z, 3.0) << "drift " << i << ", " << rate << " nT/s, seed " << seed;
        // The rate is known to ~1e-4 nT/s: the zero points and two passes pin it down.
        EXPECT_LE(f.drift.coefficients_sigma[0][i], 2e-4);
      }
      EXPECT_TRUE(f.warnings.empty()) << joined(f.warnings);
      ASSERT_TRUE(f.chi_square);
      EXPECT_GE(f.chi_square->probability, kMinChiSquareProbability);
    }
    std::printf("coil-scalar, drift %.2f nT/s, 5 hidden truths, worst |error|/floor:", rate);
    for (int j = 0; j < 9; ++j)
      std::printf(" %s %.2f", kCoilScalarParameters[static_cast<std::size_t>(j)].data(), worst[j]);
    std::printf("; drift rate worst %.2f sigma\n", worst_drift_sigmas);
  }
}

TEST(CoilScalarDriftTest, WithoutTheDriftModelTheFitIsRefusedOrFailsTheChiSquareTest) {
  // The fit the daemon made before issue 28: far off its floors, and now it says so. At
  // 0.5 nT/s (210 nT over the sweep) Gauss–Newton does not even converge.
  for (const double rate : {0.05, 0.5}) {
    double worst = 0.0;
    int refused = 0;
    for (std::uint64_t seed = 1; seed <= 5; ++seed) {
      const Truth truth = hidden_truth(seed, rate);
      const auto points = scalar_sweep(truth, plan(sphere(kN), 2, true), seed);
      CoilScalarFit f;
      try {
        f = fit_coil_scalar(points, configured_coil(), {}, 0);
      } catch (const FitRefused&) {
        ++refused;
        continue;
      }
      worst = std::max(worst, floor_ratios(f, truth).maxCoeff());
      ASSERT_FALSE(f.warnings.empty()) << rate << " nT/s, seed " << seed;
      EXPECT_NE(f.warnings.front().find("χ²"), std::string::npos) << f.warnings.front();
      ASSERT_TRUE(f.chi_square);
      EXPECT_LT(f.chi_square->probability, 1e-6);
    }
    std::printf(
        "coil-scalar without a drift model, %.2f nT/s: %d of 5 refused, the others' "
        "worst |error|/floor %.0f\n",
        rate, refused, worst);
    if (refused < 5) {
      EXPECT_GT(worst, 10.0);
    }
  }
}

TEST(CoilScalarDriftTest, OnePassOrderAliasesTheDriftIntoTheCoilAndTheFitSaysSo) {
  // Serpentine in one pass: time follows the colatitude, so a linear drift looks like scale,
  // skew and background; the fit's 1σ grow beyond 3 floors and the warning names them.
  const Truth truth = hidden_truth(1, 0.5);
  const auto points = scalar_sweep(truth, plan(sphere(kN), 1, true), 1);
  const CoilScalarFit f = fit_coil_scalar(points, configured_coil(), {}, 1);
  ASSERT_EQ(f.warnings.size(), 1u) << joined(f.warnings);
  EXPECT_NE(f.warnings[0].find("s3 ±"), std::string::npos) << f.warnings[0];
  EXPECT_NE(f.warnings[0].find("background_z ±"), std::string::npos) << f.warnings[0];
  EXPECT_EQ(f.warnings[0].find("s1 ±"), std::string::npos) << f.warnings[0];
  // The honest 1σ still covers the error.
  const double scale_error = f.scale_nT_per_A[2] / truth.coil.scale_nT_per_A()[2] - 1.0;
  EXPECT_LE(std::abs(scale_error), 3.0 * f.scale_sigma_nT_per_A[2] / f.scale_nT_per_A[2]);
  EXPECT_GT(f.scale_sigma_nT_per_A[2] / f.scale_nT_per_A[2], 5.0 * kScaleFloor);
}

// n total fields evenly spread over a cap of `half_angle_deg` about `axis` (a Fibonacci spiral
// on the cap's area).
std::vector<Vec3> cap_directions(int n, double half_angle_deg, const Vec3& axis) {
  const double h = 1.0 - std::cos(half_angle_deg * testing::kDeg);
  const Mat3 turn = Eigen::Quaterniond::FromTwoVectors(Vec3::UnitZ(), axis).toRotationMatrix();
  std::vector<Vec3> out;
  for (int i = 0; i < n; ++i) {
    const double z = 1.0 - h * (i + 0.5) / n;
    const double r = std::sqrt(1.0 - z * z);
    const double phi = i * std::numbers::pi * (3.0 - std::sqrt(5.0));
    out.push_back(kF * (turn * Vec3(r * std::cos(phi), r * std::sin(phi), z)));
  }
  return out;
}

TEST(CoilScalarConditioningTest, FortyFiveDegreeCapIsFittedWithAWarningNamingTheParameters) {
  // About z the conditioning is 0.0036, accepted, as the issue measured on the facility.
  const std::vector<Vec3> cap = cap_directions(200, 45.0, Vec3::UnitZ());
  double worst_ratio = 0.0;
  for (std::uint64_t seed = 1; seed <= 5; ++seed) {
    const Truth truth = hidden_truth(seed, 0.0);
    const auto points = scalar_sweep(truth, plan(cap, 1, false), seed);
    const CoilScalarFit f = fit_coil_scalar(points, configured_coil());
    ASSERT_EQ(f.warnings.size(), 1u) << joined(f.warnings);
    const std::string& w = f.warnings[0];
    for (const char* name : {"s3 ±", "xi1 ±", "xi2 ±", "background_z ±"})
      EXPECT_NE(w.find(name), std::string::npos) << name << " in " << w;
    // The expected errors it states are the real ones: every error within 3 of its 1σ.
    const SkewAngles t = truth.coil.triad().skew();
    for (int i = 0; i < 3; ++i) {
      const double e = f.scale_nT_per_A[i] - truth.coil.scale_nT_per_A()[i];
      EXPECT_LE(std::abs(e), 3.0 * f.scale_sigma_nT_per_A[i]) << "s" << i + 1;
      EXPECT_LE(std::abs(f.background_nT[i] - truth.coil.background_nT()[i]),
                3.0 * f.background_sigma_nT[i]);
    }
    EXPECT_LE(std::abs(f.axes.skew.xi1 - t.xi1), 3.0 * f.axes.skew_sigma[1]);
    worst_ratio = std::max(worst_ratio, f.scale_sigma_nT_per_A[2] / f.scale_nT_per_A[2] /
                                            (std::sqrt(6.0 / 200.0) * kSigma / kF));
  }
  std::printf("45° cap, 200 points: s3's 1σ %.0f× its sphere floor (worst of 5)\n", worst_ratio);
  EXPECT_GT(worst_ratio, 30.0);
  // The same 200 points on a sphere: no warning.
  const Truth truth = hidden_truth(1, 0.0);
  const CoilScalarFit sphere_fit =
      fit_coil_scalar(scalar_sweep(truth, plan(sphere(200), 1, false), 1), configured_coil());
  EXPECT_TRUE(sphere_fit.warnings.empty()) << joined(sphere_fit.warnings);
}

TEST(CoilScalarDriftTest, RefusesADriftModelWithoutTimesAndAnOrderOutOfRange) {
  const Truth truth = hidden_truth(1, 0.0);
  auto points = scalar_sweep(truth, plan(sphere(100), 2, false), 1);
  for (auto& p : points) p.t_s = 3.0;
  EXPECT_THROW(fit_coil_scalar(points, configured_coil(), {}, 1), FitRefused);
  EXPECT_THROW(fit_coil_scalar(points, configured_coil(), {}, kMaxCoilDriftOrder + 1), ModelError);
  EXPECT_THROW(fit_coil_scalar(points, configured_coil(), {}, -1), ModelError);
}

TEST(InterleavedOrderTest, EveryPassCoversTheShellAndTimeNoLongerFollowsTheColatitude) {
  std::vector<Vec3> fields = sphere(kN);
  for (const Vec3& d : fibonacci_directions(50)) fields.push_back(d * (kF / 2.0));
  EXPECT_EQ(interleaved_order(fields, 1), serpentine_order(fields));
  const std::vector<std::size_t> order = interleaved_order(fields, 2);
  std::vector<std::size_t> sorted = order;
  std::sort(sorted.begin(), sorted.end());
  for (std::size_t i = 0; i < sorted.size(); ++i) ASSERT_EQ(sorted[i], i);
  // Shells still by increasing magnitude; on the big one, z against time: serpentine's
  // correlation is −0.98, the two passes' (down, then up) is near 0.
  for (std::size_t i = 0; i < 50; ++i) EXPECT_LT(fields[order[i]].norm(), kF * 0.6);
  auto correlation = [&](const std::vector<std::size_t>& o) {
    double st = 0, sz = 0, stt = 0, szz = 0, stz = 0;
    const double n = kN;
    for (std::size_t i = 50; i < o.size(); ++i) {
      const double t = static_cast<double>(i), z = fields[o[i]].z() / kF;
      st += t, sz += z, stt += t * t, szz += z * z, stz += t * z;
    }
    return (stz - st * sz / n) / std::sqrt((stt - st * st / n) * (szz - sz * sz / n));
  };
  EXPECT_LT(correlation(interleaved_order(fields, 1)), -0.95);
  EXPECT_LT(std::abs(correlation(order)), 0.05);
  EXPECT_THROW(interleaved_order(fields, 0), ModelError);
}

// ---- coil-vector -----------------------------------------------------------------------------

// The reference magnetometer's frame is the coil frame turned by 200″, −150″, 300″.
Mat3 reference_rotation() { return rotation_from_vector(Vec3(200.0, -150.0, 300.0) * kAs); }

std::vector<CoilVectorPoint> vector_sweep(const Truth& truth, const std::vector<Planned>& p,
                                          std::uint64_t seed) {
  std::mt19937_64 rng(seed * 104729 + 3);
  std::normal_distribution<double> n(0.0, kSigma);
  std::vector<CoilVectorPoint> out;
  for (const Planned& q : p) {
    const Vec3 current = configured_coil().currents_for(q.target_nT);
    const Vec3 b = reference_rotation() * true_field(truth, current, q.t_s);
    out.push_back({current, b + Vec3(n(rng), n(rng), n(rng)), q.t_s, Vec3::Constant(kSigma)});
  }
  return out;
}

TEST(CoilVectorDriftTest, DriftModelAndZeroPointsKeepTheMatrixWithinThreeFloors) {
  double worst_m = 0.0, worst_bg = 0.0, worst_m_plain = 0.0;
  for (const double rate : {0.05, 0.5}) {
    for (std::uint64_t seed = 1; seed <= 5; ++seed) {
      const Truth truth = hidden_truth(seed, rate);
      const Mat3 m_true = reference_rotation() * truth.coil.field_per_current();
      const auto points = vector_sweep(truth, plan(sphere(kN), 2, true), seed);
      const CoilVectorFit f = fit_coil_vector(points, {}, configured_coil().scale_nT_per_A(), 1);
      // The floor: the same points without drift, fitted without a drift model.
      const Truth still{truth.coil, Vec3::Zero()};
      const CoilVectorFit floor =
          fit_coil_vector(vector_sweep(still, plan(sphere(kN), 2, true), seed), {},
                          configured_coil().scale_nT_per_A(), 0);
      const Vec3 bg = reference_rotation() *
                      (truth.coil.background_nT() + truth.drift_nT_per_s * f.drift.reference_t_s);
      for (int k = 0; k < 3; ++k) {
        for (int j = 0; j < 3; ++j) {
          const double r = std::abs(f.field_per_current(k, j) - m_true(k, j)) /
                           floor.field_per_current_sigma(k, j);
          worst_m = std::max(worst_m, r);
          EXPECT_LE(r, 3.0) << "M" << k + 1 << j + 1 << ", " << rate << " nT/s, seed " << seed;
        }
        const double rb = std::abs(f.background_nT[k] - bg[k]) / floor.background_sigma_nT[k];
        worst_bg = std::max(worst_bg, rb);
        EXPECT_LE(rb, 3.0) << "background " << k << ", " << rate << " nT/s, seed " << seed;
        EXPECT_LE(std::abs(f.drift.coefficients[0][k] -
                           reference_rotation().row(k).dot(truth.drift_nT_per_s)),
                  3.0 * f.drift.coefficients_sigma[0][k]);
      }
      EXPECT_TRUE(f.warnings.empty()) << joined(f.warnings);
      // Without the drift model: far off, and the χ² test says so.
      const CoilVectorFit plain = fit_coil_vector(points, {}, configured_coil().scale_nT_per_A());
      ASSERT_FALSE(plain.warnings.empty());
      EXPECT_NE(plain.warnings.front().find("χ²"), std::string::npos);
      worst_m_plain =
          std::max(worst_m_plain,
                   ((plain.field_per_current - m_true).cwiseQuotient(floor.field_per_current_sigma))
                       .cwiseAbs()
                       .maxCoeff());
    }
  }
  std::printf(
      "coil-vector, drift 0.05 and 0.5 nT/s, 5 hidden truths each: worst |error|/floor "
      "M %.2f, background %.2f; without a drift model M %.0f\n",
      worst_m, worst_bg, worst_m_plain);
  EXPECT_GT(worst_m_plain, 10.0);
}

}  // namespace
}  // namespace coil::model::coil_drift_test
