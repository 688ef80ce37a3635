// Per-device I/O statistics (EPICS modbus READ_OK / IO_ERRORS / LAST_IO_TIME / MAX_IO_TIME).
#pragma once

#include <chrono>
#include <cstdint>
#include <mutex>
#include <string>

namespace coil::drivers {

/// A snapshot of one device's I/O counters.
struct IoStats {
  std::uint64_t ok = 0;          ///< transactions that succeeded
  std::uint64_t errors = 0;      ///< transactions that failed (timeouts included)
  std::uint64_t reconnects = 0;  ///< successful re-connections after a loss
  /// Failed transactions a retry within the device's fault budget recovered (counted by the
  /// daemon's device worker; a subset of `errors`).
  std::uint64_t transient_errors = 0;
  double last_io_s = 0.0;        ///< duration of the last transaction
  double max_io_s = 0.0;         ///< longest transaction so far
  bool connected = false;
  std::string last_error;        ///< message of the most recent failure, empty if none
};

/// Thread-safe accumulator: the device thread records, any thread may take a snapshot.
class IoStatsRecorder {
 public:
  void record_ok(std::chrono::steady_clock::duration d) {
    std::lock_guard lock(mutex_);
    ++s_.ok;
    note_time(d);
  }
  void record_error(std::chrono::steady_clock::duration d, std::string message) {
    std::lock_guard lock(mutex_);
    ++s_.errors;
    note_time(d);
    s_.last_error = std::move(message);
  }
  void record_reconnect() {
    std::lock_guard lock(mutex_);
    ++s_.reconnects;
  }
  void set_connected(bool connected) {
    std::lock_guard lock(mutex_);
    s_.connected = connected;
  }
  IoStats snapshot() const {
    std::lock_guard lock(mutex_);
    return s_;
  }

 private:
  void note_time(std::chrono::steady_clock::duration d) {
    s_.last_io_s = std::chrono::duration<double>(d).count();
    if (s_.last_io_s > s_.max_io_s) s_.max_io_s = s_.last_io_s;
  }

  mutable std::mutex mutex_;
  IoStats s_;
};

}  // namespace coil::drivers
