// The facility controller: the one place where a field set-point becomes coil currents.
//
// Threads and messages (who owns what):
//
//   control thread (the io_context that also runs the API server, sweeps, profile playback and
//   magnetometer bookkeeping; Controller and SourceBank state is touched nowhere else)
//     │  set_field/set_currents: validate (Limits), plan, and send at once (no ramp needed) or
//     │  start the ramp timer (ticks only while moving); waiters complete on events, never on a
//     │  poll
//     │
//     ├──post(command)──▶ SourceWorker thread ×N (own io_context; blocking driver I/O; a
//     │                     simulated source has no thread: its worker runs here)
//     │                     executes in order, reads every channel back (a batch's last
//     │                     set-point and its read-back as one exchange, pipelined on Modbus
//     │                     TCP), and on its poll timer reads again
//     ◀──inbox(SourceReport)┘ SourceBank's: the report that leaves no worker busy with a command
//     │                     posts the control thread to take every report waiting (one wake for
//     │                     a batch sent to N devices, not N), and so does an error report, at
//     │                     once; a ramp tick and the read-back timeout take what waits first
//     │
//     ◀──post(sample)──── MagnetometerWorker thread ×M (blocking read_sample loop; a
//     │                     simulated one has no thread: a timer here takes each sample)
//     │
//     └──push(row)──────▶ DataLog writer thread (file I/O)
//
// On every report the controller checks the numbers (non-finite, or more than a source can
// carry: a device fault), latches faults in the FaultBook (whose decision, hold or ramp to zero,
// it carries out), and moves the present write through its phase: Ramping (ticks) → Verifying
// (every device has done its last command and reads back within tolerance, for settle_time_s;
// a read-back timeout turns "not yet" into readback_mismatch once every device still busy has
// had its say) → Holding (every read-back still checked: one off for hold_tolerance_time_s is a
// readback_mismatch). A fault ends a write that has not settled: Failed.
#pragma once

#include <array>
#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <variant>
#include <vector>

#include <boost/asio/io_context.hpp>

#include "coil/daemon/error.hpp"
#include "coil/daemon/fault_book.hpp"
#include "coil/daemon/limits.hpp"
#include "coil/daemon/pending.hpp"
#include "coil/daemon/source_bank.hpp"
#include "coil/drivers/clock.hpp"
#include "coil/model/coil_system.hpp"
#include "coil/model/profile.hpp"

namespace coil::daemon {

enum class State { idle, holding, ramping, sweeping, playing, fault, stopping };
std::string_view to_string(State s) noexcept;
/// Every write passes ramping → holding (two a millisecond under a 1 kHz profile): a change
/// between two routine states is not worth a journal line or an event.
bool routine(State s) noexcept;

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

/// The answer to a field/current write.
struct SetResult {
  Vec3 target_nT;
  Vec3 currents_A;  ///< the coil currents ramped to, as the channels carry them (quantised)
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
  /// The coil current by the one read-back rule (SourceBank::readback_current).
  std::optional<double> readback_A;
  bool faulted = false;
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
/// arrives together), sends set-points through the source bank, verifies read-back within
/// tolerance and time, watches what it holds, latches device faults and applies the fault
/// policy.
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
  Outcome<> validate_field(const Vec3& target_nT) const {
    return daemon::validate_field(limits_, coil_, target_nT);
  }
  /// Check a field profile as played at `speed` (daemon::validate_profile), with the closed
  /// loop's correction where it is kept.
  Outcome<> validate_profile(std::span<const model::ProfilePoint> points, double speed, bool loop) const {
    return daemon::validate_profile(limits_, coil_, write_correction(), points, speed, loop);
  }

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
  bool ramping() const { return std::holds_alternative<Ramping>(phase_); }
  std::optional<Vec3> target_nT() const { return target_ ? std::optional(target_->nT) : std::nullopt; }
  const std::vector<Fault>& faults() const { return faults_.all(); }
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
  /// unless a device fault, a program or the stop already decides; hold does nothing.
  void apply(Policy policy, std::string_view why);

  /// Time since the least recent report of any worker (the systemd watchdog's liveness check).
  drivers::Clock::duration report_age() const { return bank_.report_age(); }

  const model::CoilSystem& coil() const { return coil_; }
  /// Called on the control thread after a state change / a new fault.
  void on_state_change(std::function<void(State)> listener) { state_listener_ = std::move(listener); }
  void on_fault(std::function<void(const Fault&)> listener) { fault_listener_ = std::move(listener); }

 private:
  // The present write's phase, each with what it needs. Before the first read: Starting; a
  // write (or an adoption) ramps, then verifies; it settles into Holding or fails.
  struct Starting {
    std::optional<Pending<bool>> done;
  };
  struct Ramping {
    Ramp ramp;
  };
  struct Verifying {
    /// Since when every axis has read back within tolerance (for settle_time_s).
    std::optional<drivers::Clock::time_point> within_since;
    /// The read-back timeout fell due while a device was still busy with the write: its own
    /// verdict decides, and a read-back still off then is a mismatch.
    bool overdue = false;
  };
  struct Holding {
    /// Since when each axis has read back off what was written.
    std::array<std::optional<drivers::Clock::time_point>, 3> off_since;
  };
  struct Failed {
    Error error;
  };
  using Phase = std::variant<Starting, Ramping, Verifying, Holding, Failed>;

  /// A stop in progress: with `switch_off`, the ramp to zero ends with the outputs off.
  struct Stop {
    Pending<void> done;
    bool switch_off = false;
  };
  /// The field held: from a field write (a closed-loop correction may join it), or the field
  /// commanded currents make.
  struct Target {
    Vec3 nT;
    bool from_field = false;
  };
  struct Waiter {
    std::uint64_t generation;
    Pending<void> done;
    std::shared_ptr<drivers::Timer> timer;
  };

  Pending<bool> start(drivers::Clock::duration timeout);
  Pending<void> settled_waiter(std::uint64_t generation, drivers::Clock::duration timeout);
  Pending<void> begin_stop(Policy policy);
  void finish_start();
  void on_report(std::size_t worker, const SourceReport& report);
  void adopt(bool at_start);
  /// Latch a limit fault for every axis the devices hold beyond its current limit.
  void check_held_limits();
  /// What the present state refuses a write of `origin` for, if anything.
  Outcome<> check_writable(Origin origin) const;
  /// The closed loop's correction a field write includes now: the present one while kept.
  Vec3 write_correction() const { return keep_correction_ ? correction_nT_ : Vec3::Zero(); }
  Vec3 quantised(const Vec3& coil_A) const;
  SetResult start_ramp(const Vec3& currents_A, std::optional<Vec3> target_nT);
  /// The safety ramp (never refused) of every healthy axis to `currents_A`.
  void ramp_to(const Vec3& currents_A);
  void begin_generation(Phase next);
  void step();
  void arm_tick();
  void verify_from_now();
  void send(const Vec3& currents_A, bool every_axis);
  /// SourceBank::mismatch of `axis` against what is commanded.
  std::optional<std::string> readback_mismatch(int axis) const;
  void verify();
  /// The read-back timeout's verdict once every device has had its say: the first device
  /// without a read-back, or else the first axis still off, latches readback_mismatch.
  void latch_readback_timeout();
  /// While holding: one read-back off for hold_tolerance_time_s latches readback_mismatch.
  void supervise_hold(Holding& holding);
  void settle();
  void fail(const Error& error);
  void finish_stop_when_done();
  void latch(std::string device, Reason reason, std::string message, std::optional<int> axis = {});
  bool worker_faulted(std::size_t worker) const { return faults_.device_faulted(bank_.name(worker)); }
  bool axis_faulted(int axis) const { return worker_faulted(bank_.worker_of(axis)); }
  void update_state();

  asio::io_context& io_;
  drivers::Clock& clock_;
  ControllerSettings settings_;
  Limits limits_;
  SourceBank bank_;
  FaultBook faults_;
  model::CoilSystem coil_;

  Phase phase_;
  State state_ = State::idle;
  std::optional<Origin> program_;  ///< the sweep or profile that owns the field, if any
  std::optional<Stop> stop_;
  std::optional<Target> target_;
  Vec3 commanded_A_ = Vec3::Zero();    ///< coil currents last sent (or adopted), as carried
  Vec3 correction_nT_ = Vec3::Zero();  ///< the closed loop's, added to the field target
  bool keep_correction_ = false;
  std::array<bool, 3> output_on_{true, true, true};
  std::unique_ptr<drivers::Timer> start_timer_;  ///< the adoption timeout; outlives Starting
  drivers::Timer tick_timer_;
  drivers::Timer readback_timer_;
  std::uint64_t generation_ = 0;
  std::vector<Waiter> waiters_;
  std::function<void(State)> state_listener_;
  std::function<void(const Fault&)> fault_listener_;
};

}  // namespace coil::daemon
