// Controller against the in-process simulated facility, in virtual time: limits, ramps,
// read-back, faults, policies. Workers and controller share one io_context that the test runs,
// and one ManualClock that only the test advances, so every step is deterministic.
#include "coil/daemon/controller.hpp"

#include <gtest/gtest.h>

#include <chrono>
#include <memory>

#include "daemon_test_support.hpp"

namespace coil::daemon {
namespace {

using namespace std::chrono_literals;

class ControllerTest : public ::testing::Test, protected ControllerRig {};

class SourceWorkerTest : public ::testing::Test, protected VirtualTime {};

// One source with three channels, three set-points in one batch: the last goes with its own
// channel's read-back (set_current_and_read), the others are read after it, and the one report
// has each channel's state in its own place.
TEST_F(SourceWorkerTest, ABatchsLastSetPointReadsBackItsOwnChannelAndTheOthersTheirs) {
  drivers::sim::SimulationSettings sim;
  sim.sources.range_A = 20;
  drivers::sim::SimulatedFacility facility(
      sim, model::CoilSystem(model::Triad::from_skew({0, 0, 0}), Vec3::Constant(10000), Vec3::Zero()), clock_);
  for (int a = 0; a < 3; ++a) facility.set_output(a, true);
  const drivers::CurrentSourceConfig c{"psu-xyz", drivers::CurrentSourceDriver::simulated, {0, 1, 2},
                                       drivers::SimulatedSourceSettings{{0, 1, 2}}};
  SourceWorker worker(drivers::sim::make_simulated_current_source(c, facility), 0, io_.get_executor(), *clock_, 1s);
  std::vector<SourceReport> reports;
  worker.start([&](SourceReport r) { reports.push_back(std::move(r)); });
  run();
  reports.clear();
  worker.command_current(0, 1.25);
  worker.command_current(1, -2.5);
  const std::uint64_t last = worker.command_current(2, 3.75);
  run();
  ASSERT_EQ(reports.size(), 1u);
  EXPECT_EQ(reports[0].done, last);
  ASSERT_TRUE(reports[0].channels) << (reports[0].error ? reports[0].error->message : "");
  const auto& channels = *reports[0].channels;
  ASSERT_EQ(channels.size(), 3u);
  EXPECT_EQ(channels[0].setpoint_A, 1.25);
  EXPECT_EQ(channels[1].setpoint_A, -2.5);
  EXPECT_EQ(channels[2].setpoint_A, 3.75);
  worker.stop();
  run();
}

TEST_F(ControllerTest, GivenSourcesAtCurrentWhenStartingThenAdoptsWithoutWriting) {
  preset_ = Vec3(3.2, -1.5, 0.25);
  build();
  Status s = controller_->status();
  for (int a = 0; a < 3; ++a) EXPECT_DOUBLE_EQ(s.axes[a].commanded_A, preset_[a]);
  ASSERT_TRUE(s.target_nT);
  EXPECT_LT((*s.target_nT - coil_->field_from(preset_)).norm(), 1e-9);
  advance(50ms);
  for (int a = 0; a < 3; ++a) EXPECT_DOUBLE_EQ(facility_->read_source(a).setpoint_A, preset_[a]);
  EXPECT_EQ(controller_->status().state, State::holding);
}

TEST_F(ControllerTest, StepWithinLimitsGoesOutAtOnceAndSettlesWithoutAnyTimePassing) {
  preset_ = Vec3(1.0, 1.0, 1.0);
  build(Policy::hold, 20.0);
  // 0.05 A at 20 A/s takes 2.5 ms, within one 5 ms tick: a single step, sent at once.
  const Vec3 to(1.05, 0.95, 1.02);
  const Vec3 target = coil_->field_from(to);
  const auto t0 = clock_->now();
  SetResult r = controller_->set_field(target).value();
  EXPECT_LT((r.currents_A - to).norm(), 1e-12);
  EXPECT_NEAR(r.ramp_s, 0.0025, 1e-12);
  run();  // the devices' handlers, with no virtual time passing
  for (int a = 0; a < 3; ++a) EXPECT_NEAR(facility_->read_source(a).setpoint_A, to[a], 1e-12);
  ASSERT_TRUE(wait_settled(r.generation).ok());
  EXPECT_EQ(clock_->now(), t0);  // settled on the read-back after the write, not on a poll
  Status s = controller_->status();
  ASSERT_TRUE(s.field_nT);
  EXPECT_LT((*s.field_nT - target).norm(), 1e-6);
  EXPECT_EQ(s.state, State::holding);
}

TEST_F(ControllerTest, SettleTimeHoldsTheWaitUntilTheReadBackHasStayedWithinTolerance) {
  settle_time_s_ = 0.05;
  preset_ = Vec3(1.0, 0.0, 0.0);
  build(Policy::hold, 20.0);
  const auto t0 = clock_->now();
  SetResult r = controller_->set_currents(Vec3(1.01, 0.0, 0.0)).value();
  ASSERT_TRUE(wait_settled(r.generation).ok());
  // Within tolerance at once (no ramp, no lag), then stable for 50 ms, seen on the next poll.
  const double waited_s = std::chrono::duration<double>(clock_->now() - t0).count();
  EXPECT_GE(waited_s, 0.05);
  EXPECT_LE(waited_s, 0.05 + 2 * std::chrono::duration<double>(kPoll).count());
}

TEST_F(ControllerTest, RampIsStraightInFieldSpaceAndSlewLimited) {
  build(Policy::hold, 20.0);
  Vec3 target(-40000, 30000, 50000);
  Vec3 to = coil_->currents_for(target);
  Vec3 from = commanded();
  SetResult r = controller_->set_field(target).value();
  double expected_s = (to - from).cwiseAbs().maxCoeff() / 20.0;
  EXPECT_NEAR(r.ramp_s, expected_s, 1e-12);
  ASSERT_GT(r.ramp_s, 0.1);
  advance(drivers::seconds(r.ramp_s / 2));
  Status s = controller_->status();
  EXPECT_EQ(s.state, State::ramping);
  Vec3 fractions = (commanded() - from).cwiseQuotient(to - from);
  EXPECT_NEAR(fractions[0], 0.5, 0.05);
  EXPECT_NEAR(fractions[1], fractions[0], 1e-12);
  EXPECT_NEAR(fractions[2], fractions[0], 1e-12);
  // The device follows the ramp: what it holds is what was commanded at the last step.
  EXPECT_NEAR(facility_->read_source(0).setpoint_A, commanded()[0], 1e-12);
  ASSERT_TRUE(wait_settled(r.generation).ok());
  EXPECT_NEAR(facility_->read_source(2).setpoint_A, to[2], 1e-12);
}

TEST_F(ControllerTest, ComplianceSlowsTheRampWhenThereIsNoSlewLimit) {
  build(Policy::hold, 0.0);  // no slew limit: only L·dI/dt + R·I ≤ V bounds the ramp
  Vec3 to(4.0, 0.0, 0.0);
  SetResult r = controller_->set_field(coil_->field_from(to)).value();
  // (50 V − 2 Ω · 4 A) / 0.5 H = 84 A/s → 4 A in 4/84 s.
  EXPECT_NEAR(r.ramp_s, 4.0 / 84.0, 1e-9);
  const auto t0 = clock_->now();
  ASSERT_TRUE(wait_settled(r.generation).ok());
  EXPECT_GE(clock_->now() - t0, drivers::seconds(4.0 / 84.0));
}

TEST_F(ControllerTest, HoldingNeedsNoControllerTimer) {
  build(Policy::hold, 0.0);
  SetResult r = controller_->set_currents(Vec3(1.0, 2.0, 3.0)).value();
  ASSERT_TRUE(wait_settled(r.generation).ok());
  advance(2s);
  // Left: the three workers' poll timers, nothing of the controller's (no tick while holding),
  // and the workers read back at the holding pace, 0.25 s.
  EXPECT_EQ(clock_->pending_timers(), 3u);
  const auto ok_before = controller_->status().devices[0].stats.ok;
  for (int i = 0; i < 100; ++i) advance(10ms);
  EXPECT_EQ(controller_->status().devices[0].stats.ok - ok_before, 4u);
}

TEST_F(ControllerTest, ReplacingTheCoilKeepsTheCurrentsAndIsRefusedWhileAnythingMoves) {
  build(Policy::hold, 20.0);
  const model::CoilSystem calibrated(model::Triad::from_skew({2e-4, -1e-4, 3e-4}), Vec3(10020, -8982, 11016.5),
                                     Vec3(18010, 1490, -44005));
  SetResult r = controller_->set_field(Vec3(-40000, 30000, 50000)).value();
  advance(drivers::seconds(r.ramp_s / 2));
  auto refused = controller_->replace_coil(calibrated);
  ASSERT_FALSE(refused.ok());
  EXPECT_EQ(refused.error().reason, Reason::invalid_state);
  ASSERT_TRUE(wait_settled(r.generation).ok());

  controller_->keep_correction(true);
  EXPECT_EQ(controller_->replace_coil(calibrated).error().reason, Reason::invalid_state);
  controller_->keep_correction(false);

  const Vec3 before = commanded();
  ASSERT_TRUE(controller_->replace_coil(calibrated).ok());
  run();
  EXPECT_EQ(commanded(), before);  // no step: not one device write
  for (int a = 0; a < 3; ++a) EXPECT_EQ(facility_->read_source(a).setpoint_A, before[a]);
  Status s = controller_->status();
  ASSERT_TRUE(s.target_nT);
  EXPECT_LT((*s.target_nT - calibrated.field_from(before)).norm(), 1e-9);
  EXPECT_EQ(controller_->coil().scale_nT_per_A(), calibrated.scale_nT_per_A());
  // The next write plans with the new model.
  SetResult next = controller_->set_field(Vec3(-30000, 20000, 40000)).value();
  EXPECT_LT((next.currents_A - calibrated.currents_for(Vec3(-30000, 20000, 40000))).norm(), 1e-12);
}

TEST_F(ControllerTest, OverLimitIsRejectedAndNothingChanges) {
  build();
  SetResult first = controller_->set_field(Vec3(100, 200, 300)).value();
  ASSERT_TRUE(wait_settled(first.generation).ok());
  Status before = controller_->status();
  auto refused = controller_->set_currents(Vec3(0, 10.5, 0));
  ASSERT_FALSE(refused.ok());
  EXPECT_EQ(refused.error().reason, Reason::limit);
  EXPECT_EQ(refused.error().limit, "current_A");
  EXPECT_EQ(refused.error().axis, 1);
  EXPECT_DOUBLE_EQ(refused.error().value, 10.5);
  EXPECT_DOUBLE_EQ(refused.error().max, 10.0);
  run();
  Status after = controller_->status();
  EXPECT_EQ(after.generation, before.generation);
  for (int a = 0; a < 3; ++a) EXPECT_EQ(after.axes[a].commanded_A, before.axes[a].commanded_A);
}

TEST_F(ControllerTest, ANewWriteSupersedesTheOneWaitedFor) {
  build(Policy::hold, 1.0);
  SetResult slow = controller_->set_currents(Vec3(1.0, 0, 0)).value();
  std::optional<Outcome<>> done;
  controller_->async_wait_settled(slow.generation, 10s, [&](Outcome<> r) { done.emplace(std::move(r)); });
  SetResult next = controller_->set_currents(Vec3(0.5, 0, 0)).value();
  run();
  ASSERT_TRUE(done);
  ASSERT_FALSE(done->ok());
  EXPECT_EQ(done->error().reason, Reason::superseded);
  EXPECT_TRUE(wait_settled(next.generation).ok());
}

TEST_F(ControllerTest, DeviceLossLatchesAndOtherAxesHold) {
  build(Policy::hold);
  SetResult r = controller_->set_currents(Vec3(1.0, 2.0, 3.0)).value();
  ASSERT_TRUE(wait_settled(r.generation).ok());
  drivers::sim::InjectedFaults lost;
  lost.disconnected = true;
  facility_->set_source_faults(1, lost);
  run_until([&] { return controller_->status().state == State::fault; });
  const auto& faults = controller_->faults();
  ASSERT_EQ(faults.size(), 1u);
  EXPECT_EQ(faults[0].device, "psu-y");
  EXPECT_EQ(faults[0].reason, Reason::device_unavailable);
  EXPECT_FALSE(controller_->status().field_nT);  // the vector needs all three coils
  auto refused = controller_->set_currents(Vec3(0, 0, 0));
  ASSERT_FALSE(refused.ok());
  EXPECT_EQ(refused.error().reason, Reason::device_fault);
  EXPECT_DOUBLE_EQ(facility_->read_source(0).setpoint_A, 1.0);
  EXPECT_DOUBLE_EQ(facility_->read_source(2).setpoint_A, 3.0);
  // Clearing is refused while the device is still gone, accepted once it is back.
  EXPECT_EQ(controller_->clear_faults().error().reason, Reason::device_unavailable);
  facility_->clear_faults();
  run_until([&] { return controller_->clear_faults().ok(); });
  EXPECT_TRUE(controller_->faults().empty());
  EXPECT_DOUBLE_EQ(controller_->status().axes[1].commanded_A, 2.0);
}

TEST_F(ControllerTest, LostRepliesWithinTheFaultBudgetAreCountedNotLatched) {
  build(Policy::hold);
  // Budget 3: two lost replies in a row are retried at once and only counted.
  drivers::sim::InjectedFaults transient;
  transient.lost_replies = 2;
  facility_->set_source_faults(1, transient);
  SetResult r = controller_->set_currents(Vec3(1.0, 2.0, 3.0)).value();
  ASSERT_TRUE(wait_settled(r.generation).ok());
  EXPECT_TRUE(controller_->faults().empty());
  EXPECT_DOUBLE_EQ(facility_->read_source(1).setpoint_A, 2.0);
  const Status s = controller_->status();
  EXPECT_EQ(s.devices[1].stats.transient_errors, 2u);
  EXPECT_EQ(s.devices[1].stats.errors, 2u);
  EXPECT_EQ(s.devices[0].stats.transient_errors, 0u);

  // Three in a row exhaust it: the write fails and the fault latches, naming the device.
  transient.lost_replies = 3;
  facility_->set_source_faults(1, transient);
  auto failed = controller_->set_currents(Vec3(1.0, 2.5, 3.0)).value();
  const Outcome<> outcome = wait_settled(failed.generation);
  ASSERT_FALSE(outcome.ok());
  EXPECT_EQ(outcome.error().reason, Reason::timeout);
  EXPECT_EQ(outcome.error().device, "psu-y");
  ASSERT_EQ(controller_->faults().size(), 1u);
  EXPECT_EQ(controller_->faults()[0].device, "psu-y");
  EXPECT_EQ(controller_->status().devices[1].stats.transient_errors, 2u);
}

// The reports of a batch reach the controller together, taken when the last busy device
// reports; an error report is taken at once; the read-back timeout takes what waits before it
// judges (and waits for a device still busy: test_supervision.cpp). The z worker runs on an executor the test runs: a device still busy with its exchange.
// Each step is one write within the 5 ms tick at 20 A/s.
const Vec3 kStep(0.05, 0.06, 0.07);

TEST_F(ControllerTest, ABatchsReportsAreTakenWhenTheLastBusyDeviceHasReported) {
  held_axis_ = 2;
  build();
  SetResult r = controller_->set_currents(kStep).value();
  run();
  EXPECT_DOUBLE_EQ(facility_->read_source(0).setpoint_A, kStep[0]);
  EXPECT_DOUBLE_EQ(facility_->read_source(1).setpoint_A, kStep[1]);
  EXPECT_DOUBLE_EQ(*controller_->status().axes[0].setpoint_readback_A, 0.0);  // waits for z
  run_held_device();
  const Status s = controller_->status();
  for (int a = 0; a < 3; ++a) EXPECT_DOUBLE_EQ(*s.axes[a].setpoint_readback_A, kStep[a]) << a;
  EXPECT_TRUE(s.settled);
  EXPECT_TRUE(wait_settled(r.generation).ok());
}

TEST_F(ControllerTest, AnErrorReportIsTakenAtOnceWhileAnotherDeviceIsBusy) {
  held_axis_ = 2;
  build(Policy::hold);
  drivers::sim::InjectedFaults lost;
  lost.disconnected = true;
  facility_->set_source_faults(0, lost);
  ASSERT_TRUE(controller_->set_currents(kStep).ok());
  run();
  ASSERT_EQ(controller_->faults().size(), 1u);
  EXPECT_EQ(controller_->faults()[0].device, "psu-x");
  EXPECT_EQ(controller_->status().state, State::fault);
}

TEST_F(ControllerTest, WhileARampKeepsADeviceBusyEachTickTakesTheReportsThatWait) {
  held_axis_ = 2;
  build();
  ASSERT_TRUE(controller_->set_currents(Vec3(1.0, 1.0, 1.0)).ok());  // 50 ms at 20 A/s
  for (int tick = 0; tick < 4; ++tick) advance(5ms);
  // The fourth tick (at 20 ms) has taken x's report of the third step: 15 of 50 ms, 0.3 A.
  EXPECT_NEAR(*controller_->status().axes[0].setpoint_readback_A, 0.3, 1e-12);
  EXPECT_NEAR(facility_->read_source(0).setpoint_A, 0.4, 1e-12);  // the fourth step's, waiting
}

TEST_F(ControllerTest, FaultWithRampToZeroPolicyRampsTheHealthyAxes) {
  build(Policy::ramp_to_zero);
  SetResult r = controller_->set_currents(Vec3(1.0, 2.0, 3.0)).value();
  ASSERT_TRUE(wait_settled(r.generation).ok());
  drivers::sim::InjectedFaults lost;
  lost.disconnected = true;
  facility_->set_source_faults(2, lost);
  run_until([&] {
    return std::abs(facility_->read_source(0).setpoint_A) < 1e-12 &&
           std::abs(facility_->read_source(1).setpoint_A) < 1e-12;
  });
  EXPECT_NEAR(facility_->read_source(0).setpoint_A, 0.0, 1e-12);
  facility_->clear_faults();
  EXPECT_DOUBLE_EQ(facility_->read_source(2).setpoint_A, 3.0);  // the faulted one got nothing
}

TEST_F(ControllerTest, FrozenReadbackBecomesAReadbackMismatchFaultNamingTheAxis) {
  build();
  drivers::sim::InjectedFaults frozen;
  frozen.readback_frozen = true;
  facility_->set_source_faults(0, frozen);
  SetResult r = controller_->set_currents(Vec3(0.5, 0, 0)).value();
  auto settled = wait_settled(r.generation, 3s);
  ASSERT_FALSE(settled.ok());
  EXPECT_EQ(settled.error().reason, Reason::readback_mismatch);
  EXPECT_EQ(settled.error().device, "psu-x");
  EXPECT_EQ(settled.error().axis, 0);
  EXPECT_EQ(controller_->status().state, State::fault);
}

TEST_F(ControllerTest, ReadbackFaultWithRampToZeroIsReportedAsTheMismatchNotAsSuperseded) {
  build(Policy::ramp_to_zero);
  drivers::sim::InjectedFaults frozen;
  frozen.readback_frozen = true;
  facility_->set_source_faults(1, frozen);
  SetResult r = controller_->set_currents(Vec3(0, 0.5, 0)).value();
  auto settled = wait_settled(r.generation, 3s);
  ASSERT_FALSE(settled.ok());
  EXPECT_EQ(settled.error().reason, Reason::readback_mismatch);
}

TEST_F(ControllerTest, MeasuredCurrentMustFollowBeforeSettling) {
  build(Policy::hold, 0.0, /*time_constant_s=*/0.02);
  SetResult r = controller_->set_currents(Vec3(1.0, 0, 0)).value();
  const auto t0 = clock_->now();
  ASSERT_TRUE(wait_settled(r.generation).ok());
  // 1 A within 1 µA through a 20 ms first-order response needs ln(1e6)·20 ms ≈ 276 ms.
  EXPECT_GE(clock_->now() - t0, 270ms);
  EXPECT_NEAR(facility_->delivered_current(0), 1.0, 1e-6);
}

TEST_F(ControllerTest, OutputOffMeansZeroAmpsInTheReadback) {
  preset_ = Vec3(0.0, 1.5, 0.0);
  build();
  facility_->set_output(1, false);
  advance(kPoll);
  Status s = controller_->status();
  ASSERT_TRUE(s.axes[1].output_on);
  EXPECT_FALSE(*s.axes[1].output_on);
  EXPECT_NEAR(*s.axes[1].setpoint_readback_A, 1.5, 1e-12);  // the device still holds 1.5 A
  ASSERT_TRUE(s.readback_A);
  EXPECT_EQ((*s.readback_A)[1], 0.0);
  EXPECT_LT((*s.field_nT - coil_->field_from(Vec3::Zero())).norm(), 1e-9);
}

TEST_F(ControllerTest, StopWithRampToZeroEndsWithOutputsOff) {
  build();
  SetResult r = controller_->set_currents(Vec3(1.0, -1.0, 0.5)).value();
  ASSERT_TRUE(wait_settled(r.generation).ok());
  std::optional<Outcome<>> stopped;
  controller_->async_stop(Policy::ramp_to_zero, [&](Outcome<> o) { stopped.emplace(std::move(o)); });
  run_until([&] { return stopped.has_value(); });
  ASSERT_TRUE(stopped && stopped->ok());
  for (int a = 0; a < 3; ++a) EXPECT_FALSE(facility_->read_source(a).output_on);
  for (int a = 0; a < 3; ++a) EXPECT_NEAR(facility_->delivered_current(a), 0.0, 1e-9);
}

}  // namespace
}  // namespace coil::daemon
