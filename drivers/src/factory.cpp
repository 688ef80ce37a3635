// The driver factory: the one place where a config `driver` name selects an implementation.
#include "coil/drivers/factory.hpp"

#include <array>
#include <stdexcept>
#include <string>
#include <variant>

#include "coil/drivers/line_magnetometer.hpp"
#include "coil/drivers/modbus_current_source.hpp"
#include "coil/drivers/scpi_current_source.hpp"
#include "coil/drivers/sim/drivers.hpp"

namespace coil::drivers {
namespace {

constexpr std::array<std::string_view, 5> kCurrentSourceDrivers{
    "simulated", "modbus-tcp", "modbus-rtu", "scpi-serial", "scpi-tcp"};
constexpr std::array<std::string_view, 5> kMagnetometerDrivers{
    "simulated", "stream-serial", "stream-tcp", "scpi-serial", "scpi-tcp"};

// Which link a driver name demands: names ending in "-tcp" take a TcpEndpoint, the others
// (-rtu, -serial) a SerialLine.
template <class Settings>
const Settings& require(const std::string& name, const std::string& driver,
                        const std::variant<SimulatedSourceSettings, ModbusSettings, ScpiSettings>& v) {
  const auto* s = std::get_if<Settings>(&v);
  if (s == nullptr) throw std::invalid_argument(name + ": settings do not match driver \"" + driver + "\"");
  return *s;
}

void require_link(const std::string& name, const std::string& driver, const Link& link) {
  const bool tcp_driver = driver.ends_with("-tcp");
  if (tcp_driver != std::holds_alternative<TcpEndpoint>(link)) {
    throw std::invalid_argument(name + ": driver \"" + driver + "\" needs " +
                                (tcp_driver ? "host/port" : "a serial device"));
  }
}

sim::SimulatedFacility& require_facility(const std::string& name, sim::SimulatedFacility* f) {
  if (f == nullptr) throw std::invalid_argument(name + ": driver \"simulated\" needs a simulation");
  return *f;
}

}  // namespace

std::span<const std::string_view> current_source_driver_names() noexcept {
  return kCurrentSourceDrivers;
}

std::span<const std::string_view> magnetometer_driver_names() noexcept {
  return kMagnetometerDrivers;
}

std::unique_ptr<CurrentSource> make_current_source(const CurrentSourceConfig& config,
                                                   sim::SimulatedFacility* facility) {
  const std::string& d = config.driver;
  if (d == "simulated") {
    require<SimulatedSourceSettings>(config.name, d, config.settings);
    return sim::make_simulated_current_source(config, require_facility(config.name, facility));
  }
  if (d == "modbus-tcp" || d == "modbus-rtu") {
    const auto& s = require<ModbusSettings>(config.name, d, config.settings);
    require_link(config.name, d, s.link);
    return std::make_unique<ModbusCurrentSource>(config.name, s);
  }
  if (d == "scpi-tcp" || d == "scpi-serial") {
    const auto& s = require<ScpiSettings>(config.name, d, config.settings);
    require_link(config.name, d, s.link);
    return std::make_unique<ScpiCurrentSource>(config.name, s);
  }
  throw std::invalid_argument(config.name + ": unknown current-source driver \"" + d + "\"");
}

std::unique_ptr<Magnetometer> make_magnetometer(const MagnetometerConfig& config,
                                                sim::SimulatedFacility* facility) {
  const std::string& d = config.driver;
  if (d == "simulated") {
    if (!std::holds_alternative<SimulatedMagnetometerSettings>(config.settings)) {
      throw std::invalid_argument(config.name + ": settings do not match driver \"simulated\"");
    }
    return sim::make_simulated_magnetometer(config, require_facility(config.name, facility));
  }
  const bool stream = d == "stream-tcp" || d == "stream-serial";
  const bool scpi = d == "scpi-tcp" || d == "scpi-serial";
  if (!stream && !scpi) {
    throw std::invalid_argument(config.name + ": unknown magnetometer driver \"" + d + "\"");
  }
  const auto* s = std::get_if<LineMagnetometerSettings>(&config.settings);
  if (s == nullptr) {
    throw std::invalid_argument(config.name + ": settings do not match driver \"" + d + "\"");
  }
  require_link(config.name, d, s->link);
  if (scpi && s->query.empty()) {
    throw std::invalid_argument(config.name + ": driver \"" + d + "\" needs a query");
  }
  if (stream && !s->query.empty()) {
    throw std::invalid_argument(config.name + ": driver \"" + d + "\" streams; it takes no query");
  }
  return std::make_unique<LineMagnetometer>(config.name, *s);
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
