// Virtual time for daemon unit tests: one io_context that the test runs, one ManualClock that
// only the test advances.
#pragma once

#include <gtest/gtest.h>

#include <chrono>
#include <memory>
#include <optional>
#include <vector>

#include <boost/asio/io_context.hpp>

#include "coil/daemon/controller.hpp"
#include "coil/drivers/clock.hpp"
#include "coil/drivers/sim/drivers.hpp"
#include "coil/drivers/sim/facility.hpp"
#include "coil/model/triad.hpp"

namespace coil::daemon {

class VirtualTime {
 protected:
  /// Runs every handler that is ready, until none is.
  void run() {
    io_.poll();
    io_.restart();
  }
  /// Moves virtual time on by `d`, firing due timers and running what they start.
  void advance(drivers::Clock::duration d) {
    clock_->advance(d);
    run();
  }
  /// Runs, then jumps to each next timer in turn, until `done()` or `max_timers` timers fired.
  template <class F>
  void run_until(F done, int max_timers = 100000) {
    run();
    for (int i = 0; i < max_timers && !done(); ++i) {
      if (!clock_->advance_to_next_timer()) break;
      run();
    }
  }

  boost::asio::io_context io_;
  std::shared_ptr<drivers::ManualClock> clock_ = std::make_shared<drivers::ManualClock>();
};

using namespace std::chrono_literals;

constexpr double kArcsec = 4.84813681109536e-6;
constexpr auto kPoll = 5ms;

/// Three simulated sources, one per axis, behind a controller: the rig of the unit tests.
class ControllerRig : protected VirtualTime {
 public:
  virtual ~ControllerRig() = default;

 protected:
  void build(Policy on_fault = Policy::hold, double slew = 20.0, double time_constant_s = 0.0,
             double compliance_V = 50.0) {
    model::Triad triad = model::Triad::from_skew({30 * kArcsec, -12 * kArcsec, 45 * kArcsec});
    coil_ = std::make_unique<model::CoilSystem>(triad, Vec3(10000, -9000, 11000), Vec3(18000, 1500, -44000));
    drivers::sim::SimulationSettings sim;
    sim.background_nT = coil_->background_nT();
    sim.sources.range_A = 20;
    sim.coil_time_constant_s = time_constant_s;
    configure(sim);
    facility_ = std::make_unique<drivers::sim::SimulatedFacility>(sim, true_coil(*coil_), clock_);
    for (int a = 0; a < 3; ++a) facility_->set_output(a, true);
    for (int a = 0; a < 3; ++a) facility_->set_setpoint(a, preset_[a]);
    std::vector<SourceWorker*> workers;
    for (int a = 0; a < 3; ++a) {
      drivers::CurrentSourceConfig c{std::string("psu-") + "xyz"[a], drivers::CurrentSourceDriver::simulated, {a},
                                     drivers::SimulatedSourceSettings{{a}}};
      auto device = a == held_axis_ ? held_device_.get_executor() : io_.get_executor();
      workers_.push_back(std::make_unique<SourceWorker>(
          wrap_source(a, drivers::sim::make_simulated_current_source(c, *facility_)), a, device,
          *clock_, kPoll));
      workers.push_back(workers_.back().get());
    }
    ControllerSettings s{*coil_, {}, Vec3::Constant(200000), {}, {}, 0.005, Vec3::Constant(1e-6), 0.5, on_fault,
                         settle_time_s_};
    for (int a = 0; a < 3; ++a) {
      s.limits[a] = AxisLimits{10.0, slew, compliance_V, 0.5, 2.0};
      s.channels[a] = ChannelRef{static_cast<std::size_t>(a), 0};
    }
    configure_controller(s);
    controller_ = std::make_unique<Controller>(io_, *clock_, s, workers);
    std::optional<Outcome<bool>> started;
    controller_->async_start(2s, [&](Outcome<bool> r) { started.emplace(std::move(r)); });
    run_held_device();
    ASSERT_TRUE(started && started->ok() && started->value());
  }

  double settle_time_s_ = 0.0;  ///< set before build()
  /// Set before build(): this axis's worker runs on an executor of its own, which only
  /// run_held_device() runs, so that the test decides when that device is done with a command.
  std::optional<int> held_axis_;

  /// Runs the held device's handlers (its commands and polls), then what they started here.
  void run_held_device() {
    run();
    held_device_.poll();
    held_device_.restart();
    run();
  }

  /// The coil the simulation really has, given the one the controller is configured with.
  virtual model::CoilSystem true_coil(const model::CoilSystem& configured) { return configured; }

  /// Adds to the simulation before the facility is built (magnetometers, noise).
  virtual void configure(drivers::sim::SimulationSettings&) {}

  /// The source of `axis` as its worker gets it: the simulated one, or one that changes what
  /// it reports.
  virtual std::unique_ptr<drivers::CurrentSource> wrap_source(
      int /*axis*/, std::unique_ptr<drivers::CurrentSource> source) {
    return source;
  }

  /// Changes the controller's settings (limits) before it is built; `coil_` is there.
  virtual void configure_controller(ControllerSettings&) {}

  /// Runs virtual time until write `generation` completes; its outcome.
  Outcome<> wait_settled(std::uint64_t generation, std::chrono::milliseconds timeout = 5s) {
    std::optional<Outcome<>> done;
    controller_->async_wait_settled(generation, timeout, [&](Outcome<> r) { done.emplace(std::move(r)); });
    run_until([&] { return done.has_value(); });
    if (!done) return make_error(Reason::timeout, "the test's virtual time ran out");
    return *done;
  }

  Vec3 commanded() const {
    Status s = controller_->status();
    return {s.axes[0].commanded_A, s.axes[1].commanded_A, s.axes[2].commanded_A};
  }

  Vec3 preset_ = Vec3::Zero();
  std::unique_ptr<model::CoilSystem> coil_;
  std::unique_ptr<drivers::sim::SimulatedFacility> facility_;
  boost::asio::io_context held_device_;  ///< outlives the workers, whose handlers it may hold
  std::vector<std::unique_ptr<SourceWorker>> workers_;
  std::unique_ptr<Controller> controller_;
};

}  // namespace coil::daemon
