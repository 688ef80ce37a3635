// coil-sim's protocol servers: the simulated facility behind the real devices' protocols.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "coil/drivers/settings.hpp"

namespace coil::drivers::sim {

class SimulatedFacility;

/// One protocol endpoint served on its own thread. Constructing a server binds its socket or
/// opens its device (so the port is known and a bind failure throws std::runtime_error at
/// once) and starts the thread; destroying it stops the thread and closes everything.
/// Injected faults are read from the facility before every request, so they act at run time:
/// disconnected → connections closed and the endpoint refuses or ignores requests until the
/// fault clears; stall → each reply delayed by stall_s (a stream stops while it is set).
/// \note stop(), describe() and port() are thread-safe.
class Server {
 public:
  virtual ~Server() = default;
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  /// Stops the thread and closes the endpoint; idempotent.
  virtual void stop() noexcept = 0;
  /// One line for the log, e.g. "src-x: modbus-tcp on 127.0.0.1:1502 (unit 1, axes 0)".
  virtual std::string describe() const = 0;
  /// The bound TCP port (the real one when 0 was asked for); 0 for a serial endpoint.
  virtual std::uint16_t port() const = 0;

 protected:
  Server() = default;
};

/// A Modbus TCP (settings.link a TcpEndpoint) or Modbus RTU (a SerialLine: `device` is opened
/// with its baud/parity/bits, e.g. one end of a socat pty pair) slave at `settings.unit`,
/// serving settings.channels with channel c driving coil axis `axes[c]`. Register values are
/// encoded with modbus_codec exactly as the driver decodes them: setpoint and readback hold the
/// facility set-point, measured the delivered current, output 0/1, status the injected status
/// bits. A write to a setpoint (or output) register programs the facility; a set-point beyond
/// the source range is answered with exception 3 (illegal data value). An injected
/// modbus_exception answers every request with that exception code.
/// Throws std::invalid_argument for channels and axes that do not match.
std::unique_ptr<Server> make_modbus_server(const std::string& name, const ModbusSettings& settings,
                                           const std::vector<int>& axes,
                                           SimulatedFacility& facility);

/// A Kepco BOP-like SCPI instrument over TCP (settings.link a TcpEndpoint) or on a serial
/// device (a SerialLine, e.g. one end of a socat pty pair), one channel driving coil `axis`, understanding the configured ScpiCommands (`{A}` templates included, case-
/// insensitive), plus *RST and *CLS. Errors go to the queue SYST:ERR? reads:
/// -113 "Undefined header", -104 "Data type error", -222 "Data out of range", and -300
/// "Device-specific error" for every write while a modbus_exception fault is injected. Several
/// units in one line (`FUNC:MODE CURR;:VOLT 20`) are executed in turn; `VOLT x` is accepted.
/// On a serial device a disconnected fault makes the instrument silent.
std::unique_ptr<Server> make_scpi_server(const std::string& name, const ScpiSettings& settings,
                                         int axis, SimulatedFacility& facility);

/// A line-stream magnetometer over TCP or on a serial device serving simulated sensor `sensor`: with settings.query
/// empty it streams "x,y,z[,temp]" lines (configured separator, columns, column count and
/// scales; unmapped columns 0) at the sensor's rate_hz to every client; otherwise it answers
/// settings.identify and settings.query (SCPI query mode). An injected overload rails every
/// axis at ±2·range_nT. Throws std::invalid_argument for an unknown sensor.
std::unique_ptr<Server> make_stream_server(const std::string& name,
                                           const LineMagnetometerSettings& settings,
                                           const std::string& sensor, SimulatedFacility& facility);

/// The fault-injection backdoor: JSON lines over TCP, one reply line per request.
///   {"source": 0, "fault": {...}}          faults of coil axis 0 (replaces them all)
///   {"source": "src-x", "fault": {...}}    every axis of the named current source
///   {"magnetometer": "dut", "fault": {...}}  a magnetometer by config or simulation name
///   {"clear": true}                        remove every fault
///   {"get": "state"}                       set-points, delivered currents, outputs, field
/// A fault object takes disconnected, stall_s, modbus_exception, readback_frozen, overload and
/// status_bits; keys it omits are cleared. Replies {"ok": true, ...} or {"ok": false,
/// "error": "..."}. `source_axes` maps current-source names to their axes and
/// `magnetometer_sensors` magnetometer config names to simulation names.
std::unique_ptr<Server> make_backdoor(const TcpEndpoint& endpoint, SimulatedFacility& facility,
                                      std::map<std::string, std::vector<int>> source_axes,
                                      std::map<std::string, std::string> magnetometer_sensors);

/// What coil-sim serves for one config.
struct ServedFacility {
  std::vector<std::unique_ptr<Server>> servers;
  /// One line per config entry not served, and why (e.g. "scpi-serial is not served").
  std::vector<std::string> skipped;
  /// For make_backdoor: current-source names → axes, magnetometer names → simulation names.
  std::map<std::string, std::vector<int>> source_axes;
  std::map<std::string, std::string> magnetometer_sensors;
};

/// A server for every modbus-tcp, modbus-rtu, scpi-tcp and scpi-serial current source and every
/// stream-tcp, stream-serial, scpi-tcp and scpi-serial magnetometer (served from the simulation
/// magnetometer of the same name) at the entry's own endpoint or serial device. Throws std::runtime_error if an endpoint cannot be bound or opened.
ServedFacility serve(const std::vector<CurrentSourceConfig>& sources,
                     const std::vector<MagnetometerConfig>& magnetometers,
                     SimulatedFacility& facility);

}  // namespace coil::drivers::sim
