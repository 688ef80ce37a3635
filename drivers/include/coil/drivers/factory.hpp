// The one place where a config driver name becomes a driver kind, and a kind an implementation.
#pragma once

#include <memory>
#include <optional>
#include <span>
#include <string_view>

#include "coil/drivers/current_source.hpp"
#include "coil/drivers/magnetometer.hpp"
#include "coil/drivers/settings.hpp"

namespace coil::drivers {

namespace sim {
class SimulatedFacility;
}

/// What a current-source driver speaks: it decides the settings alternative it takes.
enum class SourceProtocol { simulated, modbus, scpi };
/// What a magnetometer driver speaks: line_stream and scpi both take LineMagnetometerSettings,
/// scpi with a query, line_stream without.
enum class MagnetometerProtocol { simulated, line_stream, scpi };
/// How a driver reaches its device: in_process takes no Link, tcp a TcpEndpoint, serial a
/// SerialLine.
enum class Transport { in_process, tcp, serial };

/// One row of the driver table: a driver, its config name (public contract), what it speaks
/// and how it is linked.
template <class Driver, class Protocol>
struct DriverKind {
  std::string_view name;
  Driver driver;
  Protocol protocol;
  Transport transport;
};
using CurrentSourceDriverKind = DriverKind<CurrentSourceDriver, SourceProtocol>;
using MagnetometerDriverKind = DriverKind<MagnetometerDriver, MagnetometerProtocol>;

/// The table row of a driver.
const CurrentSourceDriverKind& kind_of(CurrentSourceDriver driver) noexcept;
const MagnetometerDriverKind& kind_of(MagnetometerDriver driver) noexcept;

/// The config name of a driver, e.g. "modbus-tcp".
std::string_view to_string(CurrentSourceDriver driver) noexcept;
std::string_view to_string(MagnetometerDriver driver) noexcept;

/// The driver names the config accepts, in table order.
std::span<const std::string_view> current_source_driver_names() noexcept;
std::span<const std::string_view> magnetometer_driver_names() noexcept;

/// The driver a config name selects; nullopt for a name not in the table.
std::optional<CurrentSourceDriver> find_current_source_driver(std::string_view name) noexcept;
std::optional<MagnetometerDriver> find_magnetometer_driver(std::string_view name) noexcept;

/// Build a current source. `facility` must be non-null for driver "simulated".
/// \throws std::invalid_argument for settings or a link that do not match the driver.
std::unique_ptr<CurrentSource> make_current_source(const CurrentSourceConfig& config,
                                                   sim::SimulatedFacility* facility);

/// Build a magnetometer. `facility` must be non-null for driver "simulated".
/// \throws std::invalid_argument for settings, a link or a query that do not match the driver.
std::unique_ptr<Magnetometer> make_magnetometer(const MagnetometerConfig& config,
                                                sim::SimulatedFacility* facility);

}  // namespace coil::drivers
