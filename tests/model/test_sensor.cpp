// Tests of the sensor models, magnetic axes and frame rotations (MATH.md §3).
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "coil/model/decompose.hpp"
#include "coil/model/sensor.hpp"
#include "model_test_util.hpp"

namespace coil::model {
namespace {

using ::testing::HasSubstr;
using testing::kDeg;
using testing::mat_near;
using testing::vec_near;

Triad random_triad(std::mt19937_64& rng, double max_skew_rad) {
  const Mat3 a = testing::random_axes(rng, max_skew_rad);
  return Triad::from_unit_vectors(a.col(0), a.col(1), a.col(2));
}

double max_skew(const Triad& t) {
  return std::max({std::abs(t.gamma1()), std::abs(t.xi1()), std::abs(t.xi2())});
}

TEST(SensorTest, LowerAndUpperMatricesByElement) {
  const SkewAngles s{-0.002, 0.001, 0.0005};
  const Triad t = Triad::from_skew(s);
  const Vec3 p(1.1, 0.9, 1.05);
  const Mat3 lower = lower_sensor(p, s, Vec3::Zero()).matrix;
  Mat3 expected;
  expected << p[0], 0, 0,                     //
      s.gamma1 * p[0], t.gamma2() * p[1], 0,  //
      s.xi1 * p[0], s.xi2 * p[1], t.xi3() * p[2];
  EXPECT_TRUE(mat_near(lower, expected, 1e-16));
  EXPECT_TRUE(mat_near(upper_sensor(p, s, Vec3::Zero()).matrix, t.axes() * p.asDiagonal(), 0.0));
}

TEST(SensorTest, CscSeesAFieldAlongACoilAxisInOneChannelOnly) {
  // Paper §7.1: a field along c1 gives output in channel 1 only; a field along k^C in all three.
  const SkewAngles s{0.003, -0.002, 0.004};
  const Triad coil = Triad::from_skew(s);
  const SensorResponse csc = upper_sensor(Vec3(1.01, 0.99, 1.02), s, Vec3(5, -3, 2));
  const Vec3 out = csc.output_for_field(1e4 * coil.axes().col(0)) - csc.offset;
  EXPECT_NEAR(out[0], 1e4 / 1.01, 1e-9);
  EXPECT_NEAR(out[1], 0.0, 1e-9);
  EXPECT_NEAR(out[2], 0.0, 1e-9);
  const Vec3 out_k = csc.output_for_field(Vec3(0, 0, 1e4)) - csc.offset;
  EXPECT_GT(std::abs(out_k[0]), 1.0);
  EXPECT_GT(std::abs(out_k[1]), 1.0);
  // The CDC is the other way round: a field along the third orthogonal axis is seen by
  // channel 3 only.
  const SensorResponse cdc = lower_sensor(Vec3(1.01, 0.99, 1.02), s, Vec3::Zero());
  const Vec3 cdc_k = cdc.output_for_field(Vec3(0, 0, 1e4));
  EXPECT_NEAR(cdc_k[0], 0.0, 1e-9);
  EXPECT_NEAR(cdc_k[1], 0.0, 1e-9);
}

TEST(SensorTest, OutputFieldRoundTrip) {
  std::mt19937_64 rng(31);
  for (int n = 0; n < 200; ++n) {
    const Triad t = random_triad(rng, 5.0 * kDeg);
    const SensorResponse r = lower_sensor(Vec3(1.0, 1.0, 1.0) + testing::random_vec(rng, 0.05),
                                          t.skew(), testing::random_vec(rng, 50.0));
    const Vec3 b = testing::random_vec(rng, 6e4);
    EXPECT_LE((r.field_from_output(r.output_for_field(b)) - b).norm(), 1e-12 * b.norm());
  }
  EXPECT_THROW((SensorResponse{Mat3::Zero(), Vec3::Zero()}.output_for_field(Vec3::Ones())),
               ModelError);
}

TEST(SensorTest, MagneticAxesAreTheReciprocalBasis) {
  std::mt19937_64 rng(32);
  for (int n = 0; n < 300; ++n) {
    const Triad coil = random_triad(rng, 8.0 * kDeg);
    const Mat3& c = coil.axes();
    const Mat3 m = magnetic_axes(coil);
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) {
        EXPECT_NEAR(m.col(i).dot(c.col(j)), i == j ? 1.0 : 0.0, 1e-15) << i << j;
      }
    }
    // Eq. 22-23, from cross and triple products.
    const double vc = c.col(0).dot(c.col(1).cross(c.col(2)));
    const double vm = m.col(0).dot(m.col(1).cross(m.col(2)));
    EXPECT_NEAR(coil_volume(coil), vc, 1e-15);
    EXPECT_NEAR(magnetic_volume(coil), vm, 1e-14);
    EXPECT_NEAR(vc * vm, 1.0, 1e-14);
    EXPECT_NEAR(vc, 1.0 / (coil.gamma2() * coil.xi3()), 1e-15);
    EXPECT_TRUE(vec_near(m.col(0), c.col(1).cross(c.col(2)) / vc, 1e-15));
    EXPECT_TRUE(vec_near(m.col(1), c.col(2).cross(c.col(0)) / vc, 1e-15));
    EXPECT_TRUE(vec_near(m.col(2), c.col(0).cross(c.col(1)) / vc, 1e-15));
  }
}

TEST(SensorTest, MagneticFrameAndExactRotation) {
  std::mt19937_64 rng(33);
  for (int n = 0; n < 300; ++n) {
    const Triad coil = random_triad(rng, 8.0 * kDeg);
    const Mat3 f = magnetic_frame(coil);
    EXPECT_TRUE(mat_near(f.transpose() * f, Mat3::Identity(), 1e-15));
    EXPECT_NEAR(f.determinant(), 1.0, 1e-15);
    // k^M is along c3, i^M along m1.
    EXPECT_NEAR(f.col(2).cross(coil.axes().col(2)).norm(), 0.0, 1e-15);
    EXPECT_GT(f.col(2).dot(coil.axes().col(2)), 0.0);
    EXPECT_TRUE(vec_near(f.col(0), magnetic_axes(coil).col(0).normalized(), 1e-15));

    const Mat3 r = coil_to_magnetic_rotation(coil);
    EXPECT_TRUE(mat_near(r * r.transpose(), Mat3::Identity(), 1e-15));
    EXPECT_NEAR(r.determinant(), 1.0, 1e-15);
    // The same sensor: upper in the coil frame, lower in the magnetic frame (Table 4).
    const Vec3 p = Vec3::Ones() + testing::random_vec(rng, 0.05);
    const Mat3 in_m = r * upper_sensor(p, coil.skew(), Vec3::Zero()).matrix;
    EXPECT_TRUE(testing::is_lower(in_m, 1e-15));
    EXPECT_TRUE(mat_near(magnetic_frame_sensor(p, coil, Vec3::Zero()).matrix, in_m, 1e-15));
  }
}

TEST(SensorTest, FirstOrderRotationIsWithinSecondOrderOfTheExactOne) {
  std::mt19937_64 rng(34);
  for (int n = 0; n < 300; ++n) {
    const Triad coil = random_triad(rng, 5.0 * kDeg);
    const double eps = max_skew(coil);
    const Mat3 exact = coil_to_magnetic_rotation(coil);
    const double err =
        (coil_to_magnetic_rotation_first_order(coil.skew()) - exact).cwiseAbs().maxCoeff();
    EXPECT_LE(err, 2.0 * eps * eps) << "eps " << eps;
    // Ψ is the rotation angle of R to first order.
    EXPECT_NEAR(psi(coil.skew()), rotation_angle(exact), 2.0 * eps * eps);
  }
  // The error really is second order: shrinking the skew 10× shrinks it about 100×.
  const SkewAngles big{0.02, -0.015, 0.01};
  const SkewAngles small{0.002, -0.0015, 0.001};
  const auto err = [](const SkewAngles& s) {
    return (coil_to_magnetic_rotation_first_order(s) -
            coil_to_magnetic_rotation(Triad::from_skew(s)))
        .cwiseAbs()
        .maxCoeff();
  };
  EXPECT_NEAR(err(small) / err(big), 0.01, 0.002);
}

TEST(SensorTest, CrossTalk) {
  Mat3 f;
  f << 0, 0.001, 0.002, 0.003, 0, 0.004, 0.005, 0.006, 0;
  const Mat3 ct = cross_talk_matrix(f);
  EXPECT_EQ(ct(0, 0), 1.0);
  EXPECT_EQ(ct(0, 1), -0.001);
  EXPECT_EQ(ct(2, 1), -0.006);
  const SkewAngles s{-0.001, 0.0005, 0.0004};
  const Vec3 p(1.01, 0.98, 1.02);
  const Mat3 m = lower_sensor_with_cross_talk(p, s, f, Vec3::Zero()).matrix;
  // Eq. 16 to first order: [[1, −f12, −f13], [γ1 − f21 γ2, γ2, −f23 γ2], ...]·diag(p).
  const Triad t = Triad::from_skew(s);
  Mat3 eq16;
  eq16 << 1, -f(0, 1), -f(0, 2),                                           //
      s.gamma1 - f(1, 0) * t.gamma2(), t.gamma2(), -f(1, 2) * t.gamma2(),  //
      s.xi1 - f(2, 0) * t.xi3(), s.xi2 - f(2, 1) * t.xi3(), t.xi3();
  EXPECT_TRUE(mat_near(m, eq16 * p.asDiagonal(), 2e-5));
  // The full matrix is a rotation times a lower-triangular one.
  const TriangularDecomposition d = decompose_lower(m);
  EXPECT_TRUE(mat_near(d.rotation * d.triangular, m, 1e-15));
  EXPECT_TRUE(testing::is_lower(d.triangular));
  Mat3 diag_f = f;
  diag_f(1, 1) = 0.1;
  EXPECT_THAT([&] { cross_talk_matrix(diag_f); }, ::testing::Throws<ModelError>());
}

TEST(SensorTest, RejectsBadInput) {
  const SkewAngles s{};
  EXPECT_THROW(lower_sensor(Vec3(1, 0, 1), s, Vec3::Zero()), ModelError);
  EXPECT_THROW(upper_sensor(Vec3(1, NAN, 1), s, Vec3::Zero()), ModelError);
  EXPECT_THROW(upper_sensor(Vec3::Ones(), s, Vec3(INFINITY, 0, 0)), ModelError);
  EXPECT_THROW(lower_sensor(Vec3::Ones(), {NAN, 0, 0}, Vec3::Zero()), ModelError);
}

TEST(RotationTest, RotationVectorMatchesRodrigues) {
  std::mt19937_64 rng(35);
  for (int n = 0; n < 200; ++n) {
    const Vec3 v = testing::random_vec(rng, 1.5);
    const double th = v.norm();
    const Vec3 k = v / th;
    Mat3 kx;
    kx << 0, -k.z(), k.y(), k.z(), 0, -k.x(), -k.y(), k.x(), 0;
    const Mat3 rodrigues = Mat3::Identity() + std::sin(th) * kx + (1 - std::cos(th)) * kx * kx;
    EXPECT_TRUE(mat_near(rotation_from_vector(v), rodrigues, 1e-15));
    EXPECT_TRUE(vec_near(rotation_vector(rodrigues), v, 1e-14));
    EXPECT_NEAR(rotation_angle(rodrigues), th, 1e-14);
  }
  // Small angles keep their relative precision.
  const Vec3 tiny(1e-9, -2e-9, 3e-9);
  EXPECT_LE((rotation_vector(rotation_from_vector(tiny)) - tiny).norm(), 1e-22);
  EXPECT_EQ(rotation_from_vector(Vec3::Zero()), Mat3::Identity());
  EXPECT_THROW(rotation_vector(2.0 * Mat3::Identity()), ModelError);
  EXPECT_THROW(rotation_vector(-Mat3::Identity()), ModelError);
  EXPECT_THROW(rotation_from_vector(Vec3(NAN, 0, 0)), ModelError);
}

}  // namespace
}  // namespace coil::model
