// Field profile generators: sine, rotation, and the IGRF field along an orbit (MATH.md §8.4).
#include "coil/model/profile.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <numbers>
#include <string>

#include "checks.hpp"

namespace coil::model {
namespace {

using detail::require_finite;
using detail::str;

/// The sample times of a profile (header: ⌊duration/step + 1e-9⌋ + 1 of them, the last
/// clamped to the duration). `what` names the profile in errors.
std::vector<double> sample_times(double duration_s, double step_s, std::string_view what) {
  const std::string name(what);
  require_finite(duration_s, name + " duration (s)");
  require_finite(step_s, name + " step (s)");
  if (!(step_s > 0.0)) throw ModelError(name + " step must be > 0 s, got " + str(step_s));
  if (duration_s < 0.0) throw ModelError(name + " duration must be ≥ 0 s, got " + str(duration_s));
  const double steps = std::floor(duration_s / step_s + 1e-9);
  // Compared as a double first: a huge quotient does not fit a size_t.
  if (steps + 1.0 > static_cast<double>(kMaxProfilePoints)) {
    throw ModelError(name + " of " + str(duration_s) + " s at a step of " + str(step_s) +
                     " s has " + str(steps + 1.0) + " points, more than the " +
                     std::to_string(kMaxProfilePoints) + " a profile may have");
  }
  const std::size_t count = static_cast<std::size_t>(steps) + 1;
  std::vector<double> times(count);
  for (std::size_t i = 0; i < count; ++i) {
    times[i] = std::min(static_cast<double>(i) * step_s, duration_s);
  }
  return times;
}

/// The ECEF field b_ecef at the satellite in `frame`; to_ecef is the ECI → ECEF rotation.
Vec3 in_frame(FieldFrame frame, const OrbitState& state, const Mat3& to_ecef, const Vec3& b_ecef) {
  switch (frame) {
    case FieldFrame::ned:
      return ecef_to_ned(to_ecef * state.position_km) * b_ecef;
    case FieldFrame::ned_geodetic:
      return ecef_to_ned_geodetic(to_ecef * state.position_km) * b_ecef;
    case FieldFrame::lvlh:
      return eci_to_lvlh(state) * (to_ecef.transpose() * b_ecef);
    case FieldFrame::eci:
      return to_ecef.transpose() * b_ecef;
  }
  throw ModelError("unknown FieldFrame value");
}

}  // namespace

std::optional<FieldFrame> parse_field_frame(std::string_view name) {
  if (name == "ned") return FieldFrame::ned;
  if (name == "ned-geodetic") return FieldFrame::ned_geodetic;
  if (name == "lvlh") return FieldFrame::lvlh;
  if (name == "eci") return FieldFrame::eci;
  return std::nullopt;
}

std::string_view to_string(FieldFrame frame) {
  switch (frame) {
    case FieldFrame::ned:
      return "ned";
    case FieldFrame::ned_geodetic:
      return "ned-geodetic";
    case FieldFrame::lvlh:
      return "lvlh";
    case FieldFrame::eci:
      return "eci";
  }
  throw ModelError("unknown FieldFrame value");
}

std::vector<ProfilePoint> generate(const SineProfile& profile) {
  require_finite(profile.amplitude_nT, "sine profile amplitude (nT)");
  require_finite(profile.offset_nT, "sine profile offset (nT)");
  require_finite(profile.period_s, "sine profile period (s)");
  require_finite(profile.phase_rad, "sine profile phase (rad)");
  for (int i = 0; i < 3; ++i) {
    if (!(profile.period_s[i] > 0.0)) {
      throw ModelError("sine profile period of axis " + std::to_string(i + 1) +
                       " must be > 0 s, got " + str(profile.period_s[i]));
    }
  }
  const std::vector<double> times =
      sample_times(profile.duration_s, profile.step_s, "sine profile");
  const Vec3 omega = (2.0 * std::numbers::pi) * profile.period_s.cwiseInverse();
  std::vector<ProfilePoint> points;
  points.reserve(times.size());
  for (const double t : times) {
    const Vec3 angle = t * omega + profile.phase_rad;
    const Vec3 sine(std::sin(angle.x()), std::sin(angle.y()), std::sin(angle.z()));
    points.push_back({t, profile.offset_nT + profile.amplitude_nT.cwiseProduct(sine)});
  }
  return points;
}

std::vector<ProfilePoint> generate(const RotationProfile& profile) {
  require_finite(profile.magnitude_nT, "rotation profile magnitude (nT)");
  require_finite(profile.axis, "rotation profile axis");
  require_finite(profile.start, "rotation profile start");
  require_finite(profile.rate_rad_s, "rotation profile rate (rad/s)");
  if (!(profile.magnitude_nT > 0.0)) {
    throw ModelError("rotation profile magnitude must be > 0 nT, got " + str(profile.magnitude_nT));
  }
  if (profile.axis.isZero(0.0)) throw ModelError("rotation profile axis is zero");
  if (profile.start.isZero(0.0)) throw ModelError("rotation profile start is zero");
  const Vec3 axis = profile.axis.normalized();
  const Vec3 b0 = profile.magnitude_nT * profile.start.normalized();
  if (!(axis.cross(b0).norm() > 1e-9 * profile.magnitude_nT)) {
    throw ModelError("rotation profile start is parallel to the axis: the field would not turn");
  }
  const std::vector<double> times =
      sample_times(profile.duration_s, profile.step_s, "rotation profile");
  // Rodrigues: B(t) = B0 cos θ + (â × B0) sin θ + â (â·B0)(1 − cos θ), θ = rate·t.
  const Vec3 along = axis * axis.dot(b0);
  const Vec3 across = b0 - along;
  const Vec3 turned = axis.cross(b0);
  std::vector<ProfilePoint> points;
  points.reserve(times.size());
  for (const double t : times) {
    const double angle = profile.rate_rad_s * t;
    points.push_back({t, along + across * std::cos(angle) + turned * std::sin(angle)});
  }
  return points;
}

std::vector<ProfilePoint> generate(const OrbitProfile& profile, const Igrf& model) {
  require_finite(profile.epoch_unix_s, "orbit profile epoch (s since 1970)");
  require_finite(profile.scale, "orbit profile scale");
  if (profile.scale == 0.0) throw ModelError("orbit profile scale is zero: every field would be 0");
  const std::vector<double> times =
      sample_times(profile.duration_s, profile.step_s, "orbit profile");
  // Refuse the whole profile before computing any of it if it leaves the model's years.
  for (const double t : {times.front(), times.back()}) {
    const double year = decimal_year(profile.epoch_unix_s + t);
    if (year < model.first_year() || year > model.last_year()) {
      throw ModelError("orbit profile reaches the year " + str(year) +
                       ", outside the field model's span [" + str(model.first_year()) + ", " +
                       str(model.last_year()) + "]");
    }
  }
  std::vector<ProfilePoint> points;
  points.reserve(times.size());
  for (const double t : times) {
    const OrbitState state = propagate(profile.elements, t, profile.j2);
    const double unix_s = profile.epoch_unix_s + t;
    const Mat3 to_ecef = eci_to_ecef(unix_s);
    const Vec3 r_ecef = to_ecef * state.position_km;
    const Vec3 b_ecef = model.field_ecef(decimal_year(unix_s), r_ecef);
    points.push_back({t, profile.scale * in_frame(profile.frame, state, to_ecef, b_ecef)});
  }
  return points;
}

}  // namespace coil::model
