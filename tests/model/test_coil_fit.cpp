// The coil-system calibration fits (issue 13; MATH.md §7.8): coil-scalar from a scalar
// magnetometer's |B|, coil-vector from a calibrated vector reference.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numbers>
#include <numeric>
#include <random>
#include <string>
#include <vector>

#include "coil/model/coil_fit.hpp"
#include "coil/model/coil_system.hpp"
#include "coil/model/conventions.hpp"
#include "coil/model/directions.hpp"
#include "coil/model/sensor.hpp"
#include "model_test_util.hpp"

// A namespace of its own: the unity build compiles this file in one unit with test_fit.cpp.
namespace coil::model::coil_fit_test {
namespace {

using testing::kArcsecPerRad;
constexpr double kAs = 1.0 / kArcsecPerRad;  // 1 arcsec in rad

// The acceptance scene: total field 50 000 nT in 400 directions, scalar noise 0.05 nT.
constexpr double kF = 50000.0;
constexpr double kSigma = 0.05;
constexpr int kN = 400;

// calibration.md §6.1 noise floors of a 9-parameter scalar fit (N points, σ, F).
const double kScaleFloor = std::sqrt(5.0 / kN) * kSigma / kF;   // relative
const double kAngleFloor = std::sqrt(15.0 / kN) * kSigma / kF;  // rad
const double kBackgroundFloor = std::sqrt(3.0 / kN) * kSigma;   // nT

// The coil config/sim.json configures (merayo2000 25″, −12″, 18″; 10 000 nT/A; the Earth's field).
CoilSystem configured_coil() {
  return CoilSystem(Triad::from_skew({25.0 * kAs, -12.0 * kAs, 18.0 * kAs}),
                    Vec3(10000.0, 10000.0, 10000.0), Vec3(18000.0, 1500.0, 44000.0));
}

// The truth: scales 0.2 % off, each skew term 100″ off, the background a few nT off.
CoilSystem true_coil() {
  return CoilSystem(Triad::from_skew({125.0 * kAs, -112.0 * kAs, 118.0 * kAs}),
                    Vec3(10020.0, 9980.0, 10020.0), Vec3(18012.0, 1496.5, 44003.0));
}

std::vector<Vec3> shell(const std::vector<Vec3>& directions, double f) {
  std::vector<Vec3> out;
  for (const Vec3& d : directions) out.push_back(d * f);
  return out;
}

// The sweep plan: the currents for each total field through the configured (wrong) model, and
// the |B| the true coil makes with them, plus Gaussian noise.
std::vector<CoilScalarPoint> scalar_sweep(const CoilSystem& configured, const CoilSystem& truth,
                                          const std::vector<Vec3>& totals_nT, double noise,
                                          std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> n(0.0, 1.0);
  std::vector<CoilScalarPoint> out;
  for (const Vec3& b : totals_nT) {
    const Vec3 current = configured.currents_for(b);
    out.push_back({current, truth.field_from(current).norm() + noise * n(rng)});
  }
  return out;
}

std::vector<CoilScalarPoint> acceptance_sweep(double noise, std::uint64_t seed) {
  return scalar_sweep(configured_coil(), true_coil(), shell(fibonacci_directions(kN), kF), noise,
                      seed);
}

// Per parameter (kCoilScalarParameters order): scale relative, skew rad, background nT.
Eigen::Matrix<double, 9, 1> errors(const CoilScalarFit& f, const CoilSystem& truth) {
  Eigen::Matrix<double, 9, 1> e;
  e.segment<3>(0) = f.scale_nT_per_A.cwiseQuotient(truth.scale_nT_per_A()) - Vec3::Ones();
  const SkewAngles t = truth.triad().skew();
  e.segment<3>(3) =
      Vec3(f.axes.skew.gamma1 - t.gamma1, f.axes.skew.xi1 - t.xi1, f.axes.skew.xi2 - t.xi2);
  e.segment<3>(6) = f.background_nT - truth.background_nT();
  return e;
}

// Reported 1σ in the units of errors().
Eigen::Matrix<double, 9, 1> sigmas(const CoilScalarFit& f) {
  Eigen::Matrix<double, 9, 1> s;
  s.segment<3>(0) = f.scale_sigma_nT_per_A.cwiseQuotient(f.scale_nT_per_A.cwiseAbs());
  s.segment<3>(3) = f.axes.skew_sigma;
  s.segment<3>(6) = f.background_sigma_nT;
  return s;
}

double floor_of(int parameter) {
  return parameter < 3 ? kScaleFloor : parameter < 6 ? kAngleFloor : kBackgroundFloor;
}

// The background's own floor (MATH.md §7.8): the currents that cancel the background turn
// scale and skew errors into background errors, var(B_bg,i) ≈ (σ²/N)·(3 + Σ_{j≥i}
// k_ij·(B_bg,j/F)²), k = 6 on the diagonal (scale), 15 off it (skew). For the background of
// config/sim.json: 2.27, 2.20 and 1.60 × √(3/N)·σ. Scales and angles: the §6.1 floors.
double coupled_floor_of(int parameter, const Vec3& background_nT) {
  if (parameter < 6) return floor_of(parameter);
  const Vec3 b = background_nT / kF;
  const int i = parameter - 6;
  double v = 3.0 + 6.0 * b[i] * b[i];
  for (int j = i + 1; j < 3; ++j) v += 15.0 * b[j] * b[j];
  return std::sqrt(v / kN) * kSigma;
}

std::string refusal(const std::vector<CoilScalarPoint>& points) {
  try {
    fit_coil_scalar(points, configured_coil());
  } catch (const FitRefused& e) {
    return e.what();
  }
  ADD_FAILURE() << "no FitRefused thrown";
  return "";
}

TEST(CoilScalarFitTest, NoiselessRecoversTheTruthTo1e9) {
  const CoilScalarFit f = fit_coil_scalar(acceptance_sweep(0.0, 1), configured_coil());
  const auto e = errors(f, true_coil());
  EXPECT_LE(e.segment<3>(0).cwiseAbs().maxCoeff(), 1e-9);
  // The skew terms are ~5e-4: 1e-9 of that, and of the 47 600 nT background.
  EXPECT_LE(e.segment<3>(3).cwiseAbs().maxCoeff(), 5e-13);
  EXPECT_LE(e.segment<3>(6).cwiseAbs().maxCoeff(), 1e-9 * true_coil().background_nT().norm());
  EXPECT_LE(f.residual_rms_nT, 1e-6);
  EXPECT_LE(f.iterations, 6);
  EXPECT_TRUE(f.downweighted.empty());
  EXPECT_EQ(f.points, kN);
  EXPECT_NEAR(f.conditioning, 0.22, 0.02);
}

TEST(CoilScalarFitTest, AcceptanceSceneWithinThreeFloorsOverFiveSeeds) {
  // Scales and angles within 3× the calibration.md §6.1 floors (√(5/N)·σ/F, √(15/N)·σ/F). The
  // background within 3× its coupled floor: √(3/N)·σ is not reachable with a 47 600 nT
  // background (the reported 1σ, which matches the scatter, is 1.6–2.3 times it).
  const Vec3 bg = true_coil().background_nT();
  Eigen::Matrix<double, 9, 1> worst = Eigen::Matrix<double, 9, 1>::Zero();
  Eigen::Matrix<double, 9, 1> worst_coupled = Eigen::Matrix<double, 9, 1>::Zero();
  for (std::uint64_t seed = 1; seed <= 5; ++seed) {
    const CoilScalarFit f = fit_coil_scalar(acceptance_sweep(kSigma, seed), configured_coil());
    const auto e = errors(f, true_coil());
    for (int j = 0; j < 9; ++j) {
      worst[j] = std::max(worst[j], std::abs(e[j]) / floor_of(j));
      worst_coupled[j] = std::max(worst_coupled[j], std::abs(e[j]) / coupled_floor_of(j, bg));
      EXPECT_LE(std::abs(e[j]), 3.0 * coupled_floor_of(j, bg))
          << kCoilScalarParameters[static_cast<std::size_t>(j)] << ", seed " << seed;
    }
    EXPECT_NEAR(f.residual_rms_nT, kSigma, 0.15 * kSigma);
    EXPECT_LE(f.iterations, 12);
  }
  std::printf("coil-scalar, 5 seeds, worst |error|/floor (§6.1 floor; coupled floor):");
  for (int j = 0; j < 9; ++j) {
    std::printf(" %s %.2f; %.2f", kCoilScalarParameters[static_cast<std::size_t>(j)].data(),
                worst[j], worst_coupled[j]);
  }
  std::printf("\n");
}

TEST(CoilScalarFitTest, ReportedSigmaAgreesWithMonteCarloScatterWithin25Percent) {
  constexpr int kRuns = 400;
  Eigen::Matrix<double, 9, 1> sum_e2 = Eigen::Matrix<double, 9, 1>::Zero();
  Eigen::Matrix<double, 9, 1> sum_sigma = Eigen::Matrix<double, 9, 1>::Zero();
  for (int run = 0; run < kRuns; ++run) {
    const CoilScalarFit f = fit_coil_scalar(
        acceptance_sweep(kSigma, 1000 + static_cast<std::uint64_t>(run)), configured_coil());
    sum_e2 += errors(f, true_coil()).cwiseAbs2();
    sum_sigma += sigmas(f);
  }
  const Eigen::Matrix<double, 9, 1> scatter = (sum_e2 / kRuns).cwiseSqrt();
  const Eigen::Matrix<double, 9, 1> sigma = sum_sigma / kRuns;
  const Vec3 bg = true_coil().background_nT();
  std::printf(
      "coil-scalar, %d runs: parameter, scatter/§6.1 floor, scatter/coupled floor, "
      "reported 1σ/scatter\n",
      kRuns);
  for (int j = 0; j < 9; ++j) {
    const auto name = kCoilScalarParameters[static_cast<std::size_t>(j)];
    std::printf("  %-12s %.2f %.2f %.3f\n", name.data(), scatter[j] / floor_of(j),
                scatter[j] / coupled_floor_of(j, bg), sigma[j] / scatter[j]);
    EXPECT_NEAR(sigma[j] / scatter[j], 1.0, 0.25) << name;
    // The floors hold to their stated ~10 % (the scale's is √(6/N) more exactly, §7.8), plus
    // Huber's few per cent of lost efficiency.
    EXPECT_NEAR(scatter[j] / coupled_floor_of(j, bg), 1.0, 0.35) << name;
  }
}

TEST(CoilScalarFitTest, ReportedSigmaFollowsTheFloors) {
  // One fit's 1σ against the floors: the §6.1 ones for scales and angles (√(6/N) is the
  // scale's exact sphere value), the coupled one for the background (MATH.md §7.8).
  const CoilScalarFit f = fit_coil_scalar(acceptance_sweep(kSigma, 7), configured_coil());
  const auto s = sigmas(f);
  for (int j = 0; j < 9; ++j) {
    EXPECT_NEAR(s[j] / coupled_floor_of(j, true_coil().background_nT()), 1.0, 0.2)
        << kCoilScalarParameters[static_cast<std::size_t>(j)];
  }
  EXPECT_GT(f.background_sigma_nT.minCoeff(), 1.5 * kBackgroundFloor);
}

TEST(CoilScalarFitTest, FittedModelMakesA50MicroteslaTargetWithinHalfANanotesla) {
  // The effect at model level: currents for 50 µT targets through the fitted model, the field
  // the true coil then makes.
  const CoilScalarFit f = fit_coil_scalar(acceptance_sweep(kSigma, 3), configured_coil());
  const CoilSystem fitted = f.system();
  const CoilSystem truth = true_coil();
  const CoilSystem configured = configured_coil();
  double worst_fitted = 0.0;
  double worst_configured = 0.0;
  for (const Vec3& target : shell(fibonacci_directions(200), kF)) {
    worst_fitted =
        std::max(worst_fitted, (truth.field_from(fitted.currents_for(target)) - target).norm());
    worst_configured = std::max(
        worst_configured, (truth.field_from(configured.currents_for(target)) - target).norm());
  }
  std::printf("50 µT targets: worst field error %.3f nT fitted, %.1f nT configured\n", worst_fitted,
              worst_configured);
  EXPECT_LT(worst_fitted, 0.5);
  EXPECT_GT(worst_configured, 50.0);
}

TEST(CoilScalarFitTest, AxesInEveryConventionWithSigma) {
  const CoilScalarFit f = fit_coil_scalar(acceptance_sweep(kSigma, 2), configured_coil());
  const auto truth = all_conventions(true_coil().triad());
  ASSERT_EQ(f.axes.conventions.size(), truth.size());
  for (std::size_t c = 0; c < truth.size(); ++c) {
    SCOPED_TRACE(std::string(info(truth[c].convention).name));
    EXPECT_EQ(f.axes.conventions[c].convention, truth[c].convention);
    for (int k = 0; k < 3; ++k) {
      EXPECT_LE(std::abs(f.axes.conventions[c].parameters[k] - truth[c].parameters[k]),
                4.0 * f.axes.convention_sigma[c][k]);
      EXPECT_GT(f.axes.convention_sigma[c][k], 0.0);
    }
  }
  EXPECT_TRUE(testing::vec_near(f.axes.convention_sigma[0], f.axes.skew_sigma, 1e-15));
  // olsen1999 u ≈ (atan γ1, …): to first order the same 1σ as the skew terms.
  EXPECT_NEAR(f.axes.convention_sigma[4][0] / f.axes.skew_sigma[0], 1.0, 1e-3);
  EXPECT_TRUE(testing::vec_near(f.axes.deviations_rad, true_coil().triad().deviations(), 1e-6));

  const auto values = report_values(f);
  auto find = [&](const std::string& name) {
    return std::find_if(values.begin(), values.end(),
                        [&](const ReportValue& v) { return v.name == name; });
  };
  ASSERT_NE(find("axes.conventions.olsen1999"), values.end());
  EXPECT_EQ(find("axes.conventions.olsen1999")->unit, "arcsec");
  ASSERT_NE(find("axes.conventions.olsen1999_sigma"), values.end());
  ASSERT_NE(find("axes.conventions.merayo2000"), values.end());
  EXPECT_EQ(find("axes.conventions.merayo2000")->unit, "1");
  ASSERT_NE(find("covariance"), values.end());
  EXPECT_EQ(find("covariance")->values.size(), 81U);
  ASSERT_NE(find("scale"), values.end());
  EXPECT_NEAR(find("scale")->values[1], f.scale_nT_per_A[1], 1e-12);
  ASSERT_NE(find("downweighted"), values.end());
  EXPECT_EQ(find("downweighted")->values.size(), f.downweighted.size());
  // The covariance is symmetric, positive, and its diagonal is the reported σ².
  EXPECT_LE((f.covariance - f.covariance.transpose()).cwiseAbs().maxCoeff(),
            1e-12 * f.covariance.cwiseAbs().maxCoeff());
  EXPECT_NEAR(std::sqrt(f.covariance(6, 6)), f.background_sigma_nT[0], 1e-15);
  EXPECT_NEAR(std::sqrt(f.covariance(3, 3)), f.axes.skew_sigma[0], 1e-18);
}

TEST(CoilScalarFitTest, OutliersAreDownweightedAndReported) {
  std::vector<CoilScalarPoint> pts = acceptance_sweep(kSigma, 4);
  const std::vector<std::size_t> spikes{3, 50, 101, 177, 250, 333, 360, 399};
  for (const std::size_t i : spikes) pts[i].magnitude_nT += 5.0;
  const CoilScalarFit robust = fit_coil_scalar(pts, configured_coil());
  FitOptions plain_options;
  plain_options.robust = false;
  const CoilScalarFit plain = fit_coil_scalar(pts, configured_coil(), plain_options);
  ASSERT_EQ(robust.weights.size(), pts.size());
  for (const std::size_t i : spikes) {
    EXPECT_TRUE(std::binary_search(robust.downweighted.begin(), robust.downweighted.end(), i)) << i;
    EXPECT_LT(robust.weights[i], 0.05) << i;
  }
  EXPECT_TRUE(plain.downweighted.empty());
  const auto er = errors(robust, true_coil());
  const auto ep = errors(plain, true_coil());
  for (int j = 0; j < 9; ++j) {
    EXPECT_LE(std::abs(er[j]), 3.0 * coupled_floor_of(j, true_coil().background_nT()))
        << kCoilScalarParameters[static_cast<std::size_t>(j)];
  }
  EXPECT_GT(ep.cwiseQuotient(sigmas(plain)).cwiseAbs().maxCoeff(),
            er.cwiseQuotient(sigmas(robust)).cwiseAbs().maxCoeff());
}

TEST(CoilScalarFitTest, ConvergesFromAFarStartAndKeepsAReversedCoil) {
  // 2 % scales, 0.3° skew, 300 nT background off; axis 2 wired backwards.
  const CoilSystem configured(Triad::from_skew({0.0, 0.0, 0.0}), Vec3(10000.0, -10000.0, 10000.0),
                              Vec3(18000.0, 1500.0, 44000.0));
  const CoilSystem truth(
      Triad::from_skew({0.3 * testing::kDeg, -0.2 * testing::kDeg, 0.25 * testing::kDeg}),
      Vec3(10200.0, -9800.0, 10100.0), Vec3(18300.0, 1200.0, 44250.0));
  const auto pts = scalar_sweep(configured, truth, shell(fibonacci_directions(kN), kF), 0.0, 1);
  const CoilScalarFit f = fit_coil_scalar(pts, configured);
  EXPECT_LE(f.iterations, 12);
  const auto e = errors(f, truth);
  EXPECT_LE(e.segment<3>(0).cwiseAbs().maxCoeff(), 1e-9);
  EXPECT_LE(e.segment<3>(3).cwiseAbs().maxCoeff(), 1e-11);
  EXPECT_LE(e.segment<3>(6).cwiseAbs().maxCoeff(), 1e-6);
  EXPECT_LT(f.scale_nT_per_A[1], 0.0);
}

TEST(CoilScalarFitTest, RefusesGeometriesThatCannotDetermineTheParameters) {
  const CoilSystem truth = true_coil();
  // Too few points.
  std::vector<CoilScalarPoint> few = acceptance_sweep(kSigma, 1);
  few.resize(9);
  EXPECT_NE(refusal(few).find("at least 10"), std::string::npos);

  // All currents along coil 1.
  std::vector<CoilScalarPoint> one_axis;
  for (int i = 0; i < 60; ++i) {
    const Vec3 current(-9.0 + 0.3 * i, 0.0, 0.0);
    one_axis.push_back({current, truth.field_from(current).norm()});
  }
  const std::string m1 = refusal(one_axis);
  EXPECT_NE(m1.find("s2"), std::string::npos) << m1;
  EXPECT_NE(m1.find("s3"), std::string::npos) << m1;

  // Currents in the plane of coils 1 and 2: coil 3 is never driven.
  std::vector<CoilScalarPoint> current_plane;
  for (const Vec3& d : fibonacci_directions(100)) {
    const Vec3 current(8.0 * d.x(), 8.0 * d.y(), 0.0);
    current_plane.push_back({current, truth.field_from(current).norm()});
  }
  const std::string m2 = refusal(current_plane);
  EXPECT_NE(m2.find("s3"), std::string::npos) << m2;
  EXPECT_NE(m2.find("conditioning"), std::string::npos) << m2;

  // Total fields in the x-y plane: the background's z is not seen.
  std::vector<Vec3> ring;
  for (int i = 0; i < 60; ++i) {
    const double a = 2.0 * std::numbers::pi * i / 60.0;
    ring.emplace_back(kF * std::cos(a), kF * std::sin(a), 0.0);
  }
  const std::string m3 = refusal(scalar_sweep(configured_coil(), truth, ring, kSigma, 1));
  EXPECT_NE(m3.find("background_z"), std::string::npos) << m3;

  // A 30° cap of total-field directions is refused, a hemisphere accepted.
  auto cap = [](double half_angle_deg) {
    std::vector<Vec3> out;
    for (const Vec3& d : fibonacci_directions(4000)) {
      if (d.z() >= std::cos(half_angle_deg * testing::kDeg)) out.push_back(d * kF);
    }
    return out;
  };
  EXPECT_THROW(fit_coil_scalar(scalar_sweep(configured_coil(), truth, cap(30.0), kSigma, 1),
                               configured_coil()),
               FitRefused);
  EXPECT_NO_THROW(fit_coil_scalar(scalar_sweep(configured_coil(), truth, cap(90.0), kSigma, 1),
                                  configured_coil()));
}

TEST(CoilScalarFitTest, RejectsInputTheModelCannotRepresent) {
  std::vector<CoilScalarPoint> pts = acceptance_sweep(kSigma, 1);
  pts[5].magnitude_nT = -1.0;
  EXPECT_THROW(fit_coil_scalar(pts, configured_coil()), ModelError);
  pts[5].magnitude_nT = testing::kNaN;
  EXPECT_THROW(fit_coil_scalar(pts, configured_coil()), ModelError);
  pts[5].magnitude_nT = kF;
  pts[6].currents_A[1] = testing::kInf;
  EXPECT_THROW(fit_coil_scalar(pts, configured_coil()), ModelError);
  EXPECT_EQ(to_string(CoilFitMethod::coil_scalar), "coil-scalar");
  EXPECT_EQ(parse_coil_fit_method("coil-vector"), CoilFitMethod::coil_vector);
  EXPECT_FALSE(parse_coil_fit_method("vector"));
}

// ---- coil-vector ---------------------------------------------------------------------------

// The reference magnetometer's frame is the coil frame turned by this rotation.
const Vec3 kReferenceRotation(200.0 * kAs, -150.0 * kAs, 300.0 * kAs);

Mat3 true_matrix() {
  return rotation_from_vector(kReferenceRotation) * true_coil().field_per_current();
}

Vec3 true_reference_background() {
  return rotation_from_vector(kReferenceRotation) * true_coil().background_nT();
}

std::vector<CoilVectorPoint> vector_sweep(double noise, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> n(0.0, 1.0);
  const CoilSystem configured = configured_coil();
  const Mat3 m = true_matrix();
  const Vec3 bg = true_reference_background();
  std::vector<CoilVectorPoint> out;
  for (const Vec3& b : shell(fibonacci_directions(kN), kF)) {
    const Vec3 current = configured.currents_for(b);
    out.push_back({current, bg + m * current + noise * Vec3(n(rng), n(rng), n(rng))});
  }
  return out;
}

TEST(CoilVectorFitTest, NoiselessRecoversMatrixBackgroundAndDecomposition) {
  const CoilVectorFit f = fit_coil_vector(vector_sweep(0.0, 1));
  EXPECT_LE((f.field_per_current - true_matrix()).cwiseAbs().maxCoeff(), 1e-9 * 10000.0);
  EXPECT_LE((f.background_nT - true_reference_background()).cwiseAbs().maxCoeff(), 1e-9 * kF);
  EXPECT_LE(f.residual_rms_nT.maxCoeff(), 1e-6);
  EXPECT_NEAR(f.current_spread, 1.0, 0.1);
  ASSERT_TRUE(f.decomposition) << f.decomposition_note;
  const CoilVectorDecomposition& d = *f.decomposition;
  EXPECT_LE((d.scale_nT_per_A.cwiseQuotient(true_coil().scale_nT_per_A()) - Vec3::Ones())
                .cwiseAbs()
                .maxCoeff(),
            1e-9);
  const SkewAngles t = true_coil().triad().skew();
  EXPECT_NEAR(d.axes.skew.gamma1, t.gamma1, 1e-12);
  EXPECT_NEAR(d.axes.skew.xi1, t.xi1, 1e-12);
  EXPECT_NEAR(d.axes.skew.xi2, t.xi2, 1e-12);
  EXPECT_TRUE(testing::vec_near(d.rotation_rad, kReferenceRotation, 1e-12));
  EXPECT_TRUE(testing::vec_near(d.background_nT, true_coil().background_nT(), 1e-9 * kF));
  // The coil system in its own frame makes the same fields as the truth.
  const Vec3 current(3.0, -2.0, 5.0);
  EXPECT_TRUE(
      testing::vec_near(d.system().field_from(current), true_coil().field_from(current), 1e-7));
  EXPECT_TRUE(f.decomposition_note.empty());
}

TEST(CoilVectorFitTest, NoisyRecoveryAndSigmaAgreesWithMonteCarloScatter) {
  constexpr int kRuns = 100;
  constexpr double kNoise = 0.05;  // nT per axis
  Eigen::Matrix<double, 12, 1> sum_e2 = Eigen::Matrix<double, 12, 1>::Zero();
  Eigen::Matrix<double, 12, 1> sum_sigma = Eigen::Matrix<double, 12, 1>::Zero();
  // Decomposed: scale (rel), skew, rotation (rad).
  Eigen::Matrix<double, 9, 1> sum_d2 = Eigen::Matrix<double, 9, 1>::Zero();
  Eigen::Matrix<double, 9, 1> sum_dsigma = Eigen::Matrix<double, 9, 1>::Zero();
  const Mat3 m = true_matrix();
  const Vec3 bg = true_reference_background();
  const SkewAngles t = true_coil().triad().skew();
  for (int run = 0; run < kRuns; ++run) {
    const CoilVectorFit f =
        fit_coil_vector(vector_sweep(kNoise, 500 + static_cast<std::uint64_t>(run)));
    Eigen::Matrix<double, 12, 1> e;
    Eigen::Matrix<double, 12, 1> s;
    for (int k = 0; k < 3; ++k) {
      e.segment<3>(3 * k) = (f.field_per_current.row(k) - m.row(k)).transpose();
      s.segment<3>(3 * k) = f.field_per_current_sigma.row(k).transpose();
    }
    e.tail<3>() = f.background_nT - bg;
    s.tail<3>() = f.background_sigma_nT;
    sum_e2 += e.cwiseAbs2();
    sum_sigma += s;
    ASSERT_TRUE(f.decomposition);
    const CoilVectorDecomposition& d = *f.decomposition;
    Eigen::Matrix<double, 9, 1> de;
    Eigen::Matrix<double, 9, 1> ds;
    de.segment<3>(0) = d.scale_nT_per_A.cwiseQuotient(true_coil().scale_nT_per_A()) - Vec3::Ones();
    ds.segment<3>(0) = d.scale_sigma_nT_per_A.cwiseQuotient(d.scale_nT_per_A.cwiseAbs());
    de.segment<3>(3) =
        Vec3(d.axes.skew.gamma1 - t.gamma1, d.axes.skew.xi1 - t.xi1, d.axes.skew.xi2 - t.xi2);
    ds.segment<3>(3) = d.axes.skew_sigma;
    de.segment<3>(6) =
        rotation_vector(d.coil_to_reference * rotation_from_vector(kReferenceRotation).transpose());
    ds.segment<3>(6) = d.rotation_sigma_rad;
    sum_d2 += de.cwiseAbs2();
    sum_dsigma += ds;
  }
  const Eigen::Matrix<double, 12, 1> scatter = (sum_e2 / kRuns).cwiseSqrt();
  const Eigen::Matrix<double, 12, 1> sigma = sum_sigma / kRuns;
  for (int j = 0; j < 12; ++j)
    EXPECT_NEAR(sigma[j] / scatter[j], 1.0, 0.25) << "M/background " << j;
  const Eigen::Matrix<double, 9, 1> dscatter = (sum_d2 / kRuns).cwiseSqrt();
  const Eigen::Matrix<double, 9, 1> dsigma = sum_dsigma / kRuns;
  std::printf("coil-vector, %d runs, reported 1σ/scatter: M and background", kRuns);
  for (int j = 0; j < 12; ++j) std::printf(" %.2f", sigma[j] / scatter[j]);
  std::printf("; scale, skew, rotation");
  for (int j = 0; j < 9; ++j) std::printf(" %.2f", dsigma[j] / dscatter[j]);
  std::printf("\n");
  for (int j = 0; j < 9; ++j) EXPECT_NEAR(dsigma[j] / dscatter[j], 1.0, 0.25) << "decomposed " << j;
  // Vector noise of 0.05 nT/axis on a 50 µT sweep: M to about 0.1 ppm of its elements.
  EXPECT_LE(scatter.head<9>().maxCoeff() / 10000.0, 0.3e-6);
}

TEST(CoilVectorFitTest, PolarityDecidesTheDecomposition) {
  // Coil 3 wired backwards, the reference aligned with the coil frame.
  const CoilSystem reversed(true_coil().triad(), Vec3(10020.0, 9980.0, -10020.0),
                            true_coil().background_nT());
  std::vector<CoilVectorPoint> pts;
  for (const Vec3& d : fibonacci_directions(100)) {
    const Vec3 current = 8.0 * d;
    pts.push_back({current, reversed.field_from(current)});
  }
  const CoilVectorFit by_diagonal = fit_coil_vector(pts);
  ASSERT_TRUE(by_diagonal.decomposition) << by_diagonal.decomposition_note;
  EXPECT_TRUE(testing::vec_near(by_diagonal.decomposition->scale_nT_per_A,
                                reversed.scale_nT_per_A(), 1e-7));
  const CoilVectorFit given = fit_coil_vector(pts, {}, Vec3(1.0, 1.0, -1.0));
  ASSERT_TRUE(given.decomposition);
  EXPECT_LE(given.decomposition->rotation_rad.norm(), 1e-12);
  // All positive: M·diag(+1) is left-handed, no rotation × right-handed axes.
  const CoilVectorFit wrong = fit_coil_vector(pts, {}, Vec3(1.0, 1.0, 1.0));
  EXPECT_FALSE(wrong.decomposition);
  EXPECT_NE(wrong.decomposition_note.find("(+, +, +)"), std::string::npos)
      << wrong.decomposition_note;
  // The matrix itself does not depend on the polarity.
  EXPECT_TRUE(testing::mat_near(wrong.field_per_current, reversed.field_per_current(), 1e-7));
}

TEST(CoilVectorFitTest, RefusesCurrentsThatDoNotSpanThreeDimensions) {
  std::vector<CoilVectorPoint> plane;
  for (const Vec3& d : fibonacci_directions(100)) {
    const Vec3 current(8.0 * d.x(), 8.0 * d.y(), 1.0);  // an offset plane: I3 constant
    plane.push_back({current, true_coil().field_from(current)});
  }
  EXPECT_THROW(fit_coil_vector(plane), FitRefused);
  std::vector<CoilVectorPoint> few = vector_sweep(0.05, 1);
  few.resize(12);
  EXPECT_THROW(fit_coil_vector(few), FitRefused);
  std::vector<CoilVectorPoint> same(20, CoilVectorPoint{Vec3(1.0, 2.0, 3.0), Vec3(1.0, 2.0, 3.0)});
  EXPECT_THROW(fit_coil_vector(same), FitRefused);
  std::vector<CoilVectorPoint> bad = vector_sweep(0.05, 1);
  bad[3].field_nT[0] = testing::kNaN;
  EXPECT_THROW(fit_coil_vector(bad), ModelError);
}

TEST(CoilVectorFitTest, ReportValuesNameTheCoilInEveryConvention) {
  const CoilVectorFit f =
      fit_coil_vector(vector_sweep(0.05, 2), {}, configured_coil().scale_nT_per_A());
  const auto values = report_values(f);
  auto find = [&](const std::string& name) {
    return std::find_if(values.begin(), values.end(),
                        [&](const ReportValue& v) { return v.name == name; });
  };
  ASSERT_NE(find("field_per_current"), values.end());
  EXPECT_EQ(find("field_per_current")->values.size(), 9U);
  ASSERT_NE(find("covariance"), values.end());
  EXPECT_EQ(find("covariance")->values.size(), 144U);
  ASSERT_NE(find("coil.axes.conventions.luehr1999a"), values.end());
  EXPECT_EQ(find("coil.axes.conventions.luehr1999a")->unit, "arcsec");
  ASSERT_NE(find("coil.rotation"), values.end());
  EXPECT_NEAR(find("coil.rotation")->values[2], 300.0, 0.1);
}

}  // namespace
}  // namespace coil::model::coil_fit_test
