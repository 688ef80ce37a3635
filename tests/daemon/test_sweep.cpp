// The sweep coroutine in virtual time: each point is set, settled, waited and averaged on the
// simulated facility; pause, resume and cancel take effect on events, not on polls.
#include "coil/daemon/sweep.hpp"

#include <gtest/gtest.h>

#include <filesystem>

#include "coil/drivers/sim/drivers.hpp"
#include "coil/model/directions.hpp"
#include "daemon_test_support.hpp"

namespace coil::daemon {
namespace {

constexpr double kRate_hz = 50.0;

class SweepTest : public ::testing::Test, protected ControllerRig {
 protected:
  void configure(drivers::sim::SimulationSettings& sim) override {
    drivers::sim::SimMagnetometerSettings m;
    m.rate_hz = kRate_hz;
    m.range_nT = 200000.0;
    m.noise_nT = 0.05;
    sim.magnetometers["fgm"] = m;
  }

  void SetUp() override {
    build(Policy::hold, 0.0, 0.0, 0.0);  // no slew or compliance limit: every point is one step
    auto driver = drivers::sim::make_simulated_magnetometer(
        drivers::MagnetometerConfig{"dut", drivers::MagnetometerDriver::simulated, drivers::SimulatedMagnetometerSettings{"fgm"}}, *facility_);
    mags_.push_back(std::make_unique<MagnetometerWorker>(std::move(driver), io_.get_executor(), *clock_,
                                                         [this](const std::string&, const drivers::Sample&) { ++sunk_; }));
    mags_[0]->set_connected(true, "simulated fgm");
    data_dir_ = std::filesystem::temp_directory_path() /
                ("coild-sweep-test-" + std::to_string(::testing::UnitTest::GetInstance()->random_seed()) + "-" +
                 ::testing::UnitTest::GetInstance()->current_test_info()->name());
    sweeps_ = std::make_unique<SweepManager>(io_, *clock_, *controller_, mags_, nullptr, data_dir_,
                                             [this](const SweepProgress& p) { progress_.push_back(p); });
    pump_ = std::make_unique<drivers::Timer>(*clock_, io_.get_executor());
    arm_pump();
  }

  void TearDown() override { std::filesystem::remove_all(data_dir_); }

  /// The sensor's stream: one sample of the simulated sensor every 1/rate of virtual time.
  void arm_pump() {
    pump_->expires_after(drivers::seconds(1.0 / kRate_hz));
    pump_->async_wait([this](boost::system::error_code ec) {
      if (ec) return;
      auto r = facility_->sample_magnetometer("fgm");
      drivers::Sample s;
      s.utc = clock_->utc();
      s.monotonic = r.time;
      s.eu = r.eu;
      s.quality = drivers::SampleQuality::valid;
      s.sequence = ++sequence_;
      mags_[0]->deliver(s);
      arm_pump();
    });
  }

  SweepRequest request(int points, double settle_s, std::size_t samples) {
    SweepRequest r;
    r.shells_nT = {30000.0};
    r.directions = model::fibonacci_directions(points);
    r.settle_s = settle_s;
    r.samples = samples;
    r.magnetometer = "dut";
    return r;
  }

  SweepState state(std::uint64_t id) { return sweeps_->progress(id).value().state; }

  std::vector<std::unique_ptr<MagnetometerWorker>> mags_;
  std::unique_ptr<SweepManager> sweeps_;
  std::unique_ptr<drivers::Timer> pump_;
  std::filesystem::path data_dir_;
  std::vector<SweepProgress> progress_;
  std::uint64_t sequence_ = 0;
  std::uint64_t sunk_ = 0;
};

TEST_F(SweepTest, EveryPointIsMeasuredAtItsFieldAndTheResultFileWritten) {
  const auto t0 = clock_->now();
  const std::uint64_t id = sweeps_->start(request(12, 0.1, 5)).value();
  run_until([&] { return state(id) != SweepState::running; });
  ASSERT_EQ(state(id), SweepState::done);
  auto points = sweeps_->points(id).value();
  ASSERT_EQ(points.size(), 12u);
  for (const auto& p : points) {
    ASSERT_TRUE(p.field_nT);
    // The field the coils make is the target (the simulated coil is the configured one) ...
    EXPECT_LT((*p.field_nT - p.target_nT).norm(), 1e-6);
    EXPECT_NEAR(p.target_nT.norm(), 30000.0, 1e-9);
    // ... and the sensor's mean is its noise-free output there within 4σ/√n of the noise.
    Vec3 expect = facility_->magnetometer_output_for_field("fgm", p.target_nT);
    EXPECT_LT((p.eu_mean - expect).cwiseAbs().maxCoeff(), 4 * 0.05 / std::sqrt(5.0) + 1e-9);
    EXPECT_EQ(p.count, 5u);
  }
  // Each point: 0.1 s settle, then 5 samples at 50 Hz (the first ≤ 20 ms after the settle).
  const double elapsed = std::chrono::duration<double>(clock_->now() - t0).count();
  EXPECT_GE(elapsed, 12 * (0.1 + 4 / kRate_hz) - 1e-9);
  EXPECT_LT(elapsed, 12 * (0.1 + 5 / kRate_hz) + 0.05);
  ASSERT_EQ(progress_.back().state, SweepState::done);
  EXPECT_EQ(progress_.back().point, 12u);
  EXPECT_EQ(progress_.back().unstable, 0u);  // a still background: every window's halves agree
  for (const auto& p : points) EXPECT_FALSE(p.unstable);
  EXPECT_TRUE(std::filesystem::exists(data_dir_ / "sweep-1.json"));
  EXPECT_EQ(controller_->status().state, State::holding);
}

TEST_F(SweepTest, OnEndLeavesTheLastPointZeroCurrentOrZeroField) {
  SweepRequest r = request(4, 0.0, 3);
  const std::uint64_t held = sweeps_->start(r).value();
  run_until([&] { return state(held) != SweepState::running && controller_->status().settled; });
  ASSERT_EQ(state(held), SweepState::done);
  EXPECT_GT(
      controller_->status().axes[0].commanded_A * controller_->status().axes[0].commanded_A +
          controller_->status().axes[2].commanded_A * controller_->status().axes[2].commanded_A,
      0.01);  // hold: the last point's currents stay

  r.on_end = SweepEnd::zero_current;
  const std::uint64_t zeroed = sweeps_->start(r).value();
  run_until([&] { return state(zeroed) != SweepState::running && controller_->status().settled; });
  ASSERT_EQ(state(zeroed), SweepState::done);
  for (const auto& axis : controller_->status().axes) EXPECT_EQ(axis.commanded_A, 0.0);

  r.on_end = SweepEnd::zero_field;
  const std::uint64_t nulled = sweeps_->start(r).value();
  run_until([&] { return state(nulled) != SweepState::running && controller_->status().settled; });
  ASSERT_EQ(state(nulled), SweepState::done);
  const Status s = controller_->status();
  ASSERT_TRUE(s.target_nT);
  EXPECT_EQ(*s.target_nT, Vec3::Zero());
  ASSERT_TRUE(s.field_nT);
  EXPECT_LT(s.field_nT->norm(), 1.0);
  EXPECT_EQ(s.state, State::holding);
}

TEST_F(SweepTest, PauseTakesEffectBetweenPointsAndResumeContinues) {
  const std::uint64_t id = sweeps_->start(request(6, 0.05, 3)).value();
  run_until([&] { return sweeps_->progress(id).value().point >= 2; });
  ASSERT_TRUE(sweeps_->pause(id).ok());
  run_until([&] { return state(id) == SweepState::paused; });
  ASSERT_EQ(state(id), SweepState::paused);
  const std::size_t at = sweeps_->progress(id).value().point;
  EXPECT_GE(at, 2u);
  EXPECT_LT(at, 6u);
  // While paused, time passes and nothing is measured; clients may move the field.
  advance(2s);
  EXPECT_EQ(sweeps_->progress(id).value().point, at);
  EXPECT_EQ(controller_->status().state, State::holding);
  ASSERT_TRUE(sweeps_->resume(id).ok());
  run_until([&] { return state(id) != SweepState::running; });
  EXPECT_EQ(state(id), SweepState::done);
  EXPECT_EQ(sweeps_->points(id).value().size(), 6u);
}

TEST_F(SweepTest, CancelAbortsTheWaitAtOnce) {
  const std::uint64_t id = sweeps_->start(request(4, 3600.0, 3)).value();  // an hour's settle
  run();
  advance(1s);
  ASSERT_EQ(state(id), SweepState::running);
  const auto before = clock_->now();
  ASSERT_TRUE(sweeps_->cancel(id, "alice").ok());
  run();
  EXPECT_EQ(state(id), SweepState::cancelled);
  EXPECT_EQ(sweeps_->progress(id).value().stopped_by, "alice");
  EXPECT_EQ(clock_->now(), before);  // no virtual time needed: the settle timer was cancelled
  EXPECT_EQ(sweeps_->points(id).value().size(), 0u);
}

TEST_F(SweepTest, APointBeyondTheLimitsRefusesTheWholeSweepUpFront) {
  SweepRequest r = request(8, 0.0, 1);
  r.shells_nT = {30000.0, 5e6};
  auto refused = sweeps_->start(r);
  ASSERT_FALSE(refused.ok());
  EXPECT_EQ(refused.error().reason, Reason::limit);
  EXPECT_NE(refused.error().message.find("sweep point 8"), std::string::npos);
  EXPECT_FALSE(sweeps_->progress(std::nullopt).ok());  // nothing started
}

TEST_F(SweepTest, ADeviceFaultFailsTheSweepWithTheFault) {
  const std::uint64_t id = sweeps_->start(request(6, 0.05, 3)).value();
  run_until([&] { return sweeps_->progress(id).value().point >= 1; });
  drivers::sim::InjectedFaults lost;
  lost.disconnected = true;
  facility_->set_source_faults(0, lost);
  run_until([&] { return state(id) != SweepState::running; });
  EXPECT_EQ(state(id), SweepState::failed);
  EXPECT_NE(sweeps_->progress(id).value().error.find("psu-x"), std::string::npos);
}

// A background drifting at 20 nT/s: no window of 10 samples at 50 Hz is ever stable.
class DriftingSweepTest : public SweepTest {
 protected:
  void configure(drivers::sim::SimulationSettings& sim) override {
    SweepTest::configure(sim);
    sim.background_drift_nT_per_s = Vec3(20.0, 0.0, -10.0);
  }
};

TEST_F(DriftingSweepTest, APointWhoseStabilityCheckIsExhaustedIsKeptFlaggedAndCounted) {
  const auto t0 = clock_->now();
  const std::uint64_t id = sweeps_->start(request(3, 0.0, 10)).value();
  run_until([&] { return state(id) != SweepState::running; });
  ASSERT_EQ(state(id), SweepState::done);
  const auto points = sweeps_->points(id).value();
  ASSERT_EQ(points.size(), 3u);
  for (const auto& p : points) {
    EXPECT_TRUE(p.unstable);
    EXPECT_EQ(p.count, 10u);
    // The halves' means are 5 samples (0.1 s) apart: 2 nT and −1 nT of drift, through the
    // simulated sensor's response (near identity), within the noise of two 5-sample means.
    EXPECT_NEAR(p.spread_EU[0], 2.0, 0.2);
    EXPECT_NEAR(p.spread_EU[2], -1.0, 0.2);
  }
  EXPECT_EQ(sweeps_->progress(id).value().unstable, 3u);
  EXPECT_EQ(progress_.back().unstable, 3u);
  // Each point took all five windows of 10 samples (0.2 s each).
  const double elapsed = std::chrono::duration<double>(clock_->now() - t0).count();
  EXPECT_GE(elapsed, 3 * 5 * 9 / kRate_hz - 1e-9);
}

}  // namespace
}  // namespace coil::daemon
