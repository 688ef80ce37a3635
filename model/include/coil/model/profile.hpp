// Field profiles: time series of field set-points for the coils to play back (MATH.md §8.4).
#pragma once

#include <cstddef>
#include <optional>
#include <string_view>
#include <vector>

#include "coil/model/igrf.hpp"
#include "coil/model/orbit.hpp"
#include "coil/model/types.hpp"

namespace coil::model {

/// The most points one profile may have (a 10 Hz profile of 27 h), so a mistyped step
/// cannot exhaust memory.
inline constexpr std::size_t kMaxProfilePoints = 1'000'000;

/// One set-point: the field B_nT (frame as the profile says) from t_s after the profile starts.
struct ProfilePoint {
  double t_s;
  Vec3 B_nT;
};

// Every generator samples at t = 0, step, 2·step, … ≤ duration, the last sample falling on the
// duration when it is a multiple of the step within 1e-9·step (it is then t = duration
// exactly): ⌊duration/step + 1e-9⌋ + 1 points. Each throws ModelError, naming the value, for
// non-finite input, step ≤ 0, duration < 0 or more than kMaxProfilePoints points.

/// Per axis: B_i(t) = offset_i + amplitude_i · sin(2π t / period_i + phase_i). Every period
/// must be > 0 (also on an axis of zero amplitude).
struct SineProfile {
  Vec3 amplitude_nT;
  Vec3 offset_nT;
  Vec3 period_s;
  Vec3 phase_rad;
  double duration_s;
  double step_s;
};

/// A field of constant magnitude turning about `axis` (any non-zero vector; normalised) at
/// rate_rad_s, right-handed (positive rate: counter-clockwise seen from the axis' tip):
/// B(0) = magnitude_nT · start/|start| and B(t) = R(axis, rate·t) · B(0). The component along
/// the axis is kept, so B sweeps a cone of half-angle ∠(start, axis) (a great circle when start
/// ⊥ axis) and |B| = magnitude_nT throughout: the dynamic counterpart of a thin-shell sweep.
/// magnitude_nT must be > 0 and start non-zero and not parallel to the axis (|ŝ × â| > 1e-9);
/// the rate may be any finite value (0: a constant field).
struct RotationProfile {
  double magnitude_nT;
  Vec3 axis;
  Vec3 start;
  double rate_rad_s;
  double duration_s;
  double step_s;
};

/// The frame an orbit profile's field is expressed in.
enum class FieldFrame {
  /// Geocentric local north, east, down at the satellite (ecef_to_ned).
  ned,
  /// Geodetic (WGS84) north, east, down at the satellite (ecef_to_ned_geodetic): what a
  /// geodetic calculator gives.
  ned_geodetic,
  /// The satellite's LVLH frame (eci_to_lvlh): x ≈ along-track, y = −orbit normal, z = nadir.
  lvlh,
  /// ECI, equatorial of date (OrbitState).
  eci,
};

/// Parses "ned", "ned-geodetic", "lvlh" or "eci"; nullopt for anything else.
std::optional<FieldFrame> parse_field_frame(std::string_view name);

/// The name parse_field_frame accepts: "ned", "ned-geodetic", "lvlh" or "eci".
std::string_view to_string(FieldFrame frame);

/// The IGRF field along a Kepler orbit, expressed in `frame`, multiplied by `scale` (a
/// non-zero finite factor, e.g. to play an orbit at reduced field). Point i is the field at
/// the satellite propagate(elements, t_i, j2) reaches at UTC epoch_unix_s + t_i, rotated to
/// ECEF by eci_to_ecef at that instant, at its decimal_year.
struct OrbitProfile {
  KeplerElements elements;
  /// The UTC instant (s since 1970-01-01T00:00:00Z) of the elements and of t = 0.
  double epoch_unix_s;
  double duration_s;
  double step_s;
  bool j2 = false;
  FieldFrame frame = FieldFrame::ned;
  double scale = 1.0;
};

/// The sine profile's points (see SineProfile).
std::vector<ProfilePoint> generate(const SineProfile& profile);

/// The rotation profile's points (see RotationProfile).
std::vector<ProfilePoint> generate(const RotationProfile& profile);

/// The orbit profile's points from `model` (Igrf::igrf14() for IGRF-14). Throws ModelError as
/// propagate does for the elements, for a zero scale, and if the profile's start or end lies
/// outside the model's years.
std::vector<ProfilePoint> generate(const OrbitProfile& profile, const Igrf& model);

}  // namespace coil::model
