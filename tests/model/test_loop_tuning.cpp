// PI tuning of the field loop (issue 28; MATH.md §9) on the simulated facility's plant: coil
// τ 25 ms, the reference at 100 Hz.
#include <gtest/gtest.h>

#include <cstdio>

#include "coil/model/loop_tuning.hpp"
#include "coil/model/types.hpp"

namespace coil::model::loop_tuning_test {
namespace {

const LoopPlant kSim{0.025, 0.0, 0.01};

TEST(LoopTuningTest, TheConfiguredGainsReject1HzBy11dBAsTheFacilityMeasured) {
  // config/sim.json's kp 0.5, ki 20/s: the issue measured −10.9 dB at 1 Hz, which is
  // |1/(1 + kp + ki/jω)|, the PI on an ideal coil; the 25 ms lag and the sampling cost 0.4 dB.
  const LoopPerformance p = loop_performance(kSim, 0.5, 20.0);
  EXPECT_NEAR(p.rejection_1hz_dB, -10.5, 0.1);
  EXPECT_GT(p.phase_margin_deg, 80.0);
}

TEST(LoopTuningTest, SixtyDegreesOfPhaseMarginRejectByTwentyAndFortyDecibels) {
  const LoopTuning t = tune_loop(kSim);
  const LoopPerformance& p = t.performance;
  std::printf(
      "tuned: kp %.3f, ki %.1f/s; PM %.1f°, GM %.1f dB, crossover %.1f Hz, "
      "rejection %.1f dB at 0.1 Hz, %.1f dB at 1 Hz, overshoot %.1f %%\n",
      t.kp, t.ki, p.phase_margin_deg, p.gain_margin_dB, p.crossover_hz, p.rejection_0_1hz_dB,
      p.rejection_1hz_dB, 100 * p.step_overshoot);
  EXPECT_GE(p.phase_margin_deg, 60.0);
  EXPECT_LT(p.phase_margin_deg, 61.0);  // the margin asked for, not a lot more
  EXPECT_GE(p.gain_margin_dB, 6.0);
  EXPECT_LE(p.rejection_1hz_dB, -20.0);
  EXPECT_LE(p.rejection_0_1hz_dB, -40.0);
  EXPECT_LE(p.step_overshoot, 0.10);
  // More margin costs rejection; a dead time of two samples costs more.
  const LoopTuning safer = tune_loop(kSim, 75.0);
  EXPECT_GE(safer.performance.phase_margin_deg, 75.0);
  EXPECT_GT(safer.performance.rejection_1hz_dB, p.rejection_1hz_dB);
  const LoopTuning late = tune_loop({0.025, 0.02, 0.01});
  EXPECT_GE(late.performance.phase_margin_deg, 60.0);
  EXPECT_LT(late.ki, t.ki);
}

TEST(LoopTuningTest, RefusesPlantsAndMarginsOutOfRange) {
  EXPECT_THROW(tune_loop({0.0, 0.0, 0.01}), ModelError);
  EXPECT_THROW(tune_loop({0.025, -1.0, 0.01}), ModelError);
  EXPECT_THROW(tune_loop({0.025, 0.0, 0.0}), ModelError);
  EXPECT_THROW(tune_loop(kSim, 95.0), ModelError);
  EXPECT_THROW(loop_performance(kSim, -1.0, 2.0), ModelError);
}

}  // namespace
}  // namespace coil::model::loop_tuning_test
