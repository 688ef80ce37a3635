// Tests of the rotation × triangular factorisations.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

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

struct Truth {
  Mat3 rotation;
  Vec3 p;
  Triad triad;
};

Truth random_truth(std::mt19937_64& rng) {
  const Mat3 a = testing::random_axes(rng, 5.0 * kDeg);
  return {testing::random_rotation(rng), Vec3(1e3, 1e3, 1e3) + testing::random_vec(rng, 50.0),
          Triad::from_unit_vectors(a.col(0), a.col(1), a.col(2))};
}

void expect_recovered(const TriangularDecomposition& d, const Truth& truth) {
  EXPECT_TRUE(mat_near(d.rotation, truth.rotation, 1e-13));
  EXPECT_TRUE(vec_near(d.p, truth.p, 1e-10));
  EXPECT_NEAR(d.skew.gamma1, truth.triad.gamma1(), 1e-13);
  EXPECT_NEAR(d.skew.xi1, truth.triad.xi1(), 1e-13);
  EXPECT_NEAR(d.skew.xi2, truth.triad.xi2(), 1e-13);
  EXPECT_NEAR(d.gamma2, truth.triad.gamma2(), 1e-13);
  EXPECT_NEAR(d.xi3, truth.triad.xi3(), 1e-13);
}

TEST(DecomposeTest, RecoversALowerSensorBehindARotation) {
  std::mt19937_64 rng(41);
  for (int n = 0; n < 300; ++n) {
    const Truth truth = random_truth(rng);
    const Mat3 lower = lower_sensor(truth.p, truth.triad.skew(), Vec3::Zero()).matrix;
    expect_recovered(decompose_lower(truth.rotation * lower), truth);
  }
}

TEST(DecomposeTest, RecoversAnUpperSensorBehindARotation) {
  std::mt19937_64 rng(42);
  for (int n = 0; n < 300; ++n) {
    const Truth truth = random_truth(rng);
    const Mat3 upper = upper_sensor(truth.p, truth.triad.skew(), Vec3::Zero()).matrix;
    expect_recovered(decompose_upper(truth.rotation * upper), truth);
  }
}

TEST(DecomposeTest, AnyRightHandedMatrixFactors) {
  std::mt19937_64 rng(43);
  int tested = 0;
  while (tested < 300) {
    Mat3 m;
    m << testing::random_vec(rng, 10.0), testing::random_vec(rng, 10.0),
        testing::random_vec(rng, 10.0);
    if (m.determinant() < 1e-3) continue;
    ++tested;
    for (const auto& d : {decompose_lower(m), decompose_upper(m)}) {
      EXPECT_TRUE(mat_near(d.rotation.transpose() * d.rotation, Mat3::Identity(), 1e-14));
      EXPECT_NEAR(d.rotation.determinant(), 1.0, 1e-14);
      EXPECT_TRUE((d.p.array() > 0.0).all());
      EXPECT_LE((d.rotation * d.triangular - m).norm(), 1e-13 * m.norm());
    }
    const TriangularDecomposition lo = decompose_lower(m);
    EXPECT_TRUE(testing::is_lower(lo.triangular));
    EXPECT_LE((lower_matrix(lo.skew) * lo.p.asDiagonal() - lo.triangular).norm(), 1e-13 * m.norm());
    const TriangularDecomposition up = decompose_upper(m);
    EXPECT_TRUE(testing::is_upper(up.triangular));
    EXPECT_LE((up.triad().axes() * up.p.asDiagonal() - up.triangular).norm(), 1e-13 * m.norm());
  }
}

TEST(DecomposeTest, CoilFrameCscBecomesTheMagneticFrameLowerForm) {
  std::mt19937_64 rng(44);
  for (int n = 0; n < 100; ++n) {
    const Truth truth = random_truth(rng);
    const Mat3 csc = upper_sensor(truth.p, truth.triad.skew(), Vec3::Zero()).matrix;
    const TriangularDecomposition d = decompose_lower(csc);
    // csc = Rᵀ · L_M·diag(p/|m|): the rotation is the coil → magnetic R, transposed.
    EXPECT_TRUE(mat_near(d.rotation, coil_to_magnetic_rotation(truth.triad).transpose(), 1e-14));
    const Vec3 m_norms = magnetic_axes(truth.triad).colwise().norm().transpose();
    EXPECT_TRUE(vec_near(d.p, truth.p.cwiseQuotient(m_norms), 1e-10));
    const SkewAngles ms = magnetic_triad(truth.triad).skew();
    EXPECT_NEAR(d.skew.gamma1, ms.gamma1, 1e-14);
    EXPECT_NEAR(d.skew.xi1, ms.xi1, 1e-14);
    EXPECT_NEAR(d.skew.xi2, ms.xi2, 1e-14);
  }
}

TEST(DecomposeTest, RejectsLeftHandedSingularAndNonFinite) {
  Mat3 flipped = Mat3::Identity();
  flipped(1, 1) = -1.0;
  for (auto* f : {&decompose_lower, &decompose_upper}) {
    try {
      f(flipped);
      ADD_FAILURE() << "left-handed matrix accepted";
    } catch (const ModelError& e) {
      EXPECT_THAT(e.what(), HasSubstr("det < 0"));
    }
    Mat3 singular;
    singular << 1, 2, 3, 2, 4, 6, 0, 0, 1;
    EXPECT_THAT([&] { f(singular); }, ::testing::ThrowsMessage<ModelError>(HasSubstr("singular")));
    EXPECT_THROW(f(Mat3::Zero()), ModelError);
    Mat3 nan = Mat3::Identity();
    nan(0, 2) = std::numeric_limits<double>::quiet_NaN();
    EXPECT_THROW(f(nan), ModelError);
  }
}

}  // namespace
}  // namespace coil::model
