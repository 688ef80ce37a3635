// calibration.fit {method: coil-scalar | coil-vector}, coil.apply, coil.revert, coil.history.
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include "coil/daemon/api.hpp"
#include "coil/daemon/json.hpp"
#include "coil/model/coil_fit.hpp"
#include "coil/protocol/errors.hpp"
#include "coil/protocol/params.hpp"
#include "errors.hpp"

namespace coil::daemon {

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

/// Points measured on a shell (zero-field points track the background, not the coils), with
/// the currents the coils carried: read back where every axis was read, else as commanded.
template <class Make>
auto shell_points(const std::vector<SweepPoint>& sweep, Make make) {
  std::vector<decltype(make(sweep.front(), Vec3()))> points;
  std::vector<std::size_t> index;
  for (const auto& p : sweep) {
    if (p.zero || p.count == 0) continue;
    points.push_back(make(p, p.readback_A.value_or(p.commanded_A)));
    index.push_back(p.index);
  }
  return std::pair{std::move(points), std::move(index)};
}

[[noreturn]] void refuse_fit(const std::exception& e, std::size_t points) {
  throw RpcError(ErrorCode::invalid_state, fmt::format("the fit was refused: {}", e.what()), json{{"points", points}});
}

}  // namespace

json Api::fit_coil(model::CoilFitMethod method_id, std::uint64_t sweep_id) {
  const std::string method(model::to_string(method_id));
  const SweepResult sweep = unwrap(facility_.sweeps.result(sweep_id));
  const auto& entry = magnetometer_entry(sweep.request.magnetometer, "/params/sweep_id");
  const model::CoilSystem& configured = facility_.controller.coil();
  json out{{"method", method}, {"sweep_id", sweep_id}, {"magnetometer", entry.device.name},
           {"coil_before", to_json(configured)}};
  std::optional<model::CoilSystem> fitted;
  if (method_id == model::CoilFitMethod::coil_scalar) {
    if (entry.kind != config::MagnetometerKind::scalar) {
      throw RpcError::invalid_params(
          fmt::format("sweep {} measured with {}, a vector magnetometer; coil-scalar needs a scalar one",
                      sweep_id, entry.device.name),
          "/params/method");
    }
    auto [points, index] = shell_points(sweep.points, [](const SweepPoint& p, const Vec3& currents) {
      return model::CoilScalarPoint{currents, p.eu_mean[0]};
    });
    try {
      const auto fit = model::fit_coil_scalar(points, configured);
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
    auto [points, index] = shell_points(sweep.points, [&cal](const SweepPoint& p, const Vec3& currents) {
      return model::CoilVectorPoint{currents, cal.field_from_output(p.eu_mean)};
    });
    try {
      const auto fit = model::fit_coil_vector(points, {}, configured.scale_nT_per_A());
      if (!fit.decomposition) {
        throw model::FitRefused("the coil matrix does not factor into axes and scales: " + fit.decomposition_note);
      }
      fitted = fit.decomposition->system();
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
                  {"values", named_values(model::report_values(fit))}});
    } catch (const model::ModelError& e) {
      refuse_fit(e, points.size());
    }
  }
  out["coil"] = to_json(*fitted);
  const CoilCalibration& stored = facility_.coil_calibrations.add(method, sweep_id, *fitted, out);
  return stored.result;
}

void Api::add_coil_methods(protocol::Dispatcher& d) {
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
