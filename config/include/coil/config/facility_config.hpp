// The validated facility configuration: what coild runs from. Nothing below the loader sees JSON.
#pragma once

#include <array>
#include <cstddef>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "coil/drivers/settings.hpp"
#include "coil/drivers/sim/settings.hpp"
#include "coil/model/coil_system.hpp"
#include "coil/model/sensor.hpp"
#include "coil/model/triad.hpp"
#include "coil/model/types.hpp"

namespace coil::config {

/// `api`: the JSON-RPC listener.
struct ApiConfig {
  /// "HOST:PORT" (IPv6 as "[::1]:7700"); port 0 = ephemeral. A non-loopback host needs a token.
  std::string listen = "127.0.0.1:7700";
  /// When set, a client must `auth` with it before anything else works. Never empty.
  std::optional<std::string> token;
  /// Simultaneous client connections, 1..1024.
  int max_clients = 16;
  /// Longest request line accepted, 256..16 MiB (also the WebSocket frame limit).
  std::size_t max_line_bytes = 65536;
  /// "HOST:PORT" of the dashboard, `/ws` and `/metrics`; absent (the default) = no HTTP. A
  /// non-loopback host needs the token, as `listen` does.
  std::optional<std::string> http_listen;
  /// Names (no port) a request's Host may carry besides a loopback literal and http_listen's
  /// host; any other Host gets 421, which defeats DNS rebinding. Each 1..253 characters of
  /// letters, digits, '.', '-' and ':' (an IPv6 literal).
  std::vector<std::string> http_hosts;
};

/// `coil.limits`: per coil axis (a single number in the file applies to all three).
struct CoilLimits {
  /// |I_i| per channel, A, > 0.
  model::Vec3 current_A = model::Vec3::Zero();
  /// |B_i| per coil-frame component of the target field, nT, > 0.
  model::Vec3 field_nT = model::Vec3::Zero();
  /// Ramp rate |dI_i/dt|, A/s, ≥ 0; 0 = unlimited (a single step).
  model::Vec3 slew_A_per_s = model::Vec3::Zero();
  /// Source compliance: R·|I| + L·|dI/dt| ≤ compliance_V per channel, V, > 0; absent: no check.
  std::optional<model::Vec3> compliance_V;
  /// Coil inductance L, H, ≥ 0.
  model::Vec3 inductance_H = model::Vec3::Zero();
  /// Coil resistance R (including leads), Ω, ≥ 0.
  model::Vec3 resistance_ohm = model::Vec3::Zero();
};

/// `coil`: the calibrated coil coild believes (MATH.md §2).
struct CoilConfig {
  /// The coil axes, from `coil.axes` in whichever convention the file used.
  model::Triad triad = model::Triad::orthogonal();
  /// The `coil.axes.convention` name as given (e.g. "merayo2000", "deviations").
  std::string convention = "merayo2000";
  /// s_i, nT/A, finite and non-zero; a negative value is a coil wired with reversed polarity.
  model::Vec3 scale_nT_per_A = model::Vec3::Ones();
  /// The field with all currents at zero, nT, coil frame.
  model::Vec3 background_nT = model::Vec3::Zero();
  CoilLimits limits;
  /// Start with the coil model last applied by coil.apply/coil.revert (data_dir's
  /// coil-history.jsonl) instead of this section's; off by default, so a calibration never
  /// changes what coild does without a deliberate act.
  bool load_applied = false;

  /// The coil system of these values (eq. 7/8).
  model::CoilSystem system() const { return {triad, scale_nT_per_A, background_nT}; }
};

/// `control`: the control loop.
/// `control.loop`: closed-loop field control on a reference magnetometer.
struct LoopConfig {
  std::string magnetometer;  ///< a `magnetometers[]` entry with role reference and a calibration
  double kp = 0.5;           ///< 0..1
  double ki = 20.0;          ///< 1/s, 0..1000
  double max_correction_nT = 1000.0;
  double tolerance_nT = 0.5;
  double settle_time_s = 0.5;
  double stale_after_s = 0.5;
};

struct ControlConfig {
  /// Control-loop period (ramp steps, readback polls), s, 0.001..1.
  double tick_s = 0.02;
  /// |readback − commanded| within which an axis counts as settled, as the field it makes, nT
  /// (converted per axis through the coil scale), > 0. Unless `readback_tolerance_A` is given.
  double readback_tolerance_nT = 1.0;
  /// The same in amperes, for devices whose resolution is coarser than any field tolerance.
  std::optional<double> readback_tolerance_A;
  /// How long the read-back must stay within tolerance before a write counts as settled, s.
  double settle_time_s = 0.0;
  std::optional<LoopConfig> loop;

  /// The tolerance per axis in amperes: readback_tolerance_A, else the current that makes
  /// readback_tolerance_nT on each axis.
  model::Vec3 tolerance_A(const model::Vec3& scale_nT_per_A) const {
    if (readback_tolerance_A) return model::Vec3::Constant(*readback_tolerance_A);
    return readback_tolerance_nT * scale_nT_per_A.cwiseAbs().cwiseInverse();
  }
  /// Time a channel may take to settle after a write before it is a readback fault, s, > 0.
  double readback_timeout_s = 2.0;
  /// While holding: how long a read-back may stay off what was written before it is a
  /// readback fault, s, > 0.
  double hold_tolerance_time_s = 0.5;
};

/// The device channel that drives one coil axis.
struct AxisChannel {
  /// Index into FacilityConfig::current_sources.
  std::size_t source = 0;
  /// Channel of that source: current_sources[source].axes[channel] is this axis.
  std::size_t channel = 0;
  /// The channel's own error (commanded → delivered A), from its `calibration` block.
  model::SourceCalibration calibration;
};

/// What a magnetometer is for.
enum class MagnetometerRole {
  dut,        ///< the device under test (being calibrated)
  reference,  ///< a trusted sensor (background measurement, field checks)
};

/// What a magnetometer measures.
enum class MagnetometerKind {
  vector,  ///< three components, EU, calibrated to nT by `calibration`
  scalar,  ///< the total field |B| in nT (Overhauser, proton, Cs): its EU[0]; EU[1..2] are 0
};

/// One `magnetometers[]` entry.
struct MagnetometerEntry {
  /// Name, driver and driver settings, for drivers::make_magnetometer.
  drivers::MagnetometerConfig device;
  MagnetometerRole role = MagnetometerRole::dut;
  MagnetometerKind kind = MagnetometerKind::vector;
  /// Its calibration B = matrix·(EU − offset), when the file gives one.
  std::optional<model::SensorResponse> calibration;
};

/// What coild does at start.
enum class StartPolicy {
  adopt,         ///< read the sources back and hold what they deliver (no write)
  ramp_to_zero,  ///< adopt, then ramp to zero current at the slew limit
};

/// What coild does on stop, on a latched device fault, or when the control holder disconnects.
enum class SafePolicy {
  hold,          ///< keep the present currents
  ramp_to_zero,  ///< a controlled ramp to zero (never an abrupt output-off)
};

/// `policy`.
struct PolicyConfig {
  StartPolicy on_start = StartPolicy::adopt;
  SafePolicy on_stop = SafePolicy::hold;
  SafePolicy on_fault = SafePolicy::hold;
  SafePolicy on_client_loss = SafePolicy::hold;
};

/// A whole validated facility config.
struct FacilityConfig {
  ApiConfig api;
  /// Directory for data logs (relative: to the working directory).
  std::string data_dir = "coild-data";
  CoilConfig coil;
  ControlConfig control;
  /// One entry per device; every coil axis is driven by exactly one channel of one of them.
  std::vector<drivers::CurrentSourceConfig> current_sources;
  /// axis_channels[axis]: the channel driving coil axis 0 (x), 1 (y), 2 (z).
  std::array<AxisChannel, 3> axis_channels{};
  /// Names unique; a `simulated` one names a model in simulation->magnetometers.
  std::vector<MagnetometerEntry> magnetometers;
  PolicyConfig policy;
  /// The simulated facility's truth; present whenever a `simulated` device is configured.
  /// Angles in rad; `coil` is filled in from the calibrated coil when the file omits it.
  std::optional<drivers::sim::SimulationSettings> simulation;

  /// Where the config came from (file name or "builtin sim.json").
  std::string source_name;
  /// 16 hex digits: FNV-1a (64 bit) of the canonical dump of the document (sorted keys, no
  /// comments or whitespace), so the same content always gives the same hash.
  std::string hash;
};

/// "dut" / "reference".
std::string_view to_string(MagnetometerRole role);
/// "adopt" / "ramp_to_zero".
std::string_view to_string(StartPolicy policy);
/// "hold" / "ramp_to_zero".
std::string_view to_string(SafePolicy policy);

}  // namespace coil::config
