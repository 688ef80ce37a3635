// The CSV data log: one row per magnetometer sample, written by its own thread.
#pragma once

#include <array>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <cstdio>
#include <deque>
#include <filesystem>
#include <mutex>
#include <optional>
#include <string>
#include <utility>
#include <thread>

#include "coil/daemon/error.hpp"
#include "coil/drivers/clock.hpp"
#include "coil/drivers/magnetometer.hpp"

namespace coil::daemon {

/// Everything one row records: the sample and the control state when it arrived, or the record
/// of an applied profile point.
struct LogRow {
  std::string magnetometer;
  drivers::Sample sample;
  std::optional<std::array<double, 3>> calibrated_nT;
  std::optional<std::array<double, 3>> target_nT;
  std::array<double, 3> commanded_A{};
  std::optional<std::array<double, 3>> readback_A;
  std::optional<std::array<double, 3>> field_nT;
  std::optional<std::uint64_t> sweep_point;
  /// The closed loop's mode and state (static strings) and correction, when one is configured.
  std::string_view loop_mode;
  std::string_view loop_state;
  std::optional<std::array<double, 3>> correction_nT;
  /// The profile and its point being played (its record is in the profile's result file).
  std::optional<std::pair<std::uint64_t, std::size_t>> profile_point;
  /// |B|, nT: a scalar magnetometer's reading, or the magnitude of the calibrated field.
  std::optional<double> total_nT;
  /// Set: not a sample but the record of an applied profile point, at `sample.utc` /
  /// `sample.monotonic` (the instant it was applied). Magnetometer, sequence, quality, EU and
  /// temperature are empty; Bcal is the reference's reading, target B_nT, commanded I_A.
  struct ProfileTimes {
    double t_scheduled_s = 0.0;
    double t_applied_s = 0.0;
  };
  std::optional<ProfileTimes> profile_record;
  /// Non-empty: not a sample but an audit line, written as "# audit: ..." in sequence.
  std::string audit;
};

struct LogStatus {
  bool active = false;
  std::filesystem::path path;
  std::uint64_t rows = 0;
  std::uint64_t dropped = 0;  ///< rows refused because the queue was full (never silently)
};

/// Writes rows to a file under `data_dir`, flushing at least every `flush_interval` so a crash
/// loses at most that much; stop() (and the destructor) flushes everything queued.
/// Thread-safe; push() never blocks on the disk.
class DataLog {
 public:
  DataLog(std::filesystem::path data_dir, std::string metadata, drivers::Clock& clock,
          std::chrono::milliseconds flush_interval = std::chrono::milliseconds(500));
  ~DataLog();
  DataLog(const DataLog&) = delete;
  DataLog& operator=(const DataLog&) = delete;

  /// Open a new file. `name` (letters, digits, '.', '_', '-'; no path) defaults to a UTC
  /// timestamp; ".csv" is appended when missing. Fails with invalid_argument for a bad name or
  /// an existing file, invalid_state when a log is already open.
  Outcome<std::filesystem::path> start(const std::optional<std::string>& name);
  /// Flush and close; returns the final status. Fails with invalid_state when no log is open.
  Outcome<LogStatus> stop();
  LogStatus status() const;
  void push(LogRow row);
  /// Records a change that bears on every later row (a coil calibration applied): as an audit
  /// line in the open log, in sequence with its rows, and in the header of every later log.
  void annotate(const std::string& text);

 private:
  void run(std::stop_token stop);
  void write_row(const LogRow& row);
  void close_file();

  const std::filesystem::path data_dir_;
  const std::string metadata_;
  std::string notes_;  ///< guarded by mutex_: header lines added by annotate()
  drivers::Clock& clock_;
  const std::chrono::milliseconds flush_interval_;
  mutable std::mutex mutex_;
  std::condition_variable wake_;
  std::condition_variable drained_;
  std::deque<LogRow> queue_;
  bool writing_ = false;  ///< the writer holds rows taken off the queue
  LogStatus status_;
  std::FILE* file_ = nullptr;  ///< used by the writer thread and by start/stop under mutex_
  std::jthread thread_;
};

/// Checks a client-given log name; returns an error message, or nothing when it is fine.
std::optional<std::string> check_log_name(const std::string& name);

}  // namespace coil::daemon
