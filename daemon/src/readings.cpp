// Averages of magnetometer samples.
#include "coil/daemon/readings.hpp"

#include "coil/model/statistics.hpp"

namespace coil::daemon {

std::vector<model::Vec3> valid_outputs(std::span<const drivers::Sample> samples) {
  std::vector<model::Vec3> eu;
  eu.reserve(samples.size());
  for (const auto& s : samples) {
    if (s.quality == drivers::SampleQuality::valid) eu.emplace_back(s.eu[0], s.eu[1], s.eu[2]);
  }
  return eu;
}

Average average(std::span<const drivers::Sample> samples, const std::optional<model::SensorResponse>& cal,
                bool scalar) {
  Average a;
  double tsum = 0.0;
  std::size_t tcount = 0;
  for (const auto& s : samples) {
    if (s.quality == drivers::SampleQuality::invalid) ++a.invalid;
    if (s.quality == drivers::SampleQuality::overload) ++a.overload;
    if (s.quality != drivers::SampleQuality::valid) continue;
    if (a.count == 0) a.first = s.utc;
    a.last = s.utc;
    ++a.count;
    if (s.temperature_C) {
      tsum += *s.temperature_C;
      ++tcount;
    }
  }
  if (a.count == 0) return a;
  const std::vector<model::Vec3> eu = valid_outputs(samples);
  const model::MeanStd m = model::mean_std(eu);
  a.eu_mean = m.mean;
  a.eu_std = m.std;
  if (cal) {
    std::vector<model::Vec3> field;
    field.reserve(eu.size());
    for (const auto& v : eu) field.push_back(cal->field_from_output(v));
    const model::MeanStd f = model::mean_std(field);
    a.field_mean_nT = f.mean;
    a.field_std_nT = f.std;
    std::vector<model::Vec3> magnitude;
    magnitude.reserve(field.size());
    for (const auto& b : field) magnitude.emplace_back(b.norm(), 0.0, 0.0);
    const model::MeanStd t = model::mean_std(magnitude);
    a.total_mean_nT = t.mean[0];
    a.total_std_nT = t.std[0];
  } else if (scalar) {
    a.total_mean_nT = a.eu_mean[0];
    a.total_std_nT = a.eu_std[0];
  }
  if (tcount) a.temperature_C = tsum / static_cast<double>(tcount);
  return a;
}

}  // namespace coil::daemon
