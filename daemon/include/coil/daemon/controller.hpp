// The facility controller: the one place where a field set-point becomes coil currents.
//
// Threads and messages (who owns what):
//
//   control thread (the io_context that also runs the API server, sweeps, profile playback and
//   magnetometer bookkeeping; Controller state is touched nowhere else)
//     │  set_field/set_currents: validate, plan, and send at once (no ramp needed) or start
//     │  the ramp timer (ticks only while moving); waiters complete on events, never on a poll
//     │
//     ├──post(command)──▶ SourceWorker thread ×N (own io_context; blocking driver I/O; a
//     │                     simulated source has no thread: its worker runs here)
//     │                     executes in order, reads every channel back (a batch's last
//     │                     set-point and its read-back as one exchange, pipelined on Modbus
//     │                     TCP), and on its poll timer reads again
//     ◀──inbox(SourceReport)┘ each report: channels, last command done, error. The report that
//     │                     leaves no worker busy with a command posts the control thread to
//     │                     take every report waiting (one wake for a batch sent to N devices,
//     │                     not N), and so does an error report, at once; a ramp tick and the
//     │                     read-back timeout take what waits before they act
//     │
//     ◀──post(sample)──── MagnetometerWorker thread ×M (blocking read_sample loop; a
//     │                     simulated one has no thread: a timer here takes each sample)
//     │
//     └──push(row)──────▶ DataLog writer thread (file I/O)
//
// On every report the controller checks the numbers (non-finite, or more than a source can
// carry: a device fault), latches faults (applying the fault policy), updates what status
// shows, and checks the pending write: settled once every device has done its last command and
// read back within tolerance; a read-back timeout timer turns "not yet" into a
// readback_mismatch fault, once every device still busy has had its say. While holding, every
// read-back is checked the same way: one off for hold_tolerance_time_s is a readback_mismatch.
#pragma once

#include <array>
#include <chrono>
#include <cstdint>
#include <functional>
#include <mutex>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include <boost/asio/io_context.hpp>

#include "coil/daemon/error.hpp"
#include "coil/daemon/pending.hpp"
#include "coil/daemon/source_worker.hpp"
#include "coil/drivers/clock.hpp"
#include "coil/model/coil_system.hpp"
#include "coil/model/profile.hpp"

namespace coil::daemon {

using model::Vec3;

enum class State { idle, holding, ramping, sweeping, playing, fault, stopping };
std::string_view to_string(State s) noexcept;

/// What the other channels do when a device faults, or all of them on SIGTERM / client loss.
enum class Policy { hold, ramp_to_zero };

/// Limits of one coil axis. A zero slew, compliance or inductance means "no such limit".
struct AxisLimits {
  double current_A = 0.0;
  double slew_A_per_s = 0.0;
  double compliance_V = 0.0;
  double inductance_H = 0.0;
  double resistance_ohm = 0.0;
};

/// Which worker channel drives a coil axis.
struct ChannelRef {
  std::size_t worker = 0;
  std::size_t channel = 0;
};

struct ControllerSettings {
  model::CoilSystem coil;
  std::array<AxisLimits, 3> limits;
  Vec3 field_limit_nT = Vec3::Zero();  ///< |B_i| per coil-frame component at the centre, background included
  std::array<model::SourceCalibration, 3> calibration;
  std::array<ChannelRef, 3> channels;
  double tick_s = 0.02;  ///< ramp step period
  /// Per axis: |readback − commanded| within which the axis counts as settled, A.
  Vec3 readback_tolerance_A = Vec3::Constant(1e-4);
  double readback_timeout_s = 2.0;
  Policy on_fault = Policy::hold;
  /// How long every axis must stay within tolerance before a write counts as settled.
  double settle_time_s = 0.0;
  /// While holding: how long a read-back may stay off what was written before it latches a
  /// readback_mismatch fault (a front panel, a second program, a brown-out).
  double hold_tolerance_time_s = 0.5;
};

/// A latched fault; it stays in the list until fault.clear succeeds.
struct Fault {
  std::uint64_t id = 0;
  std::string device;
  Reason reason = Reason::device_fault;
  std::string message;
  std::chrono::system_clock::time_point time;
};

/// The answer to a field/current write.
struct SetResult {
  Vec3 target_nT;
  Vec3 currents_A;  ///< coil currents the controller ramps to
  Vec3 field_nT;    ///< the field those currents make by eq. 8
  std::uint64_t generation = 0;
  double ramp_s = 0.0;  ///< planned ramp duration
};

/// A closed-loop write as it went out (Controller::apply_correction).
struct AppliedCorrection {
  Vec3 correction_nT;  ///< what the currents carry: the one asked for, or less where a limit clamped it
  std::string limit;   ///< the limit that clamped it ("slew_A_per_s", "compliance_V", "current_A",
                       ///< "field_nT"); empty when it went out whole
};

/// Per-axis view of the present state.
struct AxisStatus {
  double commanded_A = 0.0;  ///< coil current the controller is commanding now
  std::optional<double> setpoint_readback_A;  ///< the device's set-point, as coil current
  std::optional<double> measured_A;
  std::optional<bool> output_on;
  /// The coil current by the one read-back rule: 0 A while the output is off, else the
  /// measured current where the device measures it, else the read-back set-point.
  std::optional<double> readback_A;
  bool faulted = false;
};

struct DeviceStatus {
  std::string name;
  bool connected = false;
  drivers::IoStats stats;
};

struct Status {
  State state = State::idle;
  std::optional<Vec3> target_nT;
  std::array<AxisStatus, 3> axes;
  std::optional<Vec3> readback_A;  ///< all three axes' readback_A, when all are known
  std::optional<Vec3> field_nT;    ///< eq. 8 of readback_A; absent when not valid
  bool settled = false;
  std::uint64_t generation = 0;
  Vec3 background_nT;
  std::vector<Fault> faults;
  std::vector<DeviceStatus> devices;
};

/// Who is asking for a write. While a program runs (a sweep: `sweeping`; a profile: `playing`)
/// only that program may move the field.
enum class Origin { client, sweep, profile };

/// Plans slew- and compliance-limited ramps that are straight lines in field space (every axis
/// arrives together), sends set-points to the device workers, verifies read-back within
/// tolerance and time, latches device faults and applies the fault policy.
///
/// Every member is called on the control thread (the io_context given); writes validate
/// completely and return an Error before anything changes.
class Controller {
 public:
  Controller(asio::io_context& io, drivers::Clock& clock, ControllerSettings settings,
             std::vector<SourceWorker*> workers);
  ~Controller();
  Controller(const Controller&) = delete;
  Controller& operator=(const Controller&) = delete;

  /// Start the workers; their reports come in from now on. Then wait (asynchronously) until
  /// every source has been read once, and adopt what they hold (no write). Devices that did
  /// not answer within `timeout` are latched as unavailable. Completes with true when all
  /// answered.
  template <asio::completion_token_for<void(Outcome<bool>)> Token>
  auto async_start(drivers::Clock::duration timeout, Token&& token) {
    return start(timeout).async_wait(std::forward<Token>(token));
  }

  Outcome<SetResult> set_field(const Vec3& target_nT, Origin origin = Origin::client);
  Outcome<SetResult> set_currents(const Vec3& currents_A, Origin origin = Origin::client);
  /// Replace the background; a held field target is kept (its currents re-planned).
  Outcome<> set_background(const Vec3& background_nT);
  /// Switch to another coil model (a coil calibration) without a current step: the currents
  /// stay as they are and the target becomes the field they make under `coil`. Refused while a
  /// ramp runs, a sweep or profile holds the output, or the loop keeps a correction
  /// (Reason::busy / invalid_state), and when a fault is latched.
  Outcome<> replace_coil(const model::CoilSystem& coil);
  /// The closed loop's write: command the currents for the held field target plus
  /// `correction_nT` (eq. 7), keeping the target and the pending wait. Only while a field target
  /// is held and nothing ramps (Reason::invalid_state) and nothing is latched
  /// (Reason::device_fault). A correction the limits do not allow in one tick is clamped: the
  /// currents go as far towards it as every limit, slew and compliance allow within one tick,
  /// and the result says which limit stopped them. The correction then stays part of the
  /// currents. While kept (the loop is closed) it is part of every later field write, so a new
  /// or moving target (a profile) keeps it; otherwise the next field write drops it.
  Outcome<AppliedCorrection> apply_correction(const Vec3& correction_nT);
  void keep_correction(bool kept) { keep_correction_ = kept; }
  /// The correction the present currents carry (zero after a write that dropped it).
  const Vec3& correction_nT() const { return correction_nT_; }
  /// Check `target_nT` against every limit without changing anything (sweep validation).
  Outcome<> validate_field(const Vec3& target_nT) const;
  /// Check a field profile as played at `speed` without changing anything: every point within
  /// the current, compliance and field limits, and every step between points within slew and
  /// compliance in its own dt (t_k − t_{k−1})/speed. With `loop`, the wrap from the last point
  /// but one to the first (the first point replaces the last at the shared instant). The
  /// error's `index` names the first point that fails.
  Outcome<> validate_profile(std::span<const model::ProfilePoint> points, double speed, bool loop) const;

  /// Completes when write `generation` has settled, or with its failure (the latched fault,
  /// Reason::superseded when a newer write replaced it, Reason::timeout after `timeout`).
  template <asio::completion_token_for<void(Outcome<>)> Token>
  auto async_wait_settled(std::uint64_t generation, drivers::Clock::duration timeout, Token&& token) {
    return settled_waiter(generation, timeout).async_wait(std::forward<Token>(token));
  }

  Status status() const;
  /// The two facts the closed loop needs on every sample, without building a Status.
  State state() const { return state_; }
  /// A write is still ramping toward its target (longer than one tick).
  bool ramping() const { return ramp_.has_value(); }
  const std::optional<Vec3>& target_nT() const { return target_nT_; }
  const std::vector<Fault>& faults() const { return faults_; }
  /// All three axes' coil currents by the one read-back rule, when all are known (cheaper than
  /// status() for a caller on every point).
  std::optional<Vec3> readback_A() const;
  /// Unlatch every fault if all devices are healthy now and adopt the read-back as commanded;
  /// returns how many were cleared.
  Outcome<std::size_t> clear_faults();

  /// Start running `program` (sweep or profile; fails unless writable), or end it (back to
  /// holding). While it runs, writes of any other origin are refused as busy.
  Outcome<> set_program(Origin program, bool on);
  /// Begin shutdown: with ramp_to_zero, ramp all healthy axes to zero, verify, then switch the
  /// outputs off. Completes when that is done (at once for hold).
  template <asio::completion_token_for<void(Outcome<>)> Token>
  auto async_stop(Policy policy, Token&& token) {
    return begin_stop(policy).async_wait(std::forward<Token>(token));
  }
  /// Apply a safety policy (client loss, start-up): ramp_to_zero ramps every axis to zero
  /// unless a fault, a sweep or the stop already decides; hold does nothing.
  void apply(Policy policy, std::string_view why);

  /// Time since the least recent report of any worker (the systemd watchdog's liveness check).
  drivers::Clock::duration report_age() const;

  const model::CoilSystem& coil() const { return coil_; }
  /// Called on the control thread after a state change / a new fault.
  void on_state_change(std::function<void(State)> listener) { state_listener_ = std::move(listener); }
  void on_fault(std::function<void(const Fault&)> listener) { fault_listener_ = std::move(listener); }

 private:
  struct Ramp {
    Vec3 from_A;
    Vec3 to_A;
    drivers::Clock::time_point start;
    double duration_s = 0.0;
  };
  struct Snapshot {
    bool adopted = false;  ///< one full read has succeeded
    bool connected = false;
    /// Every current the last read gave is finite and one the source can carry; an implausible
    /// one is a device fault, and no read-back of that device is used until a plausible read.
    bool plausible = true;
    std::vector<drivers::ChannelState> channels;
    drivers::Clock::time_point read_time{};
    drivers::Clock::time_point report_time{};
    std::uint64_t done = 0;
    drivers::IoStats stats;
  };
  struct Waiter {
    std::uint64_t generation;
    Pending<void> done;
    std::shared_ptr<drivers::Timer> timer;
  };

  Pending<bool> start(drivers::Clock::duration timeout);
  Pending<void> settled_waiter(std::uint64_t generation, drivers::Clock::duration timeout);
  Pending<void> begin_stop(Policy policy);
  void on_report(SourceReport report);
  /// Why the currents `snap` holds cannot be true (non-finite, or beyond what the source can
  /// carry: ten times the axis's current limit), naming the axis; nothing when they can.
  std::optional<std::string> implausible(std::size_t worker, const Snapshot& snap) const;
  /// While holding: every read-back is checked; one that stays off for hold_tolerance_time_s
  /// latches readback_mismatch.
  void supervise_hold();
  /// Latch a limit fault for every axis the devices hold beyond its current limit.
  void check_held_limits();
  void adopt(bool at_start);
  void finish_start();
  /// Whether `currents_A` (and the field they make) may be commanded from `from_A`. An axis
  /// that moves toward zero without overshooting it is never refused by the current or
  /// compliance limit, nor is the field limit checked when every axis does: the way down from
  /// an adopted current beyond a limit is always open.
  Outcome<> check_limits(const Vec3& from_A, const Vec3& currents_A, const Vec3& field_nT) const;
  Outcome<double> plan_duration(const Vec3& from_A, const Vec3& to_A) const;
  /// Whether slew and compliance let the straight step from `from_A` to `to_A` complete within
  /// `dt_s`; else the limit error of the first axis that cannot.
  Outcome<> check_step(const Vec3& from_A, const Vec3& to_A, double dt_s) const;
  /// The fastest |dI/dt| axis `a` may ramp at from `from_A` to `to_A`: the slew limit, and
  /// L·dI/dt + R·I ≤ V all the way (toward zero, |R·I − L·|dI/dt|| ≤ V); +inf when neither
  /// applies.
  Outcome<double> max_rate(int a, double from_A, double to_A) const;
  Outcome<> check_writable(Origin origin) const;
  /// The closed loop's correction a field write includes now: the present one while kept.
  Vec3 write_correction() const { return keep_correction_ ? correction_nT_ : Vec3::Zero(); }
  SetResult start_ramp(const Vec3& currents_A, std::optional<Vec3> target_nT);
  void ramp_to(const Vec3& currents_A);
  void begin_generation();
  void step();
  void arm_tick();
  void ramp_done();
  void set_poll(bool fast);
  void send(const Vec3& currents_A, bool every_axis);
  /// What is off on `axis` by the read-back tolerance (set-point, or measured current), if anything.
  std::optional<std::string> readback_mismatch(int axis) const;
  void verify();
  /// The read-back timeout's verdict once every device has had its say: the first device
  /// without a read-back, or else the first axis still off, latches readback_mismatch.
  void latch_readback_timeout();
  void settle();
  void fail(const Error& error);
  void latch(std::string device, Reason reason, std::string message, std::optional<int> axis = {});
  bool worker_faulted(std::size_t worker) const;
  bool axis_faulted(int axis) const;
  void update_state();
  std::optional<double> readback_current(int axis) const;
  /// The coil currents the channels carry when asked for `coil_A` (each device's quantisation).
  Vec3 quantised(const Vec3& coil_A) const;
  double quantised(int axis, double coil_A) const;
  /// Faults of a device (any reason but limit: a limit fault leaves the device writable, so
  /// that the way down stays open).
  bool device_fault_latched() const;
  double to_device(int axis, double coil_A) const;
  double from_device(int axis, double device_A) const;

  asio::io_context& io_;
  drivers::Clock& clock_;
  ControllerSettings settings_;
  std::vector<SourceWorker*> workers_;
  model::CoilSystem coil_;

  /// The device threads' reports on their way to the control thread (see the diagram above). A
  /// report waits here only while another worker is still busy with a command, so at most as
  /// long as that worker's exchange or a ramp tick; until then status() shows the read-back
  /// before it.
  struct Inbox {
    std::mutex mutex;
    std::vector<SourceReport> reports;
    /// Per worker: the last command sent. Only the control thread writes it (note_sent, under
    /// the lock), so it reads it without the lock.
    std::vector<std::uint64_t> sent;
    std::vector<std::uint64_t> reported;  ///< per worker: the last command a report has done
    bool posted = false;                  ///< a take_reports() is on its way
  };
  /// On the device thread of `report`'s worker.
  void deliver(SourceReport report);
  void take_reports();
  void note_sent(std::size_t worker, std::uint64_t seq);

  std::vector<Snapshot> snaps_;
  Inbox inbox_;
  std::vector<SourceReport> taken_;  ///< take_reports()'s, kept for its capacity
  State state_ = State::idle;
  bool adopted_ = false;
  std::optional<Pending<bool>> starting_;
  std::unique_ptr<drivers::Timer> start_timer_;
  std::optional<Origin> program_;  ///< the sweep or profile that owns the field, if any
  bool stopping_ = false;
  std::optional<Vec3> target_nT_;
  bool target_is_field_ = false;
  Vec3 commanded_A_ = Vec3::Zero();  ///< coil currents last sent (or adopted)
  Vec3 correction_nT_ = Vec3::Zero();  ///< the closed loop's, added to the field target
  bool keep_correction_ = false;
  std::array<bool, 3> output_on_{true, true, true};
  std::optional<Ramp> ramp_;
  drivers::Timer tick_timer_;
  drivers::Clock::time_point next_tick_{};
  drivers::Timer readback_timer_;
  drivers::Timer slow_poll_timer_;
  bool fast_poll_ = true;  ///< workers start at tick_s
  bool verifying_ = false;  ///< the ramp has ended; waiting for the read-back
  /// The read-back timeout fell due while a device was still busy with the write: its own
  /// verdict (a report, or its fault) decides, and a read-back still off then is a mismatch.
  bool overdue_ = false;
  /// While holding: since when each axis has read back off what was written.
  std::array<std::optional<drivers::Clock::time_point>, 3> off_since_;
  /// Since when every axis has read back within tolerance (for settle_time_s).
  std::optional<drivers::Clock::time_point> within_tolerance_since_;
  drivers::Clock::time_point ramp_end_{};
  bool switch_off_after_ramp_ = false;
  std::optional<Pending<void>> stopped_;
  std::uint64_t generation_ = 0;
  bool settled_ = false;
  std::optional<Error> failure_;  ///< why the present generation cannot settle
  std::vector<Waiter> waiters_;
  std::vector<Fault> faults_;
  std::uint64_t next_fault_id_ = 1;
  std::function<void(State)> state_listener_;
  std::function<void(const Fault&)> fault_listener_;
};

}  // namespace coil::daemon
