// The simulation section: the truth the simulated facility obeys.
#include <cmath>
#include <cstdint>
#include <limits>
#include <string>

#include <Eigen/LU>

#include "sections.hpp"

namespace coil::config::detail {

namespace {

using drivers::sim::InjectedFaults;
using drivers::sim::SensorModel;
using drivers::sim::SimMagnetometerSettings;

void read_faults(const Node& node, InjectedFaults& faults) {
  Object obj(node,
             "an object { disconnected, stall_s, modbus_exception, readback_frozen, "
             "overload, status_bits }");
  read(obj, "disconnected", faults.disconnected);
  read(obj, "stall_s", faults.stall_s, NumberRule::between(0, 3600));
  read(obj, "modbus_exception", faults.modbus_exception, NumberRule::integer_between(0, 255));
  read(obj, "readback_frozen", faults.readback_frozen);
  read(obj, "overload", faults.overload);
  if (auto n = obj.get("status_bits")) {
    if (auto v = n->unsigned_integer(0xFFFFFFFFu))
      faults.status_bits = static_cast<std::uint32_t>(*v);
  }
  obj.finish();
}

void read_disturbance(const Node& node, drivers::sim::BackgroundDisturbance& d) {
  using Kind = drivers::sim::BackgroundDisturbance::Kind;
  Object obj(node, "an object { kind: \"sine\", amplitude_nT, period_s } or "
                   "{ kind: \"step\", at_s, delta_nT }");
  if (!obj.valid()) return;
  auto kind_node = obj.require("kind", "sine, step");
  const auto kind = kind_node ? choose(*kind_node, {std::pair{std::string_view("sine"), Kind::sine},
                                                    std::pair{std::string_view("step"), Kind::step}})
                              : std::nullopt;
  if (!kind) {
    obj.accept_rest();
    return;
  }
  d.kind = *kind;
  if (d.kind == Kind::sine) {
    if (auto v = require_vec3(obj, "amplitude_nT", NumberRule::finite())) d.amplitude_nT = *v;
    if (auto n = obj.require("period_s", "> 0, s")) {
      if (auto v = n->number(NumberRule::positive())) d.period_s = *v;
    }
  } else {
    if (auto v = require_vec3(obj, "delta_nT", NumberRule::finite())) d.delta_nT = *v;
    if (auto n = obj.require("at_s", ">= 0, s after the start")) {
      if (auto v = n->number(NumberRule::non_negative())) d.at_s = *v;
    }
  }
  obj.finish();
}

void read_sim_magnetometer(const Node& node, SimMagnetometerSettings& sensor) {
  Object obj(node, "an object { model, p, gamma1, xi1, xi2, unit, offsets_nT, … }");
  if (!obj.valid()) return;
  if (auto n = obj.get("model")) {
    auto model = choose(*n, {std::pair{std::string_view("lower"), SensorModel::lower},
                             std::pair{std::string_view("upper"), SensorModel::upper},
                             std::pair{std::string_view("matrix"), SensorModel::matrix},
                             std::pair{std::string_view("scalar"), SensorModel::scalar}});
    if (!model) {
      obj.accept_rest();
      return;
    }
    sensor.model = *model;
  }
  if (sensor.model == SensorModel::scalar) {
    // |B| only: no response to describe, just where it cannot measure.
    read(obj, "dead_zone_deg", sensor.dead_zone_deg, NumberRule::between(0, 90));
  } else if (sensor.model == SensorModel::matrix) {
    if (auto n = obj.get("matrix")) {
      if (auto m = n->mat3(NumberRule::finite())) {
        if (invertible(*m)) {
          sensor.matrix = *m;
        } else {
          n->fail("is singular", "an invertible 3×3 matrix");
        }
      }
    }
  } else {
    read(obj, "p", sensor.p, NumberRule::nonzero_finite());
    const bool angles = obj.has("gamma1") || obj.has("xi1") || obj.has("xi2");
    double gamma1 = 0.0, xi1 = 0.0, xi2 = 0.0;
    read(obj, "gamma1", gamma1, NumberRule::finite());
    read(obj, "xi1", xi1, NumberRule::finite());
    read(obj, "xi2", xi2, NumberRule::finite());
    if (auto unit = read_angle_unit(obj, angles)) {
      sensor.gamma1 = model::to_rad(gamma1, *unit);
      sensor.xi1 = model::to_rad(xi1, *unit);
      sensor.xi2 = model::to_rad(xi2, *unit);
    }
  }
  if (sensor.model != SensorModel::scalar) read(obj, "offsets_nT", sensor.offsets_nT, NumberRule::finite());
  read(obj, "rotation_arcsec", sensor.rotation_arcsec, NumberRule::finite());
  read(obj, "noise_nT", sensor.noise_nT, NumberRule::non_negative());
  read(obj, "rate_hz", sensor.rate_hz, NumberRule::positive_up_to(100000));
  read(obj, "range_nT", sensor.range_nT, NumberRule::positive());
  if (auto n = sensor.model == SensorModel::scalar ? std::nullopt : obj.get("quadratic")) {
    if (auto planes = n->elements(3, "[3 × [3 × [3 numbers]]], nT⁻¹: EU_k += Bᵀ·quadratic[k]·B")) {
      std::array<model::Mat3, 3> quadratic;
      bool ok = true;
      for (std::size_t k = 0; k < 3; ++k) {
        if (auto m = (*planes)[k].mat3(NumberRule::finite())) {
          quadratic[k] = *m;
        } else {
          ok = false;
        }
      }
      if (ok) sensor.quadratic = quadratic;
    }
  }
  read(obj, "temperature_C", sensor.temperature_C, NumberRule::between(-273.15, 1000));
  read(obj, "temperature_coeff_ppm_per_C", sensor.temperature_coeff_ppm_per_C,
       NumberRule::finite());
  if (auto n = obj.get("faults")) read_faults(*n, sensor.faults);
  obj.finish();
}

}  // namespace

bool invertible(const model::Mat3& matrix) {
  const double size = matrix.norm();
  return std::abs(matrix.determinant()) > 1e-12 * size * size * size;
}

void read_simulation(const Node& node, const CoilConfig& coil,
                     drivers::sim::SimulationSettings& simulation) {
  Object obj(node, "an object { seed, coil, background_nT, sources, magnetometers, … }");
  drivers::sim::SimCoilTruth truth{coil.scale_nT_per_A, coil.triad.gamma1(), coil.triad.xi1(),
                                   coil.triad.xi2()};
  if (auto n = obj.get("seed")) {
    if (auto v = n->unsigned_integer(std::numeric_limits<std::uint64_t>::max())) {
      simulation.seed = *v;
    }
  }
  if (auto n = obj.get("coil")) {
    Object truth_obj(*n, "an object { scale_nT_per_A, axes }");
    read(truth_obj, "scale_nT_per_A", truth.scale_nT_per_A, NumberRule::nonzero_finite());
    if (auto axes = truth_obj.get("axes")) {
      if (auto triad = read_axes(*axes, nullptr)) {
        truth.gamma1 = triad->gamma1();
        truth.xi1 = triad->xi1();
        truth.xi2 = triad->xi2();
      }
    }
    truth_obj.finish();
  }
  simulation.coil = truth;
  simulation.background_nT = coil.background_nT;
  read(obj, "background_nT", simulation.background_nT, NumberRule::finite());
  read(obj, "background_drift_nT_per_s", simulation.background_drift_nT_per_s,
       NumberRule::finite());
  read(obj, "background_noise_nT", simulation.background_noise_nT, NumberRule::non_negative());
  if (auto n = obj.get("background_disturbances")) {
    if (auto list = n->elements(std::nullopt, "an array of { kind: \"sine\"|\"step\", … }")) {
      for (const auto& element : *list) read_disturbance(element, simulation.background_disturbances.emplace_back());
    }
  }
  read(obj, "coil_time_constant_s", simulation.coil_time_constant_s, NumberRule::between(0, 3600));
  if (auto n = obj.get("sources")) {
    Object sources(*n,
                   "an object { range_A, resolution_A, noise_A, compliance_V, "
                   "response_timeout_s }");
    auto& s = simulation.sources;
    read(sources, "range_A", s.range_A, NumberRule::positive());
    read(sources, "resolution_A", s.resolution_A, NumberRule::non_negative());
    read(sources, "noise_A", s.noise_A, NumberRule::non_negative());
    read(sources, "compliance_V", s.compliance_V, NumberRule::non_negative());
    read(sources, "response_timeout_s", s.response_timeout_s, NumberRule::positive_up_to(3600));
    sources.finish();
  }
  if (auto n = obj.get("source_faults")) {
    if (auto list = n->elements(3, "[3 fault objects], one per coil axis x, y, z")) {
      for (std::size_t i = 0; i < 3; ++i) read_faults((*list)[i], simulation.source_faults[i]);
    }
  }
  if (auto n = obj.get("magnetometers")) {
    Object sensors(*n, "an object { NAME: { model, … }, … }");
    if (sensors.valid()) {
      for (const auto& [name, value] : n->value().items()) {
        auto child = sensors.get(name);
        read_sim_magnetometer(*child, simulation.magnetometers[name]);
      }
    }
    sensors.finish();
  }
  obj.finish();
}

}  // namespace coil::config::detail
