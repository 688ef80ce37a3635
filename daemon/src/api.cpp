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
    bool wait = p.optional_bool("wait").value_or(false);
    double timeout_s = p.optional_number("timeout_s", 0.0, 86400.0).value_or(60.0);
    p.finish();
    require_control(session);
    SetResult r = controller.set_field(target);
    if (!wait) co_return set_result_json(r, false);
    co_return co_await wait_settled(r, timeout_s);
  });

  d.add_async("field.zero", [this, &controller](SessionContext& session, const json& params)
                                -> asio::awaitable<json> {
    Params p(params);
    bool wait = p.optional_bool("wait").value_or(false);
    double timeout_s = p.optional_number("timeout_s", 0.0, 86400.0).value_or(60.0);
    p.finish();
    require_control(session);
    SetResult r = controller.set_field(model::Vec3::Zero());
    if (!wait) co_return set_result_json(r, false);
    co_return co_await wait_settled(r, timeout_s);
  });

  d.add_async("currents.set", [this, &controller](SessionContext& session, const json& params)
                                  -> asio::awaitable<json> {
    Params p(params);
    model::Vec3 currents = vec(p.require_vec3("I_A", 1e6));
    bool wait = p.optional_bool("wait").value_or(false);
    double timeout_s = p.optional_number("timeout_s", 0.0, 86400.0).value_or(60.0);
    p.finish();
    require_control(session);
    SetResult r = controller.set_currents(currents);
    if (!wait) co_return set_result_json(r, false);
    co_return co_await wait_settled(r, timeout_s);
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
}

}  // namespace coil::daemon
