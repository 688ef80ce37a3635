// The controller watches what it holds: every read-back checked while holding, numbers from
// devices checked before use, currents beyond their limits found at start and the way down from
// them, set-points quantised to what the channel carries, and a device's own verdict before a
// read-back timeout's. Simulated sources on the manual clock; FAULT_MATRIX X26–X31.
#include <cmath>
#include <limits>
#include <memory>
#include <optional>
#include <string>

#include <gmock/gmock.h>

#include "daemon_test_support.hpp"

namespace coil::daemon {
namespace {

using ::testing::HasSubstr;

class SupervisionTest : public ::testing::Test, protected ControllerRig {
 protected:
  /// The time from now until a fault is latched, with `max` of virtual time at most.
  std::optional<double> seconds_until_fault(drivers::Clock::duration max) {
    const auto t0 = clock_->now();
    run_until([&] { return !controller_->faults().empty() || clock_->now() - t0 > max; });
    if (controller_->faults().empty()) return std::nullopt;
    return std::chrono::duration<double>(clock_->now() - t0).count();
  }

  /// A field held long enough that the read-back has slowed to its holding period.
  void hold(const Vec3& currents_A) {
    SetResult r = controller_->set_currents(currents_A).value();
    ASSERT_TRUE(wait_settled(r.generation).ok());
    advance(3s);
    ASSERT_TRUE(controller_->faults().empty());
    ASSERT_TRUE(controller_->status().settled);
  }
};

TEST_F(SupervisionTest, AChangeBehindItsBackWhileHoldingIsALatchedMismatchWithinOneSecond) {
  build();
  hold(Vec3(1.0, 2.0, 3.0));
  facility_->set_setpoint(1, 1.5);  // the front panel
  advance(300ms);
  // Off at the first read-back after the change, latched only once it has lasted 0.5 s.
  EXPECT_FALSE(controller_->status().settled);
  EXPECT_TRUE(controller_->faults().empty());
  const auto latched_after = seconds_until_fault(2s);
  ASSERT_TRUE(latched_after);
  EXPECT_LE(0.3 + *latched_after, 1.0);
  EXPECT_GE(0.3 + *latched_after, 0.5);
  ASSERT_EQ(controller_->faults().size(), 1u);
  const Fault& f = controller_->faults()[0];
  EXPECT_EQ(f.reason, Reason::readback_mismatch);
  EXPECT_EQ(f.device, "psu-y");
  EXPECT_THAT(f.message, HasSubstr("psu-y: read-back mismatch while holding: axis y: set-point read "
                                   "back 1.5 A, commanded 2 A"));
  EXPECT_EQ(controller_->status().state, State::fault);
}

TEST_F(SupervisionTest, AMismatchWhileHoldingAppliesTheFaultPolicy) {
  build(Policy::ramp_to_zero);
  hold(Vec3(1.0, 2.0, 3.0));
  facility_->set_setpoint(2, 0.5);
  run_until([&] {
    return facility_->read_source(0).setpoint_A == 0.0 && facility_->read_source(1).setpoint_A == 0.0;
  });
  ASSERT_EQ(controller_->faults().size(), 1u);
  EXPECT_EQ(controller_->faults()[0].device, "psu-z");
  EXPECT_EQ(facility_->read_source(0).setpoint_A, 0.0);
  EXPECT_EQ(facility_->read_source(1).setpoint_A, 0.0);
  EXPECT_EQ(facility_->read_source(2).setpoint_A, 0.5) << "the faulted device gets nothing";
}

TEST_F(SupervisionTest, AGlitchShorterThanTheHoldToleranceTimeLatchesNothing) {
  build();
  hold(Vec3(1.0, 2.0, 3.0));
  facility_->set_setpoint(0, 0.9);
  advance(300ms);
  EXPECT_FALSE(controller_->status().settled);
  facility_->set_setpoint(0, 1.0);
  advance(2s);
  EXPECT_TRUE(controller_->faults().empty());
  EXPECT_TRUE(controller_->status().settled);
}

/// A simulated source whose read-backs of one quantity can be replaced by a number the test
/// chooses (NaN, Inf, 3e38), as a device or a register map gone wrong would report.
class TamperedSource final : public drivers::CurrentSource {
 public:
  TamperedSource(std::unique_ptr<drivers::CurrentSource> real, std::optional<double>& setpoint,
                 std::optional<double>& measured)
      : real_(std::move(real)), setpoint_(setpoint), measured_(measured) {}
  const std::string& name() const override { return real_->name(); }
  std::size_t channel_count() const override { return real_->channel_count(); }
  drivers::Result<void> connect() override { return real_->connect(); }
  void disconnect() noexcept override { real_->disconnect(); }
  drivers::Result<void> set_current(std::size_t c, double amps) override {
    return real_->set_current(c, amps);
  }
  drivers::Result<void> set_output(std::size_t c, bool on) override { return real_->set_output(c, on); }
  drivers::Result<drivers::ChannelState> read_channel(std::size_t c) override {
    auto r = real_->read_channel(c);
    if (!r) return r;
    drivers::ChannelState s = r.value();
    if (setpoint_) s.setpoint_A = *setpoint_;
    if (measured_) s.measured_A = *measured_;
    return s;
  }
  drivers::IoStats stats() const override { return real_->stats(); }
  bool blocks() const override { return false; }

 private:
  std::unique_ptr<drivers::CurrentSource> real_;
  std::optional<double>& setpoint_;
  std::optional<double>& measured_;
};

class ImplausibleNumbersTest : public SupervisionTest {
 protected:
  std::unique_ptr<drivers::CurrentSource> wrap_source(
      int axis, std::unique_ptr<drivers::CurrentSource> source) override {
    if (axis != 1) return source;
    return std::make_unique<TamperedSource>(std::move(source), setpoint_, measured_);
  }

  /// Holds a field, then makes psu-y report `setpoint` or `measured`: a device fault naming
  /// `what`, and every method still answers.
  void expect_a_device_fault(std::optional<double> setpoint, std::optional<double> measured,
                             const std::string& what) {
    build();
    hold(Vec3(1.0, 2.0, 3.0));
    setpoint_ = setpoint;
    measured_ = measured;
    ASSERT_TRUE(seconds_until_fault(1s));
    ASSERT_EQ(controller_->faults().size(), 1u);
    const Fault& f = controller_->faults()[0];
    EXPECT_EQ(f.reason, Reason::device_fault);
    EXPECT_EQ(f.device, "psu-y");
    EXPECT_THAT(f.message, HasSubstr("psu-y: axis y: " + what +
                                     " is not a current the source can carry (not finite)"));
    const Status s = controller_->status();  // no exception, nothing non-finite in it
    EXPECT_FALSE(s.field_nT);
    EXPECT_FALSE(s.axes[1].readback_A);
    EXPECT_FALSE(s.axes[1].setpoint_readback_A);
    EXPECT_EQ(controller_->set_currents(Vec3::Zero()).error().reason, Reason::device_fault);
    // Sane again: fault.clear adopts it.
    setpoint_.reset();
    measured_.reset();
    advance(1s);
    EXPECT_EQ(controller_->clear_faults().value(), 1u);
    EXPECT_TRUE(controller_->status().field_nT);
  }

  std::optional<double> setpoint_;
  std::optional<double> measured_;
};

TEST_F(ImplausibleNumbersTest, ANanSetPointReadBackIsADeviceFaultAndEveryMethodStillAnswers) {
  expect_a_device_fault(std::numeric_limits<double>::quiet_NaN(), std::nullopt,
                        "set-point read back nan A");
}

TEST_F(ImplausibleNumbersTest, AnInfiniteMeasuredCurrentIsADeviceFaultAndEveryMethodStillAnswers) {
  expect_a_device_fault(std::nullopt, HUGE_VAL, "measured current inf A");
}

TEST_F(ImplausibleNumbersTest, ACurrentNoSourceCarriesAtStartIsADeviceFaultNotAnAdoptedOne) {
  setpoint_ = 3e38;
  build();
  ASSERT_EQ(controller_->faults().size(), 1u);
  const Fault& f = controller_->faults()[0];
  EXPECT_EQ(f.reason, Reason::device_fault);
  EXPECT_THAT(f.message, HasSubstr("psu-y: axis y: set-point read back 3e+38 A is not a current the "
                                   "source can carry (beyond 10 × the 10 A limit)"));
  EXPECT_EQ(controller_->status().axes[1].commanded_A, 0.0);
  EXPECT_FALSE(controller_->status().field_nT);
}

TEST_F(SupervisionTest, ACurrentBeyondItsLimitAtStartIsALimitFaultNamingAxisValueAndLimit) {
  preset_ = Vec3(10.4, -12.0, 0.5);  // the limit is 10 A, the sources carry 20 A
  build();
  ASSERT_EQ(controller_->faults().size(), 2u);
  for (const Fault& f : controller_->faults()) EXPECT_EQ(f.reason, Reason::limit);
  EXPECT_THAT(controller_->faults()[0].message,
              HasSubstr("psu-x: axis x holds 10.4 A, beyond its current limit 10 A"));
  EXPECT_THAT(controller_->faults()[1].message,
              HasSubstr("psu-y: axis y holds -12 A, beyond its current limit 10 A"));
  EXPECT_EQ(controller_->status().state, State::fault);
  // Latched: no write until fault.clear, which adopts what is held.
  EXPECT_EQ(controller_->set_currents(Vec3::Zero()).error().reason, Reason::device_fault);
  ASSERT_EQ(controller_->clear_faults().value(), 2u);
  EXPECT_EQ(commanded(), preset_);
}

TEST_F(SupervisionTest, FromBeyondTheLimitTheWayDownIsAlwaysOpenAndNeverOvershoots) {
  preset_ = Vec3(10.4, -12.0, 0.5);
  build();
  ASSERT_TRUE(controller_->clear_faults());
  // Away from zero, or across it beyond the limit: refused, and nothing changes.
  EXPECT_EQ(controller_->set_currents(Vec3(10.5, -12.0, 0.5)).error().limit, "current_A");
  EXPECT_EQ(controller_->set_currents(Vec3(-10.4, -12.0, 0.5)).error().limit, "current_A");
  EXPECT_EQ(commanded(), preset_);
  // Part of the way down, then to zero: accepted, within the slew limit (20 A/s), and no
  // set-point larger in magnitude than the present current reaches a device.
  SetResult part = controller_->set_currents(Vec3(10.1, -11.0, 0.5)).value();
  EXPECT_NEAR(part.ramp_s, 1.0 / 20, 1e-12);
  ASSERT_TRUE(wait_settled(part.generation).ok());
  SetResult down = controller_->set_currents(Vec3::Zero()).value();
  EXPECT_NEAR(down.ramp_s, 11.0 / 20, 1e-12);
  Vec3 last(10.1, -11.0, 0.5);
  bool settled = false;
  controller_->async_wait_settled(down.generation, 5s, [&](Outcome<> o) { settled = o.ok(); });
  while (!settled && clock_->advance_to_next_timer()) {
    run();
    for (int a = 0; a < 3; ++a) {
      const double sp = facility_->read_source(a).setpoint_A;
      EXPECT_LE(std::abs(sp), std::abs(last[a]) + 1e-12) << "axis " << a;
      EXPECT_GE(sp * preset_[a], 0.0) << "axis " << a << " crossed zero";
      last[a] = sp;
    }
  }
  EXPECT_TRUE(settled);
  EXPECT_EQ(last, Vec3::Zero());
}

TEST_F(SupervisionTest, OnStartRampToZeroTakesACurrentBeyondItsLimitDown) {
  preset_ = Vec3(10.4, 0.0, 0.0);
  build();
  ASSERT_EQ(controller_->faults().size(), 1u);
  controller_->apply(Policy::ramp_to_zero, "policy.on_start");
  run_until([&] { return facility_->read_source(0).setpoint_A == 0.0; });
  EXPECT_EQ(facility_->read_source(0).setpoint_A, 0.0);
  EXPECT_EQ(controller_->faults().size(), 1u) << "the fault stays until fault.clear";
}

class QuantisedTest : public SupervisionTest {
 protected:
  void configure(drivers::sim::SimulationSettings& sim) override { sim.sources.resolution_A = 0.001; }
};

TEST_F(QuantisedTest, AFieldOnAOneMilliampRegisterSettlesOnTheQuantisedCurrents) {
  build();
  const Vec3 target(31234.5, -7071.1, 12345.6);
  const Vec3 exact = coil_->currents_for(target);
  SetResult r = controller_->set_field(target).value();
  for (int a = 0; a < 3; ++a) {
    EXPECT_NEAR(r.currents_A[a], std::round(exact[a] * 1000) / 1000, 1e-12) << a;
    EXPECT_GT(std::abs(exact[a] * 1000 - std::round(exact[a] * 1000)), 1e-3) << "a real test: " << a;
  }
  EXPECT_LT((r.field_nT - coil_->field_from(r.currents_A)).norm(), 1e-9);
  ASSERT_TRUE(wait_settled(r.generation).ok());
  EXPECT_TRUE(controller_->faults().empty());
  advance(3s);  // held, and watched, on the quantised set-points
  EXPECT_TRUE(controller_->faults().empty());
  for (int a = 0; a < 3; ++a) EXPECT_EQ(controller_->status().axes[a].commanded_A, r.currents_A[a]);
}

// The read-back timeout (0.5 s in the rig) falls due while z is still busy with the write: z's
// report decides, not the timer.
class BusyDeviceTest : public SupervisionTest {
 protected:
  /// Writes a small step with psu-z's worker held busy (its executor runs only when the test
  /// says), psu-z faulted as `z_faults` say, then lets 0.6 s pass; the write's outcome, once z
  /// has run.
  Outcome<> outcome_once_z_reports(drivers::sim::InjectedFaults z_faults = {}) {
    held_axis_ = 2;
    build();
    SetResult r = controller_->set_currents(Vec3(0.05, 0.06, 0.07)).value();
    std::optional<Outcome<>> done;
    controller_->async_wait_settled(r.generation, 5s, [&](Outcome<> o) { done.emplace(std::move(o)); });
    facility_->set_source_faults(2, z_faults);
    advance(600ms);
    EXPECT_FALSE(done) << "judged before z had its say";
    EXPECT_TRUE(controller_->faults().empty());
    run_held_device();
    if (!done) return make_error(Reason::timeout, "z's report settled nothing");
    return *done;
  }
};

TEST_F(BusyDeviceTest, TheReadBackTimeoutWaitsForADeviceStillBusyAndItsGoodReadBackSettles) {
  const Outcome<> done = outcome_once_z_reports();
  EXPECT_TRUE(done.ok()) << done.error().message;
}

TEST_F(BusyDeviceTest, ADeviceThatStopsAnsweringWhileAWriteSettlesIsItsOwnFaultNotAMismatch) {
  drivers::sim::InjectedFaults lost;
  lost.disconnected = true;
  const Outcome<> done = outcome_once_z_reports(lost);
  ASSERT_FALSE(done.ok());
  EXPECT_EQ(done.error().reason, Reason::device_unavailable);
  EXPECT_EQ(done.error().device, "psu-z");
  ASSERT_EQ(controller_->faults().size(), 1u);
  EXPECT_EQ(controller_->faults()[0].reason, Reason::device_unavailable);
}

TEST_F(BusyDeviceTest, ALateReadBackStillOffIsAMismatchAtOnce) {
  drivers::sim::InjectedFaults frozen;
  frozen.readback_frozen = true;
  const Outcome<> done = outcome_once_z_reports(frozen);
  ASSERT_FALSE(done.ok());
  EXPECT_EQ(done.error().reason, Reason::readback_mismatch);
  EXPECT_EQ(done.error().device, "psu-z");
}

}  // namespace
}  // namespace coil::daemon
