// SweepManager: thin-shell sweeps point by point: ramp, settle, check stability, average.
#include "coil/daemon/sweep.hpp"

#include <cmath>
#include <fstream>

#include <fmt/chrono.h>
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include "coil/daemon/api.hpp"
#include "coil/model/directions.hpp"
#include "coil/protocol/errors.hpp"

namespace coil::daemon {

using nlohmann::json;
using protocol::ErrorCode;
using protocol::RpcError;

namespace {

constexpr int kMaxStabilityTries = 5;
constexpr auto kPoll = std::chrono::milliseconds(2);

std::string iso(std::chrono::system_clock::time_point t) {
  auto us = std::chrono::duration_cast<std::chrono::microseconds>(t.time_since_epoch()).count();
  auto secs = static_cast<std::time_t>(us / 1'000'000);
  return fmt::format("{:%Y-%m-%dT%H:%M:%S}.{:06d}Z", fmt::gmtime(secs), us % 1'000'000);
}

Vec3 vec_from(const json& j, const std::string& path) {
  if (!j.is_array() || j.size() != 3) throw RpcError::invalid_params("expected [x, y, z]", path);
  Vec3 v;
  for (int i = 0; i < 3; ++i) {
    if (!j[i].is_number()) throw RpcError::invalid_params("expected a number", fmt::format("{}/{}", path, i));
    v[i] = j[i].get<double>();
    if (!std::isfinite(v[i])) throw RpcError::invalid_params("not finite", fmt::format("{}/{}", path, i));
  }
  return v;
}

/// Per-axis white-noise σ of the valid samples from the RMS of successive differences / √2.
Vec3 successive_difference_noise(const std::vector<drivers::Sample>& samples) {
  Vec3 sum_sq = Vec3::Zero();
  std::size_t n = 0;
  const drivers::Sample* previous = nullptr;
  for (const auto& s : samples) {
    if (s.quality != drivers::SampleQuality::valid) continue;
    if (previous) {
      for (int i = 0; i < 3; ++i) sum_sq[i] += (s.eu[i] - previous->eu[i]) * (s.eu[i] - previous->eu[i]);
      ++n;
    }
    previous = &s;
  }
  if (n == 0) return Vec3::Zero();
  return (sum_sq / (2.0 * static_cast<double>(n))).cwiseSqrt();
}

json optional_json(const std::optional<Vec3>& v) { return v ? vec_json(*v) : json(nullptr); }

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

json to_json(const SweepPoint& p) {
  return json{{"index", p.index},
              {"shell_nT", p.shell_nT},
              {"direction", vec_json(p.direction)},
              {"zero", p.zero},
              {"target_nT", vec_json(p.target_nT)},
              {"commanded_A", vec_json(p.commanded_A)},
              {"readback_A", optional_json(p.readback_A)},
              {"field_nT", optional_json(p.field_nT)},
              {"eu_mean", vec_json(p.eu_mean)},
              {"eu_std", vec_json(p.eu_std)},
              {"count", p.count},
              {"temperature_C", p.temperature_C ? json(*p.temperature_C) : json(nullptr)},
              {"t_start", iso(p.t_start)},
              {"t_end", iso(p.t_end)}};
}

SweepPoint sweep_point_from_json(const json& j, const std::string& path) {
  if (!j.is_object()) throw RpcError::invalid_params("a point must be an object", path);
  SweepPoint p;
  auto field = [&](const char* key) -> const json& {
    auto it = j.find(key);
    if (it == j.end()) throw RpcError::invalid_params(fmt::format("missing '{}'", key), path);
    return *it;
  };
  p.target_nT = vec_from(field("target_nT"), path + "/target_nT");
  p.eu_mean = vec_from(field("eu_mean"), path + "/eu_mean");
  if (auto it = j.find("eu_std"); it != j.end()) p.eu_std = vec_from(*it, path + "/eu_std");
  if (auto it = j.find("zero"); it != j.end() && it->is_boolean()) p.zero = it->get<bool>();
  if (auto it = j.find("index"); it != j.end() && it->is_number_unsigned()) p.index = it->get<std::size_t>();
  if (auto it = j.find("shell_nT"); it != j.end() && it->is_number()) p.shell_nT = it->get<double>();
  else p.shell_nT = p.target_nT.norm();
  if (auto it = j.find("field_nT"); it != j.end() && !it->is_null()) p.field_nT = vec_from(*it, path + "/field_nT");
  if (auto it = j.find("temperature_C"); it != j.end() && it->is_number()) p.temperature_C = it->get<double>();
  if (auto it = j.find("count"); it != j.end() && it->is_number_unsigned()) p.count = it->get<std::size_t>();
  return p;
}

struct SweepManager::Run {
  std::uint64_t id = 0;
  SweepRequest request;
  std::vector<SweepPoint> plan;  ///< targets in measuring order; filled in as measured
  std::size_t done = 0;
  SweepState state = SweepState::running;
  bool pause_requested = false;
  bool cancel_requested = false;
  std::string error;
  std::chrono::steady_clock::time_point started;
  std::chrono::system_clock::time_point started_utc;
  std::string file;
};

SweepManager::SweepManager(Controller& controller,
                           std::vector<std::unique_ptr<MagnetometerWorker>>& mags,
                           std::filesystem::path data_dir, ProgressListener listener)
    : controller_(controller), mags_(mags), data_dir_(std::move(data_dir)), listener_(std::move(listener)) {}

SweepManager::~SweepManager() { stop(); }

void SweepManager::stop() {
  {
    std::lock_guard lock(mutex_);
    for (auto& [id, run] : runs_) run->cancel_requested = true;
    resume_.notify_all();
  }
  thread_.request_stop();
  if (thread_.joinable()) thread_.join();
}

std::uint64_t SweepManager::start(SweepRequest request) {
  MagnetometerWorker* mag = nullptr;
  for (auto& m : mags_) {
    if (m->name() == request.magnetometer) mag = m.get();
  }
  if (!mag) throw RpcError::invalid_params("unknown magnetometer", "/params/magnetometer");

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
    for (std::size_t k : model::serpentine_order(points)) {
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
    try {
      controller_.validate_field(plan[i].target_nT);
    } catch (RpcError& e) {
      e.message = fmt::format("sweep point {} (shell {:.6g} nT, direction [{:.4f}, {:.4f}, {:.4f}]): {}", i,
                              plan[i].shell_nT, plan[i].direction[0], plan[i].direction[1],
                              plan[i].direction[2], e.message);
      throw;
    }
  }

  std::lock_guard lock(mutex_);
  for (auto& [id, run] : runs_) {
    if (run->state == SweepState::running || run->state == SweepState::paused) {
      throw RpcError(ErrorCode::busy, fmt::format("sweep {} is still {}", id, to_string(run->state)));
    }
  }
  controller_.set_sweeping(true);  // throws for a latched fault / stopping
  if (thread_.joinable()) thread_.join();
  auto run = std::make_unique<Run>();
  run->id = next_id_++;
  run->request = std::move(request);
  run->plan = std::move(plan);
  run->started = std::chrono::steady_clock::now();
  run->started_utc = std::chrono::system_clock::now();
  Run& r = *run;
  runs_[r.id] = std::move(run);
  thread_ = std::jthread([this, &r](std::stop_token stop) { execute(r, stop); });
  spdlog::info("sweep {} started: {} points", r.id, r.plan.size());
  return r.id;
}

SweepManager::Run& SweepManager::find(std::optional<std::uint64_t> id) {
  return const_cast<Run&>(static_cast<const SweepManager*>(this)->find(id));
}

const SweepManager::Run& SweepManager::find(std::optional<std::uint64_t> id) const {
  if (runs_.empty()) throw RpcError(ErrorCode::invalid_state, "no sweep has been started");
  if (!id) return *runs_.rbegin()->second;
  auto it = runs_.find(*id);
  if (it == runs_.end()) {
    throw RpcError::invalid_params(fmt::format("no sweep {}", *id), "/params/sweep_id");
  }
  return *it->second;
}

SweepProgress SweepManager::progress(std::optional<std::uint64_t> id) const {
  std::lock_guard lock(mutex_);
  const Run& r = find(id);
  SweepProgress p{r.id, r.state, r.done, r.plan.size(), 0.0, r.error};
  if (r.done > 0 && r.state == SweepState::running) {
    double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - r.started).count();
    p.eta_s = elapsed / static_cast<double>(r.done) * static_cast<double>(r.plan.size() - r.done);
  }
  return p;
}

void SweepManager::pause(std::optional<std::uint64_t> id) {
  std::lock_guard lock(mutex_);
  Run& r = find(id);
  if (r.state != SweepState::running) {
    throw RpcError(ErrorCode::invalid_state, fmt::format("sweep {} is {}", r.id, to_string(r.state)));
  }
  r.pause_requested = true;
}

void SweepManager::resume(std::optional<std::uint64_t> id) {
  std::lock_guard lock(mutex_);
  Run& r = find(id);
  if (r.state != SweepState::paused && !r.pause_requested) {
    throw RpcError(ErrorCode::invalid_state, fmt::format("sweep {} is {}", r.id, to_string(r.state)));
  }
  r.pause_requested = false;
  resume_.notify_all();
}

void SweepManager::cancel(std::optional<std::uint64_t> id) {
  std::lock_guard lock(mutex_);
  Run& r = find(id);
  if (r.state != SweepState::running && r.state != SweepState::paused) {
    throw RpcError(ErrorCode::invalid_state, fmt::format("sweep {} is {}", r.id, to_string(r.state)));
  }
  r.cancel_requested = true;
  resume_.notify_all();
}

std::vector<SweepPoint> SweepManager::points(std::uint64_t id) const {
  std::lock_guard lock(mutex_);
  const Run& r = find(id);
  return std::vector<SweepPoint>(r.plan.begin(), r.plan.begin() + static_cast<long>(r.done));
}

std::optional<std::uint64_t> SweepManager::current_point() const {
  auto p = current_point_.load();
  if (p < 0) return std::nullopt;
  return static_cast<std::uint64_t>(p);
}

json SweepManager::result(std::uint64_t id) const {
  std::lock_guard lock(mutex_);
  const Run& r = find(id);
  json points = json::array();
  for (std::size_t i = 0; i < r.done; ++i) points.push_back(to_json(r.plan[i]));
  json shells = r.request.shells_nT;
  return json{{"sweep_id", r.id},
              {"state", to_string(r.state)},
              {"error", r.error},
              {"started", iso(r.started_utc)},
              {"file", r.file},
              {"request", {{"shells_nT", shells},
                           {"directions", r.request.directions_spec},
                           {"settle_s", r.request.settle_s},
                           {"samples", r.request.samples},
                           {"magnetometer", r.request.magnetometer},
                           {"zero_every", r.request.zero_every ? json(*r.request.zero_every) : json(nullptr)}}},
              {"total", r.plan.size()},
              {"points", points}};
}

void SweepManager::publish(const Run& run) {
  if (!listener_) return;
  SweepProgress p{run.id, run.state, run.done, run.plan.size(), 0.0, run.error};
  if (run.done > 0) {
    double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - run.started).count();
    p.eta_s = elapsed / static_cast<double>(run.done) * static_cast<double>(run.plan.size() - run.done);
  }
  listener_(p);
}

bool SweepManager::measure(Run& run, SweepPoint& point, std::stop_token stop) {
  MagnetometerWorker* mag = nullptr;
  for (auto& m : mags_) {
    if (m->name() == run.request.magnetometer) mag = m.get();
  }
  point.t_start = std::chrono::system_clock::now();
  SetResult set = controller_.set_field(point.target_nT, Origin::sweep);
  const auto settle_deadline = std::chrono::steady_clock::now() +
                               std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                                   std::chrono::duration<double>(set.ramp_s + 60.0));
  for (;;) {
    if (stop.stop_requested()) return false;
    SettleState s = controller_.settle_state(set.generation);
    if (s.failure) throw *s.failure;
    if (s.superseded) throw RpcError(ErrorCode::invalid_state, "the field was changed during the sweep");
    if (s.settled) break;
    if (std::chrono::steady_clock::now() > settle_deadline) {
      throw RpcError(ErrorCode::timeout, fmt::format("point {} did not settle", point.index));
    }
    std::this_thread::sleep_for(kPoll);
  }
  auto settle_end = std::chrono::steady_clock::now() +
                    std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                        std::chrono::duration<double>(run.request.settle_s));
  while (std::chrono::steady_clock::now() < settle_end) {
    if (stop.stop_requested()) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  // Accept the average only once the sensor is stable: the two halves of the window must agree
  // within their noise (a coil or sensor filter still settling shows up as a drift).
  Average a;
  for (int attempt = 0;; ++attempt) {
    auto collection = mag->collect(run.request.samples);
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(30) +
                          std::chrono::milliseconds(20 * run.request.samples);
    for (;;) {
      {
        std::lock_guard lock(collection->mutex);
        if (collection->done) break;
      }
      if (stop.stop_requested()) {
        mag->cancel(collection);
        return false;
      }
      if (std::chrono::steady_clock::now() > deadline) {
        mag->cancel(collection);
        throw RpcError(ErrorCode::timeout, fmt::format("{}: samples did not arrive", mag->name()));
      }
      std::this_thread::sleep_for(kPoll);
    }
    std::vector<drivers::Sample> samples;
    {
      std::lock_guard lock(collection->mutex);
      samples = collection->samples;
    }
    a = average(samples, std::nullopt);
    if (a.count * 2 < run.request.samples) {
      throw RpcError(ErrorCode::device_fault,
                     fmt::format("{}: only {} of {} samples valid at point {}", mag->name(), a.count,
                                 samples.size(), point.index));
    }
    std::size_t half = samples.size() / 2;
    if (half < 2 || attempt + 1 >= kMaxStabilityTries) break;
    Average first = average({samples.begin(), samples.begin() + static_cast<long>(half)}, std::nullopt);
    Average second = average({samples.begin() + static_cast<long>(half), samples.end()}, std::nullopt);
    // The noise comes from successive differences, which a slow drift hardly touches (the
    // window's std would include the drift itself and let it pass); two means of `half`
    // samples then differ by σ·√(2/half).
    Vec3 allowed = 4.0 * successive_difference_noise(samples) *
                       std::sqrt(2.0 / static_cast<double>(half)) +
                   Vec3::Constant(1e-3);
    if (((first.eu_mean - second.eu_mean).cwiseAbs().array() <= allowed.array()).all()) break;
  }
  Status st = controller_.status();
  for (int i = 0; i < 3; ++i) point.commanded_A[i] = st.axes[i].commanded_A;
  Vec3 rb;
  bool have = true;
  for (int i = 0; i < 3; ++i) {
    auto v = st.axes[i].measured_A ? st.axes[i].measured_A : st.axes[i].setpoint_readback_A;
    if (v) rb[i] = *v;
    else have = false;
  }
  if (have) point.readback_A = rb;
  point.field_nT = st.field_nT;
  point.eu_mean = a.eu_mean;
  point.eu_std = a.eu_std;
  point.count = a.count;
  point.temperature_C = a.temperature_C;
  point.t_end = std::chrono::system_clock::now();
  return true;
}

void SweepManager::execute(Run& run, std::stop_token stop) {
  for (;;) {
    std::size_t index;
    {
      std::unique_lock lock(mutex_);
      if (run.pause_requested && !run.cancel_requested) {
        run.state = SweepState::paused;
        controller_.set_sweeping(false);
        lock.unlock();
        publish(run);
        lock.lock();
        resume_.wait(lock, [&] { return !run.pause_requested || run.cancel_requested || stop.stop_requested(); });
        if (!run.cancel_requested && !stop.stop_requested()) {
          try {
            controller_.set_sweeping(true);
            run.state = SweepState::running;
          } catch (const RpcError& e) {
            run.state = SweepState::failed;
            run.error = e.message;
          }
        }
      }
      if (run.cancel_requested || stop.stop_requested()) {
        run.state = SweepState::cancelled;
      }
      if (run.state != SweepState::running) break;
      if (run.done == run.plan.size()) {
        run.state = SweepState::done;
        break;
      }
      index = run.done;
    }
    current_point_.store(static_cast<std::int64_t>(index));
    SweepPoint point = run.plan[index];
    bool ok = false;
    try {
      ok = measure(run, point, stop);
    } catch (const RpcError& e) {
      std::lock_guard lock(mutex_);
      run.state = SweepState::failed;
      run.error = e.message;
      spdlog::error("sweep {} failed at point {}: {}", run.id, index, e.message);
      break;
    }
    {
      std::lock_guard lock(mutex_);
      if (!ok) {
        run.state = SweepState::cancelled;
        break;
      }
      run.plan[index] = point;
      ++run.done;
    }
    publish(run);
  }
  current_point_.store(-1);
  {
    std::lock_guard lock(mutex_);
    if (run.state != SweepState::paused) controller_.set_sweeping(false);
    run.file = (data_dir_ / fmt::format("sweep-{}.json", run.id)).string();
  }
  write_result(run);
  publish(run);
  spdlog::info("sweep {} {}: {} of {} points", run.id, to_string(run.state), run.done, run.plan.size());
}

void SweepManager::write_result(const Run& run) const {
  std::error_code ec;
  std::filesystem::create_directories(data_dir_, ec);
  json j = result(run.id);
  std::ofstream out(run.file);
  out << j.dump(1) << '\n';
  if (!out) spdlog::error("cannot write {}", run.file);
}

}  // namespace coil::daemon
