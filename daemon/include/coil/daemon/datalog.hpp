// The CSV data log: one row per magnetometer sample, written by its own thread.
#pragma once

#include <array>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <cstdio>
#include <deque>
#include <filesystem>
#include <functional>
#include <mutex>
#include <optional>
#include <string>
#include <utility>
#include <thread>
#include <vector>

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
  std::uint64_t rows = 0;  ///< rows in the file (written whole), not rows queued
  /// Rows lost, never silently: refused because the queue was full, or not written because a
  /// write failed or was short (a full disk).
  std::uint64_t dropped = 0;
  std::string error;  ///< the last write failure of this log ("" if none)
};

/// Writes rows to a file under `data_dir` with write(2), a batch of whole rows at a time, so
/// that what `status().rows` counts is in the file (a crash of coild loses only rows queued,
/// at most one batch); stop() (and the destructor) writes everything queued. A write that
/// fails or is short is cut back to its last whole row, its rows counted in `dropped`, and
/// logged as an error (once, until writes succeed again). The header's "# end:" line says
/// how the file ended: rewritten in place by stop(), and on construction for every file left
/// "open" by a crash, whose torn last row (if any) is cut. Thread-safe; push() never blocks on
/// the disk.
class DataLog {
 public:
  /// write(2), or a stand-in that fails like a full disk (tests).
  using Writer = std::function<long(int fd, const char* data, std::size_t size)>;
  /// Called (on the writer thread, without the log's lock) when writes start failing, with
  /// the log line's text: for the event list.
  using ErrorListener = std::function<void(const std::string& message)>;

  DataLog(std::filesystem::path data_dir, std::string metadata, drivers::Clock& clock,
          Writer writer = {});
  ~DataLog();
  DataLog(const DataLog&) = delete;
  DataLog& operator=(const DataLog&) = delete;

  /// Open a new file. `name` (letters, digits, '.', '_', '-'; no path) defaults to a UTC
  /// timestamp; ".csv" is appended when missing. Fails with invalid_argument for a bad name or
  /// an existing file, invalid_state when a log is already open or when data_dir cannot take
  /// the header and a row (naming the free space).
  Outcome<std::filesystem::path> start(const std::optional<std::string>& name);
  /// Write what is queued and close; returns the final status (with `dropped` and `error`).
  /// Fails with invalid_state when no log is open.
  Outcome<LogStatus> stop();
  LogStatus status() const;
  void push(LogRow row);
  /// Records a change that bears on every later row (a coil calibration applied): as an audit
  /// line in the open log, in sequence with its rows, and in the header of every later log.
  void annotate(const std::string& text);
  void on_error(ErrorListener listener) { on_error_ = std::move(listener); }

  /// Bytes the header's "# end:" line takes, padding included, so it can be rewritten in place.
  static constexpr std::size_t kEndLineBytes = 160;

 private:
  void run(std::stop_token stop);
  void write_batch(int fd, const std::vector<LogRow>& batch);
  void close_file();
  /// Cuts the torn last row of every file a crash left "open", and says so in its header.
  void repair_open_files() const;

  const std::filesystem::path data_dir_;
  const std::string metadata_;
  std::string notes_;  ///< guarded by mutex_: header lines added by annotate()
  drivers::Clock& clock_;
  mutable std::mutex mutex_;
  std::condition_variable wake_;
  std::condition_variable drained_;
  std::deque<LogRow> queue_;
  bool writing_ = false;  ///< the writer holds rows taken off the queue
  LogStatus status_;
  int fd_ = -1;             ///< used by the writer thread and by start/stop under mutex_
  std::uint64_t size_ = 0;  ///< bytes of whole rows in the file: the writer's, or under mutex_
  std::uint64_t end_offset_ = 0;  ///< where the header's "# end:" line starts
  bool failing_ = false;          ///< writer thread: the last write failed
  Writer writer_;
  ErrorListener on_error_;
  std::jthread thread_;
};

/// Checks a client-given log name; returns an error message, or nothing when it is fine.
std::optional<std::string> check_log_name(const std::string& name);

}  // namespace coil::daemon
