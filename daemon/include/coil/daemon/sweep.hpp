// Thin-shell sweeps run inside the daemon, so a dropped client does not stop a run.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "coil/daemon/controller.hpp"
#include "coil/daemon/magnetometer_worker.hpp"
#include "coil/model/sensor.hpp"

namespace coil::daemon {

/// What sweep.start asked for, validated.
struct SweepRequest {
  std::vector<double> shells_nT;
  std::vector<Vec3> directions;  ///< unit vectors, in the order given (ordering happens later)
  nlohmann::json directions_spec;  ///< as the client gave it, for the result file
  double settle_s = 0.0;
  std::size_t samples = 10;
  std::string magnetometer;
  std::optional<std::size_t> zero_every;  ///< a zero-field point after every N points
};

/// One measured point of a sweep.
struct SweepPoint {
  std::size_t index = 0;
  double shell_nT = 0.0;
  Vec3 direction = Vec3::Zero();
  bool zero = false;
  Vec3 target_nT = Vec3::Zero();
  Vec3 commanded_A = Vec3::Zero();
  std::optional<Vec3> readback_A;
  std::optional<Vec3> field_nT;
  Vec3 eu_mean = Vec3::Zero();
  Vec3 eu_std = Vec3::Zero();
  std::size_t count = 0;
  std::optional<double> temperature_C;
  std::chrono::system_clock::time_point t_start, t_end;
};

enum class SweepState { running, paused, done, cancelled, failed };
std::string_view to_string(SweepState s) noexcept;

/// Progress as sweep.status reports it.
struct SweepProgress {
  std::uint64_t id = 0;
  SweepState state = SweepState::running;
  std::size_t point = 0;  ///< points finished
  std::size_t total = 0;
  double eta_s = 0.0;
  std::string error;
};

/// Runs one sweep at a time on its own thread and keeps the results of all sweeps of this run.
/// Thread-safe.
class SweepManager {
 public:
  using ProgressListener = std::function<void(const SweepProgress&)>;

  SweepManager(Controller& controller, std::vector<std::unique_ptr<MagnetometerWorker>>& mags,
               std::filesystem::path data_dir, ProgressListener listener);
  ~SweepManager();
  SweepManager(const SweepManager&) = delete;
  SweepManager& operator=(const SweepManager&) = delete;

  /// Validate every point against the limits, order them, and start. Throws protocol::RpcError
  /// (limit naming the first bad point, busy while another sweep runs, invalid params).
  std::uint64_t start(SweepRequest request);
  SweepProgress progress(std::optional<std::uint64_t> id) const;
  void pause(std::optional<std::uint64_t> id);
  void resume(std::optional<std::uint64_t> id);
  void cancel(std::optional<std::uint64_t> id);
  /// The result JSON of a finished (or running) sweep.
  nlohmann::json result(std::uint64_t id) const;
  /// The points of a sweep (for calibration.fit).
  std::vector<SweepPoint> points(std::uint64_t id) const;
  /// The point being measured now, for the data log.
  std::optional<std::uint64_t> current_point() const;
  /// Cancel a running sweep and wait for its thread (shutdown).
  void stop();

 private:
  struct Run;
  void execute(Run& run, std::stop_token stop);
  bool measure(Run& run, SweepPoint& point, std::stop_token stop);
  Run& find(std::optional<std::uint64_t> id);
  const Run& find(std::optional<std::uint64_t> id) const;
  void publish(const Run& run);
  void write_result(const Run& run) const;

  Controller& controller_;
  std::vector<std::unique_ptr<MagnetometerWorker>>& mags_;
  const std::filesystem::path data_dir_;
  ProgressListener listener_;
  mutable std::mutex mutex_;
  std::condition_variable resume_;
  std::map<std::uint64_t, std::unique_ptr<Run>> runs_;
  std::uint64_t next_id_ = 1;
  std::atomic<std::int64_t> current_point_{-1};
  std::jthread thread_;
};

nlohmann::json to_json(const SweepPoint& p);
/// Reads a point back from its JSON (as sweep.result or a result file gives it).
SweepPoint sweep_point_from_json(const nlohmann::json& j, const std::string& path);

}  // namespace coil::daemon
