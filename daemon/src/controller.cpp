// Controller: set-point → currents, ramps, read-back verification and supervision, faults,
// policy (see controller.hpp).
#include "coil/daemon/controller.hpp"

#include <algorithm>
#include <cassert>
#include <cmath>
#include <limits>

#include <fmt/format.h>
#include <spdlog/spdlog.h>

namespace coil::daemon {

namespace {

Reason reason_for(drivers::Errc e) {
  switch (e) {
    case drivers::Errc::not_connected:
    case drivers::Errc::io_error:
      return Reason::device_unavailable;
    case drivers::Errc::timeout:
      return Reason::timeout;
    default:
      return Reason::device_fault;
  }
}

Vec3 most_currents(const std::array<AxisLimits, 3>& limits) {
  Vec3 most;
  for (int a = 0; a < 3; ++a) {
    const double limit = limits[static_cast<std::size_t>(a)].current_A;
    most[a] = limit > 0 ? 10 * limit : std::numeric_limits<double>::infinity();
  }
  return most;
}

Error superseded() {
  return make_error(Reason::superseded, "superseded by a newer set-point before settling");
}

}  // namespace

bool routine(State s) noexcept {
  return s == State::ramping || s == State::holding || s == State::idle;
}

std::string_view to_string(State s) noexcept {
  switch (s) {
    case State::idle: return "idle";
    case State::holding: return "holding";
    case State::ramping: return "ramping";
    case State::sweeping: return "sweeping";
    case State::playing: return "playing";
    case State::fault: return "fault";
    case State::stopping: return "stopping";
  }
  return "unknown";
}

Controller::Controller(asio::io_context& io, drivers::Clock& clock, ControllerSettings settings,
                       std::vector<SourceWorker*> workers)
    : io_(io),
      clock_(clock),
      settings_(std::move(settings)),
      limits_(settings_.limits, settings_.field_limit_nT),
      bank_(io, clock, std::move(workers), settings_.channels, settings_.calibration,
            most_currents(settings_.limits), settings_.tick_s),
      faults_(settings_.on_fault),
      coil_(settings_.coil),
      tick_timer_(clock, io.get_executor()),
      readback_timer_(clock, io.get_executor()) {}

Controller::~Controller() = default;

Pending<bool> Controller::start(drivers::Clock::duration timeout) {
  Starting& starting = std::get<Starting>(phase_);
  starting.done.emplace(io_.get_executor());
  Pending<bool> started = *starting.done;
  start_timer_ = std::make_unique<drivers::Timer>(clock_, io_.get_executor());
  start_timer_->expires_after(timeout);
  start_timer_->async_wait([this](boost::system::error_code ec) {
    if (!ec) finish_start();
  });
  bank_.start([this](std::size_t worker, const SourceReport& r) { on_report(worker, r); });
  if (bank_.size() == 0) finish_start();
  return started;
}

void Controller::finish_start() {
  auto* starting = std::get_if<Starting>(&phase_);
  if (starting == nullptr) return;
  start_timer_->cancel();
  Pending<bool> done = *starting->done;
  bool all = true;
  for (std::size_t i = 0; i < bank_.size(); ++i) {
    if (bank_.snapshot(i).read) continue;
    all = false;
    latch(bank_.name(i), Reason::device_unavailable, fmt::format("{}: not read at start-up", bank_.name(i)));
  }
  adopt(true);
  update_state();
  done.complete(all);
}

void Controller::on_report(std::size_t worker, const SourceReport& report) {
  assert(io_.get_executor().running_in_this_thread());
  const SourceBank::Snapshot& snap = bank_.snapshot(worker);
  const std::string& device = bank_.name(worker);
  // A number no source can carry is the device's fault, whenever it comes.
  if (report.channels && !snap.implausible.empty()) latch(device, Reason::device_fault, snap.implausible);
  if (std::holds_alternative<Starting>(phase_)) {
    if (bank_.all_read()) finish_start();
    return;
  }
  if (report.error) latch(device, reason_for(report.error->code), report.error->message);
  if (report.channels) {
    for (const auto& ch : snap.channels) {
      if (!ch.fault.empty()) latch(device, Reason::device_fault, fmt::format("{}: device fault: {}", device, ch.fault));
    }
  }
  if (std::holds_alternative<Verifying>(phase_)) verify();
  else if (auto* holding = std::get_if<Holding>(&phase_)) supervise_hold(*holding);
  finish_stop_when_done();
  update_state();
}

void Controller::adopt(bool at_start) {
  for (int a = 0; a < 3; ++a) {
    const drivers::ChannelState* ch = bank_.channel_state(a);
    if (ch == nullptr) continue;
    output_on_[a] = ch->output_on.value_or(true);
    commanded_A_[a] = output_on_[a] ? *bank_.setpoint_readback(a) : 0.0;
  }
  target_ = Target{coil_.field_from(commanded_A_), false};
  spdlog::info("{} coil currents [{:.6g}, {:.6g}, {:.6g}] A", at_start ? "adopted" : "re-adopted",
               commanded_A_[0], commanded_A_[1], commanded_A_[2]);
  // What the devices hold is verified like any write: measured current must follow.
  begin_generation(Verifying{});
  verify_from_now();
  // fault.clear adopts a current beyond its limit as it is: the operator has seen it.
  if (at_start) check_held_limits();
}

void Controller::check_held_limits() {
  for (int a = 0; a < 3; ++a) {
    const double limit = limits_.axis(a).current_A;
    if (limit <= 0 || bank_.channel_state(a) == nullptr || std::abs(commanded_A_[a]) <= limit) continue;
    const std::string& device = bank_.name(bank_.worker_of(a));
    latch(device, Reason::limit,
          fmt::format("{}: axis {} holds {:.6g} A, beyond its current limit {:.6g} A; fault.clear "
                      "adopts it, and from there only writes toward zero are taken",
                      device, kAxisNames[a], commanded_A_[a], limit),
          a);
  }
}

void Controller::latch(std::string device, Reason reason, std::string message, std::optional<int> axis) {
  auto fault = faults_.latch(std::move(device), reason, std::move(message), clock_.utc());
  if (!fault) return;
  spdlog::error("fault latched: {}", fault->message);
  // A write that has not settled cannot now.
  if (std::holds_alternative<Ramping>(phase_) || std::holds_alternative<Verifying>(phase_)) {
    Error e = make_error(reason, fault->message);
    e.device = fault->device;
    e.axis = axis;
    fail(e);
  }
  if (fault_listener_) fault_listener_(*fault);
  const bool adopted = !std::holds_alternative<Starting>(phase_);
  if (faults_.decide(adopted, stop_.has_value(), stop_ && stop_->switch_off) ==
      FaultBook::Decision::ramp_to_zero) {
    ramp_to(Vec3::Zero());
  } else {
    tick_timer_.cancel();  // hold: every healthy channel stays where it is now
  }
}

void Controller::update_state() {
  State next;
  if (stop_) next = State::stopping;
  else if (!faults_.empty()) next = State::fault;
  else if (program_) next = *program_ == Origin::sweep ? State::sweeping : State::playing;
  else if (std::holds_alternative<Starting>(phase_)) next = State::idle;
  else if (!std::holds_alternative<Holding>(phase_)) next = State::ramping;
  else if ((commanded_A_.cwiseAbs().array() > settings_.readback_tolerance_A.array()).any()) next = State::holding;
  else next = State::idle;
  if (next == state_) return;
  // Leaving or entering anything but a routine state stays in the journal.
  spdlog::log(routine(state_) && routine(next) ? spdlog::level::debug : spdlog::level::info, "state: {}",
              to_string(next));
  state_ = next;
  if (state_listener_) state_listener_(next);
}

Outcome<> Controller::check_writable(Origin origin) const {
  if (std::holds_alternative<Starting>(phase_)) {
    return make_error(Reason::device_unavailable, "the current sources have not been read yet");
  }
  if (stop_) return make_error(Reason::invalid_state, "coild is stopping");
  if (!faults_.empty()) {
    Error e = make_error(Reason::device_fault, fmt::format("a device fault is latched ({}); use fault.clear",
                                                           faults_.all().front().message));
    e.faults = faults_.all().size();
    return e;
  }
  if (program_ && origin != *program_) {
    return make_error(Reason::busy, *program_ == Origin::sweep ? "a sweep is running; pause or cancel it first"
                                                               : "a profile is playing; pause or stop it first");
  }
  return {};
}

Vec3 Controller::quantised(const Vec3& coil_A) const {
  return {bank_.quantised(0, coil_A[0]), bank_.quantised(1, coil_A[1]), bank_.quantised(2, coil_A[2])};
}

void Controller::send(const Vec3& currents_A, bool every_axis) {
  for (int a = 0; a < 3; ++a) {
    if (axis_faulted(a)) continue;  // a faulted device gets no further set-points
    // Commanded is what the channel carries, so that its read-back can be held to it exactly.
    const double carried = bank_.quantised(a, currents_A[a]);
    if (!every_axis && carried == commanded_A_[a]) continue;
    bank_.command_current(a, carried);
    commanded_A_[a] = carried;
  }
}

void Controller::begin_generation(Phase next) {
  ++generation_;
  readback_timer_.cancel();
  tick_timer_.cancel();
  for (auto& w : waiters_) {
    if (w.timer) w.timer->cancel();
    w.done.complete(superseded());
  }
  waiters_.clear();
  phase_ = std::move(next);
}

void Controller::ramp_to(const Vec3& currents_A) {
  Vec3 to = currents_A;
  for (int a = 0; a < 3; ++a) {
    if (axis_faulted(a)) to[a] = commanded_A_[a];
  }
  const Ramp ramp{commanded_A_, to, clock_.now(), limits_.safety_ramp_duration(commanded_A_, to)};
  target_ = Target{coil_.field_from(to), false};
  begin_generation(Ramping{ramp});
  step();
}

SetResult Controller::start_ramp(const Vec3& currents_A, std::optional<Vec3> target_nT) {
  // Planned (and so validated) by the caller before anything is sent. An axis whose output is
  // off is commanded 0 A already, so switching it on at zero below does not change the plan.
  const Ramp ramp{commanded_A_, currents_A, clock_.now(), limits_.ramp_duration(commanded_A_, currents_A).value()};
  begin_generation(Ramping{ramp});
  for (int a = 0; a < 3; ++a) {
    if (output_on_[a]) continue;
    bank_.command_current(a, 0.0);
    bank_.command_output(a, true);
    output_on_[a] = true;
  }
  target_ = Target{target_nT.value_or(coil_.field_from(currents_A)), target_nT.has_value()};
  SetResult result{target_->nT, currents_A, coil_.field_from(currents_A), generation_, ramp.duration_s};
  step();  // a step within every limit goes out now, to every device at once
  update_state();
  return result;
}

void Controller::step() {
  const Ramp& ramp = std::get<Ramping>(phase_).ramp;
  const double s = ramp.progress(clock_.now(), settings_.tick_s);
  // The last step of a write programs every device, changed or not: a write re-asserts the
  // whole set-point (ramp steps in between send only what moves).
  send(ramp.at(s), s >= 1.0);
  if (s < 1.0) {
    arm_tick();
    return;
  }
  phase_ = Verifying{};
  verify_from_now();
}

void Controller::arm_tick() {
  tick_timer_.expires_after(drivers::seconds(settings_.tick_s));
  tick_timer_.async_wait([this, generation = generation_](boost::system::error_code ec) {
    // A timer cancelled after it fell due still completes without error: check the generation.
    if (ec || generation != generation_ || !ramping()) return;
    // Reports waiting for a busy device are taken every tick too: while a ramp keeps every
    // device busy from one tick to the next, none of them leaves the others idle.
    bank_.take_reports();
    if (generation != generation_ || !ramping()) return;
    step();
    update_state();
  });
}

void Controller::verify_from_now() {
  bank_.pace_settling();
  // A device with nothing left to do reads back at once, so settling waits for no poll.
  bank_.refresh_idle();
  readback_timer_.expires_after(drivers::seconds(settings_.readback_timeout_s));
  readback_timer_.async_wait([this, generation = generation_](boost::system::error_code ec) {
    const auto verifying = [&] { return generation == generation_ && std::holds_alternative<Verifying>(phase_); };
    if (ec || !verifying()) return;
    // Reports waiting for a busy device are taken first: they may settle the write, and the
    // device to blame is the one still busy, not those that have answered.
    bank_.take_reports();
    if (!verifying()) return;
    // A device still busy with the write has not had its say: its driver bounds every
    // exchange, so its report comes, and a device that stopped answering is its own fault
    // (timeout, unavailable), not a read-back mismatch. Its report decides (verify()).
    for (std::size_t i = 0; i < bank_.size(); ++i) {
      if (!worker_faulted(i) && bank_.busy(i)) {
        std::get<Verifying>(phase_).overdue = true;
        return;
      }
    }
    latch_readback_timeout();
  });
  verify();
}

void Controller::latch_readback_timeout() {
  // Name the first device that has not read back, or else the first axis still off.
  for (std::size_t i = 0; i < bank_.size(); ++i) {
    if (!worker_faulted(i) && !bank_.snapshot(i).connected) {
      latch(bank_.name(i), Reason::readback_mismatch,
            fmt::format("{}: read-back mismatch: read-back not received in time", bank_.name(i)));
      update_state();
      return;
    }
  }
  for (int a = 0; a < 3; ++a) {
    if (axis_faulted(a)) continue;
    const auto what = readback_mismatch(a);
    if (!what) continue;
    const std::string& device = bank_.name(bank_.worker_of(a));
    latch(device, Reason::readback_mismatch,
          fmt::format("{}: read-back mismatch: axis {}: {}", device, kAxisNames[a], *what), a);
    update_state();
    return;
  }
}

std::optional<std::string> Controller::readback_mismatch(int axis) const {
  return bank_.mismatch(axis, commanded_A_[axis], settings_.readback_tolerance_A[axis]);
}

void Controller::verify() {
  auto& verifying = std::get<Verifying>(phase_);
  for (std::size_t i = 0; i < bank_.size(); ++i) {
    // A faulted device has its fault; the others must have caught up.
    if (!worker_faulted(i) && (bank_.busy(i) || !bank_.snapshot(i).connected)) return;
  }
  for (int a = 0; a < 3; ++a) {
    if (!axis_faulted(a) && readback_mismatch(a)) {
      verifying.within_since.reset();
      // Past the read-back timeout, the late device's read-back was the last word.
      if (verifying.overdue) latch_readback_timeout();
      return;
    }
  }
  // Stable for settle_time_s: read-backs come every tick while a write settles, so the first
  // one after the window settles it.
  const auto now = clock_.now();
  if (!verifying.within_since) verifying.within_since = now;
  if (now - *verifying.within_since < drivers::seconds(settings_.settle_time_s)) return;
  settle();
}

void Controller::supervise_hold(Holding& holding) {
  const auto now = clock_.now();
  for (int a = 0; a < 3; ++a) {
    const std::size_t worker = bank_.worker_of(a);
    // A device still busy with a command (a closed-loop correction) reads back after it next.
    if (axis_faulted(a) || bank_.channel_state(a) == nullptr || bank_.busy(worker)) continue;
    const auto what = readback_mismatch(a);
    auto& since = holding.off_since[static_cast<std::size_t>(a)];
    if (!what) {
      since.reset();
      continue;
    }
    const std::string& device = bank_.name(worker);
    if (!since) {
      since = now;
      spdlog::warn("{}: axis {} reads back off what was written while holding: {}", device,
                   kAxisNames[a], *what);
    }
    if (now - *since < drivers::seconds(settings_.hold_tolerance_time_s)) continue;
    since.reset();
    latch(device, Reason::readback_mismatch,
          fmt::format("{}: read-back mismatch while holding: axis {}: {} for {:.3g} s", device,
                      kAxisNames[a], *what, settings_.hold_tolerance_time_s),
          a);
  }
}

void Controller::settle() {
  phase_ = Holding{};
  readback_timer_.cancel();
  bank_.pace_holding();
  for (auto& w : waiters_) {
    if (w.timer) w.timer->cancel();
    w.done.complete({});
  }
  waiters_.clear();
  if (stop_ && stop_->switch_off) {
    // Only now, with |I| verified near zero, may the outputs go off (inductive load).
    for (int a = 0; a < 3; ++a) {
      if (axis_faulted(a)) continue;
      bank_.command_output(a, false);
      output_on_[a] = false;
    }
    stop_->switch_off = false;
  } else if (stop_) {
    stop_->done.complete({});
  }
}

void Controller::fail(const Error& error) {
  phase_ = Failed{error};
  readback_timer_.cancel();
  for (auto& w : waiters_) {
    if (w.timer) w.timer->cancel();
    w.done.complete(error);
  }
  waiters_.clear();
  if (stop_ && !stop_->switch_off) stop_->done.complete(error);
}

void Controller::finish_stop_when_done() {
  // The outputs-off commands of a stop ramp's end: done once every healthy device has done them.
  if (!stop_ || stop_->switch_off || !std::holds_alternative<Holding>(phase_) || stop_->done.done()) return;
  for (std::size_t i = 0; i < bank_.size(); ++i) {
    if (!worker_faulted(i) && bank_.busy(i)) return;
  }
  stop_->done.complete({});
}

Pending<void> Controller::settled_waiter(std::uint64_t generation, drivers::Clock::duration timeout) {
  Pending<void> done(io_.get_executor());
  if (generation != generation_) {
    done.complete(superseded());
    return done;
  }
  if (const auto* failed = std::get_if<Failed>(&phase_)) {
    done.complete(failed->error);
    return done;
  }
  if (std::holds_alternative<Holding>(phase_)) {
    done.complete({});
    return done;
  }
  auto timer = std::make_shared<drivers::Timer>(clock_, io_.get_executor());
  timer->expires_after(timeout);
  timer->async_wait([done, timeout](boost::system::error_code ec) {
    if (ec) return;
    done.complete(make_error(Reason::timeout, fmt::format("not settled within {:.3g} s",
                                                          std::chrono::duration<double>(timeout).count())));
  });
  std::erase_if(waiters_, [](const Waiter& w) { return w.done.done(); });
  waiters_.push_back(Waiter{generation, done, timer});
  return done;
}

Outcome<SetResult> Controller::set_field(const Vec3& target_nT, Origin origin) {
  if (auto w = check_writable(origin); !w) return w.error();
  if (!target_nT.allFinite()) return make_error(Reason::invalid_argument, "non-finite field");
  const Vec3 correction = write_correction();
  const Vec3 field = target_nT + correction;
  const Vec3 currents = quantised(coil_.currents_for(field));
  if (auto l = limits_.check(commanded_A_, currents, field); !l) return l.error();
  if (auto d = limits_.ramp_duration(commanded_A_, currents); !d) return d.error();
  correction_nT_ = correction;
  return start_ramp(currents, target_nT);
}

Outcome<SetResult> Controller::set_currents(const Vec3& currents_A, Origin origin) {
  if (auto w = check_writable(origin); !w) return w.error();
  if (!currents_A.allFinite()) return make_error(Reason::invalid_argument, "non-finite currents");
  const Vec3 currents = quantised(currents_A);
  if (auto l = limits_.check(commanded_A_, currents, coil_.field_from(currents)); !l) return l.error();
  if (auto d = limits_.ramp_duration(commanded_A_, currents); !d) return d.error();
  correction_nT_ = Vec3::Zero();
  return start_ramp(currents, std::nullopt);
}

Outcome<AppliedCorrection> Controller::apply_correction(const Vec3& correction_nT) {
  if (!faults_.empty()) return make_error(Reason::device_fault, "a device fault is latched");
  if (!target_ || !target_->from_field || ramping() || stop_) {
    return make_error(Reason::invalid_state, "no field target is being held");
  }
  if (!correction_nT.allFinite()) return make_error(Reason::invalid_argument, "non-finite correction");
  const Vec3 wanted = coil_.currents_for(target_->nT + correction_nT);
  AppliedCorrection applied{correction_nT, {}};
  // What goes out is what the channels carry; the loop integrates the correction they make.
  const Vec3 currents =
      quantised(limits_.furthest_step(coil_, commanded_A_, wanted, settings_.tick_s, applied.limit));
  if (currents != wanted) applied.correction_nT = coil_.field_from(currents) - target_->nT;
  send(currents, false);
  correction_nT_ = applied.correction_nT;
  return applied;
}

Outcome<> Controller::set_background(const Vec3& background_nT) {
  model::CoilSystem next = coil_.with_background(background_nT);
  if (target_ && target_->from_field) {
    if (auto w = check_writable(Origin::client); !w) return w;
    const Vec3 correction = write_correction();
    const Vec3 field = target_->nT + correction;
    const Vec3 currents = quantised(next.currents_for(field));
    if (auto l = limits_.check(commanded_A_, currents, field); !l) return l;
    if (auto d = limits_.ramp_duration(commanded_A_, currents); !d) return d.error();
    coil_ = next;
    correction_nT_ = correction;
    start_ramp(currents, target_->nT);
  } else {
    coil_ = next;
    target_ = Target{coil_.field_from(commanded_A_), false};
  }
  return {};
}

Outcome<> Controller::replace_coil(const model::CoilSystem& coil) {
  if (auto w = check_writable(Origin::client); !w) return w;
  if (ramping()) return make_error(Reason::invalid_state, "the output is ramping; wait until it has settled");
  if (keep_correction_) return make_error(Reason::invalid_state, "the closed loop is running; open it first");
  coil_ = coil;
  correction_nT_ = Vec3::Zero();
  target_ = Target{coil_.field_from(commanded_A_), true};
  return {};
}

std::optional<Vec3> Controller::readback_A() const {
  Vec3 readback;
  for (int a = 0; a < 3; ++a) {
    auto r = bank_.readback_current(a);
    if (!r) return std::nullopt;
    readback[a] = *r;
  }
  return readback;
}

Status Controller::status() const {
  Status s;
  s.state = state_;
  s.target_nT = target_nT();
  // One read-back off while holding already unsettles the field, before it latches; a latched
  // fault leaves it unknown.
  const auto* holding = std::get_if<Holding>(&phase_);
  s.settled = holding != nullptr && faults_.empty() &&
              std::none_of(holding->off_since.begin(), holding->off_since.end(),
                           [](const auto& since) { return since.has_value(); });
  s.generation = generation_;
  s.background_nT = coil_.background_nT();
  s.faults = faults_.all();
  Vec3 readback;
  bool valid = !std::holds_alternative<Starting>(phase_);
  for (int a = 0; a < 3; ++a) {
    AxisStatus& ax = s.axes[a];
    ax.commanded_A = commanded_A_[a];
    ax.faulted = axis_faulted(a);
    if (const drivers::ChannelState* ch = bank_.channel_state(a)) {
      ax.setpoint_readback_A = bank_.setpoint_readback(a);
      ax.measured_A = ch->measured_A;
      ax.output_on = ch->output_on;
    }
    ax.readback_A = bank_.readback_current(a);
    // The vector depends on all three coils: one unknown current makes the field unknown.
    if (!ax.readback_A || ax.faulted) valid = false;
    else readback[a] = *ax.readback_A;
  }
  if (valid) {
    s.readback_A = readback;
    s.field_nT = coil_.field_from(readback);
  }
  s.devices = bank_.devices();
  return s;
}

Outcome<std::size_t> Controller::clear_faults() {
  if (stop_) return make_error(Reason::invalid_state, "coild is stopping");
  for (std::size_t i = 0; i < bank_.size(); ++i) {
    const auto& s = bank_.snapshot(i);
    const auto refuse = [&](Reason reason, std::string message) {
      Error e = make_error(reason, std::move(message));
      e.device = bank_.name(i);
      return e;
    };
    if (!s.read || !s.connected) {
      return refuse(Reason::device_unavailable,
                    fmt::format("{} is not answering; the fault stays latched", bank_.name(i)));
    }
    if (!s.implausible.empty()) {
      return refuse(Reason::device_fault, fmt::format("{}; the fault stays latched", s.implausible));
    }
    for (const auto& ch : s.channels) {
      if (!ch.fault.empty()) {
        return refuse(Reason::device_fault, fmt::format("{} still reports a fault ({}); the fault stays latched",
                                                        bank_.name(i), ch.fault));
      }
    }
  }
  const std::size_t n = faults_.clear();
  // Adopt what the devices hold now: never re-send a set-point from before the fault.
  adopt(false);
  spdlog::info("faults cleared");
  update_state();
  return n;
}

Outcome<> Controller::set_program(Origin program, bool on) {
  if (on) {
    if (auto w = check_writable(program); !w) return w;
    program_ = program;
  } else if (program_ == program) {
    program_.reset();
  }
  update_state();
  return {};
}

Pending<void> Controller::begin_stop(Policy policy) {
  const bool adopted = !std::holds_alternative<Starting>(phase_);
  stop_.emplace(Stop{Pending<void>(io_.get_executor()), policy == Policy::ramp_to_zero && adopted});
  Pending<void> stopped = stop_->done;
  if (stop_->switch_off) {
    ramp_to(Vec3::Zero());
  } else {
    // Hold: nothing more is written, and a write still on its way will not settle.
    stop_->done.complete({});
    if (ramping()) fail(make_error(Reason::invalid_state, "coild is stopping"));
    tick_timer_.cancel();
  }
  update_state();
  return stopped;
}

void Controller::apply(Policy policy, std::string_view why) {
  if (policy != Policy::ramp_to_zero) return;
  // A current beyond its limit (a limit fault) is one more reason to go down, not to stay.
  if (stop_ || std::holds_alternative<Starting>(phase_) || faults_.any_device_fault() || program_) return;
  spdlog::info("{}: ramping to zero", why);
  ramp_to(Vec3::Zero());
  update_state();
}

}  // namespace coil::daemon
