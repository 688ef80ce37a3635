// calibration.fit {method: coil-scalar | coil-vector}, coil.apply, coil.revert, coil.history.
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <boost/asio/use_awaitable.hpp>

#include "coil/daemon/api.hpp"
#include "coil/daemon/json.hpp"
#include "coil/model/coil_fit.hpp"
#include "coil/model/step_response.hpp"
#include "coil/protocol/errors.hpp"
#include "coil/protocol/params.hpp"
#include "errors.hpp"

namespace coil::daemon {

namespace asio = boost::asio;
using nlohmann::json;
using protocol::ErrorCode;
using protocol::Params;
using protocol::RpcError;
using protocol::SessionContext;

namespace {

json named_values(const std::vector<model::ReportValue>& values) {
  json out = json::object();
  for (const auto& v : values) out[v.name] = {{"values", v.values}, {"unit", v.unit}};
  return out;
}

json matrix_json(const auto& m) {
  json rows = json::array();
  for (int r = 0; r < m.rows(); ++r) {
    json row = json::array();
    for (int c = 0; c < m.cols(); ++c) row.push_back(m(r, c));
    rows.push_back(std::move(row));
  }
  return rows;
}

json axes_json(const model::CoilAxes& axes) {
  const double arcsec = model::from_rad(1.0, model::AngleUnit::arcsec);
  return json{{"convention", "merayo2000"},
              {"unit", "arcsec"},
              {"gamma1", axes.skew.gamma1 * arcsec},
              {"xi1", axes.skew.xi1 * arcsec},
              {"xi2", axes.skew.xi2 * arcsec},
              {"sigma", vec_json(axes.skew_sigma * arcsec)},
              {"deviations_arcsec", vec_json(axes.deviations_rad * arcsec)},
              {"deviations_sigma_arcsec", vec_json(axes.deviations_sigma_rad * arcsec)}};
}

/// The measured points of a sweep with the currents the coils carried (read back where every
/// axis was read, else as commanded) and the point's time, the midpoint of its averaging
/// window in s since the sweep started (MATH.md §7.9, §7.10). Zero-field points only with
/// `zeros`: they measure the background drift for a vector reference, but sit on the cone
/// point of |B| for a scalar one (MATH.md §7.10).
template <class Make>
auto sweep_points(const SweepResult& sweep, bool zeros, bool unstable, Make make) {
  using Point = decltype(make(sweep.points.front(), Vec3(), 0.0));
  std::vector<Point> points;
  std::vector<std::size_t> index;
  for (const auto& p : sweep.points) {
    if ((p.zero && !zeros) || (p.unstable && !unstable) || p.count == 0) continue;
    const auto mid = p.t_start + (p.t_end - p.t_start) / 2;
    const double t_s = std::chrono::duration<double>(mid - sweep.started).count();
    points.push_back(make(p, p.readback_A.value_or(p.commanded_A), t_s));
    index.push_back(p.index);
  }
  return std::pair{std::move(points), std::move(index)};
}

json drift_json(const model::CoilDrift& d) {
  json c = json::array(), s = json::array();
  for (std::size_t k = 0; k < d.coefficients.size(); ++k) {
    c.push_back(vec_json(d.coefficients[k]));
    s.push_back(vec_json(d.coefficients_sigma[k]));
  }
  return json{{"order", d.order},
              {"reference_t_s", d.reference_t_s},
              {"coefficients", c},
              {"coefficients_sigma", s},
              {"unit", "nT/s^k, k = 1..order"}};
}

json chi_square_json(const std::optional<model::ChiSquareTest>& t) {
  if (!t) return nullptr;
  return json{{"chi_square", t->chi_square}, {"dof", t->dof}, {"probability", t->probability}};
}

/// The 1σ of a point's mean from its own scatter, EU: eu_std/√count.
Vec3 mean_sigma(const SweepPoint& p) {
  return p.eu_std / std::sqrt(static_cast<double>(std::max<std::size_t>(p.count, 1)));
}

[[noreturn]] void refuse_fit(const std::exception& e, std::size_t points) {
  throw RpcError(ErrorCode::invalid_state, fmt::format("the fit was refused: {}", e.what()), json{{"points", points}});
}

}  // namespace

json Api::fit_coil(model::CoilFitMethod method_id, std::uint64_t sweep_id, int drift_order,
                   bool include_unstable) {
  const std::string method(model::to_string(method_id));
  const SweepResult sweep = unwrap(facility_.sweeps.result(sweep_id));
  const auto& entry = magnetometer_entry(sweep.request.magnetometer, "/params/sweep_id");
  const model::CoilSystem& configured = facility_.controller.coil();
  std::size_t unstable = 0;
  for (const auto& p : sweep.points) unstable += p.unstable && !include_unstable ? 1 : 0;
  json out{{"method", method},
           {"sweep_id", sweep_id},
           {"magnetometer", entry.device.name},
           {"coil_before", to_json(configured)},
           {"drift_order", drift_order},
           {"unstable_left_out", unstable}};
  std::optional<model::CoilSystem> fitted;
  if (method_id == model::CoilFitMethod::coil_scalar) {
    if (entry.kind != config::MagnetometerKind::scalar) {
      throw RpcError::invalid_params(
          fmt::format("sweep {} measured with {}, a vector magnetometer; coil-scalar needs a scalar one",
                      sweep_id, entry.device.name),
          "/params/method");
    }
    auto [points, index] = sweep_points(
        sweep, false, include_unstable, [](const SweepPoint& p, const Vec3& currents, double t_s) {
          return model::CoilScalarPoint{currents, p.eu_mean[0], t_s, mean_sigma(p)[0]};
        });
    try {
      const auto fit = model::fit_coil_scalar(points, configured, {}, drift_order);
      fitted = fit.system();
      json residuals = json::array();
      for (std::size_t i = 0; i < fit.residuals_nT.size(); ++i) {
        residuals.push_back(json::array({index[i], fit.residuals_nT[i]}));
      }
      out.update({{"points", fit.points},
                  {"scale_nT_per_A", vec_json(fit.scale_nT_per_A)},
                  {"scale_sigma_nT_per_A", vec_json(fit.scale_sigma_nT_per_A)},
                  {"axes", axes_json(fit.axes)},
                  {"background_nT", vec_json(fit.background_nT)},
                  {"background_sigma_nT", vec_json(fit.background_sigma_nT)},
                  {"parameters", model::kCoilScalarParameters},
                  {"covariance", matrix_json(fit.covariance)},
                  {"residual_rms_nT", fit.residual_rms_nT},
                  {"sigma_nT", fit.sigma_nT},
                  {"iterations", fit.iterations},
                  {"conditioning", fit.conditioning},
                  {"downweighted_points", fit.downweighted.size()},
                  {"residuals", residuals},
                  {"weights", fit.weights},
                  {"drift", drift_json(fit.drift)},
                  {"chi_square", chi_square_json(fit.chi_square)},
                  {"warnings", fit.warnings},
                  {"values", named_values(model::report_values(fit))}});
    } catch (const model::ModelError& e) {
      refuse_fit(e, points.size());
    }
  } else {
    if (entry.kind != config::MagnetometerKind::vector || !entry.calibration) {
      throw RpcError::invalid_params(
          fmt::format("sweep {} measured with {}; coil-vector needs a vector magnetometer with a calibration",
                      sweep_id, entry.device.name),
          "/params/method");
    }
    const model::SensorResponse& cal = *entry.calibration;
    auto [points, index] = sweep_points(
        sweep, true, include_unstable,
        [&cal](const SweepPoint& p, const Vec3& currents, double t_s) {
          // Each field component's 1σ: the outputs' through the calibration's response.
          const Vec3 eu_sigma = mean_sigma(p);
          Vec3 sigma;
          for (int i = 0; i < 3; ++i)
            sigma[i] = cal.matrix.row(i).cwiseProduct(eu_sigma.transpose()).norm();
          return model::CoilVectorPoint{currents, cal.field_from_output(p.eu_mean), t_s, sigma};
        });
    try {
      const auto fit = model::fit_coil_vector(points, {}, configured.scale_nT_per_A(), drift_order);
      if (!fit.decomposition) {
        throw model::FitRefused("the coil matrix does not factor into axes and scales: " + fit.decomposition_note);
      }
      fitted = fit.decomposition->system();
      // Per point (by sweep index, zero-field points included): [index, r_x, r_y, r_z] (nT)
      // and its smallest component weight, as the sensor fits give them; and every weight.
      json residuals = json::array(), weights = json::array(), component_weights = json::array();
      for (std::size_t i = 0; i < fit.residuals_nT.size(); ++i) {
        const Vec3& r = fit.residuals_nT[i];
        residuals.push_back(json::array({index[i], r[0], r[1], r[2]}));
        weights.push_back(fit.weights[i].minCoeff());
        component_weights.push_back(vec_json(fit.weights[i]));
      }
      out.update({{"points", fit.points},
                  {"field_per_current_nT_per_A", matrix_json(fit.field_per_current)},
                  {"field_per_current_sigma_nT_per_A", matrix_json(fit.field_per_current_sigma)},
                  {"scale_nT_per_A", vec_json(fit.decomposition->scale_nT_per_A)},
                  {"scale_sigma_nT_per_A", vec_json(fit.decomposition->scale_sigma_nT_per_A)},
                  {"axes", axes_json(fit.decomposition->axes)},
                  {"rotation_rad", vec_json(fit.decomposition->rotation_rad)},
                  {"background_nT", vec_json(fit.decomposition->background_nT)},
                  {"background_sigma_nT", vec_json(fit.decomposition->background_sigma_nT)},
                  {"covariance", matrix_json(fit.covariance)},
                  {"residual_rms_nT", vec_json(fit.residual_rms_nT)},
                  {"downweighted_points", fit.downweighted.size()},
                  {"residuals", residuals},
                  {"weights", weights},
                  {"component_weights", component_weights},
                  {"drift", drift_json(fit.drift)},
                  {"chi_square", chi_square_json(fit.chi_square)},
                  {"warnings", fit.warnings},
                  {"values", named_values(model::report_values(fit))}});
    } catch (const model::ModelError& e) {
      refuse_fit(e, points.size());
    }
  }
  out["coil"] = to_json(*fitted);
  for (const json& w : out["warnings"]) {
    const std::string what = fmt::format("calibration.fit {} of sweep {}: {}", method, sweep_id,
                                         w.get<std::string>());
    spdlog::warn("{}", what);
    facility_.events.post(Severity::minor, "calibration", "fit_warning", what);
  }
  const CoilCalibration& stored = facility_.coil_calibrations.add(method, sweep_id, *fitted, out);
  return stored.result;
}

void Api::add_coil_methods(protocol::Dispatcher& d) {
  // coil.identify: per axis a small current step from the present currents, the reference's
  // response fitted for τ and the dead time (MATH.md §9), the currents restored.
  d.add_async(
      "coil.identify",
      [this](SessionContext& session, const json& params) -> asio::awaitable<json> {
        Params p(params);
        const double step_nT = p.optional_number("step_nT", 10.0, 10000.0).value_or(100.0);
        const auto after =
            static_cast<std::size_t>(p.optional_int("samples", 10, 10000).value_or(40));
        p.finish();
        if (!facility_.config.control.loop) {
          throw RpcError(ErrorCode::invalid_state,
                         "coil.identify needs the loop's reference magnetometer (control.loop)");
        }
        if (facility_.loop && facility_.loop->status().mode == LoopMode::closed) {
          throw RpcError(
              ErrorCode::invalid_state,
              "open the loop first (loop.set {\"mode\": \"open\"}): it would fight the steps");
        }
        ControlClaim claim = require_control(session);
        const std::string ref = facility_.config.control.loop->magnetometer;
        const auto& entry = magnetometer_entry(ref, "/params");
        if (!entry.calibration)
          throw RpcError(ErrorCode::invalid_state, "the reference has no calibration");
        const Status st = facility_.controller.status();
        Vec3 start;
        for (int a = 0; a < 3; ++a) start[a] = st.axes[a].commanded_A;
        const model::CoilSystem coil = facility_.controller.coil();
        json axes = json::array();
        double tau_max = 0.0, delay_of_max = 0.0;
        const double timeout_s = 10.0 + 0.1 * static_cast<double>(after);
        for (int a = 0; a < 3; ++a) {
          std::vector<drivers::Sample> before = co_await collect(ref, 10, timeout_s);
          Vec3 stepped = start;
          stepped[a] += step_nT / std::abs(coil.scale_nT_per_A()[a]);
          unwrap(facility_.controller.set_currents(stepped));
          claim.commit();  // the first step went out: the write has taken control
          const auto t0 = facility_.clock.now();
          std::vector<drivers::Sample> samples = co_await collect(ref, after, timeout_s);
          unwrap(facility_.controller.set_currents(start));
          // The component along the field the step made (its direction from the data itself).
          auto field = [&](const drivers::Sample& s) {
            return entry.calibration->field_from_output(Vec3(s.eu[0], s.eu[1], s.eu[2]));
          };
          Vec3 base = Vec3::Zero(), last = Vec3::Zero();
          for (const auto& s : before) base += field(s) / static_cast<double>(before.size());
          const std::size_t q = std::max<std::size_t>(1, samples.size() / 4);
          for (std::size_t i = samples.size() - q; i < samples.size(); ++i)
            last += field(samples[i]) / static_cast<double>(q);
          const Vec3 dir = (last - base).normalized();
          std::vector<model::StepSample> points;
          for (const auto& s : before)
            points.push_back(
                {std::chrono::duration<double>(s.monotonic - t0).count(), dir.dot(field(s))});
          for (const auto& s : samples)
            points.push_back(
                {std::chrono::duration<double>(s.monotonic - t0).count(), dir.dot(field(s))});
          model::StepResponse r;
          try {
            r = model::fit_step_response(points);
          } catch (const model::ModelError& e) {
            throw RpcError(ErrorCode::invalid_state,
                           fmt::format("coil.identify, axis {}: {}", kAxisNames[a], e.what()));
          }
          if (r.tau_s > tau_max) {
            tau_max = r.tau_s;
            delay_of_max = r.delay_s;
          }
          axes.push_back({{"axis", kAxisNames[a]},
                          {"step_A", stepped[a] - start[a]},
                          {"tau_s", r.tau_s},
                          {"tau_sigma_s", r.tau_sigma_s},
                          {"delay_s", r.delay_s},
                          {"delay_sigma_s", r.delay_sigma_s},
                          {"amplitude_nT", r.amplitude_nT},
                          {"amplitude_sigma_nT", r.amplitude_sigma_nT},
                          {"residual_rms_nT", r.residual_rms_nT},
                          {"samples", r.samples}});
          co_await collect(ref, 10, timeout_s);  // the way back, before the next axis
        }
        identified_tau_delay_s_ = std::pair{tau_max, delay_of_max};
        const std::string id =
            fmt::format("identify-{}", facility_.coil_calibrations.changes().size() + 1);
        json details{
            {"axes", axes}, {"tau_s", tau_max}, {"delay_s", delay_of_max}, {"magnetometer", ref}};
        const CoilChange& change =
            facility_.coil_calibrations.record("identify", id, coil, coil, details);
        spdlog::warn("coil.identify {}: tau {:.4g} s, delay {:.3g} s (slowest axis)", id, tau_max,
                     delay_of_max);
        co_return json{{"identify_id", id}, {"version", change.version}, {"axes", axes},
                       {"tau_s", tau_max},  {"delay_s", delay_of_max},   {"magnetometer", ref}};
      });

  d.add("coil.apply", [this](SessionContext& session, const json& params) {
    Params p(params);
    const std::string id = p.require_string("calibration_id", 64);
    p.finish();
    auto claim = require_control(session);
    const CoilCalibration* cal = unwrap(facility_.coil_calibrations.find(id));
    json switched = switch_coil("apply", id, cal->system);
    claim.commit();
    return switched;
  });
  d.add("coil.revert", [this](SessionContext& session, const json& params) {
    Params p(params);
    const std::string id = p.require_string("calibration_id", 64);
    p.finish();
    auto claim = require_control(session);
    json switched = switch_coil("revert", id, unwrap(facility_.coil_calibrations.before(id)));
    claim.commit();
    return switched;
  });
  d.add("coil.history", [this](SessionContext&, const json& params) {
    Params p(params);
    p.finish();
    json changes = json::array();
    for (const auto& c : facility_.coil_calibrations.changes()) {
      changes.push_back({{"version", c.version}, {"action", c.action}, {"calibration_id", c.calibration_id},
                         {"at", iso_time(c.at)}, {"previous", to_json(c.previous)}, {"coil", to_json(c.next)}});
      if (!c.details.is_null()) changes.back()["details"] = c.details;
    }
    return json{{"changes", changes},
                {"coil", to_json(facility_.controller.coil())},
                {"file", facility_.coil_calibrations.history_file().string()}};
  });
}

json Api::switch_coil(const std::string& action, const std::string& id, const model::CoilSystem& next) {
  const model::CoilSystem previous = facility_.controller.coil();
  unwrap(facility_.controller.replace_coil(next));
  const CoilChange& change = facility_.coil_calibrations.record(action, id, previous, next);
  const auto& s = next.scale_nT_per_A();
  const auto& t = next.triad();
  const std::string audit = fmt::format(
      "coil {} {} (version {}): scale_nT_per_A=[{:.10g}, {:.10g}, {:.10g}] gamma1={:.10g} xi1={:.10g} xi2={:.10g} (rad) "
      "background_nT=[{:.10g}, {:.10g}, {:.10g}]",
      action, id, change.version, s[0], s[1], s[2], t.gamma1(), t.xi1(), t.xi2(), next.background_nT()[0],
      next.background_nT()[1], next.background_nT()[2]);
  facility_.log.annotate(audit);
  spdlog::warn("{}", audit);
  const Status status = facility_.controller.status();
  Vec3 commanded;
  for (int a = 0; a < 3; ++a) commanded[a] = status.axes[a].commanded_A;
  return json{{"version", change.version},
              {"action", action},
              {"calibration_id", id},
              {"coil", to_json(next)},
              {"previous", to_json(previous)},
              {"target_nT", optional_vec(status.target_nT)},
              {"commanded_A", vec_json(commanded)}};
}

}  // namespace coil::daemon
