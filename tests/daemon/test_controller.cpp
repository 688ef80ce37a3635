// Controller against the in-process simulated facility: limits, ramps, read-back, faults.
#include "coil/daemon/controller.hpp"

#include <gtest/gtest.h>

#include <chrono>
#include <memory>
#include <thread>

#include "coil/drivers/sim/drivers.hpp"
#include "coil/drivers/sim/facility.hpp"
#include "coil/model/triad.hpp"

namespace coil::daemon {
namespace {

using namespace std::chrono_literals;
using protocol::ErrorCode;
using protocol::RpcError;

constexpr double kArcsec = 4.84813681109536e-6;

class ControllerTest : public ::testing::Test {
 protected:
  void build(Policy on_fault = Policy::hold, double slew = 20.0) {
    model::Triad triad = model::Triad::from_skew({30 * kArcsec, -12 * kArcsec, 45 * kArcsec});
    coil_ = std::make_unique<model::CoilSystem>(triad, Vec3(10000, -9000, 11000),
                                                Vec3(18000, 1500, -44000));
    drivers::sim::SimulationSettings sim;
    sim.background_nT = coil_->background_nT();
    sim.sources.range_A = 20;
    facility_ = std::make_unique<drivers::sim::SimulatedFacility>(sim, *coil_);
    for (int a = 0; a < 3; ++a) facility_->set_output(a, true);
    for (int a = 0; a < 3; ++a) facility_->set_setpoint(a, preset_[a]);
    std::vector<SourceWorker*> workers;
    for (int a = 0; a < 3; ++a) {
      drivers::CurrentSourceConfig c{std::string("psu-") + "xyz"[a], "simulated", {a},
                                     drivers::SimulatedSourceSettings{{a}}};
      workers_.push_back(std::make_unique<SourceWorker>(
          drivers::sim::make_simulated_current_source(c, *facility_), 5ms));
      workers.push_back(workers_.back().get());
    }
    ControllerSettings s{*coil_, {}, Vec3::Constant(200000), {}, {}, 0.005, 1e-6, 0.5, on_fault};
    for (int a = 0; a < 3; ++a) {
      s.limits[a] = AxisLimits{10.0, slew, 50.0, 0.5, 2.0};
      s.channels[a] = ChannelRef{static_cast<std::size_t>(a), 0};
    }
    controller_ = std::make_unique<Controller>(s, workers);
    ASSERT_TRUE(controller_->adopt(2s));
  }

  void TearDown() override {
    controller_.reset();
    for (auto& w : workers_) w->stop();
  }

  bool wait_settled(std::uint64_t generation, std::chrono::milliseconds timeout = 5s) {
    auto deadline = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < deadline) {
      auto s = controller_->settle_state(generation);
      if (s.settled) return true;
      if (s.failure || s.superseded) return false;
      std::this_thread::sleep_for(2ms);
    }
    return false;
  }

  template <class F>
  bool eventually(F f, std::chrono::milliseconds timeout = 3s) {
    auto deadline = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < deadline) {
      if (f()) return true;
      std::this_thread::sleep_for(2ms);
    }
    return false;
  }

  Vec3 preset_ = Vec3::Zero();
  std::unique_ptr<model::CoilSystem> coil_;
  std::unique_ptr<drivers::sim::SimulatedFacility> facility_;
  std::vector<std::unique_ptr<SourceWorker>> workers_;
  std::unique_ptr<Controller> controller_;
};

TEST_F(ControllerTest, GivenSourcesAtCurrentWhenStartingThenAdoptsWithoutWriting) {
  preset_ = Vec3(3.2, -1.5, 0.25);
  build();
  Status s = controller_->status();
  for (int a = 0; a < 3; ++a) EXPECT_DOUBLE_EQ(s.axes[a].commanded_A, preset_[a]);
  ASSERT_TRUE(s.target_nT);
  EXPECT_LT((*s.target_nT - coil_->field_from(preset_)).norm(), 1e-9);
  std::this_thread::sleep_for(50ms);
  for (auto& w : workers_) EXPECT_EQ(w->snapshot().commands_sent, 0u);
  for (int a = 0; a < 3; ++a) EXPECT_DOUBLE_EQ(facility_->read_source(a).setpoint_A, preset_[a]);
}

TEST_F(ControllerTest, FieldSetSendsEq7CurrentsAndVerifiesReadback) {
  build();
  Vec3 target(1000, -2000, 3000);
  SetResult r = controller_->set_field(target);
  Vec3 expect = coil_->currents_for(target);
  EXPECT_LT((r.currents_A - expect).norm(), 1e-12);
  ASSERT_TRUE(wait_settled(r.generation));
  for (int a = 0; a < 3; ++a) EXPECT_NEAR(facility_->read_source(a).setpoint_A, expect[a], 1e-12);
  Status s = controller_->status();
  ASSERT_TRUE(s.field_nT);
  EXPECT_LT((*s.field_nT - target).norm(), 1e-6);
  EXPECT_EQ(s.state, State::holding);
}

TEST_F(ControllerTest, RampIsStraightInFieldSpaceAndSlewLimited) {
  build(Policy::hold, 20.0);
  Vec3 target(-40000, 30000, 50000);
  Vec3 to = coil_->currents_for(target);
  Vec3 from;
  for (int a = 0; a < 3; ++a) from[a] = controller_->status().axes[a].commanded_A;
  SetResult r = controller_->set_field(target);
  double expected_s = (to - from).cwiseAbs().maxCoeff() / 20.0;
  EXPECT_NEAR(r.ramp_s, expected_s, 1e-12);
  ASSERT_GT(r.ramp_s, 0.1);
  // Mid-ramp, every axis has covered the same fraction of its step.
  std::this_thread::sleep_for(std::chrono::duration<double>(r.ramp_s / 2));
  Status s = controller_->status();
  EXPECT_EQ(s.state, State::ramping);
  std::vector<double> fractions;
  for (int a = 0; a < 3; ++a) {
    fractions.push_back((s.axes[a].commanded_A - from[a]) / (to[a] - from[a]));
  }
  EXPECT_GT(fractions[0], 0.2);
  EXPECT_LT(fractions[0], 0.8);
  EXPECT_NEAR(fractions[1], fractions[0], 1e-12);
  EXPECT_NEAR(fractions[2], fractions[0], 1e-12);
  ASSERT_TRUE(wait_settled(r.generation));
}

TEST_F(ControllerTest, ComplianceSlowsTheRampWhenThereIsNoSlewLimit) {
  build(Policy::hold, 0.0);  // no slew limit: only L·dI/dt + R·I ≤ V bounds the ramp
  Vec3 to(4.0, 0.0, 0.0);
  Vec3 field = coil_->field_from(to);
  SetResult r = controller_->set_field(field);
  // (50 V − 2 Ω · 4 A) / 0.5 H = 84 A/s → 4 A in 4/84 s.
  EXPECT_NEAR(r.ramp_s, 4.0 / 84.0, 1e-9);
  ASSERT_TRUE(wait_settled(r.generation));
}

TEST_F(ControllerTest, OverLimitIsRejectedAndNothingChanges) {
  build();
  SetResult first = controller_->set_field(Vec3(100, 200, 300));
  ASSERT_TRUE(wait_settled(first.generation));
  Status before = controller_->status();
  try {
    controller_->set_currents(Vec3(0, 10.5, 0));
    FAIL() << "no limit error";
  } catch (const RpcError& e) {
    EXPECT_EQ(e.code, static_cast<int>(ErrorCode::limit));
    EXPECT_EQ(e.data.at("limit"), "current_A");
    EXPECT_EQ(e.data.at("axis"), "y");
  }
  Status after = controller_->status();
  EXPECT_EQ(after.generation, before.generation);
  for (int a = 0; a < 3; ++a) EXPECT_EQ(after.axes[a].commanded_A, before.axes[a].commanded_A);
}

TEST_F(ControllerTest, DeviceLossLatchesAndOtherAxesHold) {
  build(Policy::hold);
  SetResult r = controller_->set_currents(Vec3(1.0, 2.0, 3.0));
  ASSERT_TRUE(wait_settled(r.generation));
  drivers::sim::InjectedFaults lost;
  lost.disconnected = true;
  facility_->set_source_faults(1, lost);
  ASSERT_TRUE(eventually([&] { return controller_->status().state == State::fault; }));
  auto faults = controller_->faults();
  ASSERT_EQ(faults.size(), 1u);
  EXPECT_EQ(faults[0].device, "psu-y");
  EXPECT_EQ(faults[0].code, ErrorCode::device_unavailable);
  EXPECT_FALSE(controller_->status().field_nT);  // the vector needs all three coils
  EXPECT_THROW(controller_->set_currents(Vec3(0, 0, 0)), RpcError);
  EXPECT_DOUBLE_EQ(facility_->read_source(0).setpoint_A, 1.0);
  EXPECT_DOUBLE_EQ(facility_->read_source(2).setpoint_A, 3.0);
  // Clearing is refused while the device is still gone, accepted once it is back.
  EXPECT_THROW(controller_->clear_faults(), RpcError);
  facility_->clear_faults();
  ASSERT_TRUE(eventually([&] {
    try {
      controller_->clear_faults();
      return true;
    } catch (const RpcError&) {
      return false;
    }
  }));
  EXPECT_TRUE(controller_->faults().empty());
  EXPECT_DOUBLE_EQ(controller_->status().axes[1].commanded_A, 2.0);
}

TEST_F(ControllerTest, FaultWithRampToZeroPolicyRampsTheHealthyAxes) {
  build(Policy::ramp_to_zero);
  SetResult r = controller_->set_currents(Vec3(1.0, 2.0, 3.0));
  ASSERT_TRUE(wait_settled(r.generation));
  drivers::sim::InjectedFaults lost;
  lost.disconnected = true;
  facility_->set_source_faults(2, lost);
  ASSERT_TRUE(eventually([&] {
    return std::abs(facility_->read_source(0).setpoint_A) < 1e-12 &&
           std::abs(facility_->read_source(1).setpoint_A) < 1e-12;
  }));
  facility_->clear_faults();
  EXPECT_DOUBLE_EQ(facility_->read_source(2).setpoint_A, 3.0);  // the faulted one got nothing
}

TEST_F(ControllerTest, FrozenReadbackBecomesAReadbackMismatchFault) {
  build();
  drivers::sim::InjectedFaults frozen;
  frozen.readback_frozen = true;
  facility_->set_source_faults(0, frozen);
  SetResult r = controller_->set_currents(Vec3(0.5, 0, 0));
  EXPECT_FALSE(wait_settled(r.generation, 3s));
  auto s = controller_->settle_state(r.generation);
  ASSERT_TRUE(s.failure);
  EXPECT_EQ(s.failure->code, static_cast<int>(ErrorCode::readback_mismatch));
  EXPECT_EQ(controller_->status().state, State::fault);
}

TEST_F(ControllerTest, StopWithRampToZeroEndsWithOutputsOff) {
  build();
  SetResult r = controller_->set_currents(Vec3(1.0, -1.0, 0.5));
  ASSERT_TRUE(wait_settled(r.generation));
  controller_->begin_stop(Policy::ramp_to_zero);
  ASSERT_TRUE(controller_->wait_stopped(5s));
  ASSERT_TRUE(eventually([&] {
    for (int a = 0; a < 3; ++a) {
      if (facility_->read_source(a).output_on) return false;
    }
    return true;
  }));
  for (int a = 0; a < 3; ++a) EXPECT_NEAR(facility_->delivered_current(a), 0.0, 1e-9);
}

}  // namespace
}  // namespace coil::daemon
