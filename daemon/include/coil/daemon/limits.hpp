// The limits of the three coil axes and the field at the centre, and the straight ramps planned
// within them: pure values, shared by the controller's writes, the sweep's and the profile's
// validation.
#pragma once

#include <array>
#include <span>
#include <string>

#include "coil/daemon/error.hpp"
#include "coil/drivers/clock.hpp"
#include "coil/model/coil_system.hpp"
#include "coil/model/profile.hpp"

namespace coil::daemon {

using model::Vec3;

/// Limits of one coil axis. A zero slew, compliance or inductance means "no such limit".
struct AxisLimits {
  double current_A = 0.0;
  double slew_A_per_s = 0.0;
  double compliance_V = 0.0;
  double inductance_H = 0.0;
  double resistance_ohm = 0.0;
};

/// A move of one axis from `from_A` to `to_A` that ends nearer zero on the same side, or at zero.
bool toward_zero(double from_A, double to_A) noexcept;

/// What the coils may carry and how fast they may change. Every check returns the limit error
/// (Reason::limit, naming the limit, the axis, the value and the limit) of the first axis that
/// fails.
class Limits {
 public:
  Limits() = default;
  /// `field_nT`: |B_i| per coil-frame component at the centre, background included (0: none).
  Limits(const std::array<AxisLimits, 3>& axes, const Vec3& field_nT) : axes_(axes), field_nT_(field_nT) {}

  const AxisLimits& axis(int a) const { return axes_[static_cast<std::size_t>(a)]; }

  /// Whether `to_A` (and the field `field_nT` it makes) may be commanded from `from_A`. An axis
  /// that moves toward zero without crossing it is never refused by the current or compliance
  /// limit, nor is the field checked when every axis does: the way down from an adopted current
  /// beyond a limit is always open.
  Outcome<> check(const Vec3& from_A, const Vec3& to_A, const Vec3& field_nT) const;
  /// The duration of the straight ramp from `from_A` to `to_A` at the fastest rate slew and
  /// compliance allow on every axis, s.
  Outcome<double> ramp_duration(const Vec3& from_A, const Vec3& to_A) const;
  /// The same for a safety ramp, which is never refused: where compliance leaves no headroom,
  /// the slew limit alone.
  double safety_ramp_duration(const Vec3& from_A, const Vec3& to_A) const;
  /// Whether slew and compliance let the straight step from `from_A` to `to_A` complete within
  /// `dt_s`.
  Outcome<> check_step(const Vec3& from_A, const Vec3& to_A, double dt_s) const;
  /// As far along the straight step from `from_A` toward `wanted_A` as check() and
  /// check_step(dt_s) allow (to 2⁻⁴⁰ of the step), with `coil` giving the field; `limit` names
  /// the limit that clamped it, and stays as it is when the whole step is allowed.
  Vec3 furthest_step(const model::CoilSystem& coil, const Vec3& from_A, const Vec3& wanted_A,
                     double dt_s, std::string& limit) const;

 private:
  /// The fastest |dI/dt| of axis `a` from `from_A` to `to_A`: the slew limit, and
  /// L·dI/dt + R·I ≤ V all the way (toward zero, |R·I − L·|dI/dt|| ≤ V); +inf when neither
  /// applies.
  Outcome<double> max_rate(int a, double from_A, double to_A) const;

  std::array<AxisLimits, 3> axes_{};
  Vec3 field_nT_ = Vec3::Zero();
};

/// A straight ramp in current space: every axis arrives together, so the field moves on the
/// straight line between the two fields (eq. 8 is linear).
struct Ramp {
  Vec3 from_A;
  Vec3 to_A;
  drivers::Clock::time_point start;
  double duration_s = 0.0;

  /// How far the ramp is at `now`, 0..1. A ramp that fits in one tick of `tick_s` is one step.
  double progress(drivers::Clock::time_point now, double tick_s) const;
  Vec3 at(double progress) const { return from_A + progress * (to_A - from_A); }
};

/// Whether `target_nT` may be held from zero current (a sweep point).
Outcome<> validate_field(const Limits& limits, const model::CoilSystem& coil, const Vec3& target_nT);
/// Whether a field profile may be played at `speed` with `correction_nT` added to every point:
/// each point within the current, compliance and field limits, each step between points within
/// slew and compliance in its own dt (t_k − t_{k−1})/speed; with `loop`, the wrap from the last
/// point but one to the first (the first replaces the last at the shared instant). The error's
/// `index` names the first point that fails.
Outcome<> validate_profile(const Limits& limits, const model::CoilSystem& coil,
                           const Vec3& correction_nT, std::span<const model::ProfilePoint> points,
                           double speed, bool loop);

}  // namespace coil::daemon
