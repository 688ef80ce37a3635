// The JSON-RPC methods of coild.
#include "coil/daemon/api.hpp"

#include <cmath>

#include <boost/asio/steady_timer.hpp>
#include <boost/asio/this_coro.hpp>
#include <boost/asio/use_awaitable.hpp>
#include <fmt/chrono.h>
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include "coil/config/load.hpp"
#include "coil/model/directions.hpp"
#include "coil/model/fit.hpp"
#include "coil/protocol/params.hpp"

namespace coil::daemon {

namespace asio = boost::asio;
using nlohmann::json;
using protocol::ErrorCode;
using protocol::Params;
using protocol::RpcError;
using protocol::SessionContext;

namespace {

constexpr auto kPollInterval = std::chrono::milliseconds(5);
constexpr std::int64_t kMaxSamples = 1'000'000;
const char* const kTopics[] = {"status", "readings", "faults", "sweep"};

model::Vec3 vec(const std::array<double, 3>& a) { return {a[0], a[1], a[2]}; }

json optional_vec(const std::optional<model::Vec3>& v) { return v ? vec_json(*v) : json(nullptr); }

std::string iso_time(std::chrono::system_clock::time_point t) {
  auto us = std::chrono::duration_cast<std::chrono::microseconds>(t.time_since_epoch()).count();
  std::time_t secs = static_cast<std::time_t>(us / 1'000'000);
  return fmt::format("{:%Y-%m-%dT%H:%M:%S}.{:06d}Z", fmt::gmtime(secs), us % 1'000'000);
}

json set_result_json(const SetResult& r, bool settled) {
  return json{{"target_nT", vec_json(r.target_nT)},
              {"currents_A", vec_json(r.currents_A)},
              {"field_nT", vec_json(r.field_nT)},
              {"ramp_s", r.ramp_s},
              {"settled", settled}};
}

json device_stats_json(const drivers::IoStats& s) {
  return json{{"ok", s.ok},
              {"errors", s.errors},
              {"reconnects", s.reconnects},
              {"last_io_s", s.last_io_s},
              {"max_io_s", s.max_io_s},
              {"connected", s.connected},
              {"last_error", s.last_error}};
}

}  // namespace

json vec_json(const model::Vec3& v) { return json::array({v[0], v[1], v[2]}); }

json to_json(const Fault& f) {
  return json{{"id", f.id},
              {"device", f.device},
              {"code", protocol::to_int(f.code)},
              {"reason", protocol::to_string(f.code)},
              {"message", f.message},
              {"time", iso_time(f.time)}};
}

Average average(const std::vector<drivers::Sample>& samples,
                const std::optional<model::SensorResponse>& cal) {
  Average a;
  model::Vec3 sum = model::Vec3::Zero(), sum_sq = model::Vec3::Zero();
  model::Vec3 fsum = model::Vec3::Zero(), fsum_sq = model::Vec3::Zero();
  double tsum = 0.0;
  std::size_t tcount = 0;
  for (const auto& s : samples) {
    if (s.quality == drivers::SampleQuality::invalid) { ++a.invalid; continue; }
    if (s.quality == drivers::SampleQuality::overload) { ++a.overload; continue; }
    model::Vec3 eu = vec(s.eu);
    if (a.count == 0) a.first = s.utc;
    a.last = s.utc;
    ++a.count;
    sum += eu;
    sum_sq += eu.cwiseProduct(eu);
    if (cal) {
      model::Vec3 b = cal->field_from_output(eu);
      fsum += b;
      fsum_sq += b.cwiseProduct(b);
    }
    if (s.temperature_C) { tsum += *s.temperature_C; ++tcount; }
  }
  if (a.count == 0) return a;
  double n = static_cast<double>(a.count);
  auto stddev = [n](const model::Vec3& s1, const model::Vec3& s2) {
    model::Vec3 var = (s2 - s1.cwiseProduct(s1) / n) / std::max(1.0, n - 1.0);
    return model::Vec3(var.cwiseMax(0.0).cwiseSqrt());
  };
  a.eu_mean = sum / n;
  a.eu_std = stddev(sum, sum_sq);
  if (cal) {
    a.field_mean_nT = fsum / n;
    a.field_std_nT = stddev(fsum, fsum_sq);
  }
  if (tcount) a.temperature_C = tsum / static_cast<double>(tcount);
  return a;
}

json to_json(const Average& a) {
  json j{{"count", a.count},
         {"invalid", a.invalid},
         {"overload", a.overload},
         {"eu_mean", vec_json(a.eu_mean)},
         {"eu_std", vec_json(a.eu_std)},
         {"temperature_C", a.temperature_C ? json(*a.temperature_C) : json(nullptr)},
         {"field_nT", optional_vec(a.field_mean_nT)},
         {"field_std_nT", optional_vec(a.field_std_nT)}};
  if (a.count) {
    j["t_first"] = iso_time(a.first);
    j["t_last"] = iso_time(a.last);
  }
  return j;
}

Api::Api(Facility facility, protocol::Dispatcher& dispatcher) : facility_(facility) {
  add_methods(dispatcher);
}

void Api::require_control(const SessionContext& session) {
  std::lock_guard lock(mutex_);
  if (!holder_) {
    holder_ = session.info();  // nobody holds control: the first writer takes it
    spdlog::info("control taken by session {} ({})", holder_->id, holder_->peer);
    return;
  }
  if (holder_->id != session.info().id) {
    throw RpcError(ErrorCode::locked,
                   fmt::format("control is held by session {} ({})", holder_->id, holder_->peer),
                   json{{"holder", {{"session", holder_->id}, {"peer", holder_->peer}}}});
  }
}

void Api::session_closed(const protocol::SessionInfo& session) {
  {
    std::lock_guard lock(mutex_);
    if (!holder_ || holder_->id != session.id) return;
    holder_.reset();
  }
  spdlog::info("control released: session {} ({}) closed", session.id, session.peer);
  auto policy = facility_.config.policy.on_client_loss == config::SafePolicy::ramp_to_zero
                    ? Policy::ramp_to_zero
                    : Policy::hold;
  facility_.controller.apply(policy, "controlling client lost");
}

const config::MagnetometerEntry& Api::magnetometer_entry(const std::string& name) const {
  for (const auto& m : facility_.config.magnetometers) {
    if (m.device.name == name) return m;
  }
  std::string names;
  for (const auto& m : facility_.config.magnetometers) names += (names.empty() ? "" : ", ") + m.device.name;
  throw RpcError::invalid_params(
      fmt::format("no magnetometer {}; configured: {}", protocol::quote_bounded(name), names),
      "/params/name");
}

asio::awaitable<std::vector<drivers::Sample>> Api::collect(const std::string& name,
                                                           std::size_t count, double timeout_s) {
  MagnetometerWorker* worker = nullptr;
  for (auto& m : facility_.magnetometers) {
    if (m->name() == name) worker = m.get();
  }
  if (!worker) throw RpcError::invalid_params("unknown magnetometer", "/params/name");
  if (!worker->snapshot().connected) {
    throw RpcError(ErrorCode::device_unavailable, fmt::format("{} is not connected", name));
  }
  auto collection = worker->collect(count);
  asio::steady_timer timer(co_await asio::this_coro::executor);
  const auto deadline = std::chrono::steady_clock::now() +
                        std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                            std::chrono::duration<double>(timeout_s));
  for (;;) {
    {
      std::lock_guard lock(collection->mutex);
      if (collection->done) co_return std::move(collection->samples);
    }
    if (std::chrono::steady_clock::now() > deadline) {
      worker->cancel(collection);
      std::size_t got;
      {
        std::lock_guard lock(collection->mutex);
        got = collection->samples.size();
      }
      throw RpcError(ErrorCode::timeout,
                     fmt::format("{}: {} of {} samples within {:.3g} s", name, got, count, timeout_s));
    }
    timer.expires_after(kPollInterval);
    co_await timer.async_wait(asio::use_awaitable);
  }
}

Api::WaitParams Api::read_wait(Params& p) {
  return WaitParams{p.optional_bool("wait").value_or(false),
                    p.optional_number("timeout_s", 0.0, 86400.0).value_or(60.0)};
}

asio::awaitable<json> Api::respond(const SetResult& r, WaitParams w) {
  if (!w.wait) co_return set_result_json(r, false);
  co_return co_await wait_settled(r, w.timeout_s);
}

asio::awaitable<json> Api::wait_settled(const SetResult& r, double timeout_s) {
  asio::steady_timer timer(co_await asio::this_coro::executor);
  const auto deadline = std::chrono::steady_clock::now() +
                        std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                            std::chrono::duration<double>(timeout_s));
  for (;;) {
    SettleState s = facility_.controller.settle_state(r.generation);
    if (s.failure) throw *s.failure;
    if (s.superseded) {
      throw RpcError(ErrorCode::invalid_state, "superseded by a newer set-point before settling");
    }
    if (s.settled) co_return set_result_json(r, true);
    if (std::chrono::steady_clock::now() > deadline) {
      throw RpcError(ErrorCode::timeout,
                     fmt::format("not settled within {:.3g} s (ramp {:.3g} s)", timeout_s, r.ramp_s),
                     json{{"result", set_result_json(r, false)}});
    }
    timer.expires_after(kPollInterval);
    co_await timer.async_wait(asio::use_awaitable);
  }
}

json Api::status_json() const {
  Status s = facility_.controller.status();
  json axes = json::array();
  const char* names[3] = {"x", "y", "z"};
  json commanded = json::array(), readback = json::array(), measured = json::array();
  for (int a = 0; a < 3; ++a) {
    const auto& ax = s.axes[a];
    commanded.push_back(ax.commanded_A);
    readback.push_back(ax.setpoint_readback_A ? json(*ax.setpoint_readback_A) : json(nullptr));
    measured.push_back(ax.measured_A ? json(*ax.measured_A) : json(nullptr));
    axes.push_back({{"axis", names[a]},
                    {"output_on", ax.output_on ? json(*ax.output_on) : json(nullptr)},
                    {"faulted", ax.faulted}});
  }
  json faults = json::array();
  for (const auto& f : s.faults) faults.push_back(to_json(f));
  json devices = json::array();
  for (const auto& d : s.devices) {
    devices.push_back({{"name", d.name}, {"kind", "current_source"}, {"connected", d.connected},
                       {"stats", device_stats_json(d.stats)}});
  }
  for (const auto& m : facility_.magnetometers) {
    auto snap = m->snapshot();
    devices.push_back({{"name", m->name()},
                       {"kind", "magnetometer"},
                       {"connected", snap.connected},
                       {"identity", snap.identity},
                       {"samples", snap.samples},
                       {"invalid", snap.invalid},
                       {"overload", snap.overload},
                       {"lost", snap.lost},
                       {"stats", device_stats_json(snap.stats)}});
  }
  json holder = nullptr;
  {
    std::lock_guard lock(mutex_);
    if (holder_) holder = {{"session", holder_->id}, {"peer", holder_->peer}};
  }
  LogStatus log = facility_.log.status();
  return json{{"state", to_string(s.state)},
              {"target_nT", optional_vec(s.target_nT)},
              {"commanded_A", commanded},
              {"readback_A", readback},
              {"measured_A", measured},
              {"field_nT", optional_vec(s.field_nT)},
              {"settled", s.settled},
              {"background_nT", vec_json(s.background_nT)},
              {"axes", axes},
              {"faults", faults},
              {"control", holder},
              {"devices", devices},
              {"log", {{"active", log.active},
                       {"file", log.active ? json(log.path.filename().string()) : json(nullptr)},
                       {"rows", log.rows},
                       {"dropped", log.dropped}}}};
}

void Api::add_methods(protocol::Dispatcher& d) {
  Controller& controller = facility_.controller;

  d.add("facility.status", [this](SessionContext&, const json& params) {
    Params(params).finish();
    return status_json();
  });

  d.add_async("field.set", [this, &controller](SessionContext& session, const json& params)
                               -> asio::awaitable<json> {
    Params p(params);
    model::Vec3 target = vec(p.require_vec3("B_nT"));
    WaitParams w = read_wait(p);
    p.finish();
    require_control(session);
    SetResult r = controller.set_field(target);
    co_return co_await respond(r, w);
  });

  d.add_async("field.zero", [this, &controller](SessionContext& session, const json& params)
                                -> asio::awaitable<json> {
    Params p(params);
    WaitParams w = read_wait(p);
    p.finish();
    require_control(session);
    SetResult r = controller.set_field(model::Vec3::Zero());
    co_return co_await respond(r, w);
  });

  d.add_async("currents.set", [this, &controller](SessionContext& session, const json& params)
                                  -> asio::awaitable<json> {
    Params p(params);
    model::Vec3 currents = vec(p.require_vec3("I_A", 1e6));
    WaitParams w = read_wait(p);
    p.finish();
    require_control(session);
    SetResult r = controller.set_currents(currents);
    co_return co_await respond(r, w);
  });

  d.add("field.get", [this](SessionContext&, const json& params) {
    Params(params).finish();
    Status s = facility_.controller.status();
    return json{{"target_nT", optional_vec(s.target_nT)},
                {"field_nT", optional_vec(s.field_nT)},
                {"settled", s.settled},
                {"state", to_string(s.state)}};
  });

  d.add("background.set", [this, &controller](SessionContext& session, const json& params) {
    Params p(params);
    model::Vec3 b = vec(p.require_vec3("B_nT"));
    p.finish();
    require_control(session);
    controller.set_background(b);
    return json{{"background_nT", vec_json(b)}};
  });

  d.add_async("background.measure", [this, &controller](SessionContext& session,
                                                        const json& params) -> asio::awaitable<json> {
    Params p(params);
    std::string name = p.require_string("magnetometer", 64);
    auto samples = p.optional_int("samples", 1, kMaxSamples).value_or(100);
    double timeout_s = p.optional_number("timeout_s", 0.0, 3600.0).value_or(30.0);
    p.finish();
    const auto& entry = magnetometer_entry(name);
    if (!entry.calibration) {
      throw RpcError::invalid_params(
          fmt::format("{} has no calibration, so its field is not known", name), "/params/magnetometer");
    }
    require_control(session);
    Status before = controller.status();
    if (!before.field_nT) {
      throw RpcError(ErrorCode::device_unavailable, "the coil currents are not known now");
    }
    auto got = co_await collect(name, static_cast<std::size_t>(samples), timeout_s);
    Average a = average(got, entry.calibration);
    if (a.count == 0) throw RpcError(ErrorCode::device_fault, fmt::format("{}: no valid sample", name));
    // The coils' own contribution is what eq. 8 adds to the old background.
    model::Vec3 coil_field = *before.field_nT - before.background_nT;
    model::Vec3 background = *a.field_mean_nT - coil_field;
    controller.set_background(background);
    co_return json{{"background_nT", vec_json(background)},
                   {"measured_nT", vec_json(*a.field_mean_nT)},
                   {"coil_field_nT", vec_json(coil_field)},
                   {"samples", to_json(a)}};
  });

  d.add("coil.describe", [this, &controller](SessionContext&, const json& params) {
    Params(params).finish();
    json j = config::describe(facility_.config).at("coil");
    j["background_nT"] = vec_json(controller.coil().background_nT());
    return j;
  });

  d.add_async("magnetometer.read", [this](SessionContext&, const json& params)
                                       -> asio::awaitable<json> {
    Params p(params);
    std::string name = p.require_string("name", 64);
    auto samples = p.optional_int("samples", 1, kMaxSamples).value_or(1);
    std::optional<double> timeout = p.optional_number("timeout_s", 0.0, 3600.0);
    p.finish();
    const auto& entry = magnetometer_entry(name);
    double timeout_s = timeout.value_or(10.0 + static_cast<double>(samples) / 10.0);
    auto got = co_await collect(name, static_cast<std::size_t>(samples), timeout_s);
    json j = to_json(average(got, entry.calibration));
    j["name"] = name;
    j["role"] = config::to_string(entry.role);
    co_return j;
  });

  d.add("log.start", [this](SessionContext& session, const json& params) {
    Params p(params);
    auto name = p.optional_string("name", 128);
    p.finish();
    require_control(session);
    auto path = facility_.log.start(name);
    return json{{"file", path.filename().string()}, {"path", path.string()}};
  });

  d.add("log.stop", [this](SessionContext& session, const json& params) {
    Params(params).finish();
    require_control(session);
    LogStatus s = facility_.log.stop();
    return json{{"file", s.path.filename().string()}, {"rows", s.rows}, {"dropped", s.dropped}};
  });

  d.add("fault.list", [this](SessionContext&, const json& params) {
    Params(params).finish();
    json faults = json::array();
    for (const auto& f : facility_.controller.faults()) faults.push_back(to_json(f));
    return json{{"faults", faults}};
  });

  d.add("fault.clear", [this, &controller](SessionContext& session, const json& params) {
    Params(params).finish();
    require_control(session);
    std::size_t n = controller.faults().size();
    controller.clear_faults();
    return json{{"cleared", n}};
  });

  d.add("control.acquire", [this](SessionContext& session, const json& params) {
    Params p(params);
    bool force = p.optional_bool("force").value_or(false);
    p.finish();
    std::lock_guard lock(mutex_);
    if (holder_ && holder_->id != session.info().id && !force) {
      throw RpcError(ErrorCode::locked,
                     fmt::format("control is held by session {} ({}); use force to take it",
                                 holder_->id, holder_->peer),
                     json{{"holder", {{"session", holder_->id}, {"peer", holder_->peer}}}});
    }
    if (holder_ && holder_->id != session.info().id) {
      spdlog::warn("control taken by force from session {} ({}) by {}", holder_->id, holder_->peer,
                   session.info().peer);
    }
    holder_ = session.info();
    return json{{"holder", {{"session", holder_->id}, {"peer", holder_->peer}}}};
  });

  d.add("control.release", [this](SessionContext& session, const json& params) {
    Params(params).finish();
    std::lock_guard lock(mutex_);
    if (!holder_ || holder_->id != session.info().id) {
      throw RpcError(ErrorCode::invalid_state, "this session does not hold control");
    }
    holder_.reset();
    return json{{"released", true}};
  });

  auto topics_of = [](const json& params) {
    Params p(params);
    auto topics = p.require_string_array("topics", 8, 32);
    p.finish();
    for (std::size_t i = 0; i < topics.size(); ++i) {
      if (std::find(std::begin(kTopics), std::end(kTopics), topics[i]) == std::end(kTopics)) {
        throw RpcError::invalid_params(
            fmt::format("unknown topic {}; allowed: status, readings, faults, sweep",
                        protocol::quote_bounded(topics[i])),
            fmt::format("/params/topics/{}", i));
      }
    }
    return topics;
  };
  d.add("subscribe", [topics_of](SessionContext& session, const json& params) {
    for (auto& t : topics_of(params)) session.subscribe(t);
    return json{{"topics", session.topics()}};
  });
  d.add("unsubscribe", [topics_of](SessionContext& session, const json& params) {
    for (auto& t : topics_of(params)) session.unsubscribe(t);
    return json{{"topics", session.topics()}};
  });
  add_sweep_methods(d);
}

namespace {

constexpr std::size_t kMaxSweepPoints = 20000;

std::vector<double> read_shells(Params& p) {
  const json* raw = p.optional_raw("shells_nT");
  std::string path = Params::path_of("shells_nT");
  if (!raw) throw RpcError::invalid_params("missing required parameter 'shells_nT'", path);
  if (!raw->is_array() || raw->empty() || raw->size() > 32) {
    throw RpcError::invalid_params("'shells_nT' must be an array of 1 to 32 field magnitudes in nT", path);
  }
  std::vector<double> shells;
  for (std::size_t i = 0; i < raw->size(); ++i) {
    const json& v = (*raw)[i];
    if (!v.is_number() || !std::isfinite(v.get<double>()) || v.get<double>() <= 0 || v.get<double>() > 1e7) {
      throw RpcError::invalid_params("a shell must be a number in (0, 1e7] nT", fmt::format("{}/{}", path, i));
    }
    shells.push_back(v.get<double>());
  }
  return shells;
}

std::vector<model::Vec3> read_directions(Params& p, json& spec) {
  const json* raw = p.optional_raw("directions");
  std::string path = Params::path_of("directions");
  if (!raw) throw RpcError::invalid_params("missing required parameter 'directions'", path);
  if (!raw->is_object()) throw RpcError::invalid_params("'directions' must be an object", path);
  spec = *raw;
  Params d(*raw);
  std::string kind = d.require_string("kind", 32);
  std::vector<model::Vec3> dirs;
  // The nested reader reports "/params/<name>"; re-root its paths under /params/directions.
  try {
    if (kind == "fibonacci") {
      dirs = model::fibonacci_directions(static_cast<int>(d.require_int("count", 1, kMaxSweepPoints)));
    } else if (kind == "gauss-legendre") {
      dirs = model::gauss_legendre_directions(static_cast<int>(d.require_int("degree", 1, 20)));
    } else if (kind == "list") {
      const json* points = d.optional_raw("points");
      if (!points || !points->is_array() || points->empty() || points->size() > kMaxSweepPoints) {
        throw RpcError::invalid_params("'points' must be an array of [x, y, z] directions", "/params/points");
      }
      for (std::size_t i = 0; i < points->size(); ++i) {
        const json& v = (*points)[i];
        model::Vec3 u;
        bool ok = v.is_array() && v.size() == 3;
        for (int k = 0; ok && k < 3; ++k) {
          ok = v[k].is_number() && std::isfinite(v[k].get<double>());
          if (ok) u[k] = v[k].get<double>();
        }
        if (!ok || u.norm() < 1e-9) {
          throw RpcError::invalid_params("a direction must be 3 finite numbers, not all zero",
                                         fmt::format("/params/points/{}", i));
        }
        dirs.push_back(u.normalized());
      }
    } else {
      throw RpcError::invalid_params(
          fmt::format("unknown direction kind {}; allowed: fibonacci, gauss-legendre, list",
                      protocol::quote_bounded(kind)),
          "/params/kind");
    }
    d.finish();
  } catch (RpcError& e) {
    if (e.data.is_object() && e.data.contains("path")) {
      std::string inner = e.data["path"].get<std::string>();
      e.data["path"] = path + inner.substr(std::string("/params").size());
    }
    throw;
  }
  return dirs;
}

std::optional<std::uint64_t> optional_sweep_id(Params& p) {
  auto id = p.optional_int("sweep_id", 1, std::numeric_limits<std::int64_t>::max());
  if (!id) return std::nullopt;
  return static_cast<std::uint64_t>(*id);
}

}  // namespace

json sweep_progress_json(const SweepProgress& s) {
  json j{{"sweep_id", s.id}, {"state", to_string(s.state)}, {"point", s.point},
         {"total", s.total}, {"eta_s", s.eta_s}};
  if (!s.error.empty()) j["error"] = s.error;
  return j;
}


void Api::add_sweep_methods(protocol::Dispatcher& d) {
  SweepManager& sweeps = facility_.sweeps;
  d.add("sweep.start", [this, &sweeps](SessionContext& session, const json& params) {
    Params p(params);
    SweepRequest r;
    r.shells_nT = read_shells(p);
    r.directions = read_directions(p, r.directions_spec);
    r.settle_s = p.optional_number("settle_s", 0.0, 3600.0).value_or(0.0);
    r.samples = static_cast<std::size_t>(p.optional_int("samples", 1, 100000).value_or(10));
    r.magnetometer = p.require_string("magnetometer", 64);
    if (auto z = p.optional_int("zero_every", 1, kMaxSweepPoints)) r.zero_every = static_cast<std::size_t>(*z);
    p.finish();
    magnetometer_entry(r.magnetometer);
    if (r.shells_nT.size() * r.directions.size() > kMaxSweepPoints) {
      throw RpcError::invalid_params(fmt::format("more than {} points", kMaxSweepPoints), "/params/directions");
    }
    require_control(session);
    std::uint64_t id = sweeps.start(std::move(r));
    return json{{"sweep_id", id}, {"total", sweeps.progress(id).total}};
  });
  d.add("sweep.status", [&sweeps](SessionContext&, const json& params) {
    Params p(params);
    auto id = optional_sweep_id(p);
    p.finish();
    return sweep_progress_json(sweeps.progress(id));
  });
  auto control_method = [this, &sweeps](void (SweepManager::*action)(std::optional<std::uint64_t>)) {
    return [this, &sweeps, action](SessionContext& session, const json& params) {
      Params p(params);
      auto id = optional_sweep_id(p);
      p.finish();
      require_control(session);
      (sweeps.*action)(id);
      return sweep_progress_json(sweeps.progress(id));
    };
  };
  d.add("sweep.pause", control_method(&SweepManager::pause));
  d.add("sweep.resume", control_method(&SweepManager::resume));
  d.add("sweep.cancel", control_method(&SweepManager::cancel));
  d.add("calibration.fit", [&sweeps](SessionContext&, const json& params) {
    Params p(params);
    auto id = optional_sweep_id(p);
    const json* raw_points = p.optional_raw("points");
    std::string method_name = p.optional_string("method", 16).value_or("vector");
    int degree = static_cast<int>(p.optional_int("degree", 1, 4).value_or(4));
    p.finish();
    if (id.has_value() == (raw_points != nullptr)) {
      throw RpcError::invalid_params("give exactly one of 'sweep_id' and 'points'", "/params");
    }
    model::FitMethod method;
    if (method_name == "vector") method = model::FitMethod::vector;
    else if (method_name == "thin-shell") method = model::FitMethod::thin_shell;
    else if (method_name == "scalar") method = model::FitMethod::scalar;
    else {
      throw RpcError::invalid_params(
          fmt::format("unknown method {}; allowed: vector, thin-shell, scalar",
                      protocol::quote_bounded(method_name)),
          "/params/method");
    }
    std::vector<SweepPoint> points;
    if (id) {
      points = sweeps.points(*id);
    } else {
      if (!raw_points->is_array() || raw_points->size() > kMaxSweepPoints) {
        throw RpcError::invalid_params("'points' must be an array of sweep points", "/params/points");
      }
      for (std::size_t i = 0; i < raw_points->size(); ++i) {
        points.push_back(sweep_point_from_json((*raw_points)[i], fmt::format("/params/points/{}", i)));
      }
    }
    // Zero-field points track the background; they are not on any shell.
    std::vector<model::FitPoint> fit_points;
    std::vector<std::size_t> index;
    for (const auto& sp : points) {
      if (sp.zero) continue;
      fit_points.push_back({sp.field_nT.value_or(sp.target_nT), sp.eu_mean});
      index.push_back(sp.index);
    }
    model::FitReport report;
    try {
      report = model::fit(method, fit_points, degree);
    } catch (const model::ModelError& e) {
      throw RpcError(ErrorCode::invalid_state, fmt::format("the fit was refused: {}", e.what()),
                     json{{"points", fit_points.size()}});
    }
    json values = json::object();
    for (const auto& v : model::report_values(report)) {
      values[v.name] = {{"values", v.values}, {"unit", v.unit}};
    }
    const auto& lin = report.linear;
    json residuals = json::array();
    for (std::size_t i = 0; i < fit_points.size(); ++i) {
      const auto& fp = fit_points[i];
      if (method == model::FitMethod::scalar) {
        double r = (lin.response * (fp.output_EU - lin.offset_EU)).norm() - fp.field_nT.norm();
        residuals.push_back(json::array({index[i], r}));
      } else {
        model::Vec3 r = fp.output_EU - (lin.offset_EU + lin.output_per_field * fp.field_nT);
        residuals.push_back(json::array({index[i], r[0], r[1], r[2]}));
      }
    }
    return json{{"method", method_name},
                {"points", report.points},
                {"iterations", report.iterations},
                {"downweighted_points", report.downweighted_points},
                {"residual_rms_EU", vec_json(report.residual_rms_EU)},
                {"scalar_residual_rms_nT", report.scalar_residual_rms_nT},
                {"offsets_EU", vec_json(lin.offset_EU)},
                {"p", vec_json(lin.lower.p)},
                {"gamma", json::array({lin.lower.skew.gamma1, lin.lower.gamma2})},
                {"xi", json::array({lin.lower.skew.xi1, lin.lower.skew.xi2, lin.lower.xi3})},
                {"psi_arcsec", model::from_rad(lin.psi_rad, model::AngleUnit::arcsec)},
                {"orientation_observable", lin.orientation_observable},
                {"values", values},
                {"residuals", residuals}};
  });
  d.add("sweep.result", [&sweeps](SessionContext&, const json& params) {
    Params p(params);
    auto id = optional_sweep_id(p);
    p.finish();
    return sweeps.result(sweeps.progress(id).id);
  });
}

}  // namespace coil::daemon
