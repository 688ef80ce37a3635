// The driver factory: the one table that maps config driver names to driver kinds, and the
// implementation each kind selects.
#include "coil/drivers/factory.hpp"

#include <algorithm>
#include <array>
#include <cstddef>
#include <stdexcept>
#include <string>
#include <variant>

#include "coil/drivers/line_magnetometer.hpp"
#include "coil/drivers/modbus_current_source.hpp"
#include "coil/drivers/scpi_current_source.hpp"
#include "coil/drivers/sim/drivers.hpp"

namespace coil::drivers {
namespace {

// Rows in enum order (kind_of indexes them), listed in the order config messages name them.
constexpr std::array<CurrentSourceDriverKind, 5> kCurrentSourceDrivers{{
    {"simulated", CurrentSourceDriver::simulated, SourceProtocol::simulated, Transport::in_process},
    {"modbus-tcp", CurrentSourceDriver::modbus_tcp, SourceProtocol::modbus, Transport::tcp},
    {"modbus-rtu", CurrentSourceDriver::modbus_rtu, SourceProtocol::modbus, Transport::serial},
    {"scpi-serial", CurrentSourceDriver::scpi_serial, SourceProtocol::scpi, Transport::serial},
    {"scpi-tcp", CurrentSourceDriver::scpi_tcp, SourceProtocol::scpi, Transport::tcp},
}};
constexpr std::array<MagnetometerDriverKind, 5> kMagnetometerDrivers{{
    {"simulated", MagnetometerDriver::simulated, MagnetometerProtocol::simulated,
     Transport::in_process},
    {"stream-serial", MagnetometerDriver::stream_serial, MagnetometerProtocol::line_stream,
     Transport::serial},
    {"stream-tcp", MagnetometerDriver::stream_tcp, MagnetometerProtocol::line_stream,
     Transport::tcp},
    {"scpi-serial", MagnetometerDriver::scpi_serial, MagnetometerProtocol::scpi, Transport::serial},
    {"scpi-tcp", MagnetometerDriver::scpi_tcp, MagnetometerProtocol::scpi, Transport::tcp},
}};

template <class Row, std::size_t N>
constexpr bool indexed_by_driver(const std::array<Row, N>& table) {
  for (std::size_t i = 0; i < N; ++i) {
    if (static_cast<std::size_t>(table[i].driver) != i) return false;
  }
  return true;
}
static_assert(indexed_by_driver(kCurrentSourceDrivers));
static_assert(indexed_by_driver(kMagnetometerDrivers));

template <class Row, std::size_t N>
constexpr std::array<std::string_view, N> names_of(const std::array<Row, N>& table) {
  std::array<std::string_view, N> names{};
  for (std::size_t i = 0; i < N; ++i) names[i] = table[i].name;
  return names;
}
constexpr auto kCurrentSourceDriverNames = names_of(kCurrentSourceDrivers);
constexpr auto kMagnetometerDriverNames = names_of(kMagnetometerDrivers);

template <class Row, std::size_t N>
auto find_driver(const std::array<Row, N>& table, std::string_view name)
    -> std::optional<decltype(Row::driver)> {
  const auto row =
      std::find_if(table.begin(), table.end(), [name](const Row& r) { return r.name == name; });
  if (row == table.end()) return std::nullopt;
  return row->driver;
}

template <class Settings, class Kind, class Variant>
const Settings& require(const std::string& name, const Kind& kind, const Variant& settings) {
  const auto* s = std::get_if<Settings>(&settings);
  if (s == nullptr) {
    throw std::invalid_argument(name + ": settings do not match driver \"" +
                                std::string(kind.name) + "\"");
  }
  return *s;
}

template <class Kind>
void require_link(const std::string& name, const Kind& kind, const Link& link) {
  const bool tcp = kind.transport == Transport::tcp;
  if (tcp != std::holds_alternative<TcpEndpoint>(link)) {
    throw std::invalid_argument(name + ": driver \"" + std::string(kind.name) + "\" needs " +
                                (tcp ? "host/port" : "a serial device"));
  }
}

sim::SimulatedFacility& require_facility(const std::string& name, sim::SimulatedFacility* f) {
  if (f == nullptr) throw std::invalid_argument(name + ": driver \"simulated\" needs a simulation");
  return *f;
}

}  // namespace

const CurrentSourceDriverKind& kind_of(CurrentSourceDriver driver) noexcept {
  return kCurrentSourceDrivers[static_cast<std::size_t>(driver)];
}

const MagnetometerDriverKind& kind_of(MagnetometerDriver driver) noexcept {
  return kMagnetometerDrivers[static_cast<std::size_t>(driver)];
}

std::string_view to_string(CurrentSourceDriver driver) noexcept { return kind_of(driver).name; }

std::string_view to_string(MagnetometerDriver driver) noexcept { return kind_of(driver).name; }

std::span<const std::string_view> current_source_driver_names() noexcept {
  return kCurrentSourceDriverNames;
}

std::span<const std::string_view> magnetometer_driver_names() noexcept {
  return kMagnetometerDriverNames;
}

std::optional<CurrentSourceDriver> find_current_source_driver(std::string_view name) noexcept {
  return find_driver(kCurrentSourceDrivers, name);
}

std::optional<MagnetometerDriver> find_magnetometer_driver(std::string_view name) noexcept {
  return find_driver(kMagnetometerDrivers, name);
}

std::unique_ptr<CurrentSource> make_current_source(const CurrentSourceConfig& config,
                                                   sim::SimulatedFacility* facility) {
  const CurrentSourceDriverKind& kind = kind_of(config.driver);
  switch (kind.protocol) {
    case SourceProtocol::simulated:
      require<SimulatedSourceSettings>(config.name, kind, config.settings);
      return sim::make_simulated_current_source(config, require_facility(config.name, facility));
    case SourceProtocol::modbus: {
      const auto& s = require<ModbusSettings>(config.name, kind, config.settings);
      require_link(config.name, kind, s.link);
      return std::make_unique<ModbusCurrentSource>(config.name, s);
    }
    case SourceProtocol::scpi: {
      const auto& s = require<ScpiSettings>(config.name, kind, config.settings);
      require_link(config.name, kind, s.link);
      return std::make_unique<ScpiCurrentSource>(config.name, s);
    }
  }
  throw std::invalid_argument(config.name + ": not a current-source driver");
}

std::unique_ptr<Magnetometer> make_magnetometer(const MagnetometerConfig& config,
                                                sim::SimulatedFacility* facility) {
  const MagnetometerDriverKind& kind = kind_of(config.driver);
  if (kind.protocol == MagnetometerProtocol::simulated) {
    require<SimulatedMagnetometerSettings>(config.name, kind, config.settings);
    return sim::make_simulated_magnetometer(config, require_facility(config.name, facility));
  }
  const auto& s = require<LineMagnetometerSettings>(config.name, kind, config.settings);
  require_link(config.name, kind, s.link);
  const bool scpi = kind.protocol == MagnetometerProtocol::scpi;
  if (scpi && s.query.empty()) {
    throw std::invalid_argument(config.name + ": driver \"" + std::string(kind.name) +
                                "\" needs a query");
  }
  if (!scpi && !s.query.empty()) {
    throw std::invalid_argument(config.name + ": driver \"" + std::string(kind.name) +
                                "\" streams; it takes no query");
  }
  return std::make_unique<LineMagnetometer>(config.name, s);
}

std::string_view to_string(Errc code) noexcept {
  switch (code) {
    case Errc::timeout: return "timeout";
    case Errc::not_connected: return "not_connected";
    case Errc::io_error: return "io_error";
    case Errc::protocol_error: return "protocol_error";
    case Errc::device_exception: return "device_exception";
    case Errc::device_fault: return "device_fault";
    case Errc::invalid_argument: return "invalid_argument";
    case Errc::out_of_range: return "out_of_range";
  }
  return "unknown";
}

std::string_view to_string(SampleQuality q) noexcept {
  switch (q) {
    case SampleQuality::valid: return "valid";
    case SampleQuality::invalid: return "invalid";
    case SampleQuality::overload: return "overload";
  }
  return "unknown";
}

}  // namespace coil::drivers
