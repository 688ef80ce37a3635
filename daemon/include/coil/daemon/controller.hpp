// The facility controller: the one place where a field set-point becomes coil currents.
#pragma once

#include <array>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "coil/daemon/source_worker.hpp"
#include "coil/model/coil_system.hpp"
#include "coil/protocol/errors.hpp"

namespace coil::daemon {

using model::Vec3;

enum class State { idle, holding, ramping, sweeping, fault, stopping };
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
  double tick_s = 0.02;
  double readback_tolerance_A = 1e-3;
  double readback_timeout_s = 2.0;
  Policy on_fault = Policy::hold;
};

/// A latched fault; it stays in the list until fault.clear succeeds.
struct Fault {
  std::uint64_t id = 0;
  std::string device;
  protocol::ErrorCode code = protocol::ErrorCode::device_fault;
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

/// Per-axis view of the present state.
struct AxisStatus {
  double commanded_A = 0.0;  ///< coil current the controller is commanding now
  std::optional<double> setpoint_readback_A;  ///< the device's set-point, as coil current
  std::optional<double> measured_A;
  std::optional<bool> output_on;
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
  std::optional<Vec3> field_nT;  ///< eq. 8 of the read-back currents; absent when not valid
  bool settled = false;
  std::uint64_t generation = 0;
  Vec3 background_nT;
  std::vector<Fault> faults;
  std::vector<DeviceStatus> devices;
};

/// How a write the caller is waiting for ended (or not yet).
struct SettleState {
  bool settled = false;
  bool superseded = false;  ///< a newer write replaced it
  std::optional<protocol::RpcError> failure;
};

/// Who is asking for a write: the sweep engine may move the field while `sweeping`, nobody else.
enum class Origin { client, sweep };

/// Runs the control loop on its own thread at `tick_s`: plans slew- and compliance-limited
/// ramps that are straight lines in field space (every axis arrives together), sends each step
/// to the device workers, verifies read-back within tolerance and time, latches device faults
/// and applies the fault policy. All public methods are thread-safe; writes validate completely
/// and throw protocol::RpcError before anything changes.
class Controller {
 public:
  Controller(ControllerSettings settings, std::vector<SourceWorker*> workers);
  ~Controller();
  Controller(const Controller&) = delete;
  Controller& operator=(const Controller&) = delete;

  /// Wait until every source has been read once and adopt what they hold (no write).
  /// Devices that did not answer within `timeout` are latched as unavailable. Returns true
  /// when all answered.
  bool adopt(std::chrono::milliseconds timeout);

  SetResult set_field(const Vec3& target_nT, Origin origin = Origin::client);
  SetResult set_currents(const Vec3& currents_A, Origin origin = Origin::client);
  /// Replace the background; a held field target is kept (its currents re-planned).
  void set_background(const Vec3& background_nT);
  /// Check `target_nT` against every limit without changing anything (sweep validation).
  void validate_field(const Vec3& target_nT) const;

  Status status() const;
  std::vector<Fault> faults() const;
  /// Unlatch every fault if all devices are healthy now; adopt the read-back as commanded.
  void clear_faults();

  SettleState settle_state(std::uint64_t generation) const;

  /// Enter `sweeping` (or leave it, back to holding). Throws busy / invalid state.
  void set_sweeping(bool on);
  /// Begin shutdown: with ramp_to_zero, ramp all healthy axes to zero and switch outputs off.
  void begin_stop(Policy policy);
  /// Wait until the stop ramp (if any) has finished; false on timeout.
  bool wait_stopped(std::chrono::milliseconds timeout);
  /// Apply a safety policy (client loss, start-up): ramp_to_zero ramps every axis to zero
  /// unless a fault, a sweep or the stop already decides; hold does nothing.
  void apply(Policy policy, std::string_view why);

  /// When the control loop last completed a tick (for the systemd watchdog).
  std::chrono::steady_clock::time_point heartbeat() const;

  model::CoilSystem coil() const;
  /// Called from the control thread after a state change / a new fault.
  void on_state_change(std::function<void(State)> listener);
  void on_fault(std::function<void(const Fault&)> listener);

 private:
  struct Ramp {
    Vec3 from_A;
    Vec3 to_A;
    std::chrono::steady_clock::time_point start;
    double duration_s = 0.0;
  };

  void run(std::stop_token stop);
  void tick();
  Vec3 check_limits(const Vec3& currents_A, const Vec3& field_nT) const;
  double plan_duration(const Vec3& from_A, const Vec3& to_A) const;
  void check_writable(Origin origin) const;
  SetResult start_ramp(const Vec3& currents_A, std::optional<Vec3> target_nT);
  void ramp_to(const Vec3& currents_A);
  void send(const Vec3& currents_A);
  void latch(std::string device, protocol::ErrorCode code, std::string message);
  bool axis_faulted(int axis) const;
  void set_state(State s);
  void adopt_readback(const std::vector<SourceSnapshot>& snaps);
  std::optional<double> readback_current(int axis, const std::vector<SourceSnapshot>& snaps) const;
  double to_device(int axis, double coil_A) const;
  double from_device(int axis, double device_A) const;

  ControllerSettings settings_;
  std::vector<SourceWorker*> workers_;

  mutable std::mutex mutex_;
  std::condition_variable changed_;
  model::CoilSystem coil_;
  State state_ = State::idle;
  bool adopted_ = false;
  bool sweeping_ = false;
  bool stopping_ = false;
  std::optional<Vec3> target_nT_;
  bool target_is_field_ = false;
  Vec3 commanded_A_ = Vec3::Zero();  ///< coil currents last sent (or adopted)
  std::array<bool, 3> output_on_{true, true, true};
  std::optional<Ramp> ramp_;
  bool switch_off_after_ramp_ = false;
  std::chrono::steady_clock::time_point ramp_end_{};
  std::uint64_t generation_ = 0;
  bool settled_ = false;
  std::optional<protocol::RpcError> failure_;
  std::vector<Fault> faults_;
  std::uint64_t next_fault_id_ = 1;
  std::vector<std::uint64_t> seen_errors_;
  std::vector<SourceSnapshot> snaps_;
  std::chrono::steady_clock::time_point heartbeat_{};
  std::function<void(State)> state_listener_;
  std::function<void(const Fault&)> fault_listener_;
  std::vector<State> pending_states_;
  std::vector<Fault> pending_faults_;
  std::jthread thread_;
};

}  // namespace coil::daemon
