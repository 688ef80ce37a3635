// Controller: set-point → currents pipeline, ramps, read-back verification, faults, policy.
#include "coil/daemon/controller.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

#include <fmt/format.h>
#include <spdlog/spdlog.h>

namespace coil::daemon {

using protocol::ErrorCode;
using protocol::RpcError;

namespace {

constexpr const char* kAxisNames[3] = {"x", "y", "z"};

ErrorCode code_for(drivers::Errc e) {
  switch (e) {
    case drivers::Errc::not_connected:
    case drivers::Errc::io_error:
      return ErrorCode::device_unavailable;
    case drivers::Errc::timeout:
      return ErrorCode::timeout;
    default:
      return ErrorCode::device_fault;
  }
}

RpcError limit_error(std::string message, std::string limit, int axis, double value, double max) {
  nlohmann::json data{{"limit", limit}, {"value", value}, {"max", max}};
  if (axis >= 0) data["axis"] = kAxisNames[axis];
  return RpcError(ErrorCode::limit, std::move(message), std::move(data));
}

}  // namespace

std::string_view to_string(State s) noexcept {
  switch (s) {
    case State::idle: return "idle";
    case State::holding: return "holding";
    case State::ramping: return "ramping";
    case State::sweeping: return "sweeping";
    case State::fault: return "fault";
    case State::stopping: return "stopping";
  }
  return "unknown";
}

Controller::Controller(ControllerSettings settings, std::vector<SourceWorker*> workers)
    : settings_(std::move(settings)),
      workers_(std::move(workers)),
      coil_(settings_.coil),
      seen_errors_(workers_.size(), 0) {
  heartbeat_ = std::chrono::steady_clock::now();
  thread_ = std::jthread([this](std::stop_token stop) { run(stop); });
}

Controller::~Controller() {
  thread_.request_stop();
  if (thread_.joinable()) thread_.join();
}

model::CoilSystem Controller::coil() const {
  std::lock_guard lock(mutex_);
  return coil_;
}

void Controller::on_state_change(std::function<void(State)> listener) {
  std::lock_guard lock(mutex_);
  state_listener_ = std::move(listener);
}

void Controller::on_fault(std::function<void(const Fault&)> listener) {
  std::lock_guard lock(mutex_);
  fault_listener_ = std::move(listener);
}

std::chrono::steady_clock::time_point Controller::heartbeat() const {
  std::lock_guard lock(mutex_);
  return heartbeat_;
}

double Controller::to_device(int axis, double coil_A) const {
  return model::commanded_for_delivered(settings_.calibration[axis], coil_A);
}

double Controller::from_device(int axis, double device_A) const {
  return model::delivered_for_commanded(settings_.calibration[axis], device_A);
}

bool Controller::adopt(std::chrono::milliseconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  std::vector<SourceSnapshot> snaps;
  for (;;) {
    snaps.clear();
    for (auto* w : workers_) snaps.push_back(w->snapshot());
    bool all = std::all_of(snaps.begin(), snaps.end(), [](auto& s) { return s.adopted; });
    if (all || std::chrono::steady_clock::now() >= deadline) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  std::lock_guard lock(mutex_);
  bool all = true;
  for (std::size_t i = 0; i < workers_.size(); ++i) {
    if (!snaps[i].adopted) {
      all = false;
      std::string why = snaps[i].last_error ? snaps[i].last_error->message : "no answer";
      latch(workers_[i]->name(), ErrorCode::device_unavailable,
            fmt::format("{}: not read at start-up ({})", workers_[i]->name(), why));
    }
    seen_errors_[i] = snaps[i].error_count;
  }
  adopt_readback(snaps);
  adopted_ = true;
  set_state(State::idle);
  return all;
}

void Controller::adopt_readback(const std::vector<SourceSnapshot>& snaps) {
  for (int a = 0; a < 3; ++a) {
    const auto& ref = settings_.channels[a];
    const auto& snap = snaps[ref.worker];
    if (!snap.adopted) continue;
    const auto& ch = snap.channels[ref.channel];
    output_on_[a] = ch.output_on.value_or(true);
    commanded_A_[a] = output_on_[a] ? from_device(a, ch.setpoint_A) : 0.0;
  }
  target_nT_ = coil_.field_from(commanded_A_);
  target_is_field_ = false;
  ramp_.reset();
  ramp_end_ = std::chrono::steady_clock::now();
  settled_ = false;
  failure_.reset();
  ++generation_;
  spdlog::info("adopted coil currents [{:.6g}, {:.6g}, {:.6g}] A", commanded_A_[0], commanded_A_[1],
               commanded_A_[2]);
}

void Controller::latch(std::string device, ErrorCode code, std::string message) {
  for (const auto& f : faults_) {
    if (f.device == device && f.code == code) return;  // already latched; one entry per cause
  }
  Fault f{next_fault_id_++, std::move(device), code, std::move(message),
          std::chrono::system_clock::now()};
  spdlog::error("fault latched: {}", f.message);
  faults_.push_back(f);
  pending_faults_.push_back(f);
  if (!settled_ && !failure_) failure_ = RpcError(code, f.message);
  if (settings_.on_fault == Policy::ramp_to_zero && adopted_) {
    ramp_to(Vec3::Zero());
  } else {
    ramp_.reset();  // hold: every healthy channel stays where it is now
    ramp_end_ = std::chrono::steady_clock::now();
  }
}

bool Controller::axis_faulted(int axis) const {
  const std::string& name = workers_[settings_.channels[axis].worker]->name();
  return std::any_of(faults_.begin(), faults_.end(), [&](const Fault& f) { return f.device == name; });
}

void Controller::set_state(State s) {
  if (s == state_) return;
  state_ = s;
  pending_states_.push_back(s);
  spdlog::info("state: {}", to_string(s));
}

Vec3 Controller::check_limits(const Vec3& currents_A, const Vec3& field_nT) const {
  if (!field_nT.allFinite() || !currents_A.allFinite()) {
    throw RpcError(ErrorCode::invalid_params, "the request gives non-finite currents or field");
  }
  for (int a = 0; a < 3; ++a) {
    double limit = settings_.field_limit_nT[a];
    if (limit > 0 && std::abs(field_nT[a]) > limit) {
      throw limit_error(fmt::format("|B_{}| = {:.6g} nT exceeds the field limit {:.6g} nT",
                                    kAxisNames[a], std::abs(field_nT[a]), limit),
                        "field_nT", a, std::abs(field_nT[a]), limit);
    }
  }
  for (int a = 0; a < 3; ++a) {
    const AxisLimits& l = settings_.limits[a];
    double i = std::abs(currents_A[a]);
    if (l.current_A > 0 && i > l.current_A) {
      throw limit_error(fmt::format("|I_{}| = {:.6g} A exceeds the current limit {:.6g} A",
                                    kAxisNames[a], i, l.current_A),
                        "current_A", a, i, l.current_A);
    }
    if (l.compliance_V > 0 && l.resistance_ohm * i > l.compliance_V) {
      throw limit_error(fmt::format("R·I_{} = {:.6g} V exceeds the compliance {:.6g} V",
                                    kAxisNames[a], l.resistance_ohm * i, l.compliance_V),
                        "compliance_V", a, l.resistance_ohm * i, l.compliance_V);
    }
  }
  return currents_A;
}

double Controller::plan_duration(const Vec3& from_A, const Vec3& to_A) const {
  double duration = 0.0;
  for (int a = 0; a < 3; ++a) {
    double step = std::abs(to_A[a] - from_A[a]);
    if (step == 0.0) continue;
    const AxisLimits& l = settings_.limits[a];
    double rate = l.slew_A_per_s > 0 ? l.slew_A_per_s : std::numeric_limits<double>::infinity();
    if (l.inductance_H > 0 && l.compliance_V > 0) {
      // L·dI/dt + R·I ≤ V along the whole path; |I| is largest at one end of a straight ramp.
      double i_max = std::max(std::abs(from_A[a]), std::abs(to_A[a]));
      double headroom = l.compliance_V - l.resistance_ohm * i_max;
      if (headroom <= 0) {
        throw limit_error(fmt::format("axis {}: no compliance headroom left for a ramp at {:.6g} A",
                                      kAxisNames[a], i_max),
                          "compliance_V", a, l.resistance_ohm * i_max, l.compliance_V);
      }
      rate = std::min(rate, headroom / l.inductance_H);
    }
    if (std::isfinite(rate)) duration = std::max(duration, step / rate);
  }
  return duration;
}

void Controller::check_writable(Origin origin) const {
  if (!adopted_) {
    throw RpcError(ErrorCode::device_unavailable, "the current sources have not been read yet");
  }
  if (stopping_) throw RpcError(ErrorCode::invalid_state, "coild is stopping");
  if (!faults_.empty()) {
    throw RpcError(ErrorCode::device_fault,
                   fmt::format("a device fault is latched ({}); use fault.clear",
                               faults_.front().message),
                   nlohmann::json{{"faults", faults_.size()}});
  }
  if (sweeping_ && origin == Origin::client) {
    throw RpcError(ErrorCode::busy, "a sweep is running; pause or cancel it first");
  }
}

void Controller::send(const Vec3& currents_A) {
  for (int a = 0; a < 3; ++a) {
    if (axis_faulted(a)) continue;  // a faulted device gets no further set-points
    if (currents_A[a] == commanded_A_[a]) continue;
    const auto& ref = settings_.channels[a];
    workers_[ref.worker]->command_current(ref.channel, to_device(a, currents_A[a]));
    commanded_A_[a] = currents_A[a];
  }
}

void Controller::ramp_to(const Vec3& currents_A) {
  Vec3 from = commanded_A_;
  Vec3 to = currents_A;
  for (int a = 0; a < 3; ++a) {
    if (axis_faulted(a)) to[a] = from[a];
  }
  double duration = 0.0;
  try {
    duration = plan_duration(from, to);
  } catch (const RpcError&) {
    // A safety ramp may not be refused: fall back to the slew limit alone.
    for (int a = 0; a < 3; ++a) {
      double s = settings_.limits[a].slew_A_per_s;
      if (s > 0) duration = std::max(duration, std::abs(to[a] - from[a]) / s);
    }
  }
  ramp_ = Ramp{from, to, std::chrono::steady_clock::now(), duration};
  target_nT_ = coil_.field_from(to);
  target_is_field_ = false;
  settled_ = false;
  failure_.reset();
  ++generation_;
}

SetResult Controller::start_ramp(const Vec3& currents_A, std::optional<Vec3> target_nT) {
  // Planned (and so validated) before anything is sent. An axis whose output is off is
  // commanded 0 A already, so switching it on at zero below does not change the plan.
  const Vec3 from = commanded_A_;
  const double duration = plan_duration(from, currents_A);
  for (int a = 0; a < 3; ++a) {
    if (output_on_[a]) continue;
    const auto& ref = settings_.channels[a];
    workers_[ref.worker]->command_current(ref.channel, to_device(a, 0.0));
    workers_[ref.worker]->command_output(ref.channel, true);
    output_on_[a] = true;
  }
  ramp_ = Ramp{from, currents_A, std::chrono::steady_clock::now(), duration};
  target_is_field_ = target_nT.has_value();
  target_nT_ = target_nT ? *target_nT : coil_.field_from(currents_A);
  settled_ = false;
  failure_.reset();
  ++generation_;
  if (!sweeping_) set_state(State::ramping);
  return SetResult{*target_nT_, currents_A, coil_.field_from(currents_A), generation_, duration};
}

SetResult Controller::set_field(const Vec3& target_nT, Origin origin) {
  std::lock_guard lock(mutex_);
  check_writable(origin);
  if (!target_nT.allFinite()) throw RpcError(ErrorCode::invalid_params, "non-finite field");
  Vec3 currents = coil_.currents_for(target_nT);
  check_limits(currents, target_nT);
  return start_ramp(currents, target_nT);
}

SetResult Controller::set_currents(const Vec3& currents_A, Origin origin) {
  std::lock_guard lock(mutex_);
  check_writable(origin);
  if (!currents_A.allFinite()) throw RpcError(ErrorCode::invalid_params, "non-finite currents");
  Vec3 field = coil_.field_from(currents_A);
  check_limits(currents_A, field);
  return start_ramp(currents_A, std::nullopt);
}

void Controller::validate_field(const Vec3& target_nT) const {
  std::lock_guard lock(mutex_);
  Vec3 currents = coil_.currents_for(target_nT);
  check_limits(currents, target_nT);
  plan_duration(Vec3::Zero(), currents);
}

void Controller::set_background(const Vec3& background_nT) {
  std::lock_guard lock(mutex_);
  model::CoilSystem next = coil_.with_background(background_nT);
  if (target_is_field_ && target_nT_) {
    check_writable(Origin::client);
    Vec3 currents = next.currents_for(*target_nT_);
    check_limits(currents, *target_nT_);
    plan_duration(commanded_A_, currents);
    coil_ = next;
    start_ramp(currents, *target_nT_);
  } else {
    coil_ = next;
    target_nT_ = coil_.field_from(commanded_A_);
  }
}

std::optional<double> Controller::readback_current(int axis,
                                                   const std::vector<SourceSnapshot>& snaps) const {
  const auto& ref = settings_.channels[axis];
  if (ref.worker >= snaps.size()) return std::nullopt;
  const auto& snap = snaps[ref.worker];
  if (!snap.adopted || !snap.connected) return std::nullopt;
  const auto& ch = snap.channels[ref.channel];
  if (ch.output_on && !*ch.output_on) return 0.0;
  if (ch.measured_A) return *ch.measured_A;
  return from_device(axis, ch.setpoint_A);
}

Status Controller::status() const {
  std::lock_guard lock(mutex_);
  Status s;
  s.state = state_;
  s.target_nT = target_nT_;
  s.settled = settled_;
  s.generation = generation_;
  s.background_nT = coil_.background_nT();
  s.faults = faults_;
  Vec3 field_currents;
  bool valid = adopted_;
  for (int a = 0; a < 3; ++a) {
    AxisStatus& ax = s.axes[a];
    ax.commanded_A = commanded_A_[a];
    ax.faulted = axis_faulted(a);
    const auto& ref = settings_.channels[a];
    if (ref.worker < snaps_.size() && snaps_[ref.worker].adopted) {
      const auto& ch = snaps_[ref.worker].channels[ref.channel];
      ax.setpoint_readback_A = from_device(a, ch.setpoint_A);
      ax.measured_A = ch.measured_A;
      ax.output_on = ch.output_on;
    }
    auto rb = readback_current(a, snaps_);
    // The vector depends on all three coils: one unknown current makes the field unknown.
    if (!rb || ax.faulted) valid = false;
    else field_currents[a] = *rb;
  }
  if (valid) s.field_nT = coil_.field_from(field_currents);
  for (std::size_t i = 0; i < workers_.size(); ++i) {
    DeviceStatus d{workers_[i]->name(), false, {}};
    if (i < snaps_.size()) {
      d.connected = snaps_[i].connected;
      d.stats = snaps_[i].stats;
    }
    s.devices.push_back(std::move(d));
  }
  return s;
}

std::vector<Fault> Controller::faults() const {
  std::lock_guard lock(mutex_);
  return faults_;
}

void Controller::clear_faults() {
  std::vector<SourceSnapshot> snaps;
  for (auto* w : workers_) snaps.push_back(w->snapshot());
  std::lock_guard lock(mutex_);
  if (stopping_) throw RpcError(ErrorCode::invalid_state, "coild is stopping");
  for (std::size_t i = 0; i < workers_.size(); ++i) {
    const auto& s = snaps[i];
    if (!s.adopted || !s.connected) {
      throw RpcError(ErrorCode::device_unavailable,
                     fmt::format("{} is not answering; the fault stays latched", workers_[i]->name()));
    }
    for (const auto& ch : s.channels) {
      if (!ch.fault.empty()) {
        throw RpcError(ErrorCode::device_fault,
                       fmt::format("{} still reports a fault ({}); the fault stays latched",
                                   workers_[i]->name(), ch.fault));
      }
    }
    seen_errors_[i] = s.error_count;
  }
  faults_.clear();
  snaps_ = snaps;
  // Adopt what the devices hold now: never re-send a set-point from before the fault.
  adopt_readback(snaps);
  spdlog::info("faults cleared");
}

SettleState Controller::settle_state(std::uint64_t generation) const {
  std::lock_guard lock(mutex_);
  SettleState s;
  if (generation != generation_) {
    s.superseded = true;
    return s;
  }
  s.settled = settled_;
  s.failure = failure_;
  return s;
}

void Controller::set_sweeping(bool on) {
  std::lock_guard lock(mutex_);
  if (on) {
    check_writable(Origin::client);
  }
  sweeping_ = on;
}

void Controller::begin_stop(Policy policy) {
  std::lock_guard lock(mutex_);
  stopping_ = true;
  set_state(State::stopping);
  if (policy == Policy::ramp_to_zero && adopted_) {
    ramp_to(Vec3::Zero());
    switch_off_after_ramp_ = true;
  } else {
    ramp_.reset();  // hold: nothing more is written
    settled_ = true;
  }
  changed_.notify_all();
}

bool Controller::wait_stopped(std::chrono::milliseconds timeout) {
  std::unique_lock lock(mutex_);
  return changed_.wait_for(lock, timeout,
                           [&] { return !ramp_ && !switch_off_after_ramp_ && settled_; });
}

void Controller::apply(Policy policy, std::string_view why) {
  if (policy != Policy::ramp_to_zero) return;
  std::lock_guard lock(mutex_);
  if (stopping_ || !adopted_ || !faults_.empty() || sweeping_) return;
  spdlog::info("{}: ramping to zero", why);
  ramp_to(Vec3::Zero());
  set_state(State::ramping);
}

void Controller::run(std::stop_token stop) {
  const auto period = std::chrono::duration_cast<std::chrono::steady_clock::duration>(
      std::chrono::duration<double>(settings_.tick_s));
  auto next = std::chrono::steady_clock::now();
  while (!stop.stop_requested()) {
    tick();
    next += period;
    auto now = std::chrono::steady_clock::now();
    if (next < now) next = now;  // after a stall, do not try to catch up with a burst of ticks
    std::this_thread::sleep_until(next);
  }
}

void Controller::tick() {
  std::vector<SourceSnapshot> snaps;
  snaps.reserve(workers_.size());
  for (auto* w : workers_) snaps.push_back(w->snapshot());

  std::function<void(State)> state_listener;
  std::function<void(const Fault&)> fault_listener;
  std::vector<State> states;
  std::vector<Fault> new_faults;
  {
    std::lock_guard lock(mutex_);
    snaps_ = snaps;
    const auto now = std::chrono::steady_clock::now();
    heartbeat_ = now;
    if (!adopted_) return;

    for (std::size_t i = 0; i < workers_.size(); ++i) {
      const auto& s = snaps[i];
      if (s.error_count > seen_errors_[i]) {
        seen_errors_[i] = s.error_count;
        if (s.last_error) latch(workers_[i]->name(), code_for(s.last_error->code), s.last_error->message);
      }
      for (const auto& ch : s.channels) {
        if (!ch.fault.empty()) {
          latch(workers_[i]->name(), ErrorCode::device_fault,
                fmt::format("{}: device fault: {}", workers_[i]->name(), ch.fault));
        }
      }
    }

    if (ramp_) {
      double elapsed = std::chrono::duration<double>(now - ramp_->start).count();
      double s = ramp_->duration_s > 0 ? std::min(1.0, elapsed / ramp_->duration_s) : 1.0;
      send(ramp_->from_A + s * (ramp_->to_A - ramp_->from_A));
      if (s >= 1.0) {
        ramp_.reset();
        ramp_end_ = now;
      }
    }

    if (!ramp_ && !settled_ && !failure_) {
      bool caught_up = true;
      bool within = true;
      std::string mismatch;
      for (std::size_t i = 0; i < workers_.size(); ++i) {
        const auto& s = snaps[i];
        if (s.commands_done != s.commands_sent || s.read_time <= ramp_end_ || !s.connected) {
          caught_up = false;
        }
      }
      for (int a = 0; a < 3 && caught_up; ++a) {
        if (axis_faulted(a)) continue;
        const auto& ref = settings_.channels[a];
        const auto& ch = snaps[ref.worker].channels[ref.channel];
        double want_device = to_device(a, commanded_A_[a]);
        double tol = settings_.readback_tolerance_A;
        bool output_off = ch.output_on && !*ch.output_on;
        double want_coil = output_off ? 0.0 : commanded_A_[a];
        if (!output_off && std::abs(ch.setpoint_A - want_device) > tol) {
          within = false;
          mismatch = fmt::format("axis {}: set-point read back {:.6g} A, commanded {:.6g} A",
                                 kAxisNames[a], ch.setpoint_A, want_device);
        } else if (ch.measured_A && std::abs(*ch.measured_A - want_coil) > tol) {
          within = false;
          mismatch = fmt::format("axis {}: measured {:.6g} A, commanded {:.6g} A", kAxisNames[a],
                                 *ch.measured_A, want_coil);
        }
      }
      if (caught_up && within) {
        settled_ = true;
        if (switch_off_after_ramp_) {
          // Only now, with |I| verified near zero, may the outputs go off (inductive load).
          for (int a = 0; a < 3; ++a) {
            if (axis_faulted(a)) continue;
            const auto& ref = settings_.channels[a];
            workers_[ref.worker]->command_output(ref.channel, false);
            output_on_[a] = false;
          }
          switch_off_after_ramp_ = false;
        }
      } else if (std::chrono::duration<double>(now - ramp_end_).count() >
                 settings_.readback_timeout_s) {
        std::string msg = mismatch.empty() ? "read-back not received in time" : mismatch;
        const auto& ref = settings_.channels[0];
        std::string device = workers_[ref.worker]->name();
        for (int a = 0; a < 3; ++a) {
          if (mismatch.starts_with(fmt::format("axis {}", kAxisNames[a]))) {
            device = workers_[settings_.channels[a].worker]->name();
          }
        }
        failure_ = RpcError(ErrorCode::readback_mismatch,
                            fmt::format("{}: read-back mismatch: {}", device, msg));
        latch(device, ErrorCode::readback_mismatch, failure_->message);
      }
    }

    State next;
    if (stopping_) next = State::stopping;
    else if (!faults_.empty()) next = State::fault;
    else if (sweeping_) next = State::sweeping;
    else if (ramp_ || !settled_) next = State::ramping;
    else if (commanded_A_.cwiseAbs().maxCoeff() > settings_.readback_tolerance_A) next = State::holding;
    else next = State::idle;
    set_state(next);
    changed_.notify_all();

    states.swap(pending_states_);
    new_faults.swap(pending_faults_);
    state_listener = state_listener_;
    fault_listener = fault_listener_;
  }
  if (state_listener) for (State s : states) state_listener(s);
  if (fault_listener) for (const Fault& f : new_faults) fault_listener(f);
}

}  // namespace coil::daemon
