// Controller: set-point → currents pipeline, ramps, read-back verification, faults, policy.
#include "coil/daemon/controller.hpp"

#include <algorithm>
#include <cassert>
#include <cmath>
#include <limits>

#include <boost/asio/post.hpp>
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

/// The read-back period while holding a settled field, s (never faster than control.tick_s).
constexpr double kHoldPoll_s = 0.25;
/// How long a field is held before the read-back slows to kHoldPoll_s, s.
constexpr double kSlowDown_s = 1.0;

/// A move of one axis from `from` to `to` that ends nearer zero on the same side (or at zero).
bool toward_zero(double from, double to) {
  return to == 0.0 || (std::signbit(to) == std::signbit(from) && std::abs(to) <= std::abs(from));
}

Error limit_error(std::string message, std::string limit, int axis, double value, double max) {
  Error e = make_error(Reason::limit, std::move(message));
  e.limit = std::move(limit);
  if (axis >= 0) e.axis = axis;
  e.value = value;
  e.max = max;
  return e;
}

}  // namespace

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
      workers_(std::move(workers)),
      coil_(settings_.coil),
      snaps_(workers_.size()),
      tick_timer_(clock, io.get_executor()),
      readback_timer_(clock, io.get_executor()),
      slow_poll_timer_(clock, io.get_executor()) {
  inbox_.sent.assign(workers_.size(), 0);
  inbox_.reported.assign(workers_.size(), 0);
}

Controller::~Controller() = default;

double Controller::to_device(int axis, double coil_A) const {
  return model::commanded_for_delivered(settings_.calibration[axis], coil_A);
}

double Controller::from_device(int axis, double device_A) const {
  return model::delivered_for_commanded(settings_.calibration[axis], device_A);
}

Pending<bool> Controller::start(drivers::Clock::duration timeout) {
  starting_.emplace(io_.get_executor());
  Pending<bool> started = *starting_;
  for (auto* w : workers_) {
    w->start([this](SourceReport r) { deliver(std::move(r)); });
  }
  start_timer_ = std::make_unique<drivers::Timer>(clock_, io_.get_executor());
  start_timer_->expires_after(timeout);
  start_timer_->async_wait([this](boost::system::error_code ec) {
    if (!ec) finish_start();
  });
  if (workers_.empty()) finish_start();
  return started;
}

void Controller::finish_start() {
  if (adopted_) return;
  start_timer_->cancel();
  bool all = true;
  for (std::size_t i = 0; i < workers_.size(); ++i) {
    if (snaps_[i].adopted) continue;
    all = false;
    latch(workers_[i]->name(), Reason::device_unavailable,
          fmt::format("{}: not read at start-up", workers_[i]->name()));
  }
  adopted_ = true;
  adopt(true);
  update_state();
  starting_->complete(all);
}

void Controller::deliver(SourceReport report) {
  std::unique_lock lock(inbox_.mutex);
  const std::size_t worker = report.worker;
  inbox_.reported[worker] = report.done;
  bool others_busy = false;
  for (std::size_t j = 0; j < inbox_.sent.size(); ++j) {
    others_busy = others_busy || (j != worker && inbox_.reported[j] < inbox_.sent[j]);
  }
  // Of two workers that finish together each sees the other done (both update `reported` under
  // the lock), so the last of a batch always posts.
  const bool wake = report.error.has_value() || !others_busy;
  inbox_.reports.push_back(std::move(report));
  if (!wake || inbox_.posted) return;
  inbox_.posted = true;
  lock.unlock();
  asio::post(io_, [this] { take_reports(); });
}

void Controller::take_reports() {
  {
    std::lock_guard lock(inbox_.mutex);
    taken_.swap(inbox_.reports);
    inbox_.posted = false;
  }
  for (auto& r : taken_) on_report(std::move(r));
  taken_.clear();
}

void Controller::note_sent(std::size_t worker, std::uint64_t seq) {
  std::lock_guard lock(inbox_.mutex);
  inbox_.sent[worker] = seq;
}

void Controller::on_report(SourceReport report) {
  assert(io_.get_executor().running_in_this_thread());
  Snapshot& s = snaps_[report.worker];
  s.report_time = clock_.now();
  s.connected = report.connected;
  s.done = report.done;
  s.stats = std::move(report.stats);
  std::optional<std::string> bad;
  if (report.channels) {
    s.channels = std::move(*report.channels);
    s.read_time = report.read_time;
    s.adopted = true;
    bad = implausible(report.worker, s);
    s.plausible = !bad;
  }
  // A number no source can carry is the device's fault, whenever it comes.
  if (bad) latch(workers_[report.worker]->name(), Reason::device_fault, *bad);
  if (!adopted_) {
    if (std::all_of(snaps_.begin(), snaps_.end(), [](const Snapshot& x) { return x.adopted; })) finish_start();
    return;
  }
  const std::string& device = workers_[report.worker]->name();
  if (report.error) latch(device, reason_for(report.error->code), report.error->message);
  if (report.channels) {
    for (const auto& ch : s.channels) {
      if (!ch.fault.empty()) {
        latch(device, Reason::device_fault, fmt::format("{}: device fault: {}", device, ch.fault));
      }
    }
  }
  if (verifying_) verify();
  else if (settled_ && !ramp_) supervise_hold();
  if (stopped_ && !switch_off_after_ramp_ && settled_ && !stopped_->done()) {
    bool all_done = true;
    for (std::size_t i = 0; i < workers_.size(); ++i) {
      all_done = all_done && (worker_faulted(i) || snaps_[i].done >= inbox_.sent[i]);
    }
    if (all_done) stopped_->complete({});
  }
  update_state();
}

void Controller::adopt(bool at_start) {
  for (int a = 0; a < 3; ++a) {
    const auto& ref = settings_.channels[a];
    const auto& snap = snaps_[ref.worker];
    if (!snap.adopted || !snap.plausible) continue;
    const auto& ch = snap.channels[ref.channel];
    output_on_[a] = ch.output_on.value_or(true);
    commanded_A_[a] = output_on_[a] ? from_device(a, ch.setpoint_A) : 0.0;
  }
  target_nT_ = coil_.field_from(commanded_A_);
  target_is_field_ = false;
  ramp_.reset();
  begin_generation();
  spdlog::info("{} coil currents [{:.6g}, {:.6g}, {:.6g}] A", at_start ? "adopted" : "re-adopted",
               commanded_A_[0], commanded_A_[1], commanded_A_[2]);
  // What the devices hold is verified like any write: measured current must follow.
  ramp_done();
  // fault.clear adopts a current beyond its limit as it is: the operator has seen it.
  if (at_start) check_held_limits();
}

std::optional<std::string> Controller::implausible(std::size_t worker, const Snapshot& snap) const {
  const std::string& device = workers_[worker]->name();
  for (int a = 0; a < 3; ++a) {
    const auto& ref = settings_.channels[a];
    if (ref.worker != worker || ref.channel >= snap.channels.size()) continue;
    const auto& ch = snap.channels[ref.channel];
    const double limit = settings_.limits[a].current_A;
    // No source carries ten times the current its coil is limited to: such a number is the
    // register's or the reply's, not the coil's.
    const double most = limit > 0 ? 10 * limit : std::numeric_limits<double>::infinity();
    const auto check = [&](const char* what, double device_A) -> std::optional<std::string> {
      const double coil_A = std::isfinite(device_A) ? from_device(a, device_A) : device_A;
      if (std::isfinite(coil_A) && std::abs(coil_A) <= most) return std::nullopt;
      return fmt::format("{}: axis {}: {} {:.6g} A is not a current the source can carry ({})",
                         device, kAxisNames[a], what, device_A,
                         std::isfinite(coil_A) ? fmt::format("beyond 10 × the {:.6g} A limit", limit)
                                               : std::string("not finite"));
    };
    if (auto why = check("set-point read back", ch.setpoint_A)) return why;
    if (ch.measured_A) {
      if (auto why = check("measured current", *ch.measured_A)) return why;
    }
  }
  return std::nullopt;
}

void Controller::check_held_limits() {
  for (int a = 0; a < 3; ++a) {
    const double limit = settings_.limits[a].current_A;
    const auto& ref = settings_.channels[a];
    if (limit <= 0 || !snaps_[ref.worker].plausible || std::abs(commanded_A_[a]) <= limit) continue;
    const std::string& device = workers_[ref.worker]->name();
    latch(device, Reason::limit,
          fmt::format("{}: axis {} holds {:.6g} A, beyond its current limit {:.6g} A; fault.clear "
                      "adopts it, and from there only writes toward zero are taken",
                      device, kAxisNames[a], commanded_A_[a], limit),
          a);
  }
}

void Controller::supervise_hold() {
  const auto now = clock_.now();
  for (int a = 0; a < 3; ++a) {
    const auto& ref = settings_.channels[a];
    const Snapshot& snap = snaps_[ref.worker];
    // A device still busy with a command (a closed-loop correction) reads back before it next.
    if (axis_faulted(a) || !snap.adopted || !snap.plausible ||
        snap.done < inbox_.sent[ref.worker]) {
      continue;
    }
    const auto what = readback_mismatch(a);
    if (!what) {
      off_since_[a].reset();
      continue;
    }
    const std::string& device = workers_[ref.worker]->name();
    if (!off_since_[a]) {
      off_since_[a] = now;
      spdlog::warn("{}: axis {} reads back off what was written while holding: {}", device,
                   kAxisNames[a], *what);
    }
    if (now - *off_since_[a] < drivers::seconds(settings_.hold_tolerance_time_s)) continue;
    off_since_[a].reset();
    latch(device, Reason::readback_mismatch,
          fmt::format("{}: read-back mismatch while holding: axis {}: {} for {:.3g} s", device,
                      kAxisNames[a], *what, settings_.hold_tolerance_time_s),
          a);
  }
}

void Controller::latch(std::string device, Reason reason, std::string message, std::optional<int> axis) {
  for (const auto& f : faults_) {
    if (f.device == device && f.reason == reason) return;  // already latched; one entry per cause
  }
  Fault f{next_fault_id_++, std::move(device), reason, std::move(message), clock_.utc()};
  spdlog::error("fault latched: {}", f.message);
  faults_.push_back(f);
  if (!settled_ && !failure_) {
    Error e = make_error(reason, f.message);
    e.device = f.device;
    e.axis = axis;
    fail(e);
  }
  if (fault_listener_) fault_listener_(f);
  // A stop ramp goes on without the faulted device, whatever the fault policy says.
  if (adopted_ && ((settings_.on_fault == Policy::ramp_to_zero && !stopping_) || switch_off_after_ramp_)) {
    ramp_to(Vec3::Zero());
  } else {
    // Hold: every healthy channel stays where it is now.
    ramp_.reset();
    tick_timer_.cancel();
  }
}

bool Controller::worker_faulted(std::size_t worker) const {
  const std::string& name = workers_[worker]->name();
  return std::any_of(faults_.begin(), faults_.end(), [&](const Fault& f) {
    return f.device == name && f.reason != Reason::limit;
  });
}

bool Controller::device_fault_latched() const {
  return std::any_of(faults_.begin(), faults_.end(),
                     [](const Fault& f) { return f.reason != Reason::limit; });
}

bool Controller::axis_faulted(int axis) const { return worker_faulted(settings_.channels[axis].worker); }

void Controller::update_state() {
  State next;
  if (stopping_) next = State::stopping;
  else if (!faults_.empty()) next = State::fault;
  else if (program_) next = *program_ == Origin::sweep ? State::sweeping : State::playing;
  else if (ramp_ || !settled_) next = State::ramping;
  else if ((commanded_A_.cwiseAbs().array() > settings_.readback_tolerance_A.array()).any()) next = State::holding;
  else next = State::idle;
  if (next == state_) return;
  // Every write passes ramping → holding: at a profile's 1 kHz that would be two journal lines
  // a millisecond. Those go to debug; leaving or entering anything else stays in the journal.
  auto routine = [](State s) { return s == State::ramping || s == State::holding || s == State::idle; };
  spdlog::log(routine(state_) && routine(next) ? spdlog::level::debug : spdlog::level::info, "state: {}",
              to_string(next));
  state_ = next;
  if (state_listener_) state_listener_(next);
}

Outcome<> Controller::check_limits(const Vec3& from_A, const Vec3& currents_A,
                                   const Vec3& field_nT) const {
  if (!field_nT.allFinite() || !currents_A.allFinite()) {
    return make_error(Reason::invalid_argument, "the request gives non-finite currents or field");
  }
  std::array<bool, 3> down{};
  for (int a = 0; a < 3; ++a) down[a] = toward_zero(from_A[a], currents_A[a]);
  const bool all_down = down[0] && down[1] && down[2];
  for (int a = 0; a < 3 && !all_down; ++a) {
    double limit = settings_.field_limit_nT[a];
    if (limit > 0 && std::abs(field_nT[a]) > limit) {
      return limit_error(fmt::format("|B_{}| = {:.6g} nT exceeds the field limit {:.6g} nT",
                                     kAxisNames[a], std::abs(field_nT[a]), limit),
                         "field_nT", a, std::abs(field_nT[a]), limit);
    }
  }
  for (int a = 0; a < 3; ++a) {
    if (down[a]) continue;
    const AxisLimits& l = settings_.limits[a];
    double i = std::abs(currents_A[a]);
    if (l.current_A > 0 && i > l.current_A) {
      return limit_error(fmt::format("|I_{}| = {:.6g} A exceeds the current limit {:.6g} A",
                                     kAxisNames[a], i, l.current_A),
                         "current_A", a, i, l.current_A);
    }
    if (l.compliance_V > 0 && l.resistance_ohm * i > l.compliance_V) {
      return limit_error(fmt::format("R·I_{} = {:.6g} V exceeds the compliance {:.6g} V",
                                     kAxisNames[a], l.resistance_ohm * i, l.compliance_V),
                         "compliance_V", a, l.resistance_ohm * i, l.compliance_V);
    }
  }
  return {};
}

Outcome<double> Controller::max_rate(int a, double from_A, double to_A) const {
  const AxisLimits& l = settings_.limits[a];
  double rate = l.slew_A_per_s > 0 ? l.slew_A_per_s : std::numeric_limits<double>::infinity();
  if (l.inductance_H > 0 && l.compliance_V > 0 && toward_zero(from_A, to_A)) {
    // Toward zero the inductance's voltage opposes R·I: |R·I − L·|dI/dt|| ≤ V, tightest where
    // |I| is smallest, at the end of the ramp.
    return std::min(rate, (l.compliance_V + l.resistance_ohm * std::abs(to_A)) / l.inductance_H);
  }
  const double i_max = std::max(std::abs(from_A), std::abs(to_A));
  if (l.inductance_H > 0 && l.compliance_V > 0) {
    const double headroom = l.compliance_V - l.resistance_ohm * i_max;
    if (headroom <= 0) {
      return limit_error(fmt::format("axis {}: no compliance headroom left for a ramp at {:.6g} A",
                                     kAxisNames[a], i_max),
                         "compliance_V", a, l.resistance_ohm * i_max, l.compliance_V);
    }
    rate = std::min(rate, headroom / l.inductance_H);
  }
  return rate;
}

Outcome<double> Controller::plan_duration(const Vec3& from_A, const Vec3& to_A) const {
  double duration = 0.0;
  for (int a = 0; a < 3; ++a) {
    const double step = std::abs(to_A[a] - from_A[a]);
    if (step == 0.0) continue;
    // L·dI/dt + R·I ≤ V along the whole path; |I| is largest at one end of a straight ramp.
    auto rate = max_rate(a, from_A[a], to_A[a]);
    if (!rate) return rate.error();
    if (std::isfinite(rate.value())) duration = std::max(duration, step / rate.value());
  }
  return duration;
}

Outcome<> Controller::check_step(const Vec3& from_A, const Vec3& to_A, double dt_s) const {
  // For each axis the rate the step needs against the fastest the slew and compliance limits
  // allow at the larger |I| of its two ends.
  for (int a = 0; a < 3; ++a) {
    const double step = std::abs(to_A[a] - from_A[a]);
    if (step == 0.0) continue;
    const double i_max = std::max(std::abs(from_A[a]), std::abs(to_A[a]));
    auto rate = max_rate(a, from_A[a], to_A[a]);
    if (!rate) return rate.error();
    const double needed = step / dt_s;
    if (needed <= rate.value() * (1 + 1e-12)) continue;
    const AxisLimits& l = settings_.limits[a];
    if (l.slew_A_per_s > 0 && needed > l.slew_A_per_s) {
      return limit_error(fmt::format("axis {} needs {:.6g} A/s over {:.6g} s, more than the slew limit {:.6g} A/s",
                                     kAxisNames[a], needed, dt_s, l.slew_A_per_s),
                         "slew_A_per_s", a, needed, l.slew_A_per_s);
    }
    const double volts = l.inductance_H * needed + l.resistance_ohm * i_max;
    return limit_error(fmt::format("axis {} needs L·dI/dt + R·I = {:.6g} V over {:.6g} s, more than the compliance {:.6g} V",
                                   kAxisNames[a], volts, dt_s, l.compliance_V),
                       "compliance_V", a, volts, l.compliance_V);
  }
  return {};
}

Outcome<> Controller::check_writable(Origin origin) const {
  if (!adopted_) return make_error(Reason::device_unavailable, "the current sources have not been read yet");
  if (stopping_) return make_error(Reason::invalid_state, "coild is stopping");
  if (!faults_.empty()) {
    Error e = make_error(Reason::device_fault, fmt::format("a device fault is latched ({}); use fault.clear",
                                                           faults_.front().message));
    e.faults = faults_.size();
    return e;
  }
  if (program_ && origin != *program_) {
    return make_error(Reason::busy, *program_ == Origin::sweep ? "a sweep is running; pause or cancel it first"
                                                               : "a profile is playing; pause or stop it first");
  }
  return {};
}

void Controller::send(const Vec3& currents_A, bool every_axis) {
  for (int a = 0; a < 3; ++a) {
    if (axis_faulted(a)) continue;  // a faulted device gets no further set-points
    const auto& ref = settings_.channels[a];
    // Commanded is what the channel carries, so that its read-back can be held to it exactly.
    const double device_A = workers_[ref.worker]->quantise(ref.channel, to_device(a, currents_A[a]));
    const double coil_A = from_device(a, device_A);
    if (!every_axis && coil_A == commanded_A_[a]) continue;
    note_sent(ref.worker, workers_[ref.worker]->command_current(ref.channel, device_A));
    commanded_A_[a] = coil_A;
  }
}

double Controller::quantised(int axis, double coil_A) const {
  const auto& ref = settings_.channels[axis];
  return from_device(axis, workers_[ref.worker]->quantise(ref.channel, to_device(axis, coil_A)));
}

Vec3 Controller::quantised(const Vec3& coil_A) const {
  return {quantised(0, coil_A[0]), quantised(1, coil_A[1]), quantised(2, coil_A[2])};
}

void Controller::begin_generation() {
  ++generation_;
  settled_ = false;
  failure_.reset();
  verifying_ = false;
  overdue_ = false;
  off_since_ = {};
  readback_timer_.cancel();
  tick_timer_.cancel();
  for (auto& w : waiters_) {
    if (w.timer) w.timer->cancel();
    w.done.complete(make_error(Reason::superseded, "superseded by a newer set-point before settling"));
  }
  waiters_.clear();
}

void Controller::ramp_to(const Vec3& currents_A) {
  Vec3 from = commanded_A_;
  Vec3 to = currents_A;
  for (int a = 0; a < 3; ++a) {
    if (axis_faulted(a)) to[a] = from[a];
  }
  double duration = 0.0;
  if (auto planned = plan_duration(from, to)) {
    duration = planned.value();
  } else {
    // A safety ramp may not be refused: fall back to the slew limit alone.
    for (int a = 0; a < 3; ++a) {
      double s = settings_.limits[a].slew_A_per_s;
      if (s > 0) duration = std::max(duration, std::abs(to[a] - from[a]) / s);
    }
  }
  begin_generation();
  target_nT_ = coil_.field_from(to);
  target_is_field_ = false;
  ramp_ = Ramp{from, to, clock_.now(), duration};
  step();
}

SetResult Controller::start_ramp(const Vec3& currents_A, std::optional<Vec3> target_nT) {
  // Planned (and so validated) by the caller before anything is sent. An axis whose output is
  // off is commanded 0 A already, so switching it on at zero below does not change the plan.
  const Vec3 from = commanded_A_;
  const double duration = plan_duration(from, currents_A).value();
  begin_generation();
  for (int a = 0; a < 3; ++a) {
    if (output_on_[a]) continue;
    const auto& ref = settings_.channels[a];
    workers_[ref.worker]->command_current(ref.channel, to_device(a, 0.0));
    note_sent(ref.worker, workers_[ref.worker]->command_output(ref.channel, true));
    output_on_[a] = true;
  }
  target_is_field_ = target_nT.has_value();
  target_nT_ = target_nT ? *target_nT : coil_.field_from(currents_A);
  ramp_ = Ramp{from, currents_A, clock_.now(), duration};
  SetResult result{*target_nT_, currents_A, coil_.field_from(currents_A), generation_, duration};
  step();  // a step within every limit goes out now, to every device at once
  update_state();
  return result;
}

void Controller::step() {
  const double elapsed = std::chrono::duration<double>(clock_.now() - ramp_->start).count();
  // A move that fits in one tick is one step: the limits allow it as a jump like any ramp step.
  const double s = ramp_->duration_s > settings_.tick_s ? std::min(1.0, elapsed / ramp_->duration_s) : 1.0;
  // The last step of a write programs every device, changed or not: a write re-asserts the
  // whole set-point (ramp steps in between send only what moves).
  send(ramp_->from_A + s * (ramp_->to_A - ramp_->from_A), s >= 1.0);
  if (s >= 1.0) {
    ramp_done();
  } else {
    arm_tick();
  }
}

void Controller::arm_tick() {
  tick_timer_.expires_after(drivers::seconds(settings_.tick_s));
  tick_timer_.async_wait([this, generation = generation_](boost::system::error_code ec) {
    // A timer cancelled after it fell due still completes without error: check the generation.
    if (ec || generation != generation_ || !ramp_) return;
    // Reports waiting for a busy device are taken every tick too: while a ramp keeps every
    // device busy from one tick to the next, none of them leaves the others idle.
    take_reports();
    if (generation != generation_ || !ramp_) return;
    step();
    update_state();
  });
}

void Controller::set_poll(bool fast) {
  if (fast) {
    slow_poll_timer_.cancel();
    if (!fast_poll_) {
      fast_poll_ = true;
      for (auto* w : workers_) w->set_poll(drivers::seconds(settings_.tick_s));
    }
    return;
  }
  // While holding, the read-back only watches for faults; slow down once the field has been
  // held a while, so a stream of writes does not toggle the pace at every one.
  slow_poll_timer_.expires_after(drivers::seconds(kSlowDown_s));
  slow_poll_timer_.async_wait([this](boost::system::error_code ec) {
    if (ec || !fast_poll_ || !settled_) return;
    fast_poll_ = false;
    const auto period = std::max(drivers::seconds(settings_.tick_s), drivers::seconds(kHoldPoll_s));
    for (auto* w : workers_) w->set_poll(period);
  });
}

void Controller::ramp_done() {
  ramp_.reset();
  tick_timer_.cancel();
  ramp_end_ = clock_.now();
  verifying_ = true;
  within_tolerance_since_.reset();
  set_poll(true);
  // A device with nothing left to do reads back at once, so settling waits for no poll.
  for (std::size_t i = 0; i < workers_.size(); ++i) {
    if (snaps_[i].done >= inbox_.sent[i]) note_sent(i, workers_[i]->refresh());
  }
  readback_timer_.expires_at(ramp_end_ + drivers::seconds(settings_.readback_timeout_s));
  readback_timer_.async_wait([this, generation = generation_](boost::system::error_code ec) {
    if (ec || generation != generation_ || !verifying_) return;
    // Reports waiting for a busy device are taken first: they may settle the write, and the
    // device to blame is the one still busy, not those that have answered.
    take_reports();
    if (generation != generation_ || !verifying_) return;
    // A device still busy with the write has not had its say: its driver bounds every
    // exchange, so its report comes, and a device that stopped answering is its own fault
    // (timeout, unavailable), not a read-back mismatch. Its report decides (verify()).
    for (std::size_t i = 0; i < workers_.size(); ++i) {
      if (!worker_faulted(i) && snaps_[i].done < inbox_.sent[i]) {
        overdue_ = true;
        return;
      }
    }
    latch_readback_timeout();
  });
  verify();
}

void Controller::latch_readback_timeout() {
  // Name the first device that has not read back, or else the first axis still off.
  for (std::size_t i = 0; i < workers_.size(); ++i) {
    if (!worker_faulted(i) && !snaps_[i].connected) {
      latch(workers_[i]->name(), Reason::readback_mismatch,
            fmt::format("{}: read-back mismatch: read-back not received in time", workers_[i]->name()));
      update_state();
      return;
    }
  }
  for (int a = 0; a < 3; ++a) {
    if (axis_faulted(a)) continue;
    const auto what = readback_mismatch(a);
    if (!what) continue;
    const std::string& device = workers_[settings_.channels[a].worker]->name();
    latch(device, Reason::readback_mismatch,
          fmt::format("{}: read-back mismatch: axis {}: {}", device, kAxisNames[a], *what), a);
    update_state();
    return;
  }
}

std::optional<std::string> Controller::readback_mismatch(int axis) const {
  const auto& ref = settings_.channels[axis];
  const auto& ch = snaps_[ref.worker].channels[ref.channel];
  const double tol = settings_.readback_tolerance_A[axis];
  const double step = workers_[ref.worker]->resolution_A(ref.channel);
  const bool output_off = ch.output_on && !*ch.output_on;
  const double want_device = to_device(axis, commanded_A_[axis]);
  const double want_coil = output_off ? 0.0 : commanded_A_[axis];
  // A channel with a known step holds exactly the quantised command (a thousandth of a step
  // covers the float arithmetic); one without is held to the read-back tolerance, since how
  // the device rounds what it reports is not known.
  const double setpoint_tol = step > 0 ? 1e-3 * step : tol;
  if (!output_off && std::abs(ch.setpoint_A - want_device) > setpoint_tol) {
    return fmt::format("set-point read back {:.9g} A, commanded {:.9g} A", ch.setpoint_A,
                       want_device);
  }
  // The measured current is the quantised one plus the device's own error: within the
  // tolerance, or half a step where that is coarser.
  if (ch.measured_A && std::abs(*ch.measured_A - want_coil) > std::max(tol, 0.5 * step)) {
    return fmt::format("measured {:.6g} A, commanded {:.6g} A", *ch.measured_A, want_coil);
  }
  return std::nullopt;
}

void Controller::verify() {
  if (!verifying_ || settled_ || failure_) return;
  for (std::size_t i = 0; i < workers_.size(); ++i) {
    // A faulted device has its fault; the others must have caught up.
    if (!worker_faulted(i) && (snaps_[i].done < inbox_.sent[i] || !snaps_[i].connected)) return;
  }
  for (int a = 0; a < 3; ++a) {
    if (!axis_faulted(a) && readback_mismatch(a)) {
      within_tolerance_since_.reset();
      // Past the read-back timeout, the late device's read-back was the last word.
      if (overdue_) latch_readback_timeout();
      return;
    }
  }
  // Stable for settle_time_s: read-backs come every tick while a write settles, so the first
  // one after the window settles it.
  const auto now = clock_.now();
  if (!within_tolerance_since_) within_tolerance_since_ = now;
  if (now - *within_tolerance_since_ < drivers::seconds(settings_.settle_time_s)) return;
  settle();
}

void Controller::settle() {
  settled_ = true;
  verifying_ = false;
  overdue_ = false;
  readback_timer_.cancel();
  set_poll(false);
  for (auto& w : waiters_) {
    if (w.timer) w.timer->cancel();
    w.done.complete({});
  }
  waiters_.clear();
  if (switch_off_after_ramp_) {
    // Only now, with |I| verified near zero, may the outputs go off (inductive load).
    for (int a = 0; a < 3; ++a) {
      if (axis_faulted(a)) continue;
      const auto& ref = settings_.channels[a];
      note_sent(ref.worker, workers_[ref.worker]->command_output(ref.channel, false));
      output_on_[a] = false;
    }
    switch_off_after_ramp_ = false;
  } else if (stopped_ && !stopped_->done()) {
    stopped_->complete({});
  }
}

void Controller::fail(const Error& error) {
  failure_ = error;
  verifying_ = false;
  overdue_ = false;
  readback_timer_.cancel();
  for (auto& w : waiters_) {
    if (w.timer) w.timer->cancel();
    w.done.complete(error);
  }
  waiters_.clear();
  if (stopped_ && !stopped_->done() && !switch_off_after_ramp_) stopped_->complete(error);
}

Pending<void> Controller::settled_waiter(std::uint64_t generation, drivers::Clock::duration timeout) {
  Pending<void> done(io_.get_executor());
  if (generation != generation_) {
    done.complete(make_error(Reason::superseded, "superseded by a newer set-point before settling"));
    return done;
  }
  if (failure_) {
    done.complete(*failure_);
    return done;
  }
  if (settled_) {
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
  if (auto l = check_limits(commanded_A_, currents, field); !l) return l.error();
  if (auto d = plan_duration(commanded_A_, currents); !d) return d.error();
  correction_nT_ = correction;
  return start_ramp(currents, target_nT);
}

Outcome<SetResult> Controller::set_currents(const Vec3& currents_A, Origin origin) {
  if (auto w = check_writable(origin); !w) return w.error();
  if (!currents_A.allFinite()) return make_error(Reason::invalid_argument, "non-finite currents");
  const Vec3 currents = quantised(currents_A);
  if (auto l = check_limits(commanded_A_, currents, coil_.field_from(currents)); !l) return l.error();
  if (auto d = plan_duration(commanded_A_, currents); !d) return d.error();
  correction_nT_ = Vec3::Zero();
  return start_ramp(currents, std::nullopt);
}

Outcome<AppliedCorrection> Controller::apply_correction(const Vec3& correction_nT) {
  if (!faults_.empty()) return make_error(Reason::device_fault, "a device fault is latched");
  if (!target_is_field_ || !target_nT_ || ramp_ || stopping_) {
    return make_error(Reason::invalid_state, "no field target is being held");
  }
  if (!correction_nT.allFinite()) return make_error(Reason::invalid_argument, "non-finite correction");
  const Vec3 from = commanded_A_;
  const Vec3 wanted = coil_.currents_for(*target_nT_ + correction_nT);
  auto allowed = [&](const Vec3& to) -> Outcome<> {
    if (auto l = check_limits(from, to, coil_.field_from(to)); !l) return l;
    return check_step(from, to, settings_.tick_s);
  };
  Vec3 currents = wanted;
  AppliedCorrection applied{correction_nT, {}};
  if (auto whole = allowed(wanted); !whole) {
    // Clamp. Along the straight step the allowed part is an interval from the present currents:
    // the current, field and R·I limits are convex in the currents, and the time slew and
    // compliance need grows with the step. Bisect for its end, to 2^-40 of the step.
    applied.limit = whole.error().limit;
    double lo = 0.0;
    double hi = 1.0;
    for (int i = 0; i < 40; ++i) {
      const double mid = 0.5 * (lo + hi);
      (allowed(from + mid * (wanted - from)) ? lo : hi) = mid;
    }
    currents = from + lo * (wanted - from);
  }
  // What goes out is what the channels carry; the loop integrates the correction they make.
  currents = quantised(currents);
  if (currents != wanted) applied.correction_nT = coil_.field_from(currents) - *target_nT_;
  send(currents, false);
  correction_nT_ = applied.correction_nT;
  return applied;
}

Outcome<> Controller::validate_field(const Vec3& target_nT) const {
  Vec3 currents = coil_.currents_for(target_nT);
  if (auto l = check_limits(Vec3::Zero(), currents, target_nT); !l) return l;
  if (auto d = plan_duration(Vec3::Zero(), currents); !d) return d.error();
  return {};
}

Outcome<> Controller::validate_profile(std::span<const model::ProfilePoint> points, double speed, bool loop) const {
  auto at = [](Error e, std::size_t index) {
    e.message = fmt::format("point {}: {}", index, e.message);
    e.index = index;
    return e;
  };
  const Vec3 correction = write_correction();
  Vec3 previous_A = Vec3::Zero();
  for (std::size_t k = 0; k < points.size(); ++k) {
    const Vec3 field = points[k].B_nT + correction;
    const Vec3 currents = coil_.currents_for(field);
    if (auto l = check_limits(Vec3::Zero(), currents, field); !l) return at(l.error(), k);
    if (k > 0) {
      if (auto s = check_step(previous_A, currents, (points[k].t_s - points[k - 1].t_s) / speed); !s) {
        return at(s.error(), k);
      }
    }
    previous_A = currents;
  }
  if (loop && points.size() >= 2) {
    const std::size_t n = points.size();
    const Vec3 from = coil_.currents_for(points[n > 2 ? n - 2 : 0].B_nT + correction);
    const Vec3 to = coil_.currents_for(points[0].B_nT + correction);
    if (auto s = check_step(from, to, (points[n - 1].t_s - points[n - 2].t_s) / speed); !s) {
      Error e = at(s.error(), 0);
      e.message += " (the wrap from the end of one pass to the start of the next)";
      return e;
    }
  }
  return {};
}

Outcome<> Controller::set_background(const Vec3& background_nT) {
  model::CoilSystem next = coil_.with_background(background_nT);
  if (target_is_field_ && target_nT_) {
    if (auto w = check_writable(Origin::client); !w) return w;
    const Vec3 correction = write_correction();
    const Vec3 field = *target_nT_ + correction;
    const Vec3 currents = quantised(next.currents_for(field));
    if (auto l = check_limits(commanded_A_, currents, field); !l) return l;
    if (auto d = plan_duration(commanded_A_, currents); !d) return d.error();
    coil_ = next;
    correction_nT_ = correction;
    start_ramp(currents, *target_nT_);
  } else {
    coil_ = next;
    target_nT_ = coil_.field_from(commanded_A_);
  }
  return {};
}

Outcome<> Controller::replace_coil(const model::CoilSystem& coil) {
  if (auto w = check_writable(Origin::client); !w) return w;
  if (ramp_) return make_error(Reason::invalid_state, "the output is ramping; wait until it has settled");
  if (keep_correction_) return make_error(Reason::invalid_state, "the closed loop is running; open it first");
  coil_ = coil;
  correction_nT_ = Vec3::Zero();
  target_is_field_ = true;
  target_nT_ = coil_.field_from(commanded_A_);
  return {};
}

std::optional<double> Controller::readback_current(int axis) const {
  const auto& ref = settings_.channels[axis];
  const auto& snap = snaps_[ref.worker];
  if (!snap.adopted || !snap.connected || !snap.plausible) return std::nullopt;
  const auto& ch = snap.channels[ref.channel];
  if (ch.output_on && !*ch.output_on) return 0.0;
  if (ch.measured_A) return *ch.measured_A;
  return from_device(axis, ch.setpoint_A);
}

std::optional<Vec3> Controller::readback_A() const {
  Vec3 readback;
  for (int a = 0; a < 3; ++a) {
    auto r = readback_current(a);
    if (!r) return std::nullopt;
    readback[a] = *r;
  }
  return readback;
}

Status Controller::status() const {
  Status s;
  s.state = state_;
  s.target_nT = target_nT_;
  // One read-back off while holding already unsettles the field, before it latches; a latched
  // fault leaves it unknown.
  s.settled = settled_ && faults_.empty() &&
              std::none_of(off_since_.begin(), off_since_.end(),
                           [](const auto& since) { return since.has_value(); });
  s.generation = generation_;
  s.background_nT = coil_.background_nT();
  s.faults = faults_;
  Vec3 readback;
  bool valid = adopted_;
  for (int a = 0; a < 3; ++a) {
    AxisStatus& ax = s.axes[a];
    ax.commanded_A = commanded_A_[a];
    ax.faulted = axis_faulted(a);
    const auto& ref = settings_.channels[a];
    if (snaps_[ref.worker].adopted && snaps_[ref.worker].plausible) {
      const auto& ch = snaps_[ref.worker].channels[ref.channel];
      ax.setpoint_readback_A = from_device(a, ch.setpoint_A);
      ax.measured_A = ch.measured_A;
      ax.output_on = ch.output_on;
    }
    ax.readback_A = readback_current(a);
    // The vector depends on all three coils: one unknown current makes the field unknown.
    if (!ax.readback_A || ax.faulted) valid = false;
    else readback[a] = *ax.readback_A;
  }
  if (valid) {
    s.readback_A = readback;
    s.field_nT = coil_.field_from(readback);
  }
  for (std::size_t i = 0; i < workers_.size(); ++i) {
    s.devices.push_back(DeviceStatus{workers_[i]->name(), snaps_[i].connected, snaps_[i].stats});
  }
  return s;
}

Outcome<std::size_t> Controller::clear_faults() {
  if (stopping_) return make_error(Reason::invalid_state, "coild is stopping");
  for (std::size_t i = 0; i < workers_.size(); ++i) {
    const auto& s = snaps_[i];
    if (!s.adopted || !s.connected) {
      Error e = make_error(Reason::device_unavailable,
                           fmt::format("{} is not answering; the fault stays latched", workers_[i]->name()));
      e.device = workers_[i]->name();
      return e;
    }
    for (const auto& ch : s.channels) {
      if (!ch.fault.empty()) {
        Error e = make_error(Reason::device_fault,
                             fmt::format("{} still reports a fault ({}); the fault stays latched",
                                         workers_[i]->name(), ch.fault));
        e.device = workers_[i]->name();
        return e;
      }
    }
  }
  std::size_t n = faults_.size();
  faults_.clear();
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
  stopping_ = true;
  stopped_.emplace(io_.get_executor());
  Pending<void> stopped = *stopped_;
  if (policy == Policy::ramp_to_zero && adopted_) {
    switch_off_after_ramp_ = true;
    ramp_to(Vec3::Zero());
  } else {
    ramp_.reset();  // hold: nothing more is written
    tick_timer_.cancel();
    stopped_->complete({});
  }
  update_state();
  return stopped;
}

void Controller::apply(Policy policy, std::string_view why) {
  if (policy != Policy::ramp_to_zero) return;
  // A current beyond its limit (a limit fault) is one more reason to go down, not to stay.
  if (stopping_ || !adopted_ || device_fault_latched() || program_) return;
  spdlog::info("{}: ramping to zero", why);
  ramp_to(Vec3::Zero());
  update_state();
}

drivers::Clock::duration Controller::report_age() const {
  drivers::Clock::duration age{0};
  const auto now = clock_.now();
  for (const auto& s : snaps_) age = std::max(age, now - s.report_time);
  return age;
}

}  // namespace coil::daemon
