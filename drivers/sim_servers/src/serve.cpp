// What coil-sim serves for a config: one server per networked device entry.
#include <stdexcept>
#include <string>
#include <variant>

#include "coil/drivers/factory.hpp"
#include "coil/drivers/sim/facility.hpp"
#include "coil/sim_servers/servers.hpp"

namespace coil::drivers::sim {

ServedFacility serve(const std::vector<CurrentSourceConfig>& sources,
                     const std::vector<MagnetometerConfig>& magnetometers,
                     SimulatedFacility& facility) {
  ServedFacility out;
  for (const CurrentSourceConfig& c : sources) {
    out.source_axes[c.name] = c.axes;
    const SourceProtocol protocol = kind_of(c.driver).protocol;
    const auto* modbus = std::get_if<ModbusSettings>(&c.settings);
    const auto* scpi = std::get_if<ScpiSettings>(&c.settings);
    if (protocol == SourceProtocol::modbus && modbus) {
      out.servers.push_back(make_modbus_server(c.name, *modbus, c.axes, facility));
    } else if (protocol == SourceProtocol::scpi && scpi) {
      if (c.axes.size() != 1)
        throw std::invalid_argument(c.name + ": an SCPI source drives exactly one axis");
      out.servers.push_back(make_scpi_server(c.name, *scpi, c.axes.front(), facility));
    } else {
      out.skipped.push_back(c.name + ": driver " + std::string(to_string(c.driver)) +
                            " is not served by coil-sim");
    }
  }
  for (const MagnetometerConfig& m : magnetometers) {
    std::string sensor = m.name;
    if (const auto* s = std::get_if<SimulatedMagnetometerSettings>(&m.settings);
        s && !s->model.empty())
      sensor = s->model;
    out.magnetometer_sensors[m.name] = sensor;
    const auto* line = std::get_if<LineMagnetometerSettings>(&m.settings);
    if (!line || kind_of(m.driver).protocol == MagnetometerProtocol::simulated) {
      out.skipped.push_back(m.name + ": driver " + std::string(to_string(m.driver)) +
                            " is not served by coil-sim");
    } else if (!facility.has_magnetometer(sensor)) {
      out.skipped.push_back(m.name + ": no simulation.magnetometers entry named " + sensor);
    } else {
      out.servers.push_back(make_stream_server(m.name, *line, sensor, facility));
    }
  }
  return out;
}

}  // namespace coil::drivers::sim
