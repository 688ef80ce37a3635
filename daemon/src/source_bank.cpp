// SourceBank (see source_bank.hpp).
#include "coil/daemon/source_bank.hpp"

#include <algorithm>
#include <cassert>
#include <cmath>

#include <boost/asio/post.hpp>
#include <fmt/format.h>

#include "coil/daemon/error.hpp"

namespace coil::daemon {

namespace asio = boost::asio;

namespace {
/// The read-back period while holding a settled field, s (never faster than control.tick_s).
constexpr double kHoldPoll_s = 0.25;
/// How long a field is held before the read-back slows to kHoldPoll_s, s.
constexpr double kSlowDown_s = 1.0;
}  // namespace

SourceBank::SourceBank(asio::io_context& io, drivers::Clock& clock,
                       std::vector<SourceWorker*> workers, const std::array<ChannelRef, 3>& channels,
                       const std::array<model::SourceCalibration, 3>& calibration,
                       const Vec3& most_A, double tick_s)
    : io_(io),
      clock_(clock),
      workers_(std::move(workers)),
      channels_(channels),
      calibration_(calibration),
      most_A_(most_A),
      tick_s_(tick_s),
      snaps_(workers_.size()),
      slow_pace_timer_(clock, io.get_executor()) {
  inbox_.sent.assign(workers_.size(), 0);
  inbox_.reported.assign(workers_.size(), 0);
}

SourceBank::~SourceBank() = default;

void SourceBank::start(ReportHandler handler) {
  handler_ = std::move(handler);
  for (auto* w : workers_) w->start([this](SourceReport r) { deliver(std::move(r)); });
}

void SourceBank::deliver(SourceReport report) {
  std::unique_lock lock(inbox_.mutex);
  const std::size_t worker = report.worker;
  inbox_.reported[worker] = report.done;
  bool others_busy = false;
  for (std::size_t j = 0; j < inbox_.sent.size(); ++j) {
    others_busy = others_busy || (j != worker && inbox_.reported[j] < inbox_.sent[j]);
  }
  // One wake for a batch sent to N devices: the report that leaves no other worker busy posts.
  // Of two workers that finish together each sees the other done (both update `reported` under
  // the lock), so the last of a batch always posts. An error goes at once.
  const bool wake = report.error.has_value() || !others_busy;
  inbox_.reports.push_back(std::move(report));
  if (!wake || inbox_.posted) return;
  inbox_.posted = true;
  lock.unlock();
  asio::post(io_, [this] { take_reports(); });
}

void SourceBank::take_reports() {
  {
    std::lock_guard lock(inbox_.mutex);
    taken_.swap(inbox_.reports);
    inbox_.posted = false;
  }
  for (auto& r : taken_) {
    update(r);
    handler_(r.worker, r);
  }
  taken_.clear();
}

void SourceBank::update(SourceReport& report) {
  assert(io_.get_executor().running_in_this_thread());
  Snapshot& s = snaps_[report.worker];
  s.report_time = clock_.now();
  s.connected = report.connected;
  s.done = report.done;
  s.stats = std::move(report.stats);
  if (report.channels) {
    s.channels = std::move(*report.channels);
    s.read = true;
    s.implausible = implausible(report.worker, s);
  }
}

std::string SourceBank::implausible(std::size_t worker, const Snapshot& snap) const {
  for (int a = 0; a < 3; ++a) {
    const auto& ref = channel_of(a);
    if (ref.worker != worker || ref.channel >= snap.channels.size()) continue;
    const auto& ch = snap.channels[ref.channel];
    // No source carries ten times the current its coil is limited to: such a number is the
    // register's or the reply's, not the coil's.
    const auto check = [&](const char* what, double device_A) -> std::string {
      const double coil_A = std::isfinite(device_A) ? from_device(a, device_A) : device_A;
      if (std::isfinite(coil_A) && std::abs(coil_A) <= most_A_[a]) return {};
      return fmt::format("{}: axis {}: {} {:.6g} A is not a current the source can carry ({})",
                         name(worker), kAxisNames[a], what, device_A,
                         std::isfinite(coil_A)
                             ? fmt::format("beyond 10 × the {:.6g} A limit", most_A_[a] / 10)
                             : std::string("not finite"));
    };
    if (auto why = check("set-point read back", ch.setpoint_A); !why.empty()) return why;
    if (ch.measured_A) {
      if (auto why = check("measured current", *ch.measured_A); !why.empty()) return why;
    }
  }
  return {};
}

bool SourceBank::all_read() const {
  return std::all_of(snaps_.begin(), snaps_.end(), [](const Snapshot& s) { return s.read; });
}

double SourceBank::to_device(int axis, double coil_A) const {
  return model::commanded_for_delivered(calibration_[static_cast<std::size_t>(axis)], coil_A);
}

double SourceBank::from_device(int axis, double device_A) const {
  return model::delivered_for_commanded(calibration_[static_cast<std::size_t>(axis)], device_A);
}

double SourceBank::quantised(int axis, double coil_A) const {
  const auto& ref = channel_of(axis);
  return from_device(axis, workers_[ref.worker]->quantise(ref.channel, to_device(axis, coil_A)));
}

double SourceBank::step_A(int axis) const {
  const auto& ref = channel_of(axis);
  return workers_[ref.worker]->resolution_A(ref.channel);
}

void SourceBank::command_current(int axis, double coil_A) {
  const auto& ref = channel_of(axis);
  note_sent(ref.worker, workers_[ref.worker]->command_current(ref.channel, to_device(axis, coil_A)));
}

void SourceBank::command_output(int axis, bool on) {
  const auto& ref = channel_of(axis);
  note_sent(ref.worker, workers_[ref.worker]->command_output(ref.channel, on));
}

void SourceBank::refresh_idle() {
  for (std::size_t i = 0; i < workers_.size(); ++i) {
    if (!busy(i)) note_sent(i, workers_[i]->refresh());
  }
}

void SourceBank::note_sent(std::size_t worker, std::uint64_t seq) {
  std::lock_guard lock(inbox_.mutex);
  inbox_.sent[worker] = seq;
}

void SourceBank::pace_settling() {
  slow_pace_timer_.cancel();
  if (fast_pace_) return;
  fast_pace_ = true;
  for (auto* w : workers_) w->set_poll(drivers::seconds(tick_s_));
}

void SourceBank::pace_holding() {
  // While holding, the read-back watches the field; slow down once it has been held a while,
  // so a stream of writes does not toggle the pace at every one.
  slow_pace_timer_.expires_after(drivers::seconds(kSlowDown_s));
  slow_pace_timer_.async_wait([this](boost::system::error_code ec) {
    if (ec || !fast_pace_) return;
    fast_pace_ = false;
    const auto period = std::max(drivers::seconds(tick_s_), drivers::seconds(kHoldPoll_s));
    for (auto* w : workers_) w->set_poll(period);
  });
}

const drivers::ChannelState* SourceBank::channel_state(int axis) const {
  const auto& ref = channel_of(axis);
  const Snapshot& snap = snaps_[ref.worker];
  if (!snap.read || !snap.implausible.empty() || ref.channel >= snap.channels.size()) return nullptr;
  return &snap.channels[ref.channel];
}

std::optional<double> SourceBank::readback_current(int axis) const {
  const drivers::ChannelState* ch = channel_state(axis);
  if (ch == nullptr || !snaps_[worker_of(axis)].connected) return std::nullopt;
  if (ch->output_on && !*ch->output_on) return 0.0;
  if (ch->measured_A) return *ch->measured_A;
  return from_device(axis, ch->setpoint_A);
}

std::optional<double> SourceBank::setpoint_readback(int axis) const {
  const drivers::ChannelState* ch = channel_state(axis);
  if (ch == nullptr) return std::nullopt;
  return from_device(axis, ch->setpoint_A);
}

std::optional<std::string> SourceBank::mismatch(int axis, double commanded_A, double tolerance_A) const {
  const drivers::ChannelState* ch = channel_state(axis);
  if (ch == nullptr) return "no read-back";
  const double step = step_A(axis);
  const bool output_off = ch->output_on && !*ch->output_on;
  const double want_device = to_device(axis, commanded_A);
  const double want_coil = output_off ? 0.0 : commanded_A;
  // A channel with a known step holds exactly the quantised command (a thousandth of a step
  // covers the float arithmetic); one without is held to the tolerance, since how the device
  // rounds what it reports is not known.
  const double setpoint_tol = step > 0 ? 1e-3 * step : tolerance_A;
  if (!output_off && std::abs(ch->setpoint_A - want_device) > setpoint_tol) {
    return fmt::format("set-point read back {:.9g} A, commanded {:.9g} A", ch->setpoint_A, want_device);
  }
  // The measured current is the quantised one plus the device's own error.
  if (ch->measured_A && std::abs(*ch->measured_A - want_coil) > std::max(tolerance_A, 0.5 * step)) {
    return fmt::format("measured {:.6g} A, commanded {:.6g} A", *ch->measured_A, want_coil);
  }
  return std::nullopt;
}

drivers::Clock::duration SourceBank::report_age() const {
  drivers::Clock::duration age{0};
  const auto now = clock_.now();
  for (const auto& s : snaps_) age = std::max(age, now - s.report_time);
  return age;
}

std::vector<DeviceStatus> SourceBank::devices() const {
  std::vector<DeviceStatus> out;
  out.reserve(workers_.size());
  for (std::size_t i = 0; i < workers_.size(); ++i) {
    out.push_back(DeviceStatus{name(i), snaps_[i].connected, snaps_[i].stats});
  }
  return out;
}

}  // namespace coil::daemon
