// sweep.start, sweep.status, sweep.pause, sweep.resume, sweep.cancel, sweep.result, calibration.fit.
#include <algorithm>
#include <cmath>
#include <limits>

#include <fmt/format.h>

#include "api/errors.hpp"
#include "coil/daemon/api.hpp"
#include "coil/daemon/json.hpp"
#include "coil/model/coil_fit.hpp"
#include "coil/model/directions.hpp"
#include "coil/model/drift.hpp"
#include "coil/model/fit.hpp"
#include "coil/protocol/params.hpp"

namespace coil::daemon {

using nlohmann::json;
using protocol::ErrorCode;
using protocol::Params;
using protocol::RpcError;
using protocol::SessionContext;

namespace {

constexpr std::size_t kMaxSweepPoints = 20000;

std::vector<double> read_shells(Params& p) {
  const json* raw = p.optional_raw("shells_nT");
  const std::string path = p.path("shells_nT");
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

std::vector<Vec3> read_direction_list(Params& d) {
  const json* points = d.optional_raw("points");
  const std::string path = d.path("points");
  if (!points || !points->is_array() || points->empty() || points->size() > kMaxSweepPoints) {
    throw RpcError::invalid_params("'points' must be an array of [x, y, z] directions", path);
  }
  std::vector<Vec3> dirs;
  for (std::size_t i = 0; i < points->size(); ++i) {
    const json& v = (*points)[i];
    Vec3 u;
    bool ok = v.is_array() && v.size() == 3;
    for (int k = 0; ok && k < 3; ++k) {
      ok = v[k].is_number() && std::isfinite(v[k].get<double>());
      if (ok) u[k] = v[k].get<double>();
    }
    if (!ok || u.norm() < 1e-9) {
      throw RpcError::invalid_params("a direction must be 3 finite numbers, not all zero",
                                     fmt::format("{}/{}", path, i));
    }
    dirs.push_back(u.normalized());
  }
  return dirs;
}

std::vector<Vec3> read_directions(Params& p, json& spec) {
  const json* raw = p.optional_raw("directions");
  const std::string path = p.path("directions");
  if (!raw) throw RpcError::invalid_params("missing required parameter 'directions'", path);
  if (!raw->is_object()) throw RpcError::invalid_params("'directions' must be an object", path);
  spec = *raw;
  Params d(*raw, path);
  std::string kind = d.require_string("kind", 32);
  std::vector<Vec3> dirs;
  if (kind == "fibonacci") {
    dirs = model::fibonacci_directions(static_cast<int>(d.require_int("count", 1, kMaxSweepPoints)));
  } else if (kind == "gauss-legendre") {
    dirs = model::gauss_legendre_directions(static_cast<int>(d.require_int("degree", 1, 20)));
  } else if (kind == "list") {
    dirs = read_direction_list(d);
  } else {
    throw RpcError::invalid_params(fmt::format("unknown direction kind {}; allowed: fibonacci, gauss-legendre, list",
                                               protocol::quote_bounded(kind)),
                                   d.path("kind"));
  }
  d.finish();
  return dirs;
}

std::optional<std::uint64_t> optional_sweep_id(Params& p) {
  auto id = p.optional_int("sweep_id", 1, std::numeric_limits<std::int64_t>::max());
  if (!id) return std::nullopt;
  return static_cast<std::uint64_t>(*id);
}

Vec3 vec_at(const json& j, const std::string& path) {
  if (!j.is_array() || j.size() != 3) throw RpcError::invalid_params("expected [x, y, z]", path);
  Vec3 v;
  for (int i = 0; i < 3; ++i) {
    if (!j[i].is_number() || !std::isfinite(j[i].get<double>())) {
      throw RpcError::invalid_params("expected a finite number", fmt::format("{}/{}", path, i));
    }
    v[i] = j[i].get<double>();
  }
  return v;
}

/// sweep.start's settle_s when none is given: 8 coil time constants τ = L/R (the slowest axis
/// with both configured), so that a step's exponential tail is below 4·10⁻⁴ of what is left
/// when the ramp ends; 0 without them.
double default_settle_s(const config::FacilityConfig& config) {
  const auto& l = config.coil.limits;
  double tau = 0.0;
  for (int a = 0; a < 3; ++a) {
    if (l.inductance_H[a] > 0.0 && l.resistance_ohm[a] > 0.0)
      tau = std::max(tau, l.inductance_H[a] / l.resistance_ohm[a]);
  }
  return std::min(8.0 * tau, 3600.0);
}

/// A point as sweep.result or a result file gives it (calibration.fit {points}).
SweepPoint sweep_point_from_json(const json& j, const std::string& path) {
  if (!j.is_object()) throw RpcError::invalid_params("a point must be an object", path);
  SweepPoint p;
  auto field = [&](const char* key) -> const json& {
    auto it = j.find(key);
    if (it == j.end()) throw RpcError::invalid_params(fmt::format("missing '{}'", key), path);
    return *it;
  };
  p.target_nT = vec_at(field("target_nT"), path + "/target_nT");
  p.eu_mean = vec_at(field("eu_mean"), path + "/eu_mean");
  if (auto it = j.find("eu_std"); it != j.end()) p.eu_std = vec_at(*it, path + "/eu_std");
  if (auto it = j.find("zero"); it != j.end() && it->is_boolean()) p.zero = it->get<bool>();
  if (auto it = j.find("index"); it != j.end() && it->is_number_unsigned()) p.index = it->get<std::size_t>();
  if (auto it = j.find("shell_nT"); it != j.end() && it->is_number()) p.shell_nT = it->get<double>();
  else p.shell_nT = p.target_nT.norm();
  if (auto it = j.find("field_nT"); it != j.end() && !it->is_null()) p.field_nT = vec_at(*it, path + "/field_nT");
  if (auto it = j.find("temperature_C"); it != j.end() && it->is_number()) p.temperature_C = it->get<double>();
  if (auto it = j.find("count"); it != j.end() && it->is_number_unsigned()) p.count = it->get<std::size_t>();
  if (auto it = j.find("unstable"); it != j.end() && it->is_boolean()) p.unstable = it->get<bool>();
  // The times let the drift correction work on a result file as on the sweep itself.
  auto time_at = [&](const char* key) -> std::optional<std::chrono::system_clock::time_point> {
    auto it = j.find(key);
    return it != j.end() && it->is_string() ? parse_iso_time(it->get<std::string>()) : std::nullopt;
  };
  if (auto start = time_at("t_start"), end = time_at("t_end"); start && end) {
    p.t_start = *start;
    p.t_end = *end;
  }
  return p;
}

model::FitMethod fit_method(const std::string& name) {
  if (name == "vector") return model::FitMethod::vector;
  if (name == "thin-shell") return model::FitMethod::thin_shell;
  if (name == "scalar") return model::FitMethod::scalar;
  throw RpcError::invalid_params(
      fmt::format("unknown method {}; allowed: vector, thin-shell, scalar, coil-scalar, coil-vector", protocol::quote_bounded(name)),
      "/params/method");
}

json fit_json(const std::string& method_name, const model::FitReport& report,
              const std::vector<model::FitPoint>& fit_points, const std::vector<std::size_t>& index) {
  json values = json::object();
  for (const auto& v : model::report_values(report)) values[v.name] = {{"values", v.values}, {"unit", v.unit}};
  const auto& lin = report.linear;
  json residuals = json::array();
  if (report.method == model::FitMethod::scalar) {
    const auto r = model::scalar_residuals(report, fit_points);
    for (std::size_t i = 0; i < r.size(); ++i) residuals.push_back(json::array({index[i], r[i]}));
  } else {
    const auto r = model::vector_residuals(report, fit_points);
    for (std::size_t i = 0; i < r.size(); ++i) residuals.push_back(json::array({index[i], r[i][0], r[i][1], r[i][2]}));
  }
  json covariance = json::array();
  for (Eigen::Index r = 0; r < report.covariance.rows(); ++r) {
    json row = json::array();
    for (Eigen::Index c = 0; c < report.covariance.cols(); ++c) row.push_back(report.covariance(r, c));
    covariance.push_back(std::move(row));
  }
  json out{{"method", method_name},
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
              {"covariance", covariance},
              {"covariance_parameters", report.covariance_parameters},
              {"residuals", residuals}};
  if (report.thin_shell) {
    out["degree"] = report.thin_shell->degree;
    out["degree_note"] = report.thin_shell->degree_note;
  }
  return out;
}

}  // namespace

void Api::add_sweep_methods(protocol::Dispatcher& d) {
  SweepManager& sweeps = facility_.sweeps;
  d.add("sweep.start", [this, &sweeps](SessionContext& session, const json& params) {
    Params p(params);
    SweepRequest r;
    r.shells_nT = read_shells(p);
    r.directions = read_directions(p, r.directions_spec);
    // 8 τ of the coil: the one coil.identify measured, else L/R from the config.
    const double default_settle = identified_tau_delay_s_
                                      ? std::min(8.0 * identified_tau_delay_s_->first, 3600.0)
                                      : default_settle_s(facility_.config);
    r.settle_s = p.optional_number("settle_s", 0.0, 3600.0).value_or(default_settle);
    r.samples = static_cast<std::size_t>(p.optional_int("samples", 1, 100000).value_or(10));
    r.magnetometer = p.require_string("magnetometer", 64);
    if (auto z = p.optional_int("zero_every", 1, kMaxSweepPoints)) r.zero_every = static_cast<std::size_t>(*z);
    const std::string on_end = p.optional_string("on_end", 16).value_or("hold");
    if (on_end == "zero_current") {
      r.on_end = SweepEnd::zero_current;
    } else if (on_end == "zero_field") {
      r.on_end = SweepEnd::zero_field;
    } else if (on_end != "hold") {
      throw RpcError::invalid_params(
          fmt::format("on_end {} unknown; allowed: hold, zero_current, zero_field",
                      protocol::quote_bounded(on_end)),
          p.path("on_end"));
    }
    p.finish();
    magnetometer_entry(r.magnetometer, "/params/magnetometer");
    const double settle_s = r.settle_s;
    if (r.shells_nT.size() * r.directions.size() > kMaxSweepPoints) {
      throw RpcError::invalid_params(fmt::format("more than {} points", kMaxSweepPoints), "/params/directions");
    }
    auto claim = require_control(session);
    std::uint64_t id = unwrap(sweeps.start(std::move(r)));
    claim.commit();
    return json{
        {"sweep_id", id}, {"total", unwrap(sweeps.progress(id)).total}, {"settle_s", settle_s}};
  });
  d.add("sweep.status", [&sweeps](SessionContext&, const json& params) {
    Params p(params);
    auto id = optional_sweep_id(p);
    p.finish();
    return to_json(unwrap(sweeps.progress(id)));
  });
  using Action = std::function<Outcome<>(std::optional<std::uint64_t>, std::string by)>;
  auto control_method = [this, &sweeps](Action action) {
    return [this, &sweeps, action](SessionContext& session, const json& params) {
      Params p(params);
      auto id = optional_sweep_id(p);
      p.finish();
      auto claim = require_control(session);
      unwrap(action(id, who(session)));
      claim.commit();
      return to_json(unwrap(sweeps.progress(id)));
    };
  };
  d.add("sweep.pause",
        control_method([&sweeps](auto id, std::string) { return sweeps.pause(id); }));
  d.add("sweep.resume",
        control_method([&sweeps](auto id, std::string) { return sweeps.resume(id); }));
  d.add("sweep.cancel", control_method([&sweeps](auto id, std::string by) {
          return sweeps.cancel(id, std::move(by));
        }));
  d.add("sweep.result", [&sweeps](SessionContext&, const json& params) {
    Params p(params);
    auto id = optional_sweep_id(p);
    p.finish();
    return to_json(unwrap(sweeps.result(id)));
  });
  d.add("calibration.fit", [this, &sweeps](SessionContext&, const json& params) {
    Params p(params);
    auto id = optional_sweep_id(p);
    const json* raw_points = p.optional_raw("points");
    std::string method_name = p.optional_string("method", 16).value_or("vector");
    // Absent: the highest degree the directions support (the reply's degree_note says why).
    std::optional<int> degree;
    if (auto given = p.optional_int("degree", 1, model::kMaxThinShellDegree)) degree = static_cast<int>(*given);
    // The coil fits' background drift polynomial (MATH.md §7.10); linear unless asked.
    const auto drift_order = p.optional_int("drift_order", 0, model::kMaxCoilDriftOrder);
    // Points whose stability check was exhausted are left out unless asked for.
    const bool include_unstable = p.optional_bool("include_unstable").value_or(false);
    p.finish();
    if (id.has_value() == (raw_points != nullptr)) {
      throw RpcError::invalid_params("give exactly one of 'sweep_id' and 'points'", "/params");
    }
    if (const auto coil_method = model::parse_coil_fit_method(method_name)) {
      // The coils' own fit needs the currents of every point: only a sweep of this run has them.
      if (!id) throw RpcError::invalid_params(fmt::format("{} fits a sweep: give 'sweep_id'", method_name), "/params");
      return fit_coil(*coil_method, *id, drift_order ? static_cast<int>(*drift_order) : 1,
                      include_unstable);
    }
    if (drift_order) {
      throw RpcError::invalid_params("'drift_order' is a parameter of coil-scalar and coil-vector",
                                     "/params/drift_order");
    }
    model::FitMethod method = fit_method(method_name);
    std::vector<SweepPoint> points;
    if (id) {
      points = unwrap(sweeps.points(*id));
    } else {
      if (!raw_points->is_array() || raw_points->size() > kMaxSweepPoints) {
        throw RpcError::invalid_params("'points' must be an array of sweep points", "/params/points");
      }
      for (std::size_t i = 0; i < raw_points->size(); ++i) {
        points.push_back(sweep_point_from_json((*raw_points)[i], fmt::format("/params/points/{}", i)));
      }
    }
    // Zero-field points are not on any shell: what they measure is the offset plus the
    // background's drift, which is taken out of the shell points (interpolated at their times)
    // before the fit. Points without times (a file that lacks them) are fitted as they are.
    std::vector<model::FitPoint> fit_points;
    std::vector<std::size_t> index;
    std::vector<model::TimedZero> zeros;
    std::vector<double> times_s;
    const bool timed = std::all_of(points.begin(), points.end(), [](const SweepPoint& p) {
      return p.t_start != std::chrono::system_clock::time_point{};
    });
    const auto t0 = points.empty() ? std::chrono::system_clock::time_point{} : points.front().t_start;
    auto mid_s = [&](const SweepPoint& p) {
      return std::chrono::duration<double>(p.t_start - t0 + (p.t_end - p.t_start) / 2).count();
    };
    std::size_t unstable_left_out = 0;
    for (const auto& sp : points) {
      if (sp.unstable && !include_unstable) {
        ++unstable_left_out;
        continue;
      }
      if (sp.zero) {
        if (timed) zeros.push_back({mid_s(sp), sp.eu_mean});
        continue;
      }
      fit_points.push_back({sp.field_nT.value_or(sp.target_nT), sp.eu_mean});
      times_s.push_back(mid_s(sp));
      index.push_back(sp.index);
    }
    try {
      const model::DriftCorrection drift = model::correct_drift(zeros, times_s, fit_points);
      json out = fit_json(method_name, model::fit(method, fit_points, degree), fit_points, index);
      out["drift"] = {{"zero_points", drift.zero_points},
                      {"corrected", drift.zero_points >= 2},
                      {"max_abs_drift_EU", drift.max_abs_drift_EU},
                      {"max_abs_drift_per_channel_EU", vec_json(drift.max_abs_drift_per_channel_EU)},
                      {"drift_EU", json::array()}};
      for (const auto& d : drift.drift_EU) out["drift"]["drift_EU"].push_back(vec_json(d));
      out["unstable_left_out"] = unstable_left_out;
      return out;
    } catch (const model::ModelError& e) {
      throw RpcError(ErrorCode::invalid_state, fmt::format("the fit was refused: {}", e.what()),
                     json{{"points", fit_points.size()}});
    }
  });
}

}  // namespace coil::daemon
