// The derived description of a facility config (coild --check-config, logs).
#include <cmath>
#include <cstdio>
#include <string>
#include <variant>

#include "coil/config/load.hpp"
#include "coil/drivers/factory.hpp"
#include "coil/drivers/modbus_codec.hpp"
#include "coil/model/conventions.hpp"

namespace coil::config {

namespace {

using nlohmann::json;

constexpr const char* kAxisNames[3] = {"x", "y", "z"};

json vec(const model::Vec3& v) { return json::array({v[0], v[1], v[2]}); }

json mat(const model::Mat3& m) {
  json rows = json::array();
  for (int r = 0; r < 3; ++r) rows.push_back(json::array({m(r, 0), m(r, 1), m(r, 2)}));
  return rows;
}

json arcsec(const model::Vec3& rad) {
  return vec(model::Vec3(model::from_rad(rad[0], model::AngleUnit::arcsec),
                         model::from_rad(rad[1], model::AngleUnit::arcsec),
                         model::from_rad(rad[2], model::AngleUnit::arcsec)));
}

std::string describe_link(const drivers::Link& link) {
  if (const auto* tcp = std::get_if<drivers::TcpEndpoint>(&link)) {
    return "tcp " + tcp->host + ":" + std::to_string(tcp->port);
  }
  const auto& serial = std::get<drivers::SerialLine>(link);
  return "serial " + serial.device + " " + std::to_string(serial.baud) + " " +
         std::to_string(serial.data_bits) + serial.parity + std::to_string(serial.stop_bits);
}

json describe_triad(const model::Triad& triad) {
  json out;
  out["gamma1"] = triad.gamma1();
  out["gamma2"] = triad.gamma2();
  out["xi1"] = triad.xi1();
  out["xi2"] = triad.xi2();
  out["xi3"] = triad.xi3();
  out["U"] = mat(triad.axes());
  out["U_inv"] = mat(triad.u_inverse());
  const json d = arcsec(triad.deviations());
  out["deviations_arcsec"] = {{"d12", d[0]}, {"d13", d[1]}, {"d23", d[2]}};
  out["skew_arcsec"] = arcsec(model::Vec3(triad.gamma1(), triad.xi1(), triad.xi2()));
  try {
    json conventions = json::object();
    for (const auto& values : model::all_conventions(triad)) {
      const auto& info = model::info(values.convention);
      json parameters = json::object();
      for (int i = 0; i < 3; ++i) {
        parameters[std::string(info.parameters[static_cast<std::size_t>(i)])] =
            info.angular ? model::from_rad(values.parameters[i], model::AngleUnit::arcsec)
                         : values.parameters[i];
      }
      conventions[std::string(info.name)] = {{"parameters", parameters},
                                             {"unit", info.angular ? "arcsec" : "1"},
                                             {"column_norm_error", values.column_norm_error}};
    }
    out["conventions"] = conventions;
  } catch (const model::ModelError& e) {
    out["conventions"] = {{"error", e.what()}};
  }
  return out;
}

json describe_limits(const CoilLimits& limits) {
  json out;
  out["current_A"] = vec(limits.current_A);
  out["field_nT"] = vec(limits.field_nT);
  out["slew_A_per_s"] = vec(limits.slew_A_per_s);
  out["compliance_V"] = limits.compliance_V ? vec(*limits.compliance_V) : json(nullptr);
  out["inductance_H"] = vec(limits.inductance_H);
  out["resistance_ohm"] = vec(limits.resistance_ohm);
  return out;
}

json describe_source(const drivers::CurrentSourceConfig& source) {
  json out{{"name", source.name}, {"driver", drivers::to_string(source.driver)}};
  json axes = json::array();
  for (int axis : source.axes) axes.push_back(kAxisNames[axis]);
  out["axes"] = axes;
  if (const auto* modbus = std::get_if<drivers::ModbusSettings>(&source.settings)) {
    out["link"] = describe_link(modbus->link);
    out["unit"] = modbus->unit;
  } else if (const auto* scpi = std::get_if<drivers::ScpiSettings>(&source.settings)) {
    out["link"] = describe_link(scpi->link);
  }
  return out;
}

json describe_magnetometer(const MagnetometerEntry& entry) {
  json out{{"name", entry.device.name},
           {"driver", drivers::to_string(entry.device.driver)},
           {"role", std::string(to_string(entry.role))}};
  if (const auto* sim =
          std::get_if<drivers::SimulatedMagnetometerSettings>(&entry.device.settings)) {
    out["model"] = sim->model;
  } else {
    const auto& line = std::get<drivers::LineMagnetometerSettings>(entry.device.settings);
    out["link"] = describe_link(line.link);
    out["mode"] = line.query.empty() ? "stream" : "query";
  }
  if (entry.calibration) {
    out["calibration"] = {{"matrix_nT_per_EU", mat(entry.calibration->matrix)},
                          {"offset_EU", vec(entry.calibration->offset)}};
  } else {
    out["calibration"] = nullptr;
  }
  return out;
}

json describe_simulation(const drivers::sim::SimulationSettings& sim) {
  json out;
  out["seed"] = sim.seed;
  if (sim.coil) {
    out["coil"] = {
        {"scale_nT_per_A", vec(sim.coil->scale_nT_per_A)},
        {"skew_arcsec", arcsec(model::Vec3(sim.coil->gamma1, sim.coil->xi1, sim.coil->xi2))}};
  }
  out["background_nT"] = vec(sim.background_nT);
  out["background_drift_nT_per_s"] = vec(sim.background_drift_nT_per_s);
  out["background_noise_nT"] = sim.background_noise_nT;
  out["coil_time_constant_s"] = sim.coil_time_constant_s;
  json sensors = json::array();
  for (const auto& [name, settings] : sim.magnetometers) sensors.push_back(name);
  out["magnetometers"] = sensors;
  return out;
}

}  // namespace

AxisResolution axis_resolution(const FacilityConfig& config, const model::CoilSystem& coil) {
  AxisResolution out;
  for (int axis = 0; axis < 3; ++axis) {
    const auto& channel = config.axis_channels[static_cast<std::size_t>(axis)];
    if (channel.source >= config.current_sources.size()) continue;
    const auto& settings = config.current_sources[channel.source].settings;
    double device_step = 0.0;
    if (const auto* modbus = std::get_if<drivers::ModbusSettings>(&settings)) {
      if (channel.channel < modbus->channels.size()) {
        device_step = drivers::register_step(modbus->channels[channel.channel].setpoint);
      }
    } else if (const auto* scpi = std::get_if<drivers::ScpiSettings>(&settings)) {
      device_step = scpi->resolution_A;
    } else if (config.simulation) {
      device_step = config.simulation->sources.resolution_A;
    }
    const double step_A = std::abs(channel.calibration.gain) * device_step;
    // One count on this axis moves the centre field by this column of eq. 8 times the step.
    const double step_nT = coil.field_per_current().col(axis).norm() * step_A;
    out.setpoint_step_A[axis] = step_A;
    out.field_resolution_nT[axis] = step_nT;
    const double tolerance_nT = config.control.readback_tolerance_A
                                    ? *config.control.readback_tolerance_A *
                                          coil.field_per_current().col(axis).norm()
                                    : config.control.readback_tolerance_nT;
    if (step_nT > tolerance_nT) {
      char text[200];
      std::snprintf(text, sizeof text,
                    "axis %s: the set-point resolves %.6g A = %.3g nT, coarser than the read-back "
                    "tolerance %.3g nT; fields are reached to ±%.3g nT",
                    kAxisNames[axis], step_A, step_nT, tolerance_nT, step_nT / 2);
      out.warnings.emplace_back(text);
    }
  }
  return out;
}

json describe_coil(const model::CoilSystem& system, const CoilConfig& config) {
  json coil = describe_triad(system.triad());
  coil["convention"] = config.convention;
  coil["scale_nT_per_A"] = vec(system.scale_nT_per_A());
  coil["field_per_current_nT_per_A"] = mat(system.field_per_current());
  coil["background_nT"] = vec(system.background_nT());
  coil["limits"] = describe_limits(config.limits);
  return coil;
}

json describe(const FacilityConfig& config) {
  json out;
  out["source"] = config.source_name;
  out["hash"] = config.hash;
  out["api"] = {
      {"listen", config.api.listen},
      {"http_listen", config.api.http_listen ? json(*config.api.http_listen) : json(nullptr)},
      {"http_hosts", config.api.http_hosts},
      {"token", config.api.token.has_value()},
      {"max_clients", config.api.max_clients},
      {"max_line_bytes", config.api.max_line_bytes}};
  out["data_dir"] = config.data_dir;

  out["coil"] = describe_coil(config.coil.system(), config.coil);

  const model::Vec3 tolerance_A = config.control.tolerance_A(config.coil.scale_nT_per_A);
  out["control"] = {{"tick_s", config.control.tick_s},
                    {"readback_tolerance_nT", config.control.readback_tolerance_A
                                                  ? json(nullptr)
                                                  : json(config.control.readback_tolerance_nT)},
                    {"readback_tolerance_A", {tolerance_A[0], tolerance_A[1], tolerance_A[2]}},
                    {"settle_time_s", config.control.settle_time_s},
                    {"readback_timeout_s", config.control.readback_timeout_s}};

  const AxisResolution resolution = axis_resolution(config, config.coil.system());
  json sources = json::array();
  for (const auto& source : config.current_sources) sources.push_back(describe_source(source));
  out["current_sources"] = sources;
  json axes = json::object();
  for (std::size_t axis = 0; axis < 3; ++axis) {
    const auto& channel = config.axis_channels[axis];
    axes[kAxisNames[axis]] = {
        {"source", channel.source < config.current_sources.size()
                       ? json(config.current_sources[channel.source].name)
                       : json(nullptr)},
        {"channel", channel.channel},
        {"calibration",
         {{"gain", channel.calibration.gain}, {"offset_A", channel.calibration.offset_A}}},
        {"setpoint_step_A", resolution.setpoint_step_A[static_cast<int>(axis)]},
        {"field_resolution_nT", resolution.field_resolution_nT[static_cast<int>(axis)]}};
  }
  out["axes"] = axes;
  out["warnings"] = resolution.warnings;

  json magnetometers = json::array();
  for (const auto& entry : config.magnetometers) {
    magnetometers.push_back(describe_magnetometer(entry));
  }
  out["magnetometers"] = magnetometers;
  out["policy"] = {{"on_start", std::string(to_string(config.policy.on_start))},
                   {"on_stop", std::string(to_string(config.policy.on_stop))},
                   {"on_fault", std::string(to_string(config.policy.on_fault))},
                   {"on_client_loss", std::string(to_string(config.policy.on_client_loss))}};
  out["simulation"] = config.simulation ? describe_simulation(*config.simulation) : json(nullptr);
  return out;
}

}  // namespace coil::config
