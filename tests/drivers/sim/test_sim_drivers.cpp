// The in-process `simulated` drivers on a ManualClock: values, pacing and every injected fault.
#include <chrono>
#include <memory>

#include <gtest/gtest.h>

#include "coil/drivers/factory.hpp"
#include "coil/drivers/clock.hpp"
#include "coil/drivers/sim/drivers.hpp"
#include "coil/drivers/sim/facility.hpp"
#include "sim_test_support.hpp"

namespace coil::drivers::sim::test {
namespace {

using namespace std::chrono_literals;

class SimDriversTest : public ::testing::Test {
 protected:
  SimDriversTest() {
    SimulationSettings s = skewed_settings();
    s.sources.response_timeout_s = 0.2;
    SimMagnetometerSettings m;
    m.rate_hz = 20.0;
    m.range_nT = 200000.0;
    s.magnetometers["fgm"] = m;
    facility_ = make_facility(s, clock_);
    source_ = make_simulated_current_source(
        CurrentSourceConfig{
            "psu-zx", CurrentSourceDriver::simulated, {2, 0}, SimulatedSourceSettings{}},
        *facility_);
    magnetometer_ =
        make_simulated_magnetometer(MagnetometerConfig{"dut", MagnetometerDriver::simulated,
                                                       SimulatedMagnetometerSettings{"fgm"}},
                                    *facility_);
  }

  double elapsed_s(Clock::time_point since) const {
    return std::chrono::duration<double>(clock_->now() - since).count();
  }

  std::shared_ptr<ManualClock> clock_ = std::make_shared<ManualClock>();
  std::unique_ptr<SimulatedFacility> facility_;
  std::unique_ptr<CurrentSource> source_;
  std::unique_ptr<Magnetometer> magnetometer_;
};

TEST_F(SimDriversTest, ChannelsDriveTheirAxesAndReadBack) {
  ASSERT_TRUE(source_->connect());
  EXPECT_EQ(source_->channel_count(), 2u);
  ASSERT_TRUE(source_->set_current(0, 1.75));
  ASSERT_TRUE(source_->set_current(1, -0.5));
  EXPECT_DOUBLE_EQ(facility_->source_state(2).setpoint_A, 1.75);
  EXPECT_DOUBLE_EQ(facility_->source_state(0).setpoint_A, -0.5);
  EXPECT_DOUBLE_EQ(facility_->source_state(1).setpoint_A, 0.0);

  auto state = source_->read_channel(0);
  ASSERT_TRUE(state) << state.error().message;
  EXPECT_DOUBLE_EQ(state.value().setpoint_A, 1.75);
  ASSERT_TRUE(state.value().measured_A);
  EXPECT_DOUBLE_EQ(*state.value().measured_A, 1.75);
  EXPECT_EQ(state.value().output_on, std::optional<bool>(true));
  EXPECT_EQ(state.value().status, 0u);
  EXPECT_TRUE(state.value().fault.empty());

  ASSERT_TRUE(source_->set_output(0, false));
  EXPECT_FALSE(facility_->source_state(2).output_on);
  EXPECT_DOUBLE_EQ(*source_->read_channel(0).value().measured_A, 0.0);
  EXPECT_EQ(source_->stats().ok, 5u);
  EXPECT_TRUE(source_->stats().connected);
}

TEST_F(SimDriversTest, RefusesWhatARealDeviceWouldRefuse) {
  auto not_yet = source_->set_current(0, 1.0);
  ASSERT_FALSE(not_yet);
  EXPECT_EQ(not_yet.error().code, Errc::not_connected);
  ASSERT_TRUE(source_->connect());
  auto beyond = source_->set_current(0, 5.5);
  ASSERT_FALSE(beyond);
  EXPECT_EQ(beyond.error().code, Errc::device_exception);
  EXPECT_NE(beyond.error().message.find("psu-zx"), std::string::npos);
  EXPECT_EQ(source_->set_current(2, 1.0).error().code, Errc::invalid_argument);
  EXPECT_EQ(source_->set_current(0, std::nan("")).error().code, Errc::invalid_argument);
  EXPECT_THROW(
      make_simulated_current_source(
          {"bad", CurrentSourceDriver::simulated, {3}, SimulatedSourceSettings{}}, *facility_),
      std::invalid_argument);
}

TEST_F(SimDriversTest, DisconnectFailsThenReconnectsWhenTheFaultClears) {
  ASSERT_TRUE(source_->connect());
  facility_->set_source_faults(0, InjectedFaults{.disconnected = true});
  auto lost = source_->read_channel(0);
  ASSERT_FALSE(lost);
  EXPECT_EQ(lost.error().code, Errc::io_error);
  EXPECT_FALSE(source_->stats().connected);
  auto still = source_->set_current(0, 1.0);
  ASSERT_FALSE(still);
  EXPECT_EQ(still.error().code, Errc::not_connected);
  EXPECT_DOUBLE_EQ(facility_->source_state(2).setpoint_A, 0.0);  // nothing reached the device

  facility_->clear_faults();
  ASSERT_TRUE(source_->read_channel(0));
  EXPECT_EQ(source_->stats().reconnects, 1u);
  EXPECT_EQ(source_->stats().errors, 2u);
  EXPECT_TRUE(source_->stats().connected);
}

TEST_F(SimDriversTest, ConnectIsRefusedWhileDisconnected) {
  facility_->set_source_faults(2, InjectedFaults{.disconnected = true});
  auto r = source_->connect();
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::not_connected);
}

TEST_F(SimDriversTest, StallShorterThanTheTimeoutDelaysLongerTimesOut) {
  ASSERT_TRUE(source_->connect());
  facility_->set_source_faults(0, InjectedFaults{.stall_s = 0.05});
  auto t0 = clock_->now();
  ASSERT_TRUE(source_->set_current(0, 1.0));
  EXPECT_NEAR(elapsed_s(t0), 0.05, 1e-9);

  facility_->set_source_faults(0, InjectedFaults{.stall_s = 3.0});
  t0 = clock_->now();
  auto r = source_->set_current(0, 2.0);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::timeout);
  EXPECT_NEAR(elapsed_s(t0), 0.2, 1e-9);  // sources.response_timeout_s, not the stall
  EXPECT_DOUBLE_EQ(facility_->source_state(2).setpoint_A, 1.0);
  EXPECT_NEAR(source_->stats().max_io_s, 0.2, 1e-9);
}

TEST_F(SimDriversTest, InjectedExceptionIsADeviceException) {
  ASSERT_TRUE(source_->connect());
  facility_->set_source_faults(2, InjectedFaults{.modbus_exception = 4});
  auto r = source_->read_channel(1);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::device_exception);
  EXPECT_NE(r.error().message.find("code 4"), std::string::npos);
}

TEST_F(SimDriversTest, FrozenReadbackAcknowledgesButDoesNotFollow) {
  ASSERT_TRUE(source_->connect());
  ASSERT_TRUE(source_->set_current(0, 1.0));
  facility_->set_source_faults(2, InjectedFaults{.readback_frozen = true});
  ASSERT_TRUE(source_->set_current(0, 3.0));
  const auto s = source_->read_channel(0).value();
  EXPECT_DOUBLE_EQ(s.setpoint_A, 1.0);
  EXPECT_DOUBLE_EQ(*s.measured_A, 1.0);
  EXPECT_DOUBLE_EQ(facility_->delivered_current(2), 1.0);
}

TEST_F(SimDriversTest, StatusBitsAreReportedAsALatchedFault) {
  ASSERT_TRUE(source_->connect());
  facility_->set_source_faults(0, InjectedFaults{.status_bits = 0x24});
  const auto s = source_->read_channel(1).value();
  EXPECT_EQ(s.status, 0x24u);
  EXPECT_EQ(s.fault, "status 0x00000024");
  EXPECT_TRUE(source_->read_channel(0).value().fault.empty());  // axis 2 is clean
}

TEST_F(SimDriversTest, MagnetometerIsPacedAtItsRateAndNumbered) {
  EXPECT_TRUE(magnetometer_->identity().empty());
  ASSERT_TRUE(magnetometer_->connect());
  EXPECT_NE(magnetometer_->identity().find("fgm"), std::string::npos);
  const auto first = magnetometer_->read_sample(200ms);
  ASSERT_TRUE(first) << first.error().message;
  Clock::time_point previous = first.value().monotonic;
  EXPECT_EQ(first.value().sequence, 1u);
  for (std::uint64_t k = 2; k <= 5; ++k) {
    const auto s = magnetometer_->read_sample(200ms);
    ASSERT_TRUE(s);
    EXPECT_EQ(s.value().sequence, k);
    EXPECT_NEAR(std::chrono::duration<double>(s.value().monotonic - previous).count(), 0.05, 1e-9);
    EXPECT_EQ(s.value().quality, SampleQuality::valid);
    ASSERT_TRUE(s.value().temperature_C);
    previous = s.value().monotonic;
  }
  const auto t0 = clock_->now();
  const auto late = magnetometer_->read_sample(20ms);
  ASSERT_FALSE(late);
  EXPECT_EQ(late.error().code, Errc::timeout);
  EXPECT_NEAR(elapsed_s(t0), 0.02, 1e-9);
  // The sample that was not ready is delivered on the next call, still on the 50 ms grid.
  const auto next = magnetometer_->read_sample(200ms);
  ASSERT_TRUE(next);
  EXPECT_NEAR(std::chrono::duration<double>(next.value().monotonic - previous).count(), 0.05, 1e-9);
}

TEST_F(SimDriversTest, MagnetometerFaults) {
  ASSERT_TRUE(magnetometer_->connect());
  facility_->set_magnetometer_faults("fgm", InjectedFaults{.overload = true});
  EXPECT_EQ(magnetometer_->read_sample(200ms).value().quality, SampleQuality::overload);

  facility_->set_magnetometer_faults("fgm", InjectedFaults{.disconnected = true});
  EXPECT_EQ(magnetometer_->read_sample(200ms).error().code, Errc::io_error);
  EXPECT_EQ(magnetometer_->read_sample(200ms).error().code, Errc::not_connected);

  facility_->set_magnetometer_faults("fgm", InjectedFaults{.stall_s = 1.0});
  EXPECT_EQ(magnetometer_->read_sample(200ms).error().code, Errc::timeout);

  facility_->clear_faults();
  const auto ok = magnetometer_->read_sample(200ms);
  ASSERT_TRUE(ok);
  EXPECT_EQ(ok.value().quality, SampleQuality::valid);
  EXPECT_EQ(magnetometer_->stats().reconnects, 1u);
}

TEST_F(SimDriversTest, FactoryBuildsTheSimulatedDrivers) {
  auto src = make_current_source(
      {"psu-x", CurrentSourceDriver::simulated, {0}, SimulatedSourceSettings{{0}}},
      facility_.get());
  ASSERT_TRUE(src->connect());
  ASSERT_TRUE(src->set_current(0, 0.25));
  EXPECT_DOUBLE_EQ(facility_->source_state(0).setpoint_A, 0.25);
  auto mag = make_magnetometer(
      {"fgm", MagnetometerDriver::simulated, SimulatedMagnetometerSettings{}}, facility_.get());
  ASSERT_TRUE(mag->connect());
  EXPECT_TRUE(mag->read_sample(200ms));
  EXPECT_THROW(
      make_simulated_magnetometer(
          {"x", MagnetometerDriver::simulated, SimulatedMagnetometerSettings{"nope"}}, *facility_),
      std::invalid_argument);
}

}  // namespace
}  // namespace coil::drivers::sim::test
