// MagnetometerWorker with a computed (simulated) magnetometer: no thread, a timer on the control
// executor takes each sample when it is due; a lost link reconnects with back-off.
#include "coil/daemon/magnetometer_worker.hpp"

#include <gtest/gtest.h>

#include <vector>

#include "coil/drivers/sim/drivers.hpp"
#include "daemon_test_support.hpp"

namespace coil::daemon {
namespace {

using namespace std::chrono_literals;

class ComputedMagnetometerTest : public ::testing::Test, protected ControllerRig {
 protected:
  void configure(drivers::sim::SimulationSettings& sim) override {
    drivers::sim::SimMagnetometerSettings m;
    m.rate_hz = 100;
    m.range_nT = 200000;
    sim.magnetometers["fgm"] = m;
  }
  void SetUp() override {
    build();
    worker_ = std::make_unique<MagnetometerWorker>(
        drivers::sim::make_simulated_magnetometer(
            drivers::MagnetometerConfig{"dut", drivers::MagnetometerDriver::simulated,
                                        drivers::SimulatedMagnetometerSettings{"fgm"}},
            *facility_),
        io_.get_executor(), *clock_, [this](const std::string&, const drivers::Sample& s) { got_.push_back(s); });
  }
  void TearDown() override { worker_->stop(); }

  /// Virtual time in 10 ms steps: a timer re-armed for a time already passed fires at the next.
  void step_for(std::chrono::milliseconds d) {
    for (auto t = 0ms; t < d; t += 10ms) advance(10ms);
  }

  std::unique_ptr<MagnetometerWorker> worker_;
  std::vector<drivers::Sample> got_;
};

TEST_F(ComputedMagnetometerTest, TakesEverySampleWhenDueOnTheControlExecutor) {
  const auto start = clock_->now();
  worker_->start();
  run();
  EXPECT_TRUE(worker_->status().connected);
  for (int i = 0; i < 100; ++i) advance(10ms);
  // One at the start, then one every 10 ms: 101 in 1 s, in sequence, each stamped at its due time.
  ASSERT_EQ(got_.size(), 101u);
  for (std::size_t i = 0; i < got_.size(); ++i) {
    EXPECT_EQ(got_[i].sequence, i + 1);
    EXPECT_EQ(got_[i].monotonic - start, i * 10ms);
  }
  EXPECT_EQ(worker_->status().lost, 0u);
  worker_->stop();
  step_for(100ms);
  EXPECT_EQ(got_.size(), 101u);
}

TEST_F(ComputedMagnetometerTest, AReaderThatFellBehindGetsTheCurrentSampleAndKeepsTheGrid) {
  const auto start = clock_->now();
  worker_->start();
  run();
  step_for(30ms);
  ASSERT_EQ(got_.size(), 4u);  // at 0, 10, 20, 30 ms
  advance(35ms);  // the control thread was busy: the sample due at 40 ms is taken at 65 ms
  advance(5ms);
  step_for(20ms);
  // One sample for the late read (the current one, not a backlog of 40, 50 and 60 ms), then the
  // grid again: 70, 80, 90 ms.
  ASSERT_EQ(got_.size(), 8u);
  EXPECT_EQ(got_[4].monotonic - start, 65ms);
  EXPECT_EQ(got_[5].monotonic - start, 70ms);
  EXPECT_EQ(got_[7].monotonic - start, 90ms);
  EXPECT_EQ(worker_->status().stats.errors, 0u);
}

TEST_F(ComputedMagnetometerTest, ALostLinkIsReportedAndReconnectsWithBackOff) {
  worker_->start();
  run();
  step_for(50ms);
  drivers::sim::InjectedFaults lost;
  lost.disconnected = true;
  facility_->set_magnetometer_faults("fgm", lost);
  advance(10ms);
  EXPECT_FALSE(worker_->status().connected);
  const std::size_t before = got_.size();
  step_for(1s);  // refused at every back-off retry
  EXPECT_EQ(got_.size(), before);
  EXPECT_FALSE(worker_->status().connected);
  facility_->set_magnetometer_faults("fgm", {});
  for (int i = 0; i < 600 && !worker_->status().connected; ++i) advance(10ms);
  EXPECT_TRUE(worker_->status().connected);
  step_for(100ms);
  EXPECT_GE(got_.size(), before + 10);
}

}  // namespace
}  // namespace coil::daemon
