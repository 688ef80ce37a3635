// field.set, field.zero, currents.set, field.get, background.set, background.measure, coil.describe.
#include <fmt/format.h>

#include <algorithm>
#include <boost/asio/use_awaitable.hpp>

#include "api/errors.hpp"
#include "coil/config/load.hpp"
#include "coil/daemon/api.hpp"
#include "coil/daemon/json.hpp"
#include "coil/daemon/readings.hpp"
#include "coil/model/loop_tuning.hpp"
#include "coil/protocol/params.hpp"

namespace coil::daemon {

namespace asio = boost::asio;
using nlohmann::json;
using protocol::ErrorCode;
using protocol::Params;
using protocol::RpcError;
using protocol::SessionContext;

namespace {

constexpr std::int64_t kMaxSamples = 1'000'000;

/// `wait` and `timeout_s` of field.set, field.zero and currents.set.
struct WaitParams {
  bool wait = false;
  double timeout_s = 60.0;
};

WaitParams read_wait(Params& p) {
  return WaitParams{p.optional_bool("wait").value_or(false),
                    p.optional_number("timeout_s", 0.0, 86400.0).value_or(60.0)};
}

}  // namespace

void Api::add_field_methods(protocol::Dispatcher& d) {
  Controller& controller = facility_.controller;

  d.add("facility.status", [this](SessionContext&, const json& params) {
    Params(params).finish();
    return status_json();
  });

  d.add_async("field.set", [this, &controller](SessionContext& session, const json& params) -> asio::awaitable<json> {
    Params p(params);
    Vec3 target = vec(p.require_vec3("B_nT"));
    WaitParams w = read_wait(p);
    p.finish();
    auto claim = require_control(session);
    SetResult r = unwrap(controller.set_field(target));
    claim.commit();
    co_return co_await respond(r, w.wait, w.timeout_s);
  });

  d.add("loop.set", [this](SessionContext& session, const json& params) {
    Params p(params);
    const std::string mode = p.require_string("mode", 16);
    p.finish();
    if (mode != "open" && mode != "closed") {
      throw RpcError::invalid_params("mode " + protocol::quote_bounded(mode) + " unknown; allowed: open, closed",
                                     "/params/mode");
    }
    if (!facility_.loop) {
      throw RpcError(protocol::ErrorCode::invalid_state, "no closed loop is configured (control.loop)");
    }
    auto claim = require_control(session);
    const LoopMode m = unwrap(facility_.loop->set_mode(mode == "open" ? LoopMode::open : LoopMode::closed));
    claim.commit();
    return json{{"mode", to_string(m)}};
  });

  d.add("loop.tune", [this](SessionContext& session, const json& params) {
    Params p(params);
    const double margin = p.optional_number("phase_margin_deg", 10.0, 89.0).value_or(60.0);
    p.finish();
    if (!facility_.loop) {
      throw RpcError(protocol::ErrorCode::invalid_state,
                     "no closed loop is configured (control.loop)");
    }
    ControlClaim claim = require_control(session);
    const auto& limits = facility_.config.coil.limits;
    double tau = 0.0;
    for (int a = 0; a < 3; ++a) {
      if (limits.inductance_H[a] > 0.0 && limits.resistance_ohm[a] > 0.0)
        tau = std::max(tau, limits.inductance_H[a] / limits.resistance_ohm[a]);
    }
    if (!(tau > 0.0) && !identified_tau_delay_s_) {
      throw RpcError(
          protocol::ErrorCode::invalid_state,
          "no coil time constant: run coil.identify, or configure coil.limits.inductance_H "
          "and resistance_ohm");
    }
    const LoopStatus before = facility_.loop->status();
    if (!before.sample_period_s) {
      throw RpcError(protocol::ErrorCode::invalid_state,
                     "the loop has not seen the reference's sample period yet (no samples)");
    }
    // The measured plant when coil.identify has run, else L/R from the config.
    const bool identified = identified_tau_delay_s_.has_value();
    const model::LoopPlant plant{identified ? identified_tau_delay_s_->first : tau,
                                 identified ? identified_tau_delay_s_->second : 0.0,
                                 *before.sample_period_s};
    model::LoopTuning t;
    try {
      t = model::tune_loop(plant, margin);
    } catch (const model::ModelError& e) {
      throw RpcError(protocol::ErrorCode::invalid_state, fmt::format("loop.tune: {}", e.what()));
    }
    facility_.loop->set_gains(t.kp, t.ki, plant.tau_s);
    claim.commit();
    const auto& q = t.performance;
    return json{{"kp", t.kp},
                {"ki", t.ki},
                {"previous", {{"kp", before.kp}, {"ki", before.ki}}},
                {"plant",
                 {{"tau_s", plant.tau_s},
                  {"delay_s", plant.delay_s},
                  {"sample_s", plant.sample_s},
                  {"tau_from", identified ? "coil.identify" : "coil.limits (L/R)"}}},
                {"phase_margin_deg", q.phase_margin_deg},
                {"gain_margin_dB", q.gain_margin_dB},
                {"crossover_hz", q.crossover_hz},
                {"rejection_dB", {{"0.1Hz", q.rejection_0_1hz_dB}, {"1Hz", q.rejection_1hz_dB}}},
                {"step_overshoot", q.step_overshoot}};
  });

  d.add("loop.status", [this](SessionContext&, const json& params) {
    Params(params).finish();
    if (!facility_.loop) {
      throw RpcError(protocol::ErrorCode::invalid_state, "no closed loop is configured (control.loop)");
    }
    return to_json(facility_.loop->status(), facility_.loop->latency());
  });

  d.add_async("field.zero", [this, &controller](SessionContext& session, const json& params) -> asio::awaitable<json> {
    Params p(params);
    WaitParams w = read_wait(p);
    p.finish();
    auto claim = require_control(session);
    SetResult r = unwrap(controller.set_field(Vec3::Zero()));
    claim.commit();
    co_return co_await respond(r, w.wait, w.timeout_s);
  });

  d.add_async("currents.set", [this, &controller](SessionContext& session, const json& params) -> asio::awaitable<json> {
    Params p(params);
    Vec3 currents = vec(p.require_vec3("I_A", 1e6));
    WaitParams w = read_wait(p);
    p.finish();
    auto claim = require_control(session);
    SetResult r = unwrap(controller.set_currents(currents));
    claim.commit();
    co_return co_await respond(r, w.wait, w.timeout_s);
  });

  d.add("field.get", [&controller](SessionContext&, const json& params) {
    Params(params).finish();
    Status s = controller.status();
    return json{{"target_nT", optional_vec(s.target_nT)},
                {"field_nT", optional_vec(s.field_nT)},
                {"settled", s.settled},
                {"state", to_string(s.state)}};
  });

  d.add("background.set", [this, &controller](SessionContext& session, const json& params) {
    Params p(params);
    Vec3 b = vec(p.require_vec3("B_nT"));
    p.finish();
    auto claim = require_control(session);
    unwrap(controller.set_background(b));
    claim.commit();
    return json{{"background_nT", vec_json(b)}};
  });

  d.add_async("background.measure", [this, &controller](SessionContext& session,
                                                        const json& params) -> asio::awaitable<json> {
    Params p(params);
    std::string name = p.require_string("magnetometer", 64);
    auto samples = p.optional_int("samples", 1, kMaxSamples).value_or(100);
    double timeout_s = p.optional_number("timeout_s", 0.0, 3600.0).value_or(30.0);
    p.finish();
    const auto& entry = magnetometer_entry(name, "/params/magnetometer");
    if (!entry.calibration) {
      throw RpcError::invalid_params(fmt::format("{} has no calibration, so its field is not known", name),
                                     "/params/magnetometer");
    }
    auto claim = require_control(session);
    Status before = controller.status();
    if (!before.field_nT) throw RpcError(ErrorCode::device_unavailable, "the coil currents are not known now");
    auto got = co_await collect(name, static_cast<std::size_t>(samples), timeout_s);
    // Nothing may change for a client that went away while the samples came in.
    if (!session.open()) throw RpcError(ErrorCode::invalid_state, "the session closed");
    Average a = average(got, entry.calibration);
    // The coils' own contribution is what eq. 8 adds to the old background.
    Vec3 coil_field = *before.field_nT - before.background_nT;
    Vec3 background = *a.field_mean_nT - coil_field;
    unwrap(controller.set_background(background));
    claim.commit();
    co_return json{{"background_nT", vec_json(background)},
                   {"measured_nT", vec_json(*a.field_mean_nT)},
                   {"coil_field_nT", vec_json(coil_field)},
                   {"samples", to_json(a)}};
  });

  d.add("coil.describe", [this, &controller](SessionContext&, const json& params) {
    Params(params).finish();
    // The running model: the config's, a measured background, or an applied coil calibration.
    json j = config::describe_coil(controller.coil(), facility_.config.coil);
    const config::AxisResolution resolution =
        config::axis_resolution(facility_.config, controller.coil());
    j["field_resolution_nT"] = vec_json(resolution.field_resolution_nT);
    j["setpoint_step_A"] = vec_json(resolution.setpoint_step_A);
    j["warnings"] = resolution.warnings;
    j["config_hash"] = facility_.config.hash;
    j["config_source"] = facility_.config.source_name;
    return j;
  });
}

}  // namespace coil::daemon
