// Background drift from a sweep's zero-field points (MATH.md §7.9).
#include "coil/model/drift.hpp"

#include <algorithm>
#include <cmath>
#include <iterator>
#include <string>
#include <utility>

#include "checks.hpp"

namespace coil::model {
namespace {

// The zero points' drift (output − reference) by increasing time.
struct DriftCurve {
  Vec3 reference = Vec3::Zero();
  std::vector<std::pair<double, Vec3>> samples;
};

DriftCurve drift_curve(std::span<const TimedZero> zeros, DriftReference reference) {
  DriftCurve curve;
  for (const TimedZero& z : zeros) {
    detail::require_finite(z.t_s, "zero point time");
    detail::require_finite(z.output_EU, "zero point output");
    curve.samples.emplace_back(z.t_s, z.output_EU);
  }
  if (curve.samples.empty()) return curve;
  // Stable, so zero points at the same time keep their order (the first given is "first").
  std::stable_sort(curve.samples.begin(), curve.samples.end(),
                   [](const auto& a, const auto& b) { return a.first < b.first; });
  if (reference == DriftReference::first) {
    curve.reference = curve.samples.front().second;
  } else {
    for (const auto& s : curve.samples) curve.reference += s.second;
    curve.reference /= static_cast<double>(curve.samples.size());
  }
  for (auto& s : curve.samples) s.second -= curve.reference;
  return curve;
}

Vec3 evaluate(const DriftCurve& curve, double t_s) {
  const auto& s = curve.samples;
  if (s.empty()) return Vec3::Zero();
  // The first zero point later than t_s; t_s lies in [before, after) between them.
  const auto after = std::upper_bound(s.begin(), s.end(), t_s,
                                      [](double t, const auto& z) { return t < z.first; });
  if (after == s.begin()) return s.front().second;
  if (after == s.end()) return s.back().second;
  const auto before = std::prev(after);
  const double lambda = (t_s - before->first) / (after->first - before->first);
  return (1.0 - lambda) * before->second + lambda * after->second;
}

}  // namespace

Vec3 drift_at(std::span<const TimedZero> zeros, double t_s, DriftReference reference) {
  detail::require_finite(t_s, "drift time");
  return evaluate(drift_curve(zeros, reference), t_s);
}

DriftCorrection correct_drift(std::span<const TimedZero> zeros, std::span<const double> times_s,
                              std::span<FitPoint> points, DriftReference reference) {
  if (times_s.size() != points.size()) {
    throw ModelError("drift correction: " + std::to_string(times_s.size()) + " times but " +
                     std::to_string(points.size()) + " points");
  }
  for (const double t : times_s) detail::require_finite(t, "shell point time");
  for (const FitPoint& p : points) detail::require_finite(p.output_EU, "shell point output");
  const DriftCurve curve = drift_curve(zeros, reference);

  DriftCorrection out;
  out.reference = reference;
  out.zero_points = static_cast<int>(zeros.size());
  out.reference_EU = curve.reference;
  out.drift_EU.reserve(zeros.size());
  for (const TimedZero& z : zeros) {
    const Vec3 d = z.output_EU - curve.reference;
    out.drift_EU.push_back(d);
    out.max_abs_drift_per_channel_EU = out.max_abs_drift_per_channel_EU.cwiseMax(d.cwiseAbs());
  }
  out.max_abs_drift_EU = out.max_abs_drift_per_channel_EU.maxCoeff();
  out.subtracted_EU.reserve(points.size());
  for (std::size_t i = 0; i < points.size(); ++i) {
    const Vec3 d = evaluate(curve, times_s[i]);
    points[i].output_EU -= d;
    out.subtracted_EU.push_back(d);
  }
  return out;
}

}  // namespace coil::model
