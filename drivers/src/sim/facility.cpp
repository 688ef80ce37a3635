// The simulated facility: physics per MATH.md, evaluated analytically on an injectable clock.
#include "coil/drivers/sim/facility.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <stdexcept>
#include <utility>

#include <Eigen/LU>

#include "coil/model/triad.hpp"
#include "coil/model/types.hpp"

namespace coil::drivers::sim {

namespace {

double seconds_between(Clock::time_point from, Clock::time_point to) {
  return std::chrono::duration<double>(to - from).count();
}

double gaussian(std::mt19937_64& rng, double sigma) {
  if (sigma <= 0.0) return 0.0;
  return std::normal_distribution<double>(0.0, sigma)(rng);
}

void require(bool ok, const std::string& what) {
  if (!ok) throw std::invalid_argument("simulation: " + what);
}

model::SensorResponse linear_response(const std::string& name,
                                      const SimMagnetometerSettings& s) {
  const model::SkewAngles skew{s.gamma1, s.xi1, s.xi2};
  switch (s.model) {
    case SensorModel::lower:
      return model::lower_sensor(s.p, skew, s.offsets_nT);
    case SensorModel::upper:
      return model::upper_sensor(s.p, skew, s.offsets_nT);
    case SensorModel::scalar:
      return model::SensorResponse{model::Mat3::Identity(), model::Vec3::Zero()};
    case SensorModel::matrix: {
      // A relative determinant test: the response must be invertible for EU = O + M⁻¹ R B.
      const double norm = s.matrix.norm();
      require(s.matrix.allFinite() && norm > 0.0 &&
                  std::abs(s.matrix.determinant()) > 1e-12 * norm * norm * norm,
              "magnetometer " + name + ": matrix is singular");
      return model::SensorResponse{s.matrix, s.offsets_nT};
    }
  }
  throw std::invalid_argument("simulation: magnetometer " + name + ": unknown model");
}

}  // namespace

struct SimulatedFacility::Axis {
  double setpoint_A = 0.0;
  bool output_on = false;
  double target_A = 0.0;  // what the current relaxes towards: set-point if on, else 0
  double i0_A = 0.0;      // delivered current at t0
  Clock::time_point t0;
  InjectedFaults faults;
  std::mt19937_64 rng;
};

struct SimulatedFacility::Sensor {
  SimMagnetometerSettings settings;
  model::SensorResponse response;
  model::Mat3 rotation;
  double gain = 1.0;  // temperature-coefficient sensitivity factor
  std::mt19937_64 rng;
  InjectedFaults faults;  // the live faults; settings.faults keeps the configured ones
};

std::uint64_t stream_seed(std::uint64_t seed, std::string_view name) noexcept {
  std::uint64_t h = 1469598103934665603ull;  // FNV-1a offset basis
  for (unsigned char c : name) {
    h ^= c;
    h *= 1099511628211ull;
  }
  // splitmix64 finaliser, so neighbouring seeds give unrelated streams
  std::uint64_t z = h ^ (seed + 0x9E3779B97F4A7C15ull);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

SimulatedFacility::SimulatedFacility(SimulationSettings settings, model::CoilSystem truth,
                                     std::shared_ptr<Clock> clock)
    : settings_(std::move(settings)),
      truth_(std::move(truth)),
      clock_(clock ? std::move(clock) : std::make_shared<SteadyClock>()),
      start_(clock_->now()),
      start_utc_(clock_->utc()),
      field_rng_(stream_seed(settings_.seed, "field")) {
  const SimSourceSettings& src = settings_.sources;
  require(std::isfinite(settings_.coil_time_constant_s) && settings_.coil_time_constant_s >= 0.0,
          "coil_time_constant_s must be ≥ 0");
  require(std::isfinite(src.range_A) && src.range_A > 0.0, "sources.range_A must be > 0");
  require(std::isfinite(src.resolution_A) && src.resolution_A >= 0.0,
          "sources.resolution_A must be ≥ 0");
  require(std::isfinite(src.noise_A) && src.noise_A >= 0.0, "sources.noise_A must be ≥ 0");
  require(settings_.background_noise_nT >= 0.0, "background_noise_nT must be ≥ 0");
  for (const auto& d : settings_.background_disturbances) {
    require(d.amplitude_nT.allFinite() && d.delta_nT.allFinite() && std::isfinite(d.at_s) &&
                std::isfinite(d.period_s) && d.period_s > 0.0,
            "background_disturbances: finite values and a period > 0");
  }
  require(settings_.background_nT.allFinite() && settings_.background_drift_nT_per_s.allFinite(),
          "background_nT and background_drift_nT_per_s must be finite");

  for (int i = 0; i < 3; ++i) {
    auto a = std::make_unique<Axis>();
    a->output_on = src.output_on_at_start;
    a->t0 = start_;
    a->faults = settings_.source_faults[static_cast<std::size_t>(i)];
    a->rng.seed(stream_seed(settings_.seed, "source" + std::to_string(i)));
    axes_[static_cast<std::size_t>(i)] = std::move(a);
  }

  const double arcsec = model::to_rad(1.0, model::AngleUnit::arcsec);
  for (const auto& [name, s] : settings_.magnetometers) {
    require(std::isfinite(s.rate_hz) && s.rate_hz > 0.0,
            "magnetometer " + name + ": rate_hz must be > 0");
    require(std::isfinite(s.range_nT) && s.range_nT > 0.0,
            "magnetometer " + name + ": range_nT must be > 0");
    require(std::isfinite(s.noise_nT) && s.noise_nT >= 0.0,
            "magnetometer " + name + ": noise_nT must be ≥ 0");
    auto sensor = std::make_unique<Sensor>(
        Sensor{s, linear_response(name, s), model::rotation_from_vector(s.rotation_arcsec * arcsec),
               1.0 + s.temperature_coeff_ppm_per_C * 1e-6 * (s.temperature_C - 20.0),
               std::mt19937_64(stream_seed(settings_.seed, "magnetometer/" + name)), s.faults});
    sensors_.emplace(name, std::move(sensor));
  }
}

SimulatedFacility::~SimulatedFacility() = default;

model::CoilSystem SimulatedFacility::true_coil(const SimulationSettings& settings,
                                               const model::CoilSystem& calibrated) {
  if (settings.coil) {
    const SimCoilTruth& t = *settings.coil;
    return model::CoilSystem(model::Triad::from_skew({t.gamma1, t.xi1, t.xi2}), t.scale_nT_per_A,
                             settings.background_nT);
  }
  return calibrated.with_background(settings.background_nT);
}

void SimulatedFacility::check_axis(int axis) {
  if (axis < 0 || axis > 2)
    throw std::out_of_range("simulated facility: axis " + std::to_string(axis) + " not in 0..2");
}

double SimulatedFacility::delivered_locked(const Axis& a, Clock::time_point t) const {
  const double tau = settings_.coil_time_constant_s;
  if (tau <= 0.0) return a.target_A;
  const double dt = std::max(0.0, seconds_between(a.t0, t));
  return a.target_A + (a.i0_A - a.target_A) * std::exp(-dt / tau);
}

void SimulatedFacility::retarget_locked(Axis& a, Clock::time_point t) {
  // Continuity: the new exponential starts from where the old one is now.
  a.i0_A = delivered_locked(a, t);
  a.t0 = t;
  a.target_A = a.output_on ? a.setpoint_A : 0.0;
}

double quantise_setpoint(const SimSourceSettings& sources, double amps) noexcept {
  const double step = sources.resolution_A;
  return step > 0.0 ? std::round(amps / step) * step : amps;
}

SetpointOutcome SimulatedFacility::set_setpoint(int axis, double amps) {
  check_axis(axis);
  const SimSourceSettings& src = settings_.sources;
  if (!std::isfinite(amps) || std::abs(amps) > src.range_A) return SetpointOutcome::out_of_range;
  std::lock_guard lock(mutex_);
  Axis& a = *axes_[static_cast<std::size_t>(axis)];
  if (a.faults.readback_frozen) return SetpointOutcome::accepted;
  a.setpoint_A = quantise_setpoint(src, amps);
  retarget_locked(a, clock_->now());
  return SetpointOutcome::accepted;
}

void SimulatedFacility::set_output(int axis, bool on) {
  check_axis(axis);
  std::lock_guard lock(mutex_);
  Axis& a = *axes_[static_cast<std::size_t>(axis)];
  if (a.faults.readback_frozen) return;
  a.output_on = on;
  retarget_locked(a, clock_->now());
}

SourceReading SimulatedFacility::read_source(int axis) {
  check_axis(axis);
  std::lock_guard lock(mutex_);
  Axis& a = *axes_[static_cast<std::size_t>(axis)];
  const double noise = gaussian(a.rng, settings_.sources.noise_A);
  return {a.setpoint_A, delivered_locked(a, clock_->now()) + noise, a.output_on,
          a.faults.status_bits};
}

SourceReading SimulatedFacility::source_state(int axis) const {
  check_axis(axis);
  std::lock_guard lock(mutex_);
  const Axis& a = *axes_[static_cast<std::size_t>(axis)];
  return {a.setpoint_A, delivered_locked(a, clock_->now()), a.output_on, a.faults.status_bits};
}

double SimulatedFacility::delivered_current(int axis) const {
  check_axis(axis);
  std::lock_guard lock(mutex_);
  return delivered_locked(*axes_[static_cast<std::size_t>(axis)], clock_->now());
}

model::Vec3 SimulatedFacility::delivered_currents() const {
  std::lock_guard lock(mutex_);
  const auto t = clock_->now();
  return {delivered_locked(*axes_[0], t), delivered_locked(*axes_[1], t),
          delivered_locked(*axes_[2], t)};
}

Vec3 disturbance_at(const std::vector<BackgroundDisturbance>& disturbances, double t_s) {
  Vec3 sum = Vec3::Zero();
  for (const auto& d : disturbances) {
    switch (d.kind) {
      case BackgroundDisturbance::Kind::sine:
        sum += d.amplitude_nT * std::sin(2.0 * std::numbers::pi * t_s / d.period_s);
        break;
      case BackgroundDisturbance::Kind::step:
        if (t_s >= d.at_s) sum += d.delta_nT;
        break;
    }
  }
  return sum;
}

model::Vec3 SimulatedFacility::field_locked(Clock::time_point t, std::mt19937_64* rng) const {
  model::Vec3 currents;
  for (int i = 0; i < 3; ++i) {
    currents[i] = delivered_locked(*axes_[static_cast<std::size_t>(i)], t);
    if (rng) currents[i] += gaussian(*rng, settings_.sources.noise_A);
  }
  const double t_s = seconds_between(start_, t);
  model::Vec3 b = truth_.field_from(currents) + settings_.background_drift_nT_per_s * t_s +
                  disturbance_at(settings_.background_disturbances, t_s);
  if (rng) {
    for (int i = 0; i < 3; ++i) b[i] += gaussian(*rng, settings_.background_noise_nT);
  }
  return b;
}

model::Vec3 SimulatedFacility::field_at_centre() {
  std::lock_guard lock(mutex_);
  return field_locked(clock_->now(), &field_rng_);
}

model::Vec3 SimulatedFacility::field_at_centre_noise_free() const {
  std::lock_guard lock(mutex_);
  return field_locked(clock_->now(), nullptr);
}

std::vector<std::string> SimulatedFacility::magnetometer_names() const {
  std::vector<std::string> names;
  for (const auto& [name, s] : sensors_) names.push_back(name);
  return names;
}

bool SimulatedFacility::has_magnetometer(const std::string& name) const {
  return sensors_.contains(name);
}

const SimulatedFacility::Sensor& SimulatedFacility::sensor(const std::string& name) const {
  auto it = sensors_.find(name);
  if (it == sensors_.end())
    throw std::out_of_range("simulated facility: no magnetometer named '" + name + "'");
  return *it->second;
}

SimulatedFacility::Sensor& SimulatedFacility::sensor(const std::string& name) {
  return const_cast<Sensor&>(std::as_const(*this).sensor(name));
}

const SimMagnetometerSettings& SimulatedFacility::magnetometer_settings(
    const std::string& name) const {
  return sensor(name).settings;
}

model::Vec3 SimulatedFacility::output_locked(const Sensor& s, const model::Vec3& b_nT) const {
  const model::Vec3 bs = s.rotation * b_nT;
  if (s.settings.model == SensorModel::scalar) return {bs.norm(), 0.0, 0.0};
  const model::Vec3& o = s.response.offset;
  model::Vec3 eu = o + s.gain * (s.response.output_for_field(bs) - o);
  if (s.settings.quadratic) {
    for (int k = 0; k < 3; ++k) eu[k] += bs.dot((*s.settings.quadratic)[static_cast<std::size_t>(k)] * bs);
  }
  return eu;
}

model::Vec3 SimulatedFacility::magnetometer_output_for_field(const std::string& name,
                                                             const model::Vec3& b_nT) const {
  return output_locked(sensor(name), b_nT);
}

MagnetometerReading SimulatedFacility::sample_magnetometer(const std::string& name) {
  Sensor& s = sensor(name);
  std::lock_guard lock(mutex_);
  MagnetometerReading r;
  r.time = clock_->now();
  const model::Vec3 b = field_locked(r.time, &s.rng);
  const model::Vec3 eu = output_locked(s, b);
  if (s.settings.model == SensorModel::scalar) {
    // Only the total field carries noise; the angle to the sensor axis decides the dead zone.
    const double axis_angle = std::acos(std::min(1.0, std::abs((s.rotation * b).z()) / std::max(b.norm(), 1e-300)));
    r.dead_zone = axis_angle < s.settings.dead_zone_deg * M_PI / 180.0;
    r.eu = {eu[0] + gaussian(s.rng, s.settings.noise_nT), 0.0, 0.0};
    r.overload = r.eu[0] > s.settings.range_nT || s.faults.overload;
    r.temperature_C = s.settings.temperature_C;
    return r;
  }
  for (int i = 0; i < 3; ++i) {
    r.eu[static_cast<std::size_t>(i)] = eu[i] + gaussian(s.rng, s.settings.noise_nT);
    if (std::abs(r.eu[static_cast<std::size_t>(i)]) > s.settings.range_nT) r.overload = true;
  }
  r.temperature_C = s.settings.temperature_C;
  if (s.faults.overload) r.overload = true;
  return r;
}

void SimulatedFacility::set_source_faults(int axis, const InjectedFaults& faults) {
  check_axis(axis);
  std::lock_guard lock(mutex_);
  axes_[static_cast<std::size_t>(axis)]->faults = faults;
}

InjectedFaults SimulatedFacility::source_faults(int axis) const {
  check_axis(axis);
  std::lock_guard lock(mutex_);
  return axes_[static_cast<std::size_t>(axis)]->faults;
}

bool SimulatedFacility::take_lost_reply(std::span<const int> axes) {
  std::lock_guard lock(mutex_);
  for (int axis : axes) {
    if (axis < 0 || axis > 2) continue;
    int& left = axes_[static_cast<std::size_t>(axis)]->faults.lost_replies;
    if (left > 0) {
      --left;
      return true;
    }
  }
  return false;
}

InjectedFaults SimulatedFacility::device_faults(std::span<const int> axes) const {
  std::lock_guard lock(mutex_);
  InjectedFaults f;
  for (int axis : axes) {
    if (axis < 0 || axis > 2) continue;
    const InjectedFaults& a = axes_[static_cast<std::size_t>(axis)]->faults;
    f.disconnected = f.disconnected || a.disconnected;
    f.stall_s = std::max(f.stall_s, a.stall_s);
    if (f.modbus_exception == 0) f.modbus_exception = a.modbus_exception;
    f.readback_frozen = f.readback_frozen || a.readback_frozen;
    f.overload = f.overload || a.overload;
    f.status_bits |= a.status_bits;
  }
  return f;
}

void SimulatedFacility::set_magnetometer_faults(const std::string& name,
                                                const InjectedFaults& faults) {
  Sensor& s = sensor(name);
  std::lock_guard lock(mutex_);
  s.faults = faults;
}

InjectedFaults SimulatedFacility::magnetometer_faults(const std::string& name) const {
  const Sensor& s = sensor(name);
  std::lock_guard lock(mutex_);
  return s.faults;
}

void SimulatedFacility::clear_faults() {
  std::lock_guard lock(mutex_);
  for (auto& a : axes_) a->faults = {};
  for (auto& [name, s] : sensors_) s->faults = {};
}

std::chrono::system_clock::time_point SimulatedFacility::to_utc(Clock::time_point t) const {
  return start_utc_ +
         std::chrono::duration_cast<std::chrono::system_clock::duration>(t - start_);
}

}  // namespace coil::drivers::sim
