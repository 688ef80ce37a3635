// The `simulation` config section as typed settings: the truth the simulated facility obeys.
#pragma once

#include <array>
#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

namespace coil::drivers::sim {

using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;

/// The sensor response models of issue 3.
enum class SensorModel {
  lower,   ///< CDC / magnetic-axes form (eq. 12/28): EU = O + diag(p)⁻¹ L⁻¹ (R B)
  upper,   ///< CSC form in the coil frame (eq. 17): EU = O + diag(p)⁻¹ U⁻¹ (R B)
  matrix,  ///< any 3×3 response: EU = O + matrix⁻¹ (R B) (e.g. with cross-talk)
  scalar,  ///< a total-field magnetometer (Overhauser, proton, Cs): EU = (|B|, 0, 0)
};

/// Fault injection (the ISIS-Lewis-style backdoor), settable at start and at run time.
struct InjectedFaults {
  bool disconnected = false;        ///< the device stops answering / drops its link
  double stall_s = 0.0;             ///< every reply is delayed by this long
  int modbus_exception = 0;         ///< non-zero: every Modbus request gets this exception code
  bool readback_frozen = false;     ///< set-points are acknowledged but the output does not follow
  bool overload = false;            ///< (magnetometers) every sample reports overload
  std::uint32_t status_bits = 0;    ///< (sources) latched device status bits
  int lost_replies = 0;             ///< (sources) the next N transactions get no reply
};

/// One simulated magnetometer (`simulation.magnetometers.NAME`).
struct SimMagnetometerSettings {
  SensorModel model = SensorModel::lower;
  Vec3 p = Vec3::Ones();              ///< scale factors, nT/EU (lower/upper)
  double gamma1 = 0.0, xi1 = 0.0, xi2 = 0.0;  ///< skew (lower/upper), rad
  Mat3 matrix = Mat3::Identity();     ///< response B = matrix·(EU − O) (matrix model)
  Vec3 offsets_nT = Vec3::Zero();     ///< O, in EU (≈ nT)
  Vec3 rotation_arcsec = Vec3::Zero();  ///< mounting rotation vector: the sensor sees R·B
  double noise_nT = 0.0;              ///< white noise σ per axis, EU
  double rate_hz = 100.0;
  double range_nT = 100000.0;         ///< |EU| beyond this on any axis → overload
  /// Optional quadratic non-linearity: EU_k += Bᵀ quadratic[k] B (B in the sensor frame, nT).
  std::optional<std::array<Mat3, 3>> quadratic;
  /// (scalar) half-angle of the cones about the sensor's ±z axis (after the mounting rotation)
  /// in which it cannot measure, as optically pumped sensors cannot; samples there are invalid.
  double dead_zone_deg = 0.0;
  double temperature_C = 20.0;        ///< sensor temperature (reported with each sample)
  double temperature_coeff_ppm_per_C = 0.0;  ///< sensitivity change per °C away from 20 °C
  InjectedFaults faults;
};

/// Current sources of the simulated facility (one per coil axis).
struct SimSourceSettings {
  double range_A = 10.0;       ///< |I| the source can deliver; beyond → rejected
  double resolution_A = 0.0;   ///< set-point quantisation step (0: none)
  double noise_A = 0.0;        ///< σ of the delivered current
  double compliance_V = 0.0;   ///< informational
  /// How long an in-process `simulated` driver waits for a stalled device before it reports
  /// Errc::timeout (a stall shorter than this only delays the reply), s.
  double response_timeout_s = 0.5;
  /// Whether the outputs are on when the facility starts (a supply powered up with its output
  /// enabled), so that set-points drive the coils without an explicit output-on.
  bool output_on_at_start = true;
};

/// The true coil, when it differs from the calibration coild believes.
struct SimCoilTruth {
  Vec3 scale_nT_per_A;
  double gamma1 = 0.0, xi1 = 0.0, xi2 = 0.0;  ///< rad
};

/// A change of the background on top of its drift and noise: what a closed loop must reject.
struct BackgroundDisturbance {
  enum class Kind { sine, step };
  Kind kind = Kind::sine;
  Vec3 amplitude_nT = Vec3::Zero();  ///< sine: amplitude·sin(2π·t/period_s) per axis
  double period_s = 1.0;             ///< sine, > 0
  Vec3 delta_nT = Vec3::Zero();      ///< step: added from at_s on
  double at_s = 0.0;                 ///< step: seconds after the facility started
};

/// The sum of the disturbances `t_s` seconds after the facility started.
Vec3 disturbance_at(const std::vector<BackgroundDisturbance>& disturbances, double t_s);

struct SimulationSettings {
  std::uint64_t seed = 1;
  std::optional<SimCoilTruth> coil;   ///< absent: the calibrated coil of the config
  Vec3 background_nT = Vec3::Zero();
  Vec3 background_drift_nT_per_s = Vec3::Zero();
  double background_noise_nT = 0.0;
  std::vector<BackgroundDisturbance> background_disturbances;
  double coil_time_constant_s = 0.0;  ///< first-order L/R response of the coil current
  SimSourceSettings sources;
  std::array<InjectedFaults, 3> source_faults{};  ///< per coil axis
  std::map<std::string, SimMagnetometerSettings> magnetometers;
};

}  // namespace coil::drivers::sim
