// Thin-shell sweeps run inside the daemon, so a dropped client does not stop a run.
#pragma once

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <boost/asio/awaitable.hpp>
#include <boost/asio/cancellation_signal.hpp>
#include <boost/asio/io_context.hpp>
#include <nlohmann/json.hpp>

#include "coil/daemon/controller.hpp"
#include "coil/daemon/field_loop.hpp"
#include "coil/daemon/magnetometer_worker.hpp"

namespace coil::daemon {

/// What a sweep leaves behind once done: its last point, 0 A on every channel, or zero field.
enum class SweepEnd { hold, zero_current, zero_field };

/// What sweep.start asked for, validated.
struct SweepRequest {
  std::vector<double> shells_nT;
  std::vector<Vec3> directions;  ///< unit vectors, in the order given (ordering happens later)
  nlohmann::json directions_spec;  ///< as the client gave it, for the result file
  double settle_s = 0.0;
  std::size_t samples = 10;
  std::string magnetometer;
  std::optional<std::size_t> zero_every;  ///< a zero-field point after every N points
  SweepEnd on_end =
      SweepEnd::hold;  ///< applied once the sweep is done (not when cancelled or failed)
};

/// One measured point of a sweep.
struct SweepPoint {
  std::size_t index = 0;
  double shell_nT = 0.0;
  Vec3 direction = Vec3::Zero();
  bool zero = false;
  Vec3 target_nT = Vec3::Zero();
  Vec3 commanded_A = Vec3::Zero();
  std::optional<Vec3> readback_A;  ///< by the controller's one read-back rule
  std::optional<Vec3> field_nT;
  Vec3 eu_mean = Vec3::Zero();
  Vec3 eu_std = Vec3::Zero();
  std::size_t count = 0;
  std::optional<double> temperature_C;
  std::chrono::system_clock::time_point t_start, t_end;
  /// The stability check was exhausted (kMaxStabilityTries windows whose halves disagreed):
  /// the point is kept, flagged, and left out of fits unless they ask for it.
  bool unstable = false;
  /// Mean of the last window's second half minus its first half, EU: the drift the stability
  /// check saw.
  Vec3 spread_EU = Vec3::Zero();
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
  std::string stopped_by;  ///< who cancelled it (an owner, or coild and why); empty otherwise
  std::size_t unstable = 0;  ///< points measured so far whose stability check was exhausted
};

/// A sweep's request, state and the points measured so far (sweep.result, the result file).
struct SweepResult {
  SweepProgress progress;
  SweepRequest request;
  std::chrono::system_clock::time_point started;
  std::string file;
  std::vector<SweepPoint> points;
};

/// Runs one sweep at a time as a coroutine on the control thread and keeps the results of all
/// sweeps of this run. Each point: set the field and await its settling (with the loop closed,
/// also the loop's: the field the reference measures), wait settle_s, then await the averages
/// until the sensor is stable. Pause takes effect between points; cancel
/// (and stop) aborts whatever the sweep is waiting for at once. Control thread only.
class SweepManager {
 public:
  using ProgressListener = std::function<void(const SweepProgress&)>;

  SweepManager(asio::io_context& io, drivers::Clock& clock, Controller& controller,
               std::vector<std::unique_ptr<MagnetometerWorker>>& mags, FieldLoop* loop,
               std::filesystem::path data_dir, ProgressListener listener);
  ~SweepManager();
  SweepManager(const SweepManager&) = delete;
  SweepManager& operator=(const SweepManager&) = delete;

  /// Validate every point against the limits, order them, and start. Fails with limit naming
  /// the first bad point, busy while another sweep runs, invalid_argument for an unknown
  /// magnetometer.
  Outcome<std::uint64_t> start(SweepRequest request);
  Outcome<SweepProgress> progress(std::optional<std::uint64_t> id) const;
  Outcome<> pause(std::optional<std::uint64_t> id);
  Outcome<> resume(std::optional<std::uint64_t> id);
  /// `by` names who cancels (SweepProgress::stopped_by).
  Outcome<> cancel(std::optional<std::uint64_t> id, std::string by);
  Outcome<SweepResult> result(std::optional<std::uint64_t> id) const;
  /// The measured points of a sweep (for calibration.fit).
  Outcome<std::vector<SweepPoint>> points(std::uint64_t id) const;
  /// The point being measured now, for the data log.
  std::optional<std::uint64_t> current_point() const { return current_point_; }
  /// Cancel a running sweep (shutdown, a lease that ran out; `by` says which); it ends at its
  /// next event.
  void stop(const std::string& by);

 private:
  struct Run;
  asio::awaitable<void> execute(Run& run);
  asio::awaitable<Outcome<>> measure(Run& run, SweepPoint& point);
  Outcome<Run*> find(std::optional<std::uint64_t> id) const;
  SweepProgress progress_of(const Run& run) const;
  void publish(const Run& run);
  void write_result(const Run& run) const;
  MagnetometerWorker* magnetometer(const std::string& name) const;

  asio::io_context& io_;
  drivers::Clock& clock_;
  Controller& controller_;
  std::vector<std::unique_ptr<MagnetometerWorker>>& mags_;
  FieldLoop* loop_;  ///< when control.loop is configured
  const std::filesystem::path data_dir_;
  ProgressListener listener_;
  std::map<std::uint64_t, std::unique_ptr<Run>> runs_;
  std::uint64_t next_id_ = 1;
  std::optional<std::uint64_t> current_point_;
};

}  // namespace coil::daemon
