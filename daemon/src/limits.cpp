// Limits and ramps (see limits.hpp).
#include "coil/daemon/limits.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

#include <fmt/format.h>

#include "coil/daemon/limit_message.hpp"

namespace coil::daemon {

namespace {

Error limit_error(std::string message, std::string limit, int axis, double value, double max) {
  Error e = make_error(Reason::limit, std::move(message));
  e.limit = std::move(limit);
  e.axis = axis;
  e.value = value;
  e.max = max;
  return e;
}

}  // namespace

bool toward_zero(double from_A, double to_A) noexcept {
  return to_A == 0.0 ||
         (std::signbit(to_A) == std::signbit(from_A) && std::abs(to_A) <= std::abs(from_A));
}

Outcome<> Limits::check(const Vec3& from_A, const Vec3& to_A, const Vec3& field_nT) const {
  if (!field_nT.allFinite() || !to_A.allFinite()) {
    return make_error(Reason::invalid_argument, "the request gives non-finite currents or field");
  }
  std::array<bool, 3> down{};
  for (int a = 0; a < 3; ++a) down[a] = toward_zero(from_A[a], to_A[a]);
  const bool all_down = down[0] && down[1] && down[2];
  for (int a = 0; a < 3 && !all_down; ++a) {
    const double limit = field_nT_[a];
    if (limit > 0 && std::abs(field_nT[a]) > limit) {
      return limit_error(limit_message(fmt::format("|B_{}|", kAxisNames[a]), std::abs(field_nT[a]),
                                       "the field limit", limit, "nT"),
                         "field_nT", a, std::abs(field_nT[a]), limit);
    }
  }
  for (int a = 0; a < 3; ++a) {
    if (down[a]) continue;
    const AxisLimits& l = axis(a);
    const double i = std::abs(to_A[a]);
    if (l.current_A > 0 && i > l.current_A) {
      return limit_error(limit_message(fmt::format("|I_{}|", kAxisNames[a]), i, "the current limit",
                                       l.current_A, "A"),
                         "current_A", a, i, l.current_A);
    }
    if (l.compliance_V > 0 && l.resistance_ohm * i > l.compliance_V) {
      return limit_error(limit_message(fmt::format("R·I_{}", kAxisNames[a]), l.resistance_ohm * i,
                                       "the compliance", l.compliance_V, "V"),
                         "compliance_V", a, l.resistance_ohm * i, l.compliance_V);
    }
  }
  return {};
}

Outcome<double> Limits::max_rate(int a, double from_A, double to_A) const {
  const AxisLimits& l = axis(a);
  const double rate =
      l.slew_A_per_s > 0 ? l.slew_A_per_s : std::numeric_limits<double>::infinity();
  if (l.inductance_H <= 0 || l.compliance_V <= 0) return rate;
  if (toward_zero(from_A, to_A)) {
    // Toward zero the inductance's voltage opposes R·I: |R·I − L·|dI/dt|| ≤ V, tightest where
    // |I| is smallest, at the end of the ramp.
    return std::min(rate, (l.compliance_V + l.resistance_ohm * std::abs(to_A)) / l.inductance_H);
  }
  // L·dI/dt + R·I ≤ V along the whole path; |I| is largest at one end of a straight ramp.
  const double i_max = std::max(std::abs(from_A), std::abs(to_A));
  const double headroom = l.compliance_V - l.resistance_ohm * i_max;
  if (headroom <= 0) {
    return limit_error(fmt::format("axis {}: no compliance headroom left for a ramp at {:.6g} A",
                                   kAxisNames[a], i_max),
                       "compliance_V", a, l.resistance_ohm * i_max, l.compliance_V);
  }
  return std::min(rate, headroom / l.inductance_H);
}

Outcome<double> Limits::ramp_duration(const Vec3& from_A, const Vec3& to_A) const {
  double duration = 0.0;
  for (int a = 0; a < 3; ++a) {
    const double step = std::abs(to_A[a] - from_A[a]);
    if (step == 0.0) continue;
    auto rate = max_rate(a, from_A[a], to_A[a]);
    if (!rate) return rate.error();
    if (std::isfinite(rate.value())) duration = std::max(duration, step / rate.value());
  }
  return duration;
}

double Limits::safety_ramp_duration(const Vec3& from_A, const Vec3& to_A) const {
  if (auto planned = ramp_duration(from_A, to_A)) return planned.value();
  double duration = 0.0;
  for (int a = 0; a < 3; ++a) {
    const double slew = axis(a).slew_A_per_s;
    if (slew > 0) duration = std::max(duration, std::abs(to_A[a] - from_A[a]) / slew);
  }
  return duration;
}

Outcome<> Limits::check_step(const Vec3& from_A, const Vec3& to_A, double dt_s) const {
  for (int a = 0; a < 3; ++a) {
    const double step = std::abs(to_A[a] - from_A[a]);
    if (step == 0.0) continue;
    auto rate = max_rate(a, from_A[a], to_A[a]);
    if (!rate) return rate.error();
    const double needed = step / dt_s;
    if (needed <= rate.value() * (1 + 1e-12)) continue;
    const AxisLimits& l = axis(a);
    if (l.slew_A_per_s > 0 && needed > l.slew_A_per_s) {
      return limit_error(fmt::format("axis {} needs {:.6g} A/s over {:.6g} s, more than the slew "
                                     "limit {:.6g} A/s",
                                     kAxisNames[a], needed, dt_s, l.slew_A_per_s),
                         "slew_A_per_s", a, needed, l.slew_A_per_s);
    }
    const double i_max = std::max(std::abs(from_A[a]), std::abs(to_A[a]));
    const double volts = l.inductance_H * needed + l.resistance_ohm * i_max;
    return limit_error(fmt::format("axis {} needs L·dI/dt + R·I = {:.6g} V over {:.6g} s, more "
                                   "than the compliance {:.6g} V",
                                   kAxisNames[a], volts, dt_s, l.compliance_V),
                       "compliance_V", a, volts, l.compliance_V);
  }
  return {};
}

Vec3 Limits::furthest_step(const model::CoilSystem& coil, const Vec3& from_A, const Vec3& wanted_A,
                           double dt_s, std::string& limit) const {
  auto allowed = [&](const Vec3& to) -> Outcome<> {
    if (auto l = check(from_A, to, coil.field_from(to)); !l) return l;
    return check_step(from_A, to, dt_s);
  };
  auto whole = allowed(wanted_A);
  if (whole) return wanted_A;
  // Along the straight step the allowed part is an interval from `from_A`: the current, field
  // and R·I limits are convex in the currents, and the time slew and compliance need grows
  // with the step. Bisect for its end.
  limit = whole.error().limit;
  double lo = 0.0;
  double hi = 1.0;
  for (int i = 0; i < 40; ++i) {
    const double mid = 0.5 * (lo + hi);
    (allowed(from_A + mid * (wanted_A - from_A)) ? lo : hi) = mid;
  }
  return from_A + lo * (wanted_A - from_A);
}

double Ramp::progress(drivers::Clock::time_point now, double tick_s) const {
  // A move that fits in one tick is one step: the limits allow it as a jump like any ramp step.
  if (duration_s <= tick_s) return 1.0;
  return std::min(1.0, std::chrono::duration<double>(now - start).count() / duration_s);
}

Outcome<> validate_field(const Limits& limits, const model::CoilSystem& coil, const Vec3& target_nT) {
  const Vec3 currents = coil.currents_for(target_nT);
  if (auto l = limits.check(Vec3::Zero(), currents, target_nT); !l) return l;
  if (auto d = limits.ramp_duration(Vec3::Zero(), currents); !d) return d.error();
  return {};
}

Outcome<> validate_profile(const Limits& limits, const model::CoilSystem& coil,
                           const Vec3& correction_nT, std::span<const model::ProfilePoint> points,
                           double speed, bool loop) {
  auto at = [](Error e, std::size_t index) {
    e.message = fmt::format("point {}: {}", index, e.message);
    e.index = index;
    return e;
  };
  Vec3 previous_A = Vec3::Zero();
  for (std::size_t k = 0; k < points.size(); ++k) {
    const Vec3 field = points[k].B_nT + correction_nT;
    const Vec3 currents = coil.currents_for(field);
    if (auto l = limits.check(Vec3::Zero(), currents, field); !l) return at(l.error(), k);
    if (k > 0) {
      const double dt = (points[k].t_s - points[k - 1].t_s) / speed;
      if (auto s = limits.check_step(previous_A, currents, dt); !s) return at(s.error(), k);
    }
    previous_A = currents;
  }
  if (loop && points.size() >= 2) {
    const std::size_t n = points.size();
    const Vec3 from = coil.currents_for(points[n > 2 ? n - 2 : 0].B_nT + correction_nT);
    const Vec3 to = coil.currents_for(points[0].B_nT + correction_nT);
    if (auto s = limits.check_step(from, to, (points[n - 1].t_s - points[n - 2].t_s) / speed); !s) {
      Error e = at(s.error(), 0);
      e.message += " (the wrap from the end of one pass to the start of the next)";
      return e;
    }
  }
  return {};
}

}  // namespace coil::daemon
