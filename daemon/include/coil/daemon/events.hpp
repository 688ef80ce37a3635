// The event list: what happened to the facility, for the operator to see and acknowledge.
#pragma once

#include <array>
#include <chrono>
#include <cstdint>
#include <deque>
#include <filesystem>
#include <functional>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "coil/daemon/error.hpp"
#include "coil/drivers/clock.hpp"

namespace coil::daemon {

enum class Severity { info, minor, major };
std::string_view to_string(Severity s) noexcept;

struct Event {
  std::uint64_t id = 0;  ///< 1, 2, ... in order, across restarts
  std::chrono::system_clock::time_point time;
  Severity severity = Severity::info;
  std::string source;               ///< who raised it: "controller", "control", "datalog", ...
  std::optional<std::string> code;  ///< a short machine-readable name ("lease_expired", ...)
  std::string message;
  std::optional<std::string> acknowledged_by;  ///< who acknowledged it (event.ack), if anyone
  std::optional<std::chrono::system_clock::time_point> acknowledged_at;
};

/// Keeps the events of the facility: latched faults, warnings, leases that ran out, forced
/// take-overs, a full disk, state changes. Every event is appended to `file` (one JSON line,
/// and one more line per acknowledgement), which is read back on construction, so the list and
/// its ids survive a restart; the latest `kKept` are kept in memory. Anything in coild may post
/// one. Thread-safe; the listener runs on the posting thread, after the event is recorded.
class EventLog {
 public:
  static constexpr std::size_t kKept = 1000;
  /// event.list returns at most this many at once.
  static constexpr std::size_t kMaxListed = 500;
  using Listener = std::function<void(const Event&)>;

  EventLog(std::filesystem::path file, drivers::Clock& clock);

  /// Records an event and tells the listener; returns its id. Strings are kept as given (they
  /// reach clients as JSON and the log escaped).
  std::uint64_t post(Severity severity, std::string source, std::optional<std::string> code,
                     std::string message);
  /// The events after id `since` (all kept, without it), oldest first, at most `limit`.
  std::vector<Event> list(std::optional<std::uint64_t> since, std::size_t limit) const;
  /// Records that `by` acknowledged event `id` (acknowledging again keeps the first). Fails
  /// with invalid_argument for an id not kept.
  Outcome<Event> ack(std::uint64_t id, std::string by);
  /// Events posted since start (and read back), per severity: info, minor, major.
  std::array<std::uint64_t, 3> totals() const;
  /// Called with every event posted and every acknowledgement.
  void on_event(Listener listener);

  const std::filesystem::path& file() const { return file_; }

 private:
  void load();
  void append(const std::string& line);

  const std::filesystem::path file_;
  drivers::Clock& clock_;
  mutable std::mutex mutex_;
  std::deque<Event> events_;               // guarded by mutex_
  std::uint64_t next_id_ = 1;              // guarded by mutex_
  std::array<std::uint64_t, 3> totals_{};  // guarded by mutex_
  Listener listener_;                      // set before anything posts
};

}  // namespace coil::daemon
