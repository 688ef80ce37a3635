// coil.identify's step-response fit (issue 28; MATH.md §9): hidden τ and dead time, the
// reference at 100 Hz with 0.02 nT noise, a 100 nT step.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <random>
#include <vector>

#include "coil/model/fit.hpp"
#include "coil/model/step_response.hpp"

namespace coil::model::step_response_test {
namespace {

std::vector<StepSample> step(double tau, double delay, double phase, double noise,
                             std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> n(0.0, noise);
  std::vector<StepSample> out;
  for (int i = -10; i < 40; ++i) {
    const double t = (i + phase) * 0.01;
    const double x = t - delay;
    const double y = 500.0 + (x > 0.0 ? 100.0 * (1.0 - std::exp(-x / tau)) : 0.0);
    out.push_back({t, y + n(rng)});
  }
  return out;
}

TEST(StepResponseTest, RecoversHiddenTimeConstantsAndDeadTimesWithin3Sigma) {
  std::mt19937_64 truth(7);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  double worst = 0.0;
  for (std::uint64_t seed = 1; seed <= 5; ++seed) {
    const double tau = 0.015 + 0.025 * u(truth), delay = 0.008 * u(truth), phase = u(truth);
    const StepResponse r = fit_step_response(step(tau, delay, phase, 0.02, seed));
    const double z_tau = std::abs(r.tau_s - tau) / r.tau_sigma_s;
    worst = std::max(worst, z_tau);
    EXPECT_LE(z_tau, 3.0) << "seed " << seed << ": tau " << r.tau_s << " for " << tau;
    EXPECT_LE(std::abs(r.delay_s - delay), 3.0 * r.delay_sigma_s + 1e-6) << "seed " << seed;
    EXPECT_LE(r.tau_sigma_s, 1e-3 * tau * 10);  // better than 1 %
    EXPECT_NEAR(r.amplitude_nT, 100.0, 3.0 * r.amplitude_sigma_nT);
    EXPECT_NEAR(r.residual_rms_nT, 0.02, 0.006);
  }
  std::printf("step response, 5 hidden plants: worst |tau error| %.2f sigma\n", worst);
}

TEST(StepResponseTest, RefusesAStepLostInTheNoiseOrTooFewSamples) {
  EXPECT_THROW(fit_step_response(step(0.025, 0.0, 0.3, 20.0, 1)), FitRefused);
  auto few = step(0.025, 0.0, 0.3, 0.02, 1);
  few.resize(12);
  EXPECT_THROW(fit_step_response(few), FitRefused);
}

}  // namespace
}  // namespace coil::model::step_response_test
