// Sample statistics.
#include "coil/model/statistics.hpp"

#include <algorithm>
#include <cmath>

namespace coil::model {

MeanStd mean_std(std::span<const Vec3> values) {
  MeanStd r;
  r.count = values.size();
  if (values.empty()) return r;
  Vec3 sum = Vec3::Zero();
  for (const auto& v : values) sum += v;
  const double n = static_cast<double>(values.size());
  r.mean = sum / n;
  if (values.size() < 2) return r;
  // Two passes: the squares of deviations, not of raw values, so offsets of 1e5 nT with sub-nT
  // noise keep their digits.
  Vec3 sq = Vec3::Zero();
  for (const auto& v : values) sq += (v - r.mean).cwiseAbs2();
  r.std = (sq / (n - 1.0)).cwiseSqrt();
  return r;
}

Vec3 successive_difference_noise(std::span<const Vec3> values) {
  if (values.size() < 2) return Vec3::Zero();
  Vec3 sum_sq = Vec3::Zero();
  for (std::size_t i = 1; i < values.size(); ++i) sum_sq += (values[i] - values[i - 1]).cwiseAbs2();
  return (sum_sq / (2.0 * static_cast<double>(values.size() - 1))).cwiseSqrt();
}

bool halves_agree(std::span<const Vec3> values, double floor) {
  const std::size_t half = values.size() / 2;
  if (half < 2) return false;
  const Vec3 first = mean_std(values.first(half)).mean;
  const Vec3 second = mean_std(values.subspan(half)).mean;
  const Vec3 allowed = 4.0 * successive_difference_noise(values) * std::sqrt(2.0 / static_cast<double>(half)) +
                       Vec3::Constant(floor);
  return ((first - second).cwiseAbs().array() <= allowed.array()).all();
}

}  // namespace coil::model
