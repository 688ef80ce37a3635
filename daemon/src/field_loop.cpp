// FieldLoop (see field_loop.hpp).
#include "coil/daemon/field_loop.hpp"

#include <algorithm>

#include <fmt/format.h>
#include <spdlog/spdlog.h>

namespace coil::daemon {

std::string_view to_string(LoopMode m) noexcept { return m == LoopMode::open ? "open" : "closed"; }

std::string_view to_string(LoopState s) noexcept {
  switch (s) {
    case LoopState::off: return "off";
    case LoopState::running: return "running";
    case LoopState::suspended: return "suspended";
  }
  return "off";
}

FieldLoop::FieldLoop(Controller& controller, drivers::Clock& clock, boost::asio::any_io_executor executor,
                     LoopSettings settings)
    : controller_(controller), clock_(clock), stale_timer_(clock, executor), settings_(settings),
      executor_(executor) {}

Pending<void> FieldLoop::settled_waiter(drivers::Clock::duration timeout) {
  Pending<void> done(executor_);
  if (status_.settled && controller_.target_nT() == settled_target_) {
    done.complete({});
    return done;
  }
  if (!governs()) {
    done.complete(make_error(Reason::invalid_state, "the loop is not running"));
    return done;
  }
  auto timer = std::make_shared<drivers::Timer>(clock_, executor_);
  timer->expires_after(timeout);
  timer->async_wait([done, timeout](boost::system::error_code ec) {
    if (ec) return;
    done.complete(make_error(Reason::timeout, fmt::format("the loop did not settle within {:.3g} s",
                                                          std::chrono::duration<double>(timeout).count())));
  });
  waiters_.push_back(Waiter{done, timer});
  return done;
}

void FieldLoop::finish_waiters(Outcome<> outcome) {
  for (auto& w : waiters_) {
    w.timer->cancel();
    w.done.complete(outcome);
  }
  waiters_.clear();
}

Outcome<LoopMode> FieldLoop::set_mode(LoopMode mode) {
  if (mode == LoopMode::open) {
    // The present currents stay: opening the loop changes nothing on the coils.
    status_.mode = LoopMode::open;
    status_.state = LoopState::off;
    status_.reason.clear();
    status_.limit.clear();
    ++stale_generation_;
    stale_timer_.cancel();
    controller_.keep_correction(false);
    spdlog::info("loop: open (holding the present currents)");
    finish_waiters(make_error(Reason::invalid_state, "the loop was opened"));
    changed();
    return mode;
  }
  if (!controller_.target_nT() || controller_.state() == State::fault) {
    return make_error(Reason::invalid_state, controller_.state() == State::fault
                                                 ? "a device fault is latched"
                                                 : "there is no field target to hold");
  }
  status_.mode = LoopMode::closed;
  status_.state = LoopState::running;
  status_.reason.clear();
  status_.limit.clear();
  // Bumpless: the integrator starts from the correction the present currents carry (zero
  // unless the loop ran before and nothing has been written since).
  status_.correction_nT = controller_.correction_nT();
  status_.settled = false;
  integral_nT_ = controller_.correction_nT();
  controller_.keep_correction(true);
  last_sample_.reset();
  within_since_.reset();
  expected_nT_.reset();
  arm_stale();
  spdlog::info("loop: closed (kp {}, ki {} 1/s)", settings_.kp, settings_.ki);
  changed();
  return mode;
}

void FieldLoop::on_sample(const drivers::Sample& sample, const std::optional<Vec3>& field_nT) {
  const auto arrived = clock_.now();
  // The period: the mean interval since the first sample (a gap of more than a second, an
  // outage, starts again), given once 50 samples have come.
  if (!last_arrival_ || arrived - *last_arrival_ > std::chrono::seconds(1)) {
    first_arrival_ = arrived;
    arrivals_ = 0;
  }
  ++arrivals_;
  if (arrivals_ >= 50) {
    status_.sample_period_s = std::chrono::duration<double>(arrived - *first_arrival_).count() /
                              static_cast<double>(arrivals_ - 1);
  }
  last_arrival_ = arrived;
  // Every sample at 100 Hz comes here: read the two facts, not a whole Status.
  const std::optional<Vec3>& target = controller_.target_nT();
  if (field_nT && target) status_.error_nT = *target - *field_nT;
  if (status_.state != LoopState::running) {
    last_sample_ = arrived;
    return;
  }
  if (sample.quality == drivers::SampleQuality::overload) return suspend("reference_overload");
  if (sample.quality != drivers::SampleQuality::valid || !field_nT) return suspend("reference_invalid");
  if (controller_.state() == State::fault) return suspend("device_fault");
  arm_stale();
  if (controller_.ramping()) {
    // The feed-forward is still on its way to a new target: the error is the ramp, not a
    // disturbance. Hold the integrator and the currents, and do not judge the correction.
    last_sample_ = arrived;
    within_since_.reset();
    status_.settled = false;
    // The field is the coil lag's state: when the ramp ends it goes on from where it is.
    expected_nT_ = field_nT;
    expected_for_ = target;
    return;
  }
  const double dt = last_sample_ ? std::min(std::chrono::duration<double>(arrived - *last_sample_).count(),
                                            settings_.stale_after_s)
                                 : 0.0;
  last_sample_ = arrived;
  ++status_.samples;
  if (target != settled_target_) {
    // A new target: settled again only once its own error has stayed within tolerance.
    settled_target_ = target;
    within_since_.reset();
    status_.settled = false;
  }
  // The PI's error: from the field the feed-forward is expected to make by now. The field is
  // the state of the coil's first-order lag, so after a new target (or a ramp, or closing) it
  // goes from where it is to the target as e^(−t/τ), whenever the currents went out.
  Vec3 e = status_.error_nT;
  if (settings_.plant_tau_s > 0.0 && target && field_nT) {
    if (!expected_nT_ || expected_for_ != target) {
      expected_nT_ = *field_nT;
    } else {
      *expected_nT_ =
          *target + (*expected_nT_ - *target) * std::exp(-dt / settings_.plant_tau_s);
    }
    expected_for_ = target;
    e = *expected_nT_ - *field_nT;
  } else {
    expected_nT_ = target;
    expected_for_ = target;
  }
  // Anti-windup: while a limit clamps the correction the integrator stands still. When the clamp
  // ends the loop takes up from the correction the currents carry, as when it closes: otherwise
  // the proportional part kicks on the error the clamp left behind, and overshoots.
  const bool was_clamped = !status_.limit.empty();
  const Vec3 base = was_clamped ? Vec3(controller_.correction_nT() - settings_.kp * e) : integral_nT_;
  const Vec3 integral = base + settings_.ki * dt * e;
  const Vec3 correction = settings_.kp * e + integral;
  if (correction.cwiseAbs().maxCoeff() > settings_.max_correction_nT) return suspend("correction_limit");
  if (auto r = controller_.apply_correction(correction); r) {
    if (r.value().limit.empty()) integral_nT_ = integral;
    status_.correction_nT = r.value().correction_nT;
    status_.limit = r.value().limit;
    note_clamp(arrived);
    status_.last_latency_s = std::chrono::duration<double>(clock_.now() - arrived).count();
    latencies_[latency_count_++ % latencies_.size()] = *status_.last_latency_s;
  } else if (r.error().reason == Reason::device_fault) {
    return suspend("device_fault");
  }
  const bool within = (status_.error_nT.cwiseAbs().array() <= settings_.tolerance_nT).all();
  if (!within) {
    within_since_.reset();
    status_.settled = false;
  } else {
    if (!within_since_) within_since_ = arrived;
    status_.settled = arrived - *within_since_ >= drivers::seconds(settings_.settle_time_s);
    if (status_.settled) finish_waiters({});
  }
}

void FieldLoop::note_clamp(drivers::Clock::time_point now) {
  if (status_.limit.empty()) {
    clamped_since_.reset();
    clamp_warned_ = false;
    status_.clamped_s = 0.0;
    return;
  }
  if (!clamped_since_) clamped_since_ = now;
  status_.clamped_s = std::chrono::duration<double>(now - *clamped_since_).count();
  if (!clamp_warned_ && status_.clamped_s > kClampWarning_s) {
    clamp_warned_ = true;
    spdlog::warn(
        "loop: the correction has been clamped by the {} limit for {:.3g} s: the field "
        "is not the target (error [{:.4g}, {:.4g}, {:.4g}] nT)",
        status_.limit, status_.clamped_s, status_.error_nT[0], status_.error_nT[1],
        status_.error_nT[2]);
    changed();
  }
}

void FieldLoop::set_gains(double kp, double ki, double plant_tau_s) {
  settings_.kp = kp;
  settings_.ki = ki;
  settings_.plant_tau_s = plant_tau_s;
  spdlog::warn("loop: gains set to kp {:.4g}, ki {:.4g} 1/s, plant tau {:.4g} s", kp, ki,
               plant_tau_s);
  changed();
}

LoopStatus FieldLoop::status() const {
  LoopStatus s = status_;
  s.kp = settings_.kp;
  s.ki = settings_.ki;
  if (last_sample_) s.last_sample_age_s = std::chrono::duration<double>(clock_.now() - *last_sample_).count();
  return s;
}

LoopLatency FieldLoop::latency() const {
  LoopLatency l;
  l.count = std::min(latency_count_, latencies_.size());
  if (l.count == 0) return l;
  std::vector<double> v(latencies_.begin(), latencies_.begin() + static_cast<std::ptrdiff_t>(l.count));
  std::sort(v.begin(), v.end());
  l.p50_s = v[v.size() / 2];
  l.p99_s = v[static_cast<std::size_t>(0.99 * static_cast<double>(v.size() - 1))];
  l.max_s = v.back();
  return l;
}

void FieldLoop::suspend(std::string reason) {
  status_.state = LoopState::suspended;
  clamped_since_.reset();
  clamp_warned_ = false;
  status_.clamped_s = 0.0;
  status_.reason = std::move(reason);
  status_.settled = false;
  ++stale_generation_;
  stale_timer_.cancel();
  spdlog::warn("loop: suspended ({}), holding the present currents", status_.reason);
  finish_waiters(make_error(Reason::invalid_state, "the loop suspended (" + status_.reason + ")"));
  changed();
}

void FieldLoop::arm_stale() {
  stale_timer_.expires_after(drivers::seconds(settings_.stale_after_s));
  stale_timer_.async_wait([this, generation = ++stale_generation_](boost::system::error_code ec) {
    if (ec || generation != stale_generation_ || status_.state != LoopState::running) return;
    suspend("reference_stale");
  });
}

void FieldLoop::changed() {
  if (on_change_) on_change_();
}

}  // namespace coil::daemon
