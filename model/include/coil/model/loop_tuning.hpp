// PI gains of the closed field loop from the identified plant (MATH.md §9, issue 28): the loop
// of daemon/field_loop.hpp on a coil with a first-order lag, sampled by the reference.
#pragma once

namespace coil::model {

/// What the loop acts on: the coil current (and so the field) follows a step of the command
/// as 1 − e^(−t/τ), seen by a reference sampled every sample_s after a dead time delay_s.
struct LoopPlant {
  /// Coil time constant τ = L/R, s; > 0.
  double tau_s = 0.025;
  /// Dead time between a correction leaving and the field starting to move, s; ≥ 0. Rounded
  /// to whole samples.
  double delay_s = 0.0;
  /// The reference's sample period, s; > 0 (the loop corrects once a sample).
  double sample_s = 0.01;
};

/// What the loop's PI gains give on a plant (MATH.md §9).
struct LoopPerformance {
  /// Phase margin at the (first) gain crossover, degrees.
  double phase_margin_deg = 0.0;
  /// Gain margin at the phase crossover, dB (infinity when the phase never reaches −180°).
  double gain_margin_dB = 0.0;
  /// Gain crossover frequency, Hz.
  double crossover_hz = 0.0;
  /// 20·log10|S| of the disturbance sensitivity S = 1/(1 + C·G) at 0.1 Hz and 1 Hz, dB
  /// (negative: rejected).
  double rejection_0_1hz_dB = 0.0;
  double rejection_1hz_dB = 0.0;
  /// Overshoot of the loop's own step response (no feed-forward), fraction of the step.
  double step_overshoot = 0.0;
};

/// Gains and what they give.
struct LoopTuning {
  double kp = 0.0;
  /// 1/s.
  double ki = 0.0;
  LoopPerformance performance;
};

/// The loop's performance with gains kp, ki (the discrete PI of FieldLoop: u_k = kp·e_k + I_k,
/// I_k = I_(k−1) + ki·T·e_k) on `plant`. Throws ModelError for a plant or gains out of range.
LoopPerformance loop_performance(const LoopPlant& plant, double kp, double ki);

/// The PI gains with the most integral gain (the most rejection at low frequencies) whose
/// phase margin is at least `phase_margin_deg` (10 .. 89) and gain margin at least 6 dB, with
/// one gain crossover. Throws ModelError for a plant or margin out of range.
LoopTuning tune_loop(const LoopPlant& plant, double phase_margin_deg = 60.0);

}  // namespace coil::model
