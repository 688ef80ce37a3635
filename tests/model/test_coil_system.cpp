// Tests of field ↔ currents for a skew coil system (MATH.md §2, eqs. 7-8).
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/LU>
#include <limits>

#include "coil/model/coil_system.hpp"
#include "model_test_util.hpp"

namespace coil::model {
namespace {

using ::testing::HasSubstr;
using testing::kDeg;
using testing::vec_near;

using testing::kInf;
using testing::kNaN;

// c1 = x, c2 = (0.6, 0.8, 0) (≈36.87° skew towards c1), c3 = z; axis 3 wired backwards.
CoilSystem hand_worked_system() {
  return CoilSystem(Triad::from_unit_vectors(Vec3(1, 0, 0), Vec3(0.6, 0.8, 0), Vec3(0, 0, 1)),
                    Vec3(1000.0, 2000.0, -500.0), Vec3(10.0, -20.0, 30.0));
}

TEST(CoilSystemTest, HandWorkedExample) {
  const CoilSystem sys = hand_worked_system();
  // I = (0.5, 1, 2) A: s∘I = (500, 2000, −1000) nT; U(s∘I) = (500 + 0.6·2000, 0.8·2000, −1000);
  // plus the background: (1710, 1580, −970) nT.
  EXPECT_TRUE(vec_near(sys.field_from(Vec3(0.5, 1.0, 2.0)), Vec3(1710.0, 1580.0, -970.0), 1e-12));
  EXPECT_TRUE(vec_near(sys.currents_for(Vec3(1710.0, 1580.0, -970.0)), Vec3(0.5, 1.0, 2.0), 1e-15));
  // The background alone needs no current.
  EXPECT_TRUE(vec_near(sys.currents_for(sys.background_nT()), Vec3::Zero(), 0.0));
  // A field straight along +z needs a negative current in the reversed coil 3.
  EXPECT_LT(sys.currents_for(sys.background_nT() + Vec3(0, 0, 100)).z(), 0.0);
}

TEST(CoilSystemTest, MatchesAnIndependentGeneralSolve) {
  std::mt19937_64 rng(21);
  std::uniform_real_distribution<double> scale(5e3, 5e4);
  for (int n = 0; n < 500; ++n) {
    const Mat3 a = testing::random_axes(rng, 5.0 * kDeg);
    const Triad triad = Triad::from_unit_vectors(a.col(0), a.col(1), a.col(2));
    Vec3 s(scale(rng), -scale(rng), scale(rng));
    const Vec3 bg = testing::random_vec(rng, 5e4);
    const CoilSystem sys(triad, s, bg);
    const Vec3 target = testing::random_vec(rng, 1e5);
    // B − B_bg = A·diag(s)·I, with A rebuilt from the frame of eq. 3 and solved by full-pivot LU.
    const Mat3 frame = orthogonal_frame(a.col(0), a.col(1));
    const Mat3 field_per_amp = frame.transpose() * a * s.asDiagonal();
    const Vec3 expected = field_per_amp.fullPivLu().solve(target - bg);
    const Vec3 got = sys.currents_for(target);
    EXPECT_LE((got - expected).norm(), 1e-12 * expected.norm()) << n;
    EXPECT_TRUE(testing::mat_near(sys.field_per_current(), field_per_amp, 1e-9));
  }
}

TEST(CoilSystemTest, CurrentsFieldCurrentsRoundTrip) {
  std::mt19937_64 rng(22);
  for (int n = 0; n < 500; ++n) {
    const Mat3 a = testing::random_axes(rng, 8.0 * kDeg);
    const CoilSystem sys(Triad::from_unit_vectors(a.col(0), a.col(1), a.col(2)),
                         Vec3(3e4, 2.5e4, -4e4) + testing::random_vec(rng, 1e3),
                         testing::random_vec(rng, 5e4));
    const Vec3 currents = testing::random_vec(rng, 10.0);
    const Vec3 back = sys.currents_for(sys.field_from(currents));
    EXPECT_LE((back - currents).norm(), 1e-12 * currents.norm()) << n;
    const Vec3 target = testing::random_vec(rng, 1e5);
    EXPECT_LE((sys.field_from(sys.currents_for(target)) - target).norm(), 1e-12 * target.norm());
  }
}

TEST(CoilSystemTest, WithBackgroundKeepsTheCoils) {
  const CoilSystem sys = hand_worked_system();
  const CoilSystem moved = sys.with_background(Vec3(1, 2, 3));
  EXPECT_EQ(moved.background_nT(), Vec3(1, 2, 3));
  EXPECT_EQ(moved.scale_nT_per_A(), sys.scale_nT_per_A());
  EXPECT_EQ(moved.triad().axes(), sys.triad().axes());
  EXPECT_TRUE(vec_near(moved.currents_for(Vec3(1, 2, 3)), Vec3::Zero(), 0.0));
}

TEST(CoilSystemTest, RejectsZeroAndNonFiniteInput) {
  const Triad t = Triad::orthogonal();
  try {
    CoilSystem(t, Vec3(1.0, 0.0, 1.0));
    ADD_FAILURE() << "zero scale accepted";
  } catch (const ModelError& e) {
    EXPECT_THAT(e.what(), HasSubstr("axis 2 is zero"));
  }
  for (double bad : {kNaN, kInf}) {
    EXPECT_THROW(CoilSystem(t, Vec3(1.0, bad, 1.0)), ModelError);
    EXPECT_THROW(CoilSystem(t, Vec3::Ones(), Vec3(0.0, 0.0, bad)), ModelError);
    const CoilSystem sys(t, Vec3::Ones());
    EXPECT_THROW(sys.currents_for(Vec3(bad, 0.0, 0.0)), ModelError);
    EXPECT_THROW(sys.field_from(Vec3(0.0, bad, 0.0)), ModelError);
    EXPECT_THROW(sys.with_background(Vec3(bad, 0.0, 0.0)), ModelError);
  }
}

TEST(SourceCalibrationTest, GainAndOffset) {
  const SourceCalibration cal{1.02, 0.01};
  EXPECT_DOUBLE_EQ(delivered_for_commanded(cal, 2.0), 2.05);
  EXPECT_DOUBLE_EQ(commanded_for_delivered(cal, 2.05), 2.0);
  EXPECT_DOUBLE_EQ(commanded_for_delivered(SourceCalibration{}, -3.5), -3.5);
  for (double amps : {-10.0, -0.3, 0.0, 0.7, 9.9}) {
    EXPECT_NEAR(delivered_for_commanded(cal, commanded_for_delivered(cal, amps)), amps, 1e-15);
  }
  EXPECT_THROW(commanded_for_delivered({0.0, 0.0}, 1.0), ModelError);
  EXPECT_THROW(delivered_for_commanded({0.0, 0.0}, 1.0), ModelError);
  EXPECT_THROW(commanded_for_delivered({kNaN, 0.0}, 1.0), ModelError);
  EXPECT_THROW(commanded_for_delivered({1.0, kInf}, 1.0), ModelError);
  EXPECT_THROW(delivered_for_commanded(cal, kNaN), ModelError);
}

}  // namespace
}  // namespace coil::model
