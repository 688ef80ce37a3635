// What coil-sim serves for a config: one server per networked device entry.
#include <stdexcept>

#include "coil/drivers/sim/facility.hpp"
#include "coil/sim_servers/servers.hpp"

namespace coil::drivers::sim {

ServedFacility serve(const std::vector<CurrentSourceConfig>& sources,
                     const std::vector<MagnetometerConfig>& magnetometers,
                     SimulatedFacility& facility) {
  ServedFacility out;
  for (const CurrentSourceConfig& c : sources) {
    out.source_axes[c.name] = c.axes;
    const bool modbus = c.driver == "modbus-tcp" || c.driver == "modbus-rtu";
    if (const auto* m = std::get_if<ModbusSettings>(&c.settings); modbus && m) {
      out.servers.push_back(make_modbus_server(c.name, *m, c.axes, facility));
    } else if (const auto* s = std::get_if<ScpiSettings>(&c.settings);
               (c.driver == "scpi-tcp" || c.driver == "scpi-serial") && s) {
      if (c.axes.size() != 1)
        throw std::invalid_argument(c.name + ": an SCPI source drives exactly one axis");
      out.servers.push_back(make_scpi_server(c.name, *s, c.axes.front(), facility));
    } else {
      out.skipped.push_back(c.name + ": driver " + c.driver + " is not served by coil-sim");
    }
  }
  for (const MagnetometerConfig& m : magnetometers) {
    std::string sensor = m.name;
    if (const auto* s = std::get_if<SimulatedMagnetometerSettings>(&m.settings);
        s && !s->model.empty())
      sensor = s->model;
    out.magnetometer_sensors[m.name] = sensor;
    const auto* line = std::get_if<LineMagnetometerSettings>(&m.settings);
    if (!line || m.driver == "simulated") {
      out.skipped.push_back(m.name + ": driver " + m.driver + " is not served by coil-sim");
    } else if (!facility.has_magnetometer(sensor)) {
      out.skipped.push_back(m.name + ": no simulation.magnetometers entry named " + sensor);
    } else {
      out.servers.push_back(make_stream_server(m.name, *line, sensor, facility));
    }
  }
  return out;
}

}  // namespace coil::drivers::sim
