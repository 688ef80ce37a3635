// Averages of magnetometer samples, as magnetometer.read, background.measure and sweeps use.
#pragma once

#include <chrono>
#include <cstddef>
#include <optional>
#include <span>

#include "coil/drivers/magnetometer.hpp"
#include "coil/model/sensor.hpp"

namespace coil::daemon {

struct Average {
  std::size_t count = 0;  ///< valid samples in the mean
  std::size_t invalid = 0;
  std::size_t overload = 0;
  model::Vec3 eu_mean = model::Vec3::Zero();
  model::Vec3 eu_std = model::Vec3::Zero();
  std::optional<double> temperature_C;
  std::optional<model::Vec3> field_mean_nT;  ///< through the magnetometer's calibration
  std::optional<model::Vec3> field_std_nT;
  /// |B|, nT: a scalar magnetometer's reading, or the magnitude of a calibrated vector's field.
  std::optional<double> total_mean_nT;
  std::optional<double> total_std_nT;
  std::chrono::system_clock::time_point first, last;
};

/// The EU vectors of the valid samples, in order.
std::vector<model::Vec3> valid_outputs(std::span<const drivers::Sample> samples);

/// Mean and standard deviation of the valid samples (and of the calibrated field if `cal`);
/// `scalar`: the samples are a total-field magnetometer's, |B| in EU[0].
Average average(std::span<const drivers::Sample> samples, const std::optional<model::SensorResponse>& cal,
                bool scalar = false);

}  // namespace coil::daemon
