// SweepManager: thin-shell sweeps point by point: set, settle, check stability, average.
#include "coil/daemon/sweep.hpp"

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <boost/asio/as_tuple.hpp>
#include <boost/asio/bind_cancellation_slot.hpp>
#include <boost/asio/co_spawn.hpp>
#include <boost/asio/this_coro.hpp>
#include <boost/asio/use_awaitable.hpp>
#include <cmath>
#include <fstream>
#include <span>

#include "coil/daemon/json.hpp"
#include "coil/daemon/readings.hpp"
#include "coil/model/directions.hpp"
#include "coil/model/statistics.hpp"

namespace coil::daemon {

namespace {

constexpr int kMaxStabilityTries = 5;
/// How much longer than the planned ramp a point may take to settle.
constexpr double kSettleMargin_s = 60.0;

Error at_point(const SweepPoint& p, Error e) {
  e.message = p.zero ? fmt::format("sweep point {} (zero field): {}", p.index, e.message)
                     : fmt::format("sweep point {} (shell {:.6g} nT, direction [{:.4f}, {:.4f}, {:.4f}]): {}",
                                   p.index, p.shell_nT, p.direction[0], p.direction[1], p.direction[2],
                                   e.message);
  return e;
}

}  // namespace

std::string_view to_string(SweepState s) noexcept {
  switch (s) {
    case SweepState::running: return "running";
    case SweepState::paused: return "paused";
    case SweepState::done: return "done";
    case SweepState::cancelled: return "cancelled";
    case SweepState::failed: return "failed";
  }
  return "unknown";
}

struct SweepManager::Run {
  explicit Run(asio::any_io_executor ex) : resumed(ex) {}
  std::uint64_t id = 0;
  SweepRequest request;
  std::vector<SweepPoint> plan;  ///< targets in measuring order; filled in as measured
  std::size_t done = 0;
  SweepState state = SweepState::running;
  bool pause_requested = false;
  bool cancel_requested = false;
  Pending<void> resumed;  ///< completed by resume() or cancel() while paused
  asio::cancellation_signal cancel_signal;
  std::string error;
  std::string stopped_by;
  drivers::Clock::time_point started;
  std::chrono::system_clock::time_point started_utc;
  std::string file;
};

SweepManager::SweepManager(asio::io_context& io, drivers::Clock& clock, Controller& controller,
                           std::vector<std::unique_ptr<MagnetometerWorker>>& mags, FieldLoop* loop,
                           std::filesystem::path data_dir, ProgressListener listener)
    : io_(io),
      clock_(clock),
      controller_(controller),
      mags_(mags),
      loop_(loop),
      data_dir_(std::move(data_dir)),
      listener_(std::move(listener)) {}

SweepManager::~SweepManager() = default;

MagnetometerWorker* SweepManager::magnetometer(const std::string& name) const {
  for (auto& m : mags_) {
    if (m->name() == name) return m.get();
  }
  return nullptr;
}

void SweepManager::stop(const std::string& by) {
  for (auto& [id, run] : runs_) {
    if (run->state != SweepState::running && run->state != SweepState::paused) continue;
    run->cancel_requested = true;
    run->stopped_by = by;
    run->resumed.complete({});
    run->cancel_signal.emit(asio::cancellation_type::terminal);
  }
}

Outcome<std::uint64_t> SweepManager::start(SweepRequest request) {
  if (!magnetometer(request.magnetometer)) {
    Error e = make_error(Reason::invalid_argument, "unknown magnetometer");
    e.path = "/params/magnetometer";
    return e;
  }
  // The plan: each shell ordered for small current steps, shells one after another, with
  // zero-field points interleaved to track the background.
  std::vector<SweepPoint> plan;
  auto add_zero = [&] {
    SweepPoint z;
    z.zero = true;
    plan.push_back(z);
  };
  std::size_t since_zero = 0;
  if (request.zero_every) add_zero();
  for (double shell : request.shells_nT) {
    std::vector<Vec3> points;
    for (const auto& d : request.directions) points.push_back(shell * d);
    // Two passes per shell: a background drift linear in time then does not follow the
    // direction, so the coil fits separate it from the coil (MATH.md §7.6, §7.10).
    for (std::size_t k : model::interleaved_order(points, 2)) {
      const Vec3& b = points[k];
      SweepPoint p;
      p.shell_nT = shell;
      p.direction = b / b.norm();
      p.target_nT = b;
      plan.push_back(p);
      if (request.zero_every && ++since_zero == *request.zero_every) {
        add_zero();
        since_zero = 0;
      }
    }
  }
  if (request.zero_every && !plan.back().zero) add_zero();
  for (std::size_t i = 0; i < plan.size(); ++i) {
    plan[i].index = i;
    if (auto v = controller_.validate_field(plan[i].target_nT); !v) return at_point(plan[i], v.error());
  }
  for (auto& [id, run] : runs_) {
    if (run->state == SweepState::running || run->state == SweepState::paused) {
      return make_error(Reason::busy, fmt::format("sweep {} is still {}", id, to_string(run->state)));
    }
  }
  if (auto s = controller_.set_program(Origin::sweep, true); !s) return s.error();  // a latched fault, stopping
  auto run = std::make_unique<Run>(io_.get_executor());
  run->id = next_id_++;
  run->request = std::move(request);
  run->plan = std::move(plan);
  run->started = clock_.now();
  run->started_utc = clock_.utc();
  run->file = (data_dir_ / fmt::format("sweep-{}.json", run->id)).string();
  Run& r = *run;
  runs_[r.id] = std::move(run);
  asio::co_spawn(io_, execute(r),
                 asio::bind_cancellation_slot(r.cancel_signal.slot(), [id = r.id](std::exception_ptr e) {
                   if (!e) return;
                   try {
                     std::rethrow_exception(e);
                   } catch (const std::exception& x) {
                     spdlog::error("sweep {} ended by an exception: {}", id, x.what());
                   }
                 }));
  spdlog::info("sweep {} started: {} points", r.id, r.plan.size());
  return r.id;
}

Outcome<SweepManager::Run*> SweepManager::find(std::optional<std::uint64_t> id) const {
  if (runs_.empty()) return make_error(Reason::invalid_state, "no sweep has been started");
  if (!id) return runs_.rbegin()->second.get();
  auto it = runs_.find(*id);
  if (it == runs_.end()) {
    Error e = make_error(Reason::invalid_argument, fmt::format("no sweep {}", *id));
    e.path = "/params/sweep_id";
    return e;
  }
  return it->second.get();
}

SweepProgress SweepManager::progress_of(const Run& r) const {
  SweepProgress p{r.id, r.state, r.done, r.plan.size(), 0.0, r.error, r.stopped_by};
  for (std::size_t i = 0; i < r.done; ++i) p.unstable += r.plan[i].unstable ? 1 : 0;
  if (r.done > 0 && r.state == SweepState::running) {
    double elapsed = std::chrono::duration<double>(clock_.now() - r.started).count();
    p.eta_s = elapsed / static_cast<double>(r.done) * static_cast<double>(r.plan.size() - r.done);
  }
  return p;
}

Outcome<SweepProgress> SweepManager::progress(std::optional<std::uint64_t> id) const {
  auto r = find(id);
  if (!r) return r.error();
  return progress_of(*r.value());
}

Outcome<> SweepManager::pause(std::optional<std::uint64_t> id) {
  auto found = find(id);
  if (!found) return found.error();
  Run& r = *found.value();
  if (r.state != SweepState::running || r.pause_requested) {
    return make_error(Reason::invalid_state, fmt::format("sweep {} is {}", r.id,
                                                         r.pause_requested ? "pausing" : to_string(r.state)));
  }
  r.pause_requested = true;
  return {};
}

Outcome<> SweepManager::resume(std::optional<std::uint64_t> id) {
  auto found = find(id);
  if (!found) return found.error();
  Run& r = *found.value();
  if (r.state != SweepState::paused && !r.pause_requested) {
    return make_error(Reason::invalid_state, fmt::format("sweep {} is {}", r.id, to_string(r.state)));
  }
  r.pause_requested = false;
  r.resumed.complete({});
  return {};
}

Outcome<> SweepManager::cancel(std::optional<std::uint64_t> id, std::string by) {
  auto found = find(id);
  if (!found) return found.error();
  Run& r = *found.value();
  if (r.state != SweepState::running && r.state != SweepState::paused) {
    return make_error(Reason::invalid_state, fmt::format("sweep {} is {}", r.id, to_string(r.state)));
  }
  r.cancel_requested = true;
  r.stopped_by = std::move(by);
  r.resumed.complete({});
  r.cancel_signal.emit(asio::cancellation_type::terminal);
  return {};
}

Outcome<std::vector<SweepPoint>> SweepManager::points(std::uint64_t id) const {
  auto r = find(id);
  if (!r) return r.error();
  const Run& run = *r.value();
  return std::vector<SweepPoint>(run.plan.begin(), run.plan.begin() + static_cast<long>(run.done));
}

Outcome<SweepResult> SweepManager::result(std::optional<std::uint64_t> id) const {
  auto r = find(id);
  if (!r) return r.error();
  const Run& run = *r.value();
  return SweepResult{progress_of(run), run.request, run.started_utc, run.file,
                     std::vector<SweepPoint>(run.plan.begin(), run.plan.begin() + static_cast<long>(run.done))};
}

void SweepManager::publish(const Run& run) {
  if (listener_) listener_(progress_of(run));
}

asio::awaitable<Outcome<>> SweepManager::measure(Run& run, SweepPoint& point) {
  MagnetometerWorker* mag = magnetometer(run.request.magnetometer);
  point.t_start = clock_.utc();
  auto set = controller_.set_field(point.target_nT, Origin::sweep);
  if (!set) co_return at_point(point, set.error());
  const auto settle_limit = drivers::seconds(set.value().ramp_s + kSettleMargin_s);
  Outcome<> settled = co_await controller_.async_wait_settled(set.value().generation, settle_limit,
                                                              asio::use_awaitable);
  if (!settled) {
    Error e = settled.error();
    if (e.reason == Reason::superseded) e.message = "the field was changed during the sweep";
    co_return at_point(point, e);
  }
  if (loop_ && loop_->status().mode == LoopMode::closed) {
    // Selected but suspended, the loop holds the last currents: a point measured then would be
    // a field nothing held on its target, recorded as if it were.
    if (!loop_->governs()) {
      co_return at_point(point, make_error(Reason::invalid_state,
                                           fmt::format("the closed loop is selected but suspended "
                                                       "({}): the field is not held on the target",
                                                       loop_->status().reason)));
    }
    Outcome<> field = co_await loop_->async_wait_settled(settle_limit, asio::use_awaitable);
    if (!field) co_return at_point(point, field.error());
  }
  if (run.request.settle_s > 0) {
    drivers::Timer settle(clock_, co_await asio::this_coro::executor);
    settle.expires_after(drivers::seconds(run.request.settle_s));
    auto [ec] = co_await settle.async_wait(asio::as_tuple(asio::use_awaitable));
    if (ec) co_return make_error(Reason::cancelled, "cancelled");
  }
  // Accept the average only once the sensor is stable: the two halves of the window must agree
  // within their noise (a coil or sensor filter still settling shows up as a drift).
  const auto collect_limit = std::chrono::seconds(30) + std::chrono::milliseconds(20 * run.request.samples);
  Average a;
  int tries = 0;
  for (int attempt = 0;; ++attempt) {
    auto got = co_await mag->async_collect(run.request.samples, collect_limit, asio::use_awaitable);
    if (!got) co_return at_point(point, got.error());
    const auto& samples = got.value();
    a = average(samples, std::nullopt);
    if (a.count * 2 < samples.size()) {
      co_return at_point(point, make_error(Reason::device_fault,
                                           fmt::format("{}: only {} of {} samples valid", mag->name(),
                                                       a.count, samples.size())));
    }
    const auto eu = valid_outputs(samples);
    tries = attempt + 1;
    if (eu.size() < 4) break;  // too few to judge
    const std::span<const Vec3> all(eu);
    point.spread_EU = model::mean_std(all.subspan(eu.size() / 2)).mean -
                      model::mean_std(all.first(eu.size() / 2)).mean;
    if (model::halves_agree(eu, 1e-3)) break;
    if (tries >= kMaxStabilityTries) {
      point.unstable = true;
      break;
    }
  }
  if (point.unstable) {
    const Vec3& s = point.spread_EU;
    spdlog::warn(
        "sweep {}: {}", run.id,
        at_point(point,
                 make_error(Reason::device_fault,
                            fmt::format("{}: not stable after {} windows of {} "
                                        "samples, halves differ by [{:.4g}, {:.4g}, "
                                        "{:.4g}] EU; kept, flagged unstable",
                                        mag->name(), tries, run.request.samples, s[0], s[1], s[2])))
            .message);
  }
  const Status st = controller_.status();
  for (int i = 0; i < 3; ++i) point.commanded_A[i] = st.axes[i].commanded_A;
  point.readback_A = st.readback_A;
  point.field_nT = st.field_nT;
  point.eu_mean = a.eu_mean;
  point.eu_std = a.eu_std;
  point.count = a.count;
  point.temperature_C = a.temperature_C;
  point.t_end = clock_.utc();
  co_return Outcome<>{};
}

asio::awaitable<void> SweepManager::execute(Run& run) {
  // Cancellation arrives as an outcome of the operation awaited, never as an exception.
  co_await asio::this_coro::throw_if_cancelled(false);
  for (;;) {
    if (run.pause_requested && !run.cancel_requested) {
      run.state = SweepState::paused;
      run.resumed = Pending<void>(io_.get_executor());
      (void)controller_.set_program(Origin::sweep, false);  // leaving `sweeping` cannot fail
      current_point_.reset();
      publish(run);
      co_await run.resumed.async_wait(asio::use_awaitable);
      if (!run.cancel_requested) {
        if (auto s = controller_.set_program(Origin::sweep, true); !s) {
          run.state = SweepState::failed;
          run.error = s.error().message;
          break;
        }
        run.state = SweepState::running;
      }
    }
    if (run.cancel_requested) {
      run.state = SweepState::cancelled;
      break;
    }
    if (run.done == run.plan.size()) {
      run.state = SweepState::done;
      break;
    }
    current_point_ = run.done;
    SweepPoint point = run.plan[run.done];
    Outcome<> measured = co_await measure(run, point);
    if (run.cancel_requested) {
      run.state = SweepState::cancelled;
      break;
    }
    if (!measured) {
      run.state = SweepState::failed;
      run.error = measured.error().message;
      spdlog::error("sweep {} failed: {}", run.id, run.error);
      break;
    }
    run.plan[run.done] = point;
    ++run.done;
    publish(run);
  }
  current_point_.reset();
  // Still as the sweep's own write, before its program ends, so no other write slips in first.
  if (run.state == SweepState::done && run.request.on_end != SweepEnd::hold) {
    auto ended = run.request.on_end == SweepEnd::zero_current
                     ? controller_.set_currents(Vec3::Zero(), Origin::sweep)
                     : controller_.set_field(Vec3::Zero(), Origin::sweep);
    if (!ended) spdlog::error("sweep {}: on_end refused: {}", run.id, ended.error().message);
  }
  if (run.state != SweepState::paused) (void)controller_.set_program(Origin::sweep, false);
  write_result(run);
  publish(run);
  spdlog::info("sweep {} {}: {} of {} points", run.id, to_string(run.state), run.done, run.plan.size());
}

void SweepManager::write_result(const Run& run) const {
  std::error_code ec;
  std::filesystem::create_directories(data_dir_, ec);
  auto r = result(run.id);
  std::ofstream out(run.file);
  out << to_json(r.value()).dump(1) << '\n';
  if (!out) spdlog::error("cannot write {}", run.file);
}

}  // namespace coil::daemon
