// The one place where a config driver name becomes an implementation.
#pragma once

#include <memory>
#include <span>
#include <string_view>

#include "coil/drivers/current_source.hpp"
#include "coil/drivers/magnetometer.hpp"
#include "coil/drivers/settings.hpp"

namespace coil::drivers {

namespace sim {
class SimulatedFacility;
}

/// The driver names the config accepts (public contract).
std::span<const std::string_view> current_source_driver_names() noexcept;
std::span<const std::string_view> magnetometer_driver_names() noexcept;

/// Build a current source. `facility` must be non-null for driver "simulated".
/// \throws std::invalid_argument for an unknown driver name or settings of the wrong kind.
std::unique_ptr<CurrentSource> make_current_source(const CurrentSourceConfig& config,
                                                   sim::SimulatedFacility* facility);

/// Build a magnetometer. `facility` must be non-null for driver "simulated".
std::unique_ptr<Magnetometer> make_magnetometer(const MagnetometerConfig& config,
                                                sim::SimulatedFacility* facility);

}  // namespace coil::drivers
