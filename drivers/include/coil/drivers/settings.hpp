// Typed driver settings: what the config loader produces and the factory consumes.
// Nothing below the config loader sees JSON.
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <variant>
#include <vector>

namespace coil::drivers {

/// A raw TCP peer (Modbus TCP, SCPI on port 5025, a line-stream server).
struct TcpEndpoint {
  std::string host;
  std::uint16_t port = 0;
};

/// A serial line (Modbus RTU, SCPI over RS-232, a line-stream instrument).
struct SerialLine {
  std::string device;
  unsigned baud = 9600;
  char parity = 'N';  ///< 'N', 'E' or 'O'
  int data_bits = 8;
  int stop_bits = 1;
};

using Link = std::variant<TcpEndpoint, SerialLine>;

// ---- Modbus ---------------------------------------------------------------------------------

enum class RegisterTable { holding, input, coil };
enum class RegisterType { int16, uint16, int32, uint32, float32 };
enum class WordOrder { big, little };  ///< big: most significant word at `address`

/// One value in the device's register map. Engineering value = raw·scale + offset.
struct RegisterSpec {
  RegisterTable table = RegisterTable::holding;
  int address = 0;  ///< 0-based protocol address
  RegisterType type = RegisterType::int16;
  WordOrder word_order = WordOrder::big;
  double scale = 1.0;   ///< A per count (unused for coils)
  double offset = 0.0;  ///< A
};

/// The registers of one channel. Only `setpoint` is required.
struct ModbusChannel {
  RegisterSpec setpoint;
  std::optional<RegisterSpec> readback;
  std::optional<RegisterSpec> measured;
  std::optional<RegisterSpec> output;
  std::optional<RegisterSpec> status;
  std::uint32_t status_fault_mask = 0xFFFFFFFFu;  ///< status bits that mean a latched fault
};

struct ModbusSettings {
  Link link;  ///< TcpEndpoint → Modbus TCP, SerialLine → Modbus RTU
  int unit = 1;
  double response_timeout_s = 0.5;
  int retries = 1;  ///< extra attempts after a timeout before the call fails
  double reconnect_min_s = 0.5;
  double reconnect_max_s = 20.0;
  /// Modbus TCP only: send a set-point's write and its read-back (or a read-back's several reads)
  /// back to back and take the replies in order, one round trip instead of one per transaction.
  /// The protocol lets a client keep several transactions open; a server or gateway that takes
  /// only one at a time needs this off.
  bool pipeline = false;
  std::vector<ModbusChannel> channels;
};

// ---- SCPI -----------------------------------------------------------------------------------

/// Command templates; `{A}` is replaced by the current in amperes. Defaults: Kepco BOP.
struct ScpiCommands {
  std::string on_connect = "FUNC:MODE CURR";  ///< sent after *IDN?; empty = nothing
  std::string identify = "*IDN?";
  std::string set_current = "CURR {A}";
  std::string query_setpoint = "CURR?";
  std::string query_measured = "MEAS:CURR?";  ///< empty = not supported
  std::string output_on = "OUTP ON";
  std::string output_off = "OUTP OFF";
  std::string query_output = "OUTP?";         ///< empty = not supported
  std::string query_error = "SYST:ERR?";      ///< sent after every write; empty = never
};

struct ScpiSettings {
  Link link;
  ScpiCommands commands;
  std::string terminator = "\n";
  double reply_timeout_s = 1.0;
  double reconnect_min_s = 0.5;
  double reconnect_max_s = 20.0;
  /// The set-point step the instrument programs and reports, A (0: as sent).
  double resolution_A = 0.0;
};

// ---- Magnetometer line streams --------------------------------------------------------------

/// Which fields of a line hold what, and their scale to engineering units.
struct StreamColumns {
  std::array<int, 3> xyz{0, 1, 2};
  /// A total-field (scalar) instrument: |B| from this column into EU[0] (EU[1..2] are 0);
  /// `xyz` is then unused.
  std::optional<int> total;
  /// (scalar) The instrument's signal-quality figure (e.g. 0..99 of an Overhauser); a sample
  /// below `min_quality` is invalid.
  std::optional<int> quality;
  double min_quality = 0.0;
  std::optional<int> temperature;
  std::array<double, 3> scale{1.0, 1.0, 1.0};
  double temperature_scale = 1.0;
  /// Fields a well-formed line has; a line with any other count is invalid. Unset: the highest
  /// mapped column + 1 (so two lines run together, or a truncated one, never parse).
  std::optional<int> column_count;
};

/// ASCII line magnetometer: streaming (`query` empty) or SCPI query mode (`query` sent per sample).
struct LineMagnetometerSettings {
  Link link;
  std::string separator = ",";  ///< a single " " also splits on runs of blanks and tabs
  StreamColumns columns;
  std::string terminator = "\n";
  std::string query;             ///< empty: the instrument streams by itself
  std::string identify = "*IDN?";  ///< SCPI mode only
  double rate_hz = 10.0;           ///< query mode: queries per second, on a steady schedule
  std::optional<double> range_nT;  ///< |EU| beyond this on any axis → quality overload
  double reconnect_min_s = 0.5;
  double reconnect_max_s = 20.0;
};

// ---- Simulation -----------------------------------------------------------------------------

/// A current source of the in-process simulated facility; its channels drive these coil axes.
struct SimulatedSourceSettings {
  std::vector<int> axes;
};

/// A magnetometer of the in-process simulated facility: `model` names an entry of
/// `simulation.magnetometers`.
struct SimulatedMagnetometerSettings {
  std::string model;
};

// ---- What the factory takes -----------------------------------------------------------------

/// The current-source drivers; factory.hpp maps each to its config name, protocol and link.
enum class CurrentSourceDriver { simulated, modbus_tcp, modbus_rtu, scpi_serial, scpi_tcp };
/// The magnetometer drivers; factory.hpp maps each to its config name, protocol and link.
enum class MagnetometerDriver { simulated, stream_serial, stream_tcp, scpi_serial, scpi_tcp };

using CurrentSourceSettings = std::variant<SimulatedSourceSettings, ModbusSettings, ScpiSettings>;
using MagnetometerSettings = std::variant<SimulatedMagnetometerSettings, LineMagnetometerSettings>;

/// One `current_sources[]` entry: `axes[c]` is the coil axis (0..2) that channel c drives.
struct CurrentSourceConfig {
  static constexpr int kDefaultFaultBudget = 3;
  std::string name;
  CurrentSourceDriver driver = CurrentSourceDriver::simulated;
  std::vector<int> axes;
  CurrentSourceSettings settings;
  /// Transactions that may fail in a row (each with the driver's own retries) before the
  /// failure is a fault.
  int fault_budget = kDefaultFaultBudget;
};

struct MagnetometerConfig {
  std::string name;
  MagnetometerDriver driver = MagnetometerDriver::simulated;
  MagnetometerSettings settings;
};

}  // namespace coil::drivers
