// Background drift from a sweep's zero-field points (MATH.md §7.9): measured at the zero points,
// interpolated in time and subtracted from the shell points before a sensor fit.
#pragma once

#include <span>
#include <vector>

#include "coil/model/fit.hpp"
#include "coil/model/types.hpp"

namespace coil::model {

/// A zero-field point of a sweep (target field 0): when it was measured and what the sensor
/// read, its offset plus the background at that time.
struct TimedZero {
  /// Time of the point, s, on the same origin as the shell points' times (e.g. the midpoint of
  /// its averaging window, in s since the sweep started).
  double t_s = 0.0;
  /// The sensor's outputs, EU.
  Vec3 output_EU = Vec3::Zero();
};

/// What the drift is measured from.
enum class DriftReference {
  /// The earliest zero point: the fitted offsets are those of the sweep's start. Its noise goes
  /// into the offsets (σ of one zero point).
  first,
  /// The mean of the zero points: no added offset noise, but the offsets absorb the sweep's
  /// mean drift.
  mean,
};

/// The drift correct_drift measured and removed.
struct DriftCorrection {
  /// The reference the drift is measured from.
  DriftReference reference = DriftReference::first;
  /// Zero points used.
  int zero_points = 0;
  /// The zero-point output the drift is measured from (the first one's, or their mean), EU;
  /// zero without zero points.
  Vec3 reference_EU = Vec3::Zero();
  /// Per zero point, in the order given: its output minus reference_EU, EU.
  std::vector<Vec3> drift_EU;
  /// Per channel, the largest |drift| over the zero points, EU.
  Vec3 max_abs_drift_per_channel_EU = Vec3::Zero();
  /// The largest |drift| over zero points and channels, EU.
  double max_abs_drift_EU = 0.0;
  /// Per shell point, in the order given: the drift subtracted from its output, EU.
  std::vector<Vec3> subtracted_EU;
};

/// The drift at time t_s: zero-point drift (output − reference) interpolated linearly in time
/// between the zero points around t_s, held at the first / last zero point's value before / after
/// them; zero without zero points. Zero points may come in any order. Throws ModelError for
/// non-finite times or outputs.
Vec3 drift_at(std::span<const TimedZero> zeros, double t_s,
              DriftReference reference = DriftReference::first);

/// Removes the background drift the zero points measure from the shell points, in place:
/// points[i].output_EU −= drift_at(zeros, times_s[i], reference), points[i].field_nT unchanged
/// (MATH.md §7.9). Without zero points (or with one) nothing changes. Call it before fit(),
/// fit_vector(), fit_thin_shell() or fit_scalar(). Throws ModelError if times_s and points
/// differ in length, or for non-finite times or outputs.
DriftCorrection correct_drift(std::span<const TimedZero> zeros, std::span<const double> times_s,
                              std::span<FitPoint> points,
                              DriftReference reference = DriftReference::first);

}  // namespace coil::model
