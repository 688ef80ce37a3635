// Tests of skew triads and their orthogonal frames (MATH.md §1).
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <numbers>

#include "coil/model/triad.hpp"
#include "model_test_util.hpp"

namespace coil::model {
namespace {

using ::testing::HasSubstr;
using testing::kDeg;
using testing::mat_near;

using testing::kInf;
using testing::kNaN;

// The closed form of U from γ, ξ (MATH.md §2, eq. 8), written out independently.
Mat3 u_closed_form(double g1, double g2, double x1, double x2, double x3) {
  Mat3 u;
  u << 1.0, -g1 / g2, (g1 * x2 - g2 * x1) / (g2 * x3),  //
      0.0, 1.0 / g2, -x2 / (g2 * x3),                   //
      0.0, 0.0, 1.0 / x3;
  return u;
}

template <class F>
std::string error_of(F&& f) {
  try {
    f();
  } catch (const ModelError& e) {
    return e.what();
  }
  return "(no ModelError thrown)";
}

TEST(TriadTest, OrthogonalIsTheIdentity) {
  const Triad t = Triad::orthogonal();
  EXPECT_EQ(t.axes(), Mat3::Identity());
  EXPECT_EQ(t.u_inverse(), Mat3::Identity());
  EXPECT_EQ(t.deviations(), Vec3::Zero());
  EXPECT_EQ(t.volume(), 1.0);
}

TEST(TriadTest, HandWorkedSingleDeviation) {
  // Axis 2 leans 1° towards axis 1 in the 1-2 plane: a2 = (sin 1°, cos 1°, 0).
  const double d = 1.0 * kDeg;
  const Triad t = Triad::from_deviations(d, 0.0, 0.0);
  Mat3 u;
  u << 1.0, std::sin(d), 0.0, 0.0, std::cos(d), 0.0, 0.0, 0.0, 1.0;
  EXPECT_TRUE(mat_near(t.axes(), u, 1e-16));
  // j = γ1 a1 + γ2 a2: γ2 = 1/cos d, γ1 = −tan d.
  EXPECT_NEAR(t.gamma1(), -std::tan(d), 1e-16);
  EXPECT_NEAR(t.gamma2(), 1.0 / std::cos(d), 1e-15);
  EXPECT_NEAR(t.xi1(), 0.0, 1e-16);
  EXPECT_NEAR(t.xi2(), 0.0, 1e-16);
  EXPECT_NEAR(t.xi3(), 1.0, 1e-16);
  EXPECT_NEAR(t.deviations()[0], d, 1e-16);
}

TEST(TriadTest, FromUnitVectorsInAnyFrame) {
  std::mt19937_64 rng(11);
  for (int n = 0; n < 200; ++n) {
    const Mat3 a = testing::random_axes(rng, 5.0 * kDeg);
    const Triad t = Triad::from_unit_vectors(a.col(0), a.col(1), a.col(2));
    // The frame of eq. 3 is orthonormal and right-handed, and in it A = Fᵀ·[a1 a2 a3] = U.
    const Mat3 f = orthogonal_frame(a.col(0), a.col(1));
    EXPECT_TRUE(mat_near(f.transpose() * f, Mat3::Identity(), 1e-15));
    EXPECT_NEAR(f.determinant(), 1.0, 1e-15);
    EXPECT_TRUE(mat_near(f.transpose() * a, t.axes(), 1e-15));
    // The cosines are the dot products, whatever the frame.
    EXPECT_NEAR(t.cosines()[0], a.col(0).dot(a.col(1)), 1e-15);
    EXPECT_NEAR(t.cosines()[1], a.col(0).dot(a.col(2)), 1e-15);
    EXPECT_NEAR(t.cosines()[2], a.col(1).dot(a.col(2)), 1e-15);
    EXPECT_NEAR(t.volume(), a.determinant(), 1e-14);
    // Lengths are ignored.
    const Triad scaled = Triad::from_unit_vectors(3.0 * a.col(0), 0.5 * a.col(1), 7.0 * a.col(2));
    EXPECT_TRUE(mat_near(scaled.axes(), t.axes(), 1e-15));
  }
}

TEST(TriadTest, IdentitiesOnRandomTriads) {
  std::mt19937_64 rng(12);
  for (int n = 0; n < 500; ++n) {
    const Mat3 a = testing::random_axes(rng, 8.0 * kDeg);
    const Triad t = Triad::from_unit_vectors(a.col(0), a.col(1), a.col(2));
    const Mat3& u = t.axes();
    EXPECT_TRUE(testing::is_upper(u));
    EXPECT_TRUE(testing::is_upper(t.u_inverse()));
    EXPECT_TRUE((u.diagonal().array() > 0.0).all());
    EXPECT_TRUE(mat_near(u * t.u_inverse(), Mat3::Identity(), 1e-15));
    EXPECT_TRUE(mat_near(t.u_inverse() * u, Mat3::Identity(), 1e-15));
    for (int c = 0; c < 3; ++c) EXPECT_NEAR(u.col(c).norm(), 1.0, 1e-15);
    // Eq. 4 and its paper form for ξ3.
    const Vec3 cos_n = t.cosines();
    EXPECT_NEAR(t.gamma2(), std::sqrt(1.0 + t.gamma1() * t.gamma1()), 1e-15);
    EXPECT_NEAR(cos_n[0], -t.gamma1() / t.gamma2(), 1e-15);
    EXPECT_NEAR(
        t.xi3(),
        std::sqrt(1.0 + t.xi1() * t.xi1() + t.xi2() * t.xi2() + 2.0 * t.xi1() * t.xi2() * cos_n[0]),
        1e-15);
    EXPECT_NEAR(
        t.xi3(),
        std::sqrt((1.0 - cos_n[0] * cos_n[0]) / (1.0 - cos_n.squaredNorm() + 2.0 * cos_n.prod())),
        1e-14);
    EXPECT_TRUE(
        mat_near(u, u_closed_form(t.gamma1(), t.gamma2(), t.xi1(), t.xi2(), t.xi3()), 1e-15));
    EXPECT_NEAR(t.volume(), 1.0 / (t.gamma2() * t.xi3()), 1e-15);
    // Every constructor gives back the same triad.
    EXPECT_TRUE(mat_near(Triad::from_skew(t.skew()).axes(), u, 1e-15));
    EXPECT_TRUE(mat_near(Triad::from_cosines(cos_n[0], cos_n[1], cos_n[2]).axes(), u, 1e-15));
    const Vec3 d = t.deviations();
    EXPECT_TRUE(mat_near(Triad::from_deviations(d[0], d[1], d[2]).axes(), u, 1e-15));
    EXPECT_TRUE(mat_near(Triad::from_axes_matrix(u).axes(), u, 1e-15));
    EXPECT_TRUE(mat_near(Triad::from_axes_elements(u(0, 1), u(0, 2), u(1, 2)).u_inverse(),
                         t.u_inverse(), 1e-15));
  }
}

TEST(TriadTest, DeviationSignIsPositiveWhenAxesLeanTogether) {
  const Triad t = Triad::from_unit_vectors(Vec3(1, 0, 0), Vec3(0.01, 1, 0), Vec3(0, 0, 1));
  EXPECT_GT(t.deviations()[0], 0.0);
  EXPECT_LT(t.gamma1(), 0.0);
}

TEST(TriadTest, RejectsDegenerateAxes) {
  const Vec3 x(1, 0, 0), y(0, 1, 0), z(0, 0, 1);
  EXPECT_THAT(error_of([&] { Triad::from_unit_vectors(x, 2.0 * x, z); }), HasSubstr("parallel"));
  EXPECT_THAT(error_of([&] { Triad::from_unit_vectors(x, -x, z); }), HasSubstr("parallel"));
  EXPECT_THAT(error_of([&] { Triad::from_unit_vectors(x, y, Vec3(1, 1, 0)); }),
              HasSubstr("coplanar"));
  EXPECT_THAT(error_of([&] { Triad::from_unit_vectors(x, y, -z); }), HasSubstr("left-handed"));
  EXPECT_THAT(error_of([&] { Triad::from_unit_vectors(Vec3::Zero(), y, z); }),
              HasSubstr("zero vector"));
  EXPECT_THAT(error_of([] { Triad::from_cosines(1.0, 0.0, 0.0); }), HasSubstr("parallel"));
  // Three axes at 120° in one plane: Gram determinant 0.
  EXPECT_THAT(error_of([] { Triad::from_cosines(-0.5, -0.5, -0.5); }), HasSubstr("coplanar"));
  EXPECT_THROW(Triad::from_cosines(0.9, 0.9, -0.9), ModelError);
  EXPECT_THROW(Triad::from_deviations(std::numbers::pi / 2, 0.0, 0.0), ModelError);
  EXPECT_THROW(Triad::from_skew({1e12, 0.0, 0.0}), ModelError);
  EXPECT_THAT(error_of([&] { orthogonal_frame(x, 3.0 * x); }), HasSubstr("parallel"));
}

TEST(TriadTest, RejectsNonFiniteInput) {
  const Vec3 y(0, 1, 0), z(0, 0, 1);
  for (double bad : {kNaN, kInf, -kInf}) {
    EXPECT_THAT(error_of([&] { Triad::from_unit_vectors(Vec3(1, bad, 0), y, z); }),
                HasSubstr("not finite"));
    EXPECT_THROW(Triad::from_cosines(0.0, bad, 0.0), ModelError);
    EXPECT_THROW(Triad::from_deviations(0.0, 0.0, bad), ModelError);
    EXPECT_THAT(error_of([&] { Triad::from_skew({bad, 0.0, 0.0}); }), HasSubstr("gamma1"));
    EXPECT_THROW(Triad::from_skew({0.0, 0.0, bad}), ModelError);
    EXPECT_THROW(Triad::from_axes_elements(bad, 0.0, 0.0), ModelError);
    Mat3 m = Mat3::Identity();
    m(1, 2) = bad;
    EXPECT_THROW(Triad::from_axes_matrix(m), ModelError);
  }
}

TEST(TriadTest, FromAxesMatrixRejectsWhatIsNotAnAxesMatrix) {
  Mat3 lower = Mat3::Identity();
  lower(2, 0) = 0.1;
  EXPECT_THAT(error_of([&] { Triad::from_axes_matrix(lower); }), HasSubstr("upper triangular"));
  EXPECT_THAT(error_of([] { Triad::from_axes_matrix(2.0 * Mat3::Identity()); }), HasSubstr("unit"));
  Mat3 flipped = Mat3::Identity();
  flipped(2, 2) = -1.0;
  EXPECT_THAT(error_of([&] { Triad::from_axes_matrix(flipped); }), HasSubstr("left-handed"));
}

}  // namespace
}  // namespace coil::model
