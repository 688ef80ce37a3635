// Sample statistics of magnetometer readings: the mean and spread behind every average, and
// the white-noise estimate the sweep's stability check uses.
#pragma once

#include <cstddef>
#include <span>

#include "coil/model/types.hpp"

namespace coil::model {

/// Mean and sample standard deviation (n − 1) per component.
struct MeanStd {
  std::size_t count = 0;
  Vec3 mean = Vec3::Zero();
  Vec3 std = Vec3::Zero();  ///< zero for fewer than two values
};

MeanStd mean_std(std::span<const Vec3> values);

/// Per-component white-noise σ from successive differences: RMS(x[i+1] − x[i]) / √2. A slow
/// drift hardly touches it, unlike the window's std, which includes the drift itself.
/// Zero for fewer than two values.
Vec3 successive_difference_noise(std::span<const Vec3> values);

/// True when the means of the first and second half of `values` agree within four times the
/// noise of successive differences (two means of h samples differ by σ·√(2/h)), plus `floor`
/// per component. False when a half has fewer than two values, or when they drift apart.
bool halves_agree(std::span<const Vec3> values, double floor);

}  // namespace coil::model
