// The paper's own numbers (MATH.md §6, Table 1: the Ørsted CSC magnetometer).
#include <gtest/gtest.h>

#include <Eigen/LU>
#include <cmath>

#include "coil/model/conventions.hpp"
#include "coil/model/decompose.hpp"
#include "coil/model/sensor.hpp"
#include "coil/model/triad.hpp"
#include "model_test_util.hpp"

namespace coil::model {
namespace {

using testing::kArcsecPerRad;

using testing::kTable1Offset;
using testing::kTable1P;
constexpr SkewAngles kTable1 = testing::kTable1Skew;

TEST(PaperTable1Test, Gamma2AndXi3FollowFromTheSkewTerms) {
  const Triad t = Triad::from_skew(kTable1);
  EXPECT_NEAR(t.gamma2(), 1.0000010529, 5e-11);
  EXPECT_NEAR(t.xi3(), 1.0000001991, 5e-11);
  // The table prints both truncated to 8 decimals.
  EXPECT_EQ(std::floor(t.gamma2() * 1e8), 100000105.0);
  EXPECT_EQ(std::floor(t.xi3() * 1e8), 100000019.0);
}

TEST(PaperTable1Test, DeviationsOfTheNormalisedMagneticAxes) {
  // Table 1 is the lower (magnetic-axes) form L = (A_m̂⁻¹)ᵀ, so the m̂ triad has these γ, ξ.
  const Vec3 d = Triad::from_skew(kTable1).deviations() * kArcsecPerRad;
  EXPECT_NEAR(d[0], 299.3, 0.05);
  EXPECT_NEAR(d[1], -98.2, 0.05);
  EXPECT_NEAR(d[2], -85.6, 0.05);

  // Independently: invert the printed lower form with a general inverse and measure the angles
  // between its (normalised) axes.
  Mat3 u_inv;
  u_inv << 1.0, kTable1.gamma1, kTable1.xi1, 0.0, 1.0000010529, kTable1.xi2, 0.0, 0.0, 1.0000001991;
  const Mat3 a = u_inv.inverse();
  const auto dev = [&](int i, int j) {
    const double cosine = a.col(i).normalized().dot(a.col(j).normalized());
    return (std::acos(0.0) - std::acos(cosine)) * kArcsecPerRad;
  };
  EXPECT_NEAR(dev(0, 1), d[0], 1e-3);
  EXPECT_NEAR(dev(0, 2), d[1], 1e-3);
  EXPECT_NEAR(dev(1, 2), d[2], 1e-3);
}

TEST(PaperTable1Test, OrientationErrorPsi) {
  EXPECT_NEAR(psi(kTable1) * kArcsecPerRad, 326.4, 0.05);
}

TEST(PaperTable1Test, OffsetMagnitude) {
  const SensorResponse s = lower_sensor(kTable1P, kTable1, kTable1Offset);
  EXPECT_NEAR(s.offset.norm(), 34.525, 5e-4);
  EXPECT_TRUE(testing::vec_near(s.field_from_output(kTable1Offset), Vec3::Zero(), 0.0));
}

TEST(PaperTable1Test, OlsenAnglesOfTheSameAxes) {
  // calibration.md §1.5: u1 = atan γ1 = −299.3", u2 ≈ −98.2", u3 ≈ −85.5".
  const Vec3 u =
      convention_parameters(Convention::olsen1999, Triad::from_skew(kTable1)) * kArcsecPerRad;
  EXPECT_NEAR(u[0], std::atan(kTable1.gamma1) * kArcsecPerRad, 1e-9);
  EXPECT_NEAR(u[0], -299.3, 0.05);
  EXPECT_NEAR(u[1], -98.2, 0.05);
  EXPECT_NEAR(u[2], -85.5, 0.05);
}

TEST(PaperTable1Test, EveryConventionAgreesToFirstOrder) {
  // Table 2: products of skew terms are below 2.1 ppm, so Table 3's small-angle column holds.
  const Triad t = Triad::from_skew(kTable1);
  const double g1 = kTable1.gamma1, x1 = kTable1.xi1, x2 = kTable1.xi2;
  const auto expect_params = [&](Convention c, Vec3 expected) {
    const Vec3 got = convention_parameters(c, t);
    EXPECT_TRUE(testing::vec_near(got, expected, 2.1e-6)) << info(c).name;
    EXPECT_LT(column_norm_error(c, got), 2.1e-6) << info(c).name;
    EXPECT_TRUE(testing::mat_near(convention_matrix(c, got), t.axes(), 2.1e-6)) << info(c).name;
  };
  expect_params(Convention::merayo2000, {g1, x1, x2});
  expect_params(Convention::goedderz1999, {g1, x1, x2});
  expect_params(Convention::luehr1999a, {-g1, -x1, -x2});
  expect_params(Convention::olsen1999, {g1, -x1, -x2});
  expect_params(Convention::langel1994, {g1, x2, x1});
  const Vec3 b = convention_parameters(Convention::luehr1999b, t);
  EXPECT_NEAR(b[0], -g1, 2.1e-6);
  EXPECT_NEAR(b[1] * std::cos(b[2]), -x1, 2.1e-6);
  EXPECT_NEAR(b[1] * std::sin(b[2]), -x2, 2.1e-6);
}

TEST(PaperTable1Test, LowerFormDecomposesBackToTable1) {
  const Mat3 q = rotation_from_vector(Vec3(0.3, -0.2, 0.1));
  const TriangularDecomposition d =
      decompose_lower(q * lower_sensor(kTable1P, kTable1, Vec3::Zero()).matrix);
  EXPECT_TRUE(testing::vec_near(d.p, kTable1P, 1e-14));
  EXPECT_NEAR(d.skew.gamma1, kTable1.gamma1, 1e-14);
  EXPECT_NEAR(d.skew.xi1, kTable1.xi1, 1e-14);
  EXPECT_NEAR(d.skew.xi2, kTable1.xi2, 1e-14);
  EXPECT_NEAR(d.gamma2, 1.0000010529, 5e-11);
  EXPECT_NEAR(d.xi3, 1.0000001991, 5e-11);
  EXPECT_TRUE(testing::mat_near(d.rotation, q, 1e-14));
}

}  // namespace
}  // namespace coil::model
