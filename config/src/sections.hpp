// The section readers of the facility config (internal to coil_config).
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "coil/config/facility_config.hpp"
#include "coil/model/triad.hpp"
#include "coil/model/types.hpp"
#include "node.hpp"

namespace coil::config::detail {

/// The axis conventions `axes.convention` accepts, in the documented order.
const std::vector<std::string>& axes_convention_names();

/// A triad from an `axes { convention, …params, unit }` object; `convention` receives the
/// name. nullopt when anything is wrong (recorded).
std::optional<model::Triad> read_axes(const Node& node, std::string* convention);

/// Whether a response matrix is safely invertible (relative determinant above 1e-12).
bool invertible(const model::Mat3& matrix);

/// `unit`: required when `required`, else absent means rad. nullopt when invalid (recorded).
std::optional<model::AngleUnit> read_angle_unit(Object& obj, bool required);

/// The sections; each fills its part of `config` and records every problem.
void read_api(const Node& node, ApiConfig& api);
void read_coil(const Node& node, CoilConfig& coil);
void read_control(const Node& node, ControlConfig& control);
void read_policy(const Node& node, PolicyConfig& policy);

/// What the device sections leave for the cross-checks.
struct DeviceRefs {
  /// The path of the first `simulated` device, if any (it needs a `simulation` section).
  std::optional<std::string> first_simulated;
  /// Each simulated magnetometer: where its model is named, the model, and its kind, which the
  /// model must match.
  struct SimulatedModel {
    std::string path;
    std::string model;
    MagnetometerKind kind = MagnetometerKind::vector;
  };
  std::vector<SimulatedModel> simulated_models;
};

void read_current_sources(const Node& node, FacilityConfig& config, DeviceRefs& refs);
void read_magnetometers(const Node& node, FacilityConfig& config, DeviceRefs& refs);

/// `simulation`; `coil` is the calibrated coil (the truth's default).
void read_simulation(const Node& node, const CoilConfig& coil,
                     drivers::sim::SimulationSettings& simulation);

}  // namespace coil::config::detail
