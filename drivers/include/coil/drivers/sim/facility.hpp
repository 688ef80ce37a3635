// The simulated facility: true coil physics, current sources, magnetometers and injected faults.
#pragma once

#include <array>
#include <chrono>
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <random>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "coil/drivers/clock.hpp"
#include "coil/drivers/sim/settings.hpp"
#include "coil/model/coil_system.hpp"
#include "coil/model/sensor.hpp"

namespace coil::drivers::sim {

/// What one simulated source channel (one coil axis) reports, at one instant.
struct SourceReading {
  double setpoint_A = 0.0;   ///< the programmed (quantised) set-point
  double measured_A = 0.0;   ///< delivered current including the source's noise
  bool output_on = false;
  std::uint32_t status = 0;  ///< the injected latched status bits
};

/// One simulated magnetometer reading, at one instant.
struct MagnetometerReading {
  Clock::time_point time;
  std::array<double, 3> eu{};  ///< raw outputs, EU
  double temperature_C = 20.0;
  bool overload = false;       ///< |EU| > range_nT on an axis, or an injected overload
  bool dead_zone = false;      ///< (scalar) the field lies in the sensor's dead zone: no reading
};

/// The set-point a simulated source holds for `amps`: the nearest step of sources.resolution_A.
double quantise_setpoint(const SimSourceSettings& sources, double amps) noexcept;

/// Why set_setpoint refused a value.
enum class SetpointOutcome {
  accepted,      ///< programmed (or, with readback_frozen, acknowledged and ignored)
  out_of_range,  ///< |I| > sources.range_A or not finite: the device would refuse it
};

/// The whole simulated facility: three coil axes each driven by one source channel, the true
/// coil (which may differ from the calibration coild believes) and the simulated magnetometers
/// of `SimulationSettings::magnetometers`.
///
/// Physics (MATH.md): the field at the centre is eq. 8 of the true coil with the delivered
/// currents, plus the background (constant + drift·t + white noise). The delivered current of
/// each axis follows its target (the set-point while the output is on, else 0) with the
/// first-order coil time constant, evaluated analytically from the elapsed clock time. A
/// sensor sees R·B (R from its rotation_arcsec) and outputs per its model (§3), with optional
/// temperature coefficient, quadratic non-linearity and noise.
///
/// Determinism: every random stream (one per axis, one per magnetometer, one for field queries
/// not tied to a sensor) is seeded from `seed` and the stream's name, so a sequence of calls on
/// one device is reproducible regardless of how other devices interleave.
///
/// Faults are stored here (the backdoor); the facility itself applies only readback_frozen
/// (set-point and output changes are acknowledged but ignored, so readbacks keep the old
/// values), status_bits (reported) and overload (flagged). The drivers and protocol servers act
/// out disconnected / stall / modbus_exception as a real device would.
///
/// \note Thread-safe: every member may be called from any thread (one internal mutex).
class SimulatedFacility {
 public:
  /// `truth`: the true coil (see true_coil()). `clock`: null means a SteadyClock.
  /// Throws std::invalid_argument for settings the physics cannot represent (e.g. a negative
  /// time constant, a non-positive rate, a singular matrix sensor) and coil::model::ModelError
  /// from the model.
  SimulatedFacility(SimulationSettings settings, model::CoilSystem truth,
                    std::shared_ptr<Clock> clock = nullptr);
  ~SimulatedFacility();
  SimulatedFacility(const SimulatedFacility&) = delete;
  SimulatedFacility& operator=(const SimulatedFacility&) = delete;

  /// The true coil of `settings`: simulation.coil (scale and skew) if given, else the
  /// calibrated coil's triad and scale; the background is always settings.background_nT
  /// (drift and noise are added by the facility, not by the CoilSystem).
  static model::CoilSystem true_coil(const SimulationSettings& settings,
                                     const model::CoilSystem& calibrated);

  Clock& clock() const noexcept { return *clock_; }
  const SimulationSettings& settings() const noexcept { return settings_; }
  const model::CoilSystem& truth() const noexcept { return truth_; }

  // ---- Current sources (axis 0..2; std::out_of_range for any other axis) --------------------

  /// Program the set-point of `axis` in A, quantised to sources.resolution_A.
  SetpointOutcome set_setpoint(int axis, double amps);
  /// Switch the output of `axis`; off drives the delivered current towards 0 A.
  void set_output(int axis, bool on);
  /// Set-point, measured (noisy) current, output and status of `axis` now.
  SourceReading read_source(int axis);
  /// As read_source() with measured_A noise-free (draws nothing from the axis' noise stream).
  SourceReading source_state(int axis) const;
  /// The noise-free delivered current of `axis` now, A.
  double delivered_current(int axis) const;
  /// The noise-free delivered currents of all axes now, A.
  model::Vec3 delivered_currents() const;

  // ---- Field and magnetometers ---------------------------------------------------------------

  /// The field at the centre now, nT in the coil frame, with background drift and noise and
  /// the sources' current noise (drawn from the facility's own stream).
  model::Vec3 field_at_centre();
  /// As field_at_centre() but without any noise.
  model::Vec3 field_at_centre_noise_free() const;

  /// The configured simulated magnetometer names (keys of settings().magnetometers).
  std::vector<std::string> magnetometer_names() const;
  bool has_magnetometer(const std::string& name) const;
  /// The configured settings of magnetometer `name` (its `faults` are those configured at
  /// start; magnetometer_faults() gives the live ones); std::out_of_range if unknown.
  const SimMagnetometerSettings& magnetometer_settings(const std::string& name) const;
  /// Sample magnetometer `name` now; std::out_of_range if unknown.
  MagnetometerReading sample_magnetometer(const std::string& name);
  /// The noise-free outputs magnetometer `name` gives in the facility-frame field `b_nT`
  /// (model, rotation, temperature coefficient, non-linearity); std::out_of_range if unknown.
  model::Vec3 magnetometer_output_for_field(const std::string& name,
                                            const model::Vec3& b_nT) const;

  // ---- Fault injection (the backdoor) --------------------------------------------------------

  void set_source_faults(int axis, const InjectedFaults& faults);
  InjectedFaults source_faults(int axis) const;
  /// The faults of a device whose channels drive `axes`: link faults combined over the axes
  /// (any disconnected, the longest stall, the first non-zero exception), per-channel faults
  /// (readback_frozen, status_bits) or-ed. Axes outside 0..2 are ignored.
  InjectedFaults device_faults(std::span<const int> axes) const;
  /// Whether the transaction of a device driving `axes` loses its reply: true while one of
  /// them has `lost_replies` left, which this takes one from.
  bool take_lost_reply(std::span<const int> axes);
  /// std::out_of_range if `name` is unknown.
  void set_magnetometer_faults(const std::string& name, const InjectedFaults& faults);
  InjectedFaults magnetometer_faults(const std::string& name) const;
  /// Removes every injected fault (sources and magnetometers).
  void clear_faults();

  /// UTC for a time of this facility's clock (the offset is fixed at construction).
  std::chrono::system_clock::time_point to_utc(Clock::time_point t) const;

 private:
  struct Axis;
  struct Sensor;

  static void check_axis(int axis);
  double delivered_locked(const Axis& a, Clock::time_point t) const;
  void retarget_locked(Axis& a, Clock::time_point t);
  model::Vec3 field_locked(Clock::time_point t, std::mt19937_64* rng) const;
  model::Vec3 output_locked(const Sensor& s, const model::Vec3& b_nT) const;
  const Sensor& sensor(const std::string& name) const;
  Sensor& sensor(const std::string& name);

  SimulationSettings settings_;
  model::CoilSystem truth_;
  std::shared_ptr<Clock> clock_;
  Clock::time_point start_;
  std::chrono::system_clock::time_point start_utc_;

  mutable std::mutex mutex_;
  std::array<std::unique_ptr<Axis>, 3> axes_;
  std::map<std::string, std::unique_ptr<Sensor>> sensors_;
  std::mt19937_64 field_rng_;
};

/// The stream seed for `name` under `seed` (FNV-1a of the name mixed with the seed), so that
/// every random stream is reproducible on any platform.
std::uint64_t stream_seed(std::uint64_t seed, std::string_view name) noexcept;

}  // namespace coil::drivers::sim
