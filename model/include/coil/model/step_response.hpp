// The coil's response to a current step, as a reference magnetometer sees it (coil.identify,
// issue 28; MATH.md §9): a first-order lag τ = L/R after a dead time.
#pragma once

#include <span>

namespace coil::model {

/// One reference sample of a step: its time after the step was commanded (s; negative before
/// it) and the field component along the stepped coil's axis (nT).
struct StepSample {
  double t_s = 0.0;
  double value_nT = 0.0;
};

/// y(t) = base for t ≤ delay, base + amplitude·(1 − e^(−(t − delay)/τ)) after; with 1σ from
/// σ̂²(JᵀJ)⁻¹, σ̂ the residual's own scale.
struct StepResponse {
  double tau_s = 0.0;
  double tau_sigma_s = 0.0;
  double delay_s = 0.0;
  double delay_sigma_s = 0.0;
  double amplitude_nT = 0.0;
  double amplitude_sigma_nT = 0.0;
  double base_nT = 0.0;
  double residual_rms_nT = 0.0;
  int samples = 0;
  int iterations = 0;
};

/// Fits the step response (Levenberg–Marquardt from the 63 % point, MATH.md §9). Needs samples
/// before the step (t < 0) and at least 4 after it, a step above 10 times the noise, and a
/// transient that at least two samples catch; FitRefused otherwise, ModelError for non-finite
/// input.
StepResponse fit_step_response(std::span<const StepSample> samples);

}  // namespace coil::model
