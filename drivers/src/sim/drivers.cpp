// The in-process `simulated` drivers: a real driver's behaviour, faults included, without I/O.
#include "coil/drivers/sim/drivers.hpp"

#include <cmath>
#include <cstdio>
#include <stdexcept>
#include <string>
#include <vector>

#include "coil/drivers/sim/facility.hpp"

namespace coil::drivers::sim {

namespace {

using namespace std::chrono_literals;

Clock::duration from_seconds(double s) {
  return std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s));
}

std::string hex32(std::uint32_t v) {
  char buf[16];
  std::snprintf(buf, sizeof buf, "0x%08X", v);
  return buf;
}

/// The link state machine both simulated drivers share: a lost link fails the call in flight
/// with io_error, later calls with not_connected, and the first call after the fault clears
/// counts a reconnect, as a real driver's bounded reconnect would.
class SimLink {
 public:
  SimLink(std::string name, Clock& clock) : name_(std::move(name)), clock_(clock) {}

  Result<void> connect(const InjectedFaults& f) {
    if (f.disconnected) {
      stats_.record_error(0s, name_ + ": connection refused (simulated disconnect)");
      return make_error(Errc::not_connected, name_ + ": connection refused (simulated disconnect)");
    }
    open_ = true;
    up_ = true;
    stats_.set_connected(true);
    return {};
  }

  void disconnect() noexcept {
    open_ = false;
    up_ = false;
    stats_.set_connected(false);
  }

  /// Plays the link faults of one transaction; `timeout` bounds a stall.
  Result<void> begin(const InjectedFaults& f, Clock::duration timeout, Clock::time_point& start) {
    start = clock_.now();
    if (!open_) return make_error(Errc::not_connected, name_ + ": not connected");
    if (f.disconnected) {
      if (up_) {
        up_ = false;
        stats_.set_connected(false);
        return fail(start, Errc::io_error, "connection lost (simulated disconnect)");
      }
      return fail(start, Errc::not_connected, "not connected (simulated disconnect)");
    }
    if (!up_) {
      up_ = true;
      stats_.record_reconnect();
      stats_.set_connected(true);
    }
    if (f.stall_s > 0.0) {
      const auto stall = from_seconds(f.stall_s);
      if (stall >= timeout) {
        clock_.sleep_until(start + timeout);
        return fail(start, Errc::timeout, "no reply (simulated stall)");
      }
      clock_.sleep_until(start + stall);
    }
    return {};
  }

  Error fail(Clock::time_point start, Errc code, const std::string& what) {
    std::string message = name_ + ": " + what;
    stats_.record_error(clock_.now() - start, message);
    return make_error(code, std::move(message));
  }

  void succeed(Clock::time_point start) { stats_.record_ok(clock_.now() - start); }

  const std::string& name() const { return name_; }
  bool open() const { return open_; }
  IoStats stats() const { return stats_.snapshot(); }

 private:
  std::string name_;
  Clock& clock_;
  IoStatsRecorder stats_;
  bool open_ = false;
  bool up_ = false;
};

class SimCurrentSource final : public CurrentSource {
 public:
  SimCurrentSource(std::string name, std::vector<int> axes, SimulatedFacility& facility)
      : facility_(facility),
        axes_(std::move(axes)),
        link_(std::move(name), facility.clock()),
        timeout_(from_seconds(facility.settings().sources.response_timeout_s)) {}

  const std::string& name() const override { return link_.name(); }
  std::size_t channel_count() const override { return axes_.size(); }

  Result<void> connect() override { return link_.connect(facility_.device_faults(axes_)); }
  double quantise(std::size_t, double amps) const override {
    return quantise_setpoint(facility_.settings().sources, amps);
  }
  double resolution_A(std::size_t) const override {
    return facility_.settings().sources.resolution_A;
  }
  void disconnect() noexcept override { link_.disconnect(); }

  Result<void> set_current(std::size_t channel, double amps) override {
    if (channel >= axes_.size())
      return make_error(Errc::invalid_argument, name() + ": no channel " + std::to_string(channel));
    if (!std::isfinite(amps))
      return make_error(Errc::invalid_argument, name() + ": set-point is not finite");
    Clock::time_point start;
    const InjectedFaults f = facility_.device_faults(axes_);
    if (auto r = begin(f, start); !r) return r;
    if (facility_.set_setpoint(axes_[channel], amps) == SetpointOutcome::out_of_range) {
      return link_.fail(start, Errc::device_exception,
                        "channel " + std::to_string(channel) + ": " + std::to_string(amps) +
                            " A refused, beyond the source range of " +
                            std::to_string(facility_.settings().sources.range_A) + " A");
    }
    link_.succeed(start);
    return {};
  }

  Result<ChannelState> read_channel(std::size_t channel) override {
    if (channel >= axes_.size())
      return make_error(Errc::invalid_argument, name() + ": no channel " + std::to_string(channel));
    Clock::time_point start;
    const InjectedFaults f = facility_.device_faults(axes_);
    if (auto r = begin(f, start); !r) return r.error();
    const SourceReading s = facility_.read_source(axes_[channel]);
    ChannelState state;
    state.setpoint_A = s.setpoint_A;
    state.measured_A = s.measured_A;
    state.output_on = s.output_on;
    state.status = s.status;
    if (s.status != 0) state.fault = "status " + hex32(s.status);
    link_.succeed(start);
    return state;
  }

  Result<void> set_output(std::size_t channel, bool on) override {
    if (channel >= axes_.size())
      return make_error(Errc::invalid_argument, name() + ": no channel " + std::to_string(channel));
    Clock::time_point start;
    const InjectedFaults f = facility_.device_faults(axes_);
    if (auto r = begin(f, start); !r) return r;
    facility_.set_output(axes_[channel], on);
    link_.succeed(start);
    return {};
  }

  IoStats stats() const override { return link_.stats(); }

  /// A configured stall is played by waiting, as a real device would make its caller wait.
  bool blocks() const override { return facility_.device_faults(axes_).stall_s > 0.0; }

 private:
  /// The faults a transaction meets before the device acts: the link's, a lost reply (at
  /// once, as though the response timeout had passed), an exception reply.
  Result<void> begin(const InjectedFaults& f, Clock::time_point& start) {
    if (auto r = link_.begin(f, timeout_, start); !r) return r;
    if (facility_.take_lost_reply(axes_)) {
      return link_.fail(start, Errc::timeout, "no reply (simulated lost reply)");
    }
    if (f.modbus_exception == 0) return {};
    return link_.fail(start, Errc::device_exception,
                      "device exception code " + std::to_string(f.modbus_exception) +
                          " (simulated)");
  }

  SimulatedFacility& facility_;
  std::vector<int> axes_;
  SimLink link_;
  Clock::duration timeout_;
};

const char* model_name(SensorModel m) {
  switch (m) {
    case SensorModel::lower: return "lower";
    case SensorModel::upper: return "upper";
    case SensorModel::matrix: return "matrix";
    case SensorModel::scalar: return "scalar";
  }
  return "?";
}

class SimMagnetometer final : public Magnetometer {
 public:
  SimMagnetometer(std::string name, std::string sensor, SimulatedFacility& facility)
      : facility_(facility),
        sensor_(std::move(sensor)),
        link_(std::move(name), facility.clock()),
        period_(from_seconds(1.0 / facility.magnetometer_settings(sensor_).rate_hz)) {}

  const std::string& name() const override { return link_.name(); }

  std::string identity() const override {
    if (!link_.open()) return {};
    return "coil-sim,simulated magnetometer," + sensor_ + "," +
           model_name(facility_.magnetometer_settings(sensor_).model);
  }

  Result<void> connect() override {
    auto r = link_.connect(facility_.magnetometer_faults(sensor_));
    if (r) {
      // Samples fall on the multiples of the period since the clock's epoch, so sensors of one
      // rate are due together: a reader sharing an executor wakes once for all of them.
      const auto now = facility_.clock().now().time_since_epoch();
      next_due_ = Clock::time_point((now + period_ - Clock::duration(1)) / period_ * period_);
    }
    return r;
  }
  void disconnect() noexcept override { link_.disconnect(); }

  Result<Sample> read_sample(std::chrono::milliseconds timeout) override {
    Clock& clock = facility_.clock();
    Clock::time_point start;
    if (auto r = link_.begin(facility_.magnetometer_faults(sensor_), timeout, start); !r)
      return r.error();
    const auto now = clock.now();
    // A reader that fell behind gets the current sample, not a backlog of stale ones (and the
    // samples stay on their grid).
    if (next_due_ + period_ < now) next_due_ += (now - next_due_) / period_ * period_;
    if (next_due_ > now && next_due_ > start + timeout) {
      clock.sleep_until(start + timeout);
      return link_.fail(start, Errc::timeout, "no sample within the timeout");
    }
    clock.sleep_until(next_due_);
    next_due_ += period_;
    const MagnetometerReading m = facility_.sample_magnetometer(sensor_);
    Sample s;
    s.monotonic = m.time;
    s.utc = facility_.to_utc(m.time);
    s.eu = m.eu;
    s.temperature_C = m.temperature_C;
    s.quality = m.dead_zone  ? SampleQuality::invalid
                : m.overload ? SampleQuality::overload
                             : SampleQuality::valid;
    s.sequence = ++sequence_;
    link_.succeed(start);
    return s;
  }

  std::optional<Clock::time_point> next_sample_due() const override { return next_due_; }

  IoStats stats() const override { return link_.stats(); }

 private:
  SimulatedFacility& facility_;
  std::string sensor_;
  SimLink link_;
  Clock::duration period_;
  Clock::time_point next_due_;
  std::uint64_t sequence_ = 0;
};

}  // namespace

std::unique_ptr<CurrentSource> make_simulated_current_source(const CurrentSourceConfig& config,
                                                             SimulatedFacility& facility) {
  std::vector<int> axes = config.axes;
  if (axes.empty()) {
    if (const auto* s = std::get_if<SimulatedSourceSettings>(&config.settings)) axes = s->axes;
  }
  if (axes.empty())
    throw std::invalid_argument("current source " + config.name + ": no axes to drive");
  for (int axis : axes) {
    if (axis < 0 || axis > 2)
      throw std::invalid_argument("current source " + config.name + ": axis " +
                                  std::to_string(axis) + " not in 0..2");
  }
  return std::make_unique<SimCurrentSource>(config.name, std::move(axes), facility);
}

std::unique_ptr<Magnetometer> make_simulated_magnetometer(const MagnetometerConfig& config,
                                                          SimulatedFacility& facility) {
  std::string sensor = config.name;
  if (const auto* s = std::get_if<SimulatedMagnetometerSettings>(&config.settings);
      s && !s->model.empty())
    sensor = s->model;
  if (!facility.has_magnetometer(sensor))
    throw std::invalid_argument("magnetometer " + config.name + ": simulation.magnetometers has no '" +
                                sensor + "'");
  return std::make_unique<SimMagnetometer>(config.name, std::move(sensor), facility);
}

}  // namespace coil::drivers::sim
