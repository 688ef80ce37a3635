// Metrics: coild's state as Prometheus text exposition (format 0.0.4), in base units.
#pragma once

#include <array>
#include <chrono>
#include <cstdint>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>

#include <nlohmann/json.hpp>

#include "coil/model/types.hpp"

namespace coil::daemon {

/// Durations of API requests per method, as a Prometheus histogram. Thread-safe.
class RequestMetrics {
 public:
  /// Upper bounds of the buckets, s: from a status read (tens of µs) to a waited ramp (minutes).
  static constexpr std::array<double, 16> kBuckets{1e-5,   2.5e-5, 1e-4, 2.5e-4, 1e-3, 2.5e-3,
                                                   1e-2,   2.5e-2, 0.1,  0.25,   1.0,  2.5,
                                                   10.0,   30.0,   60.0, 300.0};

  void observe(std::string_view method, std::chrono::steady_clock::duration duration);
  /// Appends `coild_request_duration_seconds` (HELP, TYPE, buckets, sum and count per method).
  void render(std::string& out) const;

 private:
  struct Histogram {
    std::array<std::uint64_t, kBuckets.size()> buckets{};  // not cumulative; summed on render
    std::uint64_t count = 0;
    double sum_s = 0;
  };
  mutable std::mutex mutex_;
  std::map<std::string, Histogram, std::less<>> methods_;  // guarded by mutex_
};

class SweepManager;
class ProfileManager;

/// A magnetometer's latest valid output, in its engineering units (scalar: |B| in eu[0] only).
struct MagnetometerEu {
  std::array<double, 3> eu{};
  bool scalar = false;
};

/// The last sweep's points done / total; none before the first sweep. Control thread.
std::optional<double> sweep_progress_ratio(const SweepManager& sweeps);
/// The last playback's profile time / the profile's duration (within the pass of a looping one;
/// 1 once done); none before the first playback. Control thread.
std::optional<double> profile_progress_ratio(const ProfileManager& profiles);

/// What /metrics shows besides the status document.
struct MetricsInputs {
  /// `facility.status` as the API returns it.
  const nlohmann::json& status;
  /// Latest calibrated reading per magnetometer, nT (those without a calibration are absent).
  const std::map<std::string, model::Vec3>& measured_nT;
  model::Vec3 current_limit_A;
  std::uint64_t notifications_dropped = 0;
  std::size_t sessions = 0;
  const RequestMetrics& requests;
  /// Every magnetometer that has given a valid sample, calibrated or not.
  const std::map<std::string, MagnetometerEu>& eu;
  std::optional<double> sweep_progress;
  std::optional<double> profile_progress;
  /// When coild started, Unix time, s.
  double start_time_s = 0.0;
};

/// The whole exposition: build info and start time, field and currents, magnetometer outputs,
/// state and faults, devices, sweep and profile progress, requests, sessions, notifications
/// and, with a loop configured, its error.
std::string render_metrics(const MetricsInputs& in);

}  // namespace coil::daemon
