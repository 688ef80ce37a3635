// PI tuning of the field loop on a sampled first-order plant (MATH.md §9).
#include "coil/model/loop_tuning.hpp"

#include <algorithm>
#include <cmath>
#include <complex>
#include <limits>
#include <numbers>
#include <string>
#include <vector>

#include "checks.hpp"
#include "coil/model/types.hpp"

namespace coil::model {
namespace {

using cd = std::complex<double>;

// The frequency grid, up to Nyquist: fine at low frequencies, where the crossovers are.
constexpr int kGrid = 3000;

void require_plant(const LoopPlant& p) {
  if (!(p.tau_s > 0.0) || !std::isfinite(p.tau_s))
    throw ModelError("loop plant: tau_s must be > 0 (" + detail::str(p.tau_s) + ")");
  if (!(p.delay_s >= 0.0) || !std::isfinite(p.delay_s))
    throw ModelError("loop plant: delay_s must be >= 0 (" + detail::str(p.delay_s) + ")");
  if (!(p.sample_s > 0.0) || !std::isfinite(p.sample_s))
    throw ModelError("loop plant: sample_s must be > 0 (" + detail::str(p.sample_s) + ")");
}

struct Discrete {
  double a;  // e^(−T/τ)
  int delay_samples;
  double t;
};

Discrete discretise(const LoopPlant& p) {
  return {std::exp(-p.sample_s / p.tau_s), static_cast<int>(std::lround(p.delay_s / p.sample_s)),
          p.sample_s};
}

// C(z)·G(z) at z = e^(jωT): C = kp + ki·T·z/(z − 1), G = z^(−m)(1 − a)/(z − a) (the exact
// zero-order-hold equivalent of 1/(1 + sτ), MATH.md §9). Its phase as a continuous sum of the
// factors' phases, so no unwrapping is needed.
struct Loop {
  cd value;
  double phase;
};

Loop open_loop(const Discrete& d, double kp, double ki, double omega) {
  const cd z = std::polar(1.0, omega * d.t);
  const cd c = kp + ki * d.t * z / (z - 1.0);
  const cd g = (1.0 - d.a) / (z - d.a);
  const double phase = std::arg(c) + std::arg(g) - d.delay_samples * omega * d.t;
  return {c * g * std::polar(1.0, -d.delay_samples * omega * d.t), phase};
}

double sensitivity_dB(const Discrete& d, double kp, double ki, double f_hz) {
  const cd l = open_loop(d, kp, ki, 2 * std::numbers::pi * f_hz).value;
  return 20.0 * std::log10(std::abs(1.0 / (1.0 + l)));
}

double overshoot(const Discrete& d, double kp, double ki) {
  // The loop alone after a unit step of the target: x the field, e = 1 − x.
  const int n = static_cast<int>(std::ceil(5.0 / d.t));
  std::vector<double> u_hist(static_cast<std::size_t>(d.delay_samples) + 1, 0.0);
  double x = 0.0, integral = 0.0, peak = 0.0;
  for (int k = 0; k < n; ++k) {
    const double e = 1.0 - x;
    integral += ki * d.t * e;
    u_hist.insert(u_hist.begin(), kp * e + integral);
    u_hist.pop_back();
    x = d.a * x + (1.0 - d.a) * u_hist.back();
    peak = std::max(peak, x);
  }
  return std::max(0.0, peak - 1.0);
}

// Phase and gain margins; crossings counted so that a design crossing 0 dB twice is rejected.
struct Margins {
  double pm_deg = 0.0, gm_dB = std::numeric_limits<double>::infinity(), crossover_hz = 0.0;
  int crossings = 0;
};

Margins margins(const Discrete& d, double kp, double ki) {
  Margins m;
  const double nyquist = std::numbers::pi / d.t;
  double prev_mag = 0.0, prev_phase = 0.0;
  for (int i = 0; i <= kGrid; ++i) {
    // Log-spaced from 10⁻³ of Nyquist to Nyquist.
    const double omega = nyquist * std::pow(10.0, -3.0 + 3.0 * i / kGrid);
    const Loop l = open_loop(d, kp, ki, omega);
    const double mag = std::abs(l.value);
    if (i > 0 && prev_mag >= 1.0 && mag < 1.0) {
      if (m.crossings++ == 0) {
        m.pm_deg = 180.0 + l.phase * 180.0 / std::numbers::pi;
        m.crossover_hz = omega / (2 * std::numbers::pi);
      }
    }
    if (i > 0 && prev_mag < 1.0 && mag >= 1.0) ++m.crossings;
    if (i > 0 && prev_phase > -std::numbers::pi && l.phase <= -std::numbers::pi &&
        !std::isfinite(m.gm_dB))
      m.gm_dB = -20.0 * std::log10(mag);
    prev_mag = mag;
    prev_phase = l.phase;
  }
  return m;
}

}  // namespace

LoopPerformance loop_performance(const LoopPlant& plant, double kp, double ki) {
  require_plant(plant);
  if (!(kp >= 0.0) || !(ki >= 0.0) || !std::isfinite(kp) || !std::isfinite(ki))
    throw ModelError("loop gains must be finite and >= 0 (kp " + detail::str(kp) + ", ki " +
                     detail::str(ki) + ")");
  const Discrete d = discretise(plant);
  const Margins m = margins(d, kp, ki);
  LoopPerformance p;
  p.phase_margin_deg = m.pm_deg;
  p.gain_margin_dB = m.gm_dB;
  p.crossover_hz = m.crossover_hz;
  p.rejection_0_1hz_dB = sensitivity_dB(d, kp, ki, 0.1);
  p.rejection_1hz_dB = sensitivity_dB(d, kp, ki, 1.0);
  p.step_overshoot = overshoot(d, kp, ki);
  return p;
}

LoopTuning tune_loop(const LoopPlant& plant, double phase_margin_deg) {
  require_plant(plant);
  if (!(phase_margin_deg >= 10.0 && phase_margin_deg <= 89.0))
    throw ModelError("phase margin " + detail::str(phase_margin_deg) + "° is outside 10 .. 89°");
  const Discrete d = discretise(plant);
  auto acceptable = [&](double kp, double ki) {
    const Margins m = margins(d, kp, ki);
    return m.crossings == 1 && m.pm_deg >= phase_margin_deg && m.gm_dB >= 6.0;
  };
  // For each kp, the largest ki that keeps the margins (bisection: more ki only loses phase);
  // then the kp whose largest ki is the largest.
  LoopTuning best;
  const double ki_max = 10.0 / d.t;
  for (int i = 1; i <= 100; ++i) {
    const double kp = 0.05 * i;
    if (!acceptable(kp, 1e-6)) continue;
    double lo = 1e-6, hi = ki_max;
    if (acceptable(kp, hi)) lo = hi;
    for (int it = 0; it < 40 && hi - lo > 1e-4 * hi; ++it) {
      const double mid = (lo + hi) / 2.0;
      (acceptable(kp, mid) ? lo : hi) = mid;
    }
    if (lo > best.ki) {
      best.kp = kp;
      best.ki = lo;
    }
  }
  if (!(best.ki > 0.0)) {
    throw ModelError("no PI gains reach a phase margin of " + detail::str(phase_margin_deg) +
                     "° on this plant (tau " + detail::str(plant.tau_s) + " s, delay " +
                     detail::str(plant.delay_s) + " s, sample " + detail::str(plant.sample_s) +
                     " s)");
  }
  best.performance = loop_performance(plant, best.kp, best.ki);
  return best;
}

}  // namespace coil::model
