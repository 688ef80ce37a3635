// FieldLoop: closed-loop field control on a reference magnetometer (PI in field space).
#pragma once

#include <array>
#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <boost/asio/any_io_executor.hpp>

#include "coil/daemon/controller.hpp"
#include "coil/daemon/error.hpp"
#include "coil/daemon/pending.hpp"
#include "coil/drivers/clock.hpp"
#include "coil/drivers/magnetometer.hpp"

namespace coil::daemon {

/// A correction clamped by a limit this long without a break is a warning (issue 28).
inline constexpr double kClampWarning_s = 1.0;

struct LoopSettings {
  double kp = 0.5;                 ///< proportional gain, 0..1
  double ki = 2.0;                 ///< integral gain, 1/s
  double max_correction_nT = 1000;  ///< per axis; a larger correction suspends the loop
  double tolerance_nT = 0.5;       ///< per axis, for "settled"
  double settle_time_s = 0.5;      ///< within tolerance this long is settled
  double stale_after_s = 0.5;      ///< no reference sample this long suspends the loop
  /// The coil time constant the feed-forward is expected to lag by (loop.tune sets it), s: the
  /// PI acts on the field expected from a new target's feed-forward, not on the target, so a
  /// step does not wind the integrator up with the lag it will outlive. 0: on the target.
  double plant_tau_s = 0.0;
};

enum class LoopMode { open, closed };
enum class LoopState { off, running, suspended };
std::string_view to_string(LoopMode m) noexcept;
std::string_view to_string(LoopState s) noexcept;

struct LoopStatus {
  LoopMode mode = LoopMode::open;
  LoopState state = LoopState::off;
  std::string reason;  ///< why suspended: reference_stale, reference_invalid, reference_overload,
                       ///< correction_limit, device_fault; empty otherwise
  Vec3 error_nT = Vec3::Zero();       ///< target − measured at the last sample (coil frame)
  Vec3 correction_nT = Vec3::Zero();  ///< what the loop adds to the target now
  std::string limit;  ///< the limit that clamped the last correction (AppliedCorrection::limit)
  /// How long the correction has been clamped without a break, s (0 when not clamped); past
  /// kClampWarning_s the loop logs a warning and sends a status notification.
  double clamped_s = 0.0;
  std::uint64_t samples = 0;          ///< reference samples used while running
  std::optional<double> last_sample_age_s;
  bool settled = false;  ///< |error| ≤ tolerance on every axis for settle_time_s
  /// Sample arrival → write handed to the devices, of the last corrected sample, s.
  std::optional<double> last_latency_s;
  double kp = 0.0;  ///< the gains in use (the configured ones until loop.tune)
  double ki = 0.0;
  /// The reference's sample period as the loop sees it (the mean interval, after 50 samples), s.
  std::optional<double> sample_period_s;
};

/// The sample → write latency over the last kWindow corrected samples (loop.status).
struct LoopLatency {
  static constexpr std::size_t kWindow = 1024;
  std::size_t count = 0;  ///< samples in the window
  double p50_s = 0.0;
  double p99_s = 0.0;
  double max_s = 0.0;
};

/// Closes the loop on every reference sample, on the controller's executor: error = target −
/// measured (coil frame); correction = kp·error + ∫ki·error dt, sent as the currents of
/// target + correction through U⁻¹ (Controller::apply_correction, which clamps the step to every
/// limit). While a limit clamps the correction the integrator stands still (no windup), and when
/// the clamp ends the loop takes up bumplessly from the currents as they are; while the
/// controller ramps to a new target the currents hold (that error is the ramp's).
/// Switching to closed starts from the present currents, its integrator from the correction
/// they carry; switching to open keeps the present currents. The loop suspends, holding the
/// last currents and never stepping, when the reference goes stale, sends an invalid or
/// overloaded sample, the correction would exceed max_correction_nT, or a device fault
/// latches; only set_mode(closed) resumes it.
/// \note Control executor only.
class FieldLoop {
 public:
  FieldLoop(Controller& controller, drivers::Clock& clock, boost::asio::any_io_executor executor,
            LoopSettings settings);

  /// Reason::invalid_state when closing needs a held field target that is not there.
  Outcome<LoopMode> set_mode(LoopMode mode);
  /// A reference sample with its calibrated field (coil frame), none when it could not be
  /// calibrated (invalid).
  void on_sample(const drivers::Sample& sample, const std::optional<Vec3>& field_nT);
  LoopStatus status() const;
  /// Percentiles of the latency window (sorts it: for loop.status, not every sample).
  LoopLatency latency() const;
  /// Whether the loop is closed and running: then "settled" means its error, not the read-back.
  bool governs() const { return status_.mode == LoopMode::closed && status_.state == LoopState::running; }
  /// Completes when the loop is settled (at once if it is), with Reason::timeout after
  /// `timeout`, or with Reason::invalid_state when it suspends or opens first.
  template <asio::completion_token_for<void(Outcome<>)> Token>
  auto async_wait_settled(drivers::Clock::duration timeout, Token&& token) {
    return settled_waiter(timeout).async_wait(std::forward<Token>(token));
  }
  /// New PI gains and plant τ (LoopSettings::plant_tau_s) from the next sample on (loop.tune);
  /// the integrator keeps its value.
  void set_gains(double kp, double ki, double plant_tau_s);
  /// Called after every change of mode or state.
  void on_change(std::function<void()> listener) { on_change_ = std::move(listener); }

 private:
  Pending<void> settled_waiter(drivers::Clock::duration timeout);
  void finish_waiters(Outcome<> outcome);
  void suspend(std::string reason);
  /// Tracks how long the correction has been clamped; warns once past kClampWarning_s.
  void note_clamp(drivers::Clock::time_point now);
  void arm_stale();
  void changed();

  Controller& controller_;
  drivers::Clock& clock_;
  drivers::Timer stale_timer_;
  LoopSettings settings_;
  LoopStatus status_;
  Vec3 integral_nT_ = Vec3::Zero();
  std::array<double, LoopLatency::kWindow> latencies_{};  ///< a ring, the newest at latency_count_ − 1
  std::size_t latency_count_ = 0;
  std::optional<drivers::Clock::time_point> last_sample_;
  std::optional<drivers::Clock::time_point> last_arrival_;  ///< of any sample, for the period
  std::optional<drivers::Clock::time_point> first_arrival_;
  std::uint64_t arrivals_ = 0;
  std::optional<Vec3> expected_nT_;   ///< the field the feed-forward makes now (plant_tau_s)
  std::optional<Vec3> expected_for_;  ///< the target expected_nT_ is heading to
  std::optional<drivers::Clock::time_point> within_since_;
  std::optional<drivers::Clock::time_point> clamped_since_;
  bool clamp_warned_ = false;
  std::optional<Vec3> settled_target_;  ///< the target the settled flag is about
  std::uint64_t stale_generation_ = 0;
  std::function<void()> on_change_;
  boost::asio::any_io_executor executor_;
  struct Waiter {
    Pending<void> done;
    std::shared_ptr<drivers::Timer> timer;
  };
  std::vector<Waiter> waiters_;
};

}  // namespace coil::daemon
