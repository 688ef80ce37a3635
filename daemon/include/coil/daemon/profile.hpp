// Field profiles: time series of field set-points, stored, validated and played inside the
// daemon (like a sweep, a client that goes away does not stop a playback).
//
// Playback runs on the control thread. Each point k of pass m is applied at
// start + (m·T + t_k)/speed on the steady clock, from one absolute start time, so that timer
// latency never accumulates; T is the profile's duration. A looping profile's passes join at
// the shared instant T, where the first point of the next pass replaces the last point.
// Linear interpolation adds set-points every control tick inside longer segments.
#pragma once

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <boost/asio/io_context.hpp>

#include "coil/daemon/controller.hpp"
#include "coil/drivers/clock.hpp"
#include "coil/model/profile.hpp"

namespace coil::daemon {

enum class Interpolation { hold, linear };
std::string_view to_string(Interpolation i) noexcept;
std::optional<Interpolation> parse_interpolation(std::string_view name);

/// What the field does when a profile that does not loop ends: keep its last point, or ramp
/// the coil currents to 0 A.
enum class OnEnd { hold, zero };
std::optional<OnEnd> parse_on_end(std::string_view name);

enum class ProfileState { idle, playing, paused, done, stopped };
std::string_view to_string(ProfileState s) noexcept;

/// A stored profile's identity, as profile.load / append / seal / list report it.
struct ProfileInfo {
  std::uint64_t profile_id = 0;
  std::string name;
  std::size_t points = 0;
  double duration_s = 0.0;
  Interpolation interpolation = Interpolation::hold;
  bool loop = false;
  bool sealed = false;
  std::string sha256;  ///< of the canonical point list (profile_sha256); empty until sealed
};

/// One applied point of a playback. Times are seconds from the start of playback on the steady
/// clock (a pause shifts both alike). The read-back and the reference reading are the latest
/// ones before the next point was applied: what this point produced.
struct ProfileRecord {
  std::size_t index = 0;
  std::uint64_t pass = 0;
  double t_scheduled_s = 0.0;
  /// The set-point's time in the profile (within its pass), whatever the speed: what a plot
  /// of the playback against the profile puts on its x axis.
  double t_s = 0.0;
  std::optional<double> t_applied_s;  ///< absent for a point that has not been played
  Vec3 B_nT = Vec3::Zero();
  std::optional<Vec3> I_A;
  std::optional<Vec3> readback_A;
  std::optional<Vec3> reference_nT;
};

struct ProfileStatus {
  std::uint64_t profile_id = 0;  ///< 0: none has played
  ProfileState state = ProfileState::idle;
  std::size_t index = 0;  ///< the point applied last
  double t_s = 0.0;       ///< its time in the profile
  double lag_s = 0.0;     ///< its t_applied − t_scheduled
  std::uint64_t loops_done = 0;
  double speed = 1.0;
  bool lead_in = false;  ///< playing, still ramping to the first point (the clock not started)
  std::string error;  ///< why a playback stopped on its own
  std::string stopped_by;  ///< who stopped it (an owner, or coild and why); empty otherwise
};

struct ProfileResult {
  std::uint64_t profile_id = 0;
  ProfileState state = ProfileState::idle;
  std::vector<ProfileRecord> records;
  std::size_t total_records = 0;  ///< records of the playback; `records` holds [from, from + count)
  std::string file;  ///< the result file, once the playback has ended
};

/// SHA-256 (OpenSSL EVP) of the canonical point list: for every point, t_s, B_x, B_y, B_z as
/// IEEE-754 binary64, little-endian, concatenated; as 64 lowercase hex digits. In Python:
/// hashlib.sha256(b"".join(struct.pack("<4d", t, *B) for t, B in points)).hexdigest().
std::string profile_sha256(std::span<const model::ProfilePoint> points);

/// Parses "t_s,Bx_nT,By_nT,Bz_nT" lines (an optional header line of that text first; blank
/// lines ignored) and appends them to `points`. Returns the error, naming the line, or nothing.
std::optional<std::string> parse_profile_csv(std::string_view csv, std::vector<model::ProfilePoint>& points);

/// Stores profiles and plays one at a time. Control thread only.
class ProfileManager {
 public:
  using ProgressListener = std::function<void(const ProfileStatus&)>;
  /// The reference magnetometer's latest calibrated reading (coil frame, nT), if there is one.
  using ReferenceReading = std::function<std::optional<Vec3>()>;
  /// Every record once complete (its read-back and reference in), with the instant its point
  /// was applied: for the data log.
  using RecordListener =
      std::function<void(std::uint64_t profile_id, const ProfileRecord&, drivers::Clock::time_point applied)>;

  static constexpr std::size_t kMaxProfiles = 16;
  static constexpr std::size_t kMaxStoredPoints = 4 * model::kMaxProfilePoints;
  /// Records kept in memory per playback; the result file has them all.
  static constexpr std::size_t kMaxRecords = 2 * model::kMaxProfilePoints;

  ProfileManager(asio::io_context& io, drivers::Clock& clock, Controller& controller, double tick_s,
                 std::filesystem::path data_dir, ReferenceReading reference, ProgressListener listener);
  ~ProfileManager();
  ProfileManager(const ProfileManager&) = delete;
  ProfileManager& operator=(const ProfileManager&) = delete;

  void on_record(RecordListener listener) { record_listener_ = std::move(listener); }

  /// Store a profile; `seal` validates it at once (a refusal stores nothing). Fails with
  /// invalid_argument (`path`) for times that are not strictly increasing from 0, limit (with
  /// `index`) for a point or step beyond the limits, busy when the store is full.
  Outcome<ProfileInfo> load(std::optional<std::string> name, std::vector<model::ProfilePoint> points,
                            Interpolation interpolation, bool loop, bool seal);
  /// Add points to a profile that is not sealed yet (they continue its times).
  Outcome<ProfileInfo> append(std::uint64_t id, std::vector<model::ProfilePoint> points);
  /// Validate at speed 1 and seal; a refusal leaves the profile open and unchanged.
  Outcome<ProfileInfo> seal(std::uint64_t id);
  Outcome<> remove(std::uint64_t id);
  std::vector<ProfileInfo> list() const;

  /// Validate at `speed`, take the field (busy while a sweep runs), ramp to the first point and
  /// start the clock once it has settled.
  Outcome<ProfileStatus> play(std::uint64_t id, double speed, OnEnd on_end);
  Outcome<ProfileStatus> pause();
  Outcome<ProfileStatus> resume();
  /// `by` names who stops it (ProfileStatus::stopped_by).
  Outcome<ProfileStatus> stop(std::string by);
  /// The profile playing, or the last one played; state idle (and profile_id 0) before any.
  ProfileStatus status() const;
  /// The records of the playback of `id` (or its points, if it has not played).
  Outcome<ProfileResult> result(std::uint64_t id, std::size_t from, std::size_t count) const;
  /// The profile and point being played now, for the data log.
  std::optional<std::pair<std::uint64_t, std::size_t>> current_point() const;
  /// Stop a playback (shutdown): the field is left to the controller's stop policy.
  void shutdown();

 private:
  struct Profile;
  struct Playback;
  /// A set-point of the playback: at `time` (profile seconds since the start, over all passes),
  /// on the way to point `k` of pass `pass`; the point itself when `at_point`.
  struct Cursor {
    std::uint64_t pass = 0;
    std::size_t k = 0;
    double time = 0.0;
    bool at_point = true;
    /// Between points: the set-point's tick count from the previous point (time is that
    /// point's time plus substep·tick·speed, a product, so ticks never accumulate rounding).
    std::size_t substep = 0;
  };

  Outcome<Profile*> find(std::uint64_t id) const;
  Outcome<> check_times(const Profile& p, const std::vector<model::ProfilePoint>& more) const;
  ProfileInfo info(const Profile& p) const;
  void lead_in();
  void begin();
  void arm();
  void on_timer();
  /// The cursor after `c`, or nothing at the end of a profile that does not loop.
  std::optional<Cursor> next(const Cursor& c) const;
  drivers::Clock::time_point due(const Cursor& c) const;
  /// The profile time of the point before point `k` of pass `pass`.
  double previous_time(std::uint64_t pass, std::size_t k) const;
  void record(const Cursor& c, const SetResult& r, drivers::Clock::time_point now);
  /// After the last point: its read-back, on_end, done.
  void end_of_profile();
  void complete_last_record();
  void finish(ProfileState state, std::string error = {});
  ProfileStatus status_of(const Playback& pb) const;
  /// Notify the listener, at most every 100 ms: a change within that time is sent (with
  /// whatever came after it) when the interval ends.
  void publish();
  void write_record(const ProfileRecord& r);

  drivers::Clock& clock_;
  Controller& controller_;
  const double tick_s_;
  const std::filesystem::path data_dir_;
  ReferenceReading reference_;
  ProgressListener listener_;
  RecordListener record_listener_;
  std::map<std::uint64_t, std::unique_ptr<Profile>> profiles_;
  std::uint64_t next_id_ = 1;
  std::unique_ptr<Playback> playback_;  ///< the one playing, or the last one played
  drivers::Timer timer_;
  drivers::Timer notify_timer_;
  drivers::Clock::time_point last_notify_{};
  bool notify_pending_ = false;
};

}  // namespace coil::daemon
