// FieldLoop in virtual time against the simulated facility: a coil whose truth differs from the
// configured one (0.1 % scale, 300" axis), drifting background and a 0.05 Hz sine, a reference
// magnetometer with 0.1 nT noise at 100 Hz. The truth is the noiseless field at the centre.
#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <numbers>

#include "coil/daemon/field_loop.hpp"
#include "coil/daemon/profile.hpp"
#include "coil/model/loop_tuning.hpp"
#include "daemon_test_support.hpp"

namespace coil::daemon {
namespace {

using namespace std::chrono_literals;

constexpr auto kSample = 10ms;  // the reference's 100 Hz

class FieldLoopTest : public ::testing::Test, protected ControllerRig {
 protected:
  void configure(drivers::sim::SimulationSettings& sim) override {
    drivers::sim::SimMagnetometerSettings ref;
    ref.rate_hz = 100;
    ref.range_nT = 200000;
    ref.noise_nT = 0.1;
    sim.magnetometers["ref"] = ref;
    sim.background_drift_nT_per_s = Vec3(1.0, 1.0, 1.0);
    drivers::sim::BackgroundDisturbance sine;
    sine.amplitude_nT = Vec3(20.0, 20.0, 20.0);
    sine.period_s = 20.0;
    sim.background_disturbances = {sine};
  }

  // The truth: 0.1 % more field per ampere on every axis and one axis 300" off.
  model::CoilSystem true_coil(const model::CoilSystem& configured) override {
    const model::Triad skewed = model::Triad::from_skew({330 * kArcsec, -12 * kArcsec, 45 * kArcsec});
    return {skewed, configured.scale_nT_per_A() * 1.001, configured.background_nT()};
  }

  void SetUp() override {
    build(Policy::hold, 0.0, 0.0, 0.0);
    make_loop(1000.0);
    ASSERT_TRUE(wait_settled(controller_->set_field(target_).value().generation).ok());
  }

  /// kp 0.5, ki 40/s; tolerance, settle time and staleness 0.5 (nT, s, s).
  void make_loop(double max_correction_nT) {
    LoopSettings s;
    s.kp = 0.5;
    s.ki = 40.0;
    s.max_correction_nT = max_correction_nT;
    s.tolerance_nT = 0.5;
    s.settle_time_s = 0.5;
    s.stale_after_s = 0.5;
    loop_ = std::make_unique<FieldLoop>(*controller_, *clock_, io_.get_executor(), s);
  }

  /// One reference sample: the facility's reading (an identity sensor), plus `offset_nT` the
  /// loop sees and the truth does not, goes to the loop.
  void sample(const Vec3& offset_nT = Vec3::Zero()) {
    advance(kSample);
    const auto m = facility_->sample_magnetometer("ref");
    drivers::Sample s;
    s.eu = m.eu;
    s.quality = drivers::SampleQuality::valid;
    loop_->on_sample(s, Vec3(m.eu[0], m.eu[1], m.eu[2]) + offset_nT);
    run();
  }

  /// The true field's error from the target (noiseless: the facility has no background noise).
  Vec3 true_error() { return target_ - facility_->field_at_centre(); }

  /// RMS over every axis and sample of the true error while holding for `d`.
  double hold_rms(std::chrono::milliseconds d) {
    double sum = 0.0;
    long n = 0;
    for (auto t = 0ms; t < d; t += kSample) {
      sample();
      sum += true_error().squaredNorm();
      n += 3;
    }
    return std::sqrt(sum / static_cast<double>(n));
  }

  const Vec3 target_{20000.0, -10000.0, 40000.0};
  std::unique_ptr<FieldLoop> loop_;
};

TEST_F(FieldLoopTest, ClosedLoopHoldsTheTrueFieldWhereOpenLoopIsOffByTheCoilError) {
  const double open_rms = hold_rms(30s);
  EXPECT_GT(open_rms, 20.0);
  ASSERT_TRUE(loop_->set_mode(LoopMode::closed).ok());
  for (int i = 0; i < 500 && !loop_->status().settled; ++i) sample();
  ASSERT_TRUE(loop_->status().settled);
  const double closed_rms = hold_rms(30s);
  EXPECT_LE(closed_rms, 0.5);
  EXPECT_EQ(loop_->status().state, LoopState::running);
  RecordProperty("open_rms_nT", std::to_string(open_rms));
  RecordProperty("closed_rms_nT", std::to_string(closed_rms));
}

TEST_F(FieldLoopTest, WaitingForSettledMeansTheLoopErrorOfTheNewTarget) {
  ASSERT_TRUE(loop_->set_mode(LoopMode::closed).ok());
  for (int i = 0; i < 500 && !loop_->status().settled; ++i) sample();
  ASSERT_TRUE(loop_->status().settled);
  // A new target: the old "settled" does not count for it.
  ASSERT_TRUE(controller_->set_field(target_ + Vec3(0, 0, -1000)).ok());
  std::optional<Outcome<>> done;
  loop_->async_wait_settled(5s, [&](Outcome<> r) { done.emplace(std::move(r)); });
  run();
  EXPECT_FALSE(done);
  for (int i = 0; i < 500 && !done; ++i) sample();
  ASSERT_TRUE(done && done->ok());
  const Vec3 off = (target_ + Vec3(0, 0, -1000)) - facility_->field_at_centre();
  EXPECT_LT(off.cwiseAbs().maxCoeff(), 1.0) << off.transpose();
  // A suspension ends a wait with its reason.
  ASSERT_TRUE(controller_->set_field(target_).ok());
  std::optional<Outcome<>> cut;
  loop_->async_wait_settled(5s, [&](Outcome<> r) { cut.emplace(std::move(r)); });
  advance(600ms);  // no samples: the reference goes stale
  ASSERT_TRUE(cut && !cut->ok());
  EXPECT_EQ(cut->error().reason, Reason::invalid_state);
}

TEST_F(FieldLoopTest, AStepOfTheBackgroundIsCorrectedWithinOneSecond) {
  ASSERT_TRUE(loop_->set_mode(LoopMode::closed).ok());
  for (int i = 0; i < 500 && !loop_->status().settled; ++i) sample();
  ASSERT_TRUE(loop_->status().settled);
  // 100 nT on every axis from now on: a step disturbance of the ambient field.
  const Vec3 step = Vec3::Constant(100.0);
  Vec3 offset = Vec3::Zero();
  for (auto t = 0ms; t < 1000ms; t += kSample) {
    sample(step);
    offset = true_error() - step;  // the loop sees the stepped field; the truth is its error
  }
  EXPECT_LT(offset.cwiseAbs().maxCoeff(), 1.0) << offset.transpose();
}

/// The same facility with a slew limit of 2 A/s (10 mA per 5 ms tick, about 90 nT on y) and a
/// current limit on x 50 mA (about 500 nT) above the current the target needs.
class LimitedFieldLoopTest : public FieldLoopTest {
 protected:
  void configure_controller(ControllerSettings& s) override {
    x_limit_A_ = std::abs(coil_->currents_for(target_)[0]) + 0.05;
    s.limits[0].current_A = x_limit_A_;
  }

  void SetUp() override {
    build(Policy::hold, 2.0, 0.0, 0.0);
    make_loop(1e5);
    ASSERT_TRUE(controller_->set_field(target_).ok());  // a ramp at 2 A/s
    run_until([&] { return controller_->status().settled; });
    ASSERT_TRUE(controller_->status().settled);
    ASSERT_TRUE(loop_->set_mode(LoopMode::closed).ok());
    for (int i = 0; i < 500 && !loop_->status().settled; ++i) sample();
    ASSERT_TRUE(loop_->status().settled);
  }

  static constexpr double kTickSlew_A = 2.0 * 0.005;
  double x_limit_A_ = 0.0;
};

TEST_F(LimitedFieldLoopTest, ACorrectionBeyondOneTickOfSlewIsClampedToItNotRefused) {
  // The loop sees 1000 nT too little on y: it needs about 0.11 A, eleven ticks of slew, and the
  // slew clamps its first steps (until what is left fits in a tick).
  const Vec3 offset(0.0, -1000.0, 0.0);
  int clamped = 0;
  for (int i = 0; i < 300; ++i) {
    const double before = commanded()[1];
    sample(offset);
    const double step = std::abs(commanded()[1] - before);
    EXPECT_LE(step, kTickSlew_A * (1 + 1e-9)) << "sample " << i;
    if (loop_->status().limit == "slew_A_per_s") {
      ++clamped;
      EXPECT_GT(step, 0.999 * kTickSlew_A) << "sample " << i << ": a clamped step goes as far as the slew allows";
    }
  }
  EXPECT_GE(clamped, 5);
  EXPECT_EQ(loop_->status().limit, "");
  EXPECT_EQ(loop_->status().state, LoopState::running);
  // The loop made the field it saw right: the truth is 1000 nT above the target on y.
  EXPECT_NEAR(true_error()[1], -1000.0, 1.0);
}

TEST_F(LimitedFieldLoopTest, ALimitStopsTheIntegratorAndNothingOvershootsWhenItClears) {
  // The loop sees 5000 nT too little on x and can give only the 500 nT the current limit leaves.
  // For 2 s it clamps there. A winding integrator (40/s × 4500 nT a second) would pass
  // max_correction_nT (10⁵ nT) and suspend the loop.
  int changes = 0;
  loop_->on_change([&changes] { ++changes; });
  for (int i = 0; i < 200; ++i) sample(Vec3(-5000.0, 0.0, 0.0));
  EXPECT_NEAR(commanded()[0], x_limit_A_, 1e-9);
  EXPECT_EQ(loop_->status().limit, "current_A");
  EXPECT_EQ(loop_->status().state, LoopState::running);
  // Clamped for all but the first samples of those 2 s: past kClampWarning_s it is a warning
  // (a log line and a status notification, through on_change).
  EXPECT_GT(loop_->status().clamped_s, 1.9);
  EXPECT_LT(loop_->status().clamped_s, 2.0);
  EXPECT_EQ(changes, 1);
  const double pushed = -true_error()[0];
  EXPECT_GT(pushed, 300.0);  // the field did follow the loop up to the limit
  // The limit clears with the error: the field comes back within tolerance in 1 s, and from
  // then on stays within 2× tolerance; nor does it swing past the target by more than that.
  const double tolerance = 0.5;
  std::optional<int> within_at;
  double after_within = 0.0;
  double overshoot = 0.0;
  for (int i = 0; i < 300; ++i) {
    sample();
    const double e = true_error()[0];
    overshoot = std::max(overshoot, e);  // the field went above the target by pushed; below is past it
    if (!within_at && true_error().cwiseAbs().maxCoeff() <= tolerance) within_at = i;
    if (within_at) after_within = std::max(after_within, true_error().cwiseAbs().maxCoeff());
  }
  ASSERT_TRUE(within_at);
  EXPECT_LT(*within_at, 100);
  EXPECT_LE(after_within, 2 * tolerance);
  EXPECT_LE(overshoot, 2 * tolerance);
  EXPECT_TRUE(loop_->status().settled);
  EXPECT_EQ(loop_->status().limit, "");
  EXPECT_EQ(loop_->status().clamped_s, 0.0);
  RecordProperty("pushed_nT", std::to_string(pushed));
  RecordProperty("samples_to_tolerance", std::to_string(*within_at));
}

TEST_F(FieldLoopTest, SwitchingStepsTheCurrentsByNoMoreThanOneCorrection) {
  const Vec3 before = controller_->status().axes[0].commanded_A * Vec3::UnitX() +
                      controller_->status().axes[1].commanded_A * Vec3::UnitY() +
                      controller_->status().axes[2].commanded_A * Vec3::UnitZ();
  ASSERT_TRUE(loop_->set_mode(LoopMode::closed).ok());
  sample();
  const auto s = loop_->status();
  auto commanded = [&] {
    const Status st = controller_->status();
    return Vec3(st.axes[0].commanded_A, st.axes[1].commanded_A, st.axes[2].commanded_A);
  };
  // The first step is the first correction, and nothing more.
  const Vec3 first_step_nT = coil_->field_from(commanded()) - coil_->field_from(before);
  EXPECT_LT((first_step_nT - s.correction_nT).norm(), 1e-6);
  for (int i = 0; i < 200; ++i) sample();
  const Vec3 held = commanded();
  ASSERT_TRUE(loop_->set_mode(LoopMode::open).ok());
  for (int i = 0; i < 10; ++i) sample();
  EXPECT_EQ(commanded(), held);  // opening keeps the present currents
  EXPECT_EQ(loop_->status().state, LoopState::off);
}

TEST_F(FieldLoopTest, ReferenceLossSuspendsWithinStaleAfterAndHoldsTheCurrents) {
  ASSERT_TRUE(loop_->set_mode(LoopMode::closed).ok());
  for (int i = 0; i < 100; ++i) sample();
  const Status held = controller_->status();
  advance(499ms);
  EXPECT_EQ(loop_->status().state, LoopState::running);
  advance(2ms);
  EXPECT_EQ(loop_->status().state, LoopState::suspended);
  EXPECT_EQ(loop_->status().reason, "reference_stale");
  // Samples that come back do not resume it; only closing again does.
  for (int i = 0; i < 10; ++i) sample();
  EXPECT_EQ(loop_->status().state, LoopState::suspended);
  for (int a = 0; a < 3; ++a) EXPECT_EQ(controller_->status().axes[a].commanded_A, held.axes[a].commanded_A);
  ASSERT_TRUE(loop_->set_mode(LoopMode::closed).ok());
  EXPECT_EQ(loop_->status().state, LoopState::running);
}

TEST_F(FieldLoopTest, AnInvalidOrOverloadedSampleSuspendsWithItsReason) {
  ASSERT_TRUE(loop_->set_mode(LoopMode::closed).ok());
  sample();
  drivers::Sample bad;
  bad.quality = drivers::SampleQuality::overload;
  loop_->on_sample(bad, Vec3::Zero());
  EXPECT_EQ(loop_->status().reason, "reference_overload");
  ASSERT_TRUE(loop_->set_mode(LoopMode::closed).ok());
  bad.quality = drivers::SampleQuality::invalid;
  loop_->on_sample(bad, std::nullopt);
  EXPECT_EQ(loop_->status().reason, "reference_invalid");
}

TEST_F(FieldLoopTest, ACorrectionBeyondItsLimitSuspendsAndHoldsTheCurrents) {
  make_loop(150.0);  // the coil error needs about 60 nT
  ASSERT_TRUE(loop_->set_mode(LoopMode::closed).ok());
  for (int i = 0; i < 500 && !loop_->status().settled; ++i) sample();
  ASSERT_EQ(loop_->status().state, LoopState::running);
  const Vec3 held = commanded();
  sample(Vec3(400.0, 0.0, 0.0));  // kp alone adds 200 nT to it, beyond the 150 nT allowed
  EXPECT_EQ(loop_->status().state, LoopState::suspended);
  EXPECT_EQ(loop_->status().reason, "correction_limit");
  for (int i = 0; i < 10; ++i) sample();
  EXPECT_EQ(commanded(), held);
}

TEST_F(FieldLoopTest, ALatchedDeviceFaultSuspendsTheLoop) {
  ASSERT_TRUE(loop_->set_mode(LoopMode::closed).ok());
  for (int i = 0; i < 50; ++i) sample();
  drivers::sim::InjectedFaults lost;
  lost.disconnected = true;
  facility_->set_source_faults(1, lost);
  for (int i = 0; i < 300 && controller_->state() != State::fault; ++i) sample();
  ASSERT_EQ(controller_->state(), State::fault);
  sample();
  EXPECT_EQ(loop_->status().state, LoopState::suspended);
  EXPECT_EQ(loop_->status().reason, "device_fault");
  EXPECT_EQ(loop_->set_mode(LoopMode::closed).error().reason, Reason::invalid_state);
}

/// Per axis, the amplitude of the `period_s` sine in `e` (sampled every kSample), fitted by
/// least squares together with an offset and a drift so that neither leaks into it. The normal
/// equations of the four columns are fixed-size: (1, t, sin, cos) over two periods is well
/// conditioned, and a dynamic QR would bring Eigen's blocked Householder and matrix-product code
/// into this test binary for this one fit.
Vec3 sine_amplitude(const std::vector<Vec3>& e, double period_s) {
  const double w = 2 * M_PI / period_s;
  Eigen::Matrix4d normal = Eigen::Matrix4d::Zero();
  Eigen::Matrix<double, 4, 3> moments = Eigen::Matrix<double, 4, 3>::Zero();
  for (std::size_t i = 0; i < e.size(); ++i) {
    const double t = static_cast<double>(i) * 0.01;
    const Eigen::Vector4d row(1.0, t, std::sin(w * t), std::cos(w * t));
    normal += row * row.transpose();
    moments += row * e[i].transpose();
  }
  const Eigen::Matrix<double, 4, 3> c = normal.ldlt().solve(moments);
  Vec3 amplitude;
  for (int a = 0; a < 3; ++a) amplitude[a] = std::hypot(c(2, a), c(3, a));
  return amplitude;
}

TEST_F(FieldLoopTest, TheLoopAttenuatesTheSlowSineDisturbance) {
  // Two periods of the 20 nT, 0.05 Hz ambient sine, open and then closed.
  auto record = [&] {
    std::vector<Vec3> e;
    for (auto t = 0ms; t < 40s; t += kSample) {
      sample();
      e.push_back(true_error());
    }
    return sine_amplitude(e, 20.0);
  };
  const Vec3 open = record();
  ASSERT_TRUE(loop_->set_mode(LoopMode::closed).ok());
  for (int i = 0; i < 500 && !loop_->status().settled; ++i) sample();
  const Vec3 closed = record();
  for (int a = 0; a < 3; ++a) EXPECT_NEAR(open[a], 20.0, 1.0) << "axis " << a;  // the disturbance itself
  const double attenuation_dB = 20 * std::log10(open.minCoeff() / closed.maxCoeff());
  EXPECT_GE(attenuation_dB, 40.0) << "closed " << closed.transpose();
  RecordProperty("attenuation_dB", std::to_string(attenuation_dB));
}

TEST_F(FieldLoopTest, TheClosedLoopTracksAPlayingProfile) {
  // A circle of 2000 nT about the held target in 20 s, at 100 Hz: the target moves every sample.
  std::vector<model::ProfilePoint> points;
  for (int k = 0; k <= 2000; ++k) {
    const double t = k / 100.0, phase = 2 * M_PI * t / 20.0;
    points.push_back({t, target_ + 2000.0 * Vec3(std::cos(phase) - 1.0, std::sin(phase), 0.0)});
  }
  const auto data_dir = std::filesystem::temp_directory_path() /
                        ("coild-loop-profile-" + std::to_string(::testing::UnitTest::GetInstance()->random_seed()));
  ProfileManager profiles(io_, *clock_, *controller_, 0.005, data_dir, {}, {});
  const std::uint64_t id = profiles.load({}, points, Interpolation::hold, false, true).value().profile_id;
  // RMS of the true field's error from the moving target, over the playback after its first 2 s.
  auto play_rms = [&] {
    EXPECT_TRUE(profiles.play(id, 1.0, OnEnd::hold).ok());
    double sum = 0.0;
    long n = 0;
    while (profiles.status().state == ProfileState::playing) {
      sample();
      if (profiles.status().t_s < 2.0) continue;
      sum += (*controller_->target_nT() - facility_->field_at_centre()).squaredNorm();
      n += 3;
    }
    return std::sqrt(sum / static_cast<double>(n));
  };
  const double open_rms = play_rms();
  ASSERT_TRUE(controller_->set_field(target_).ok());
  ASSERT_TRUE(loop_->set_mode(LoopMode::closed).ok());
  for (int i = 0; i < 500 && !loop_->status().settled; ++i) sample();
  const double closed_rms = play_rms();
  std::filesystem::remove_all(data_dir);
  EXPECT_GT(open_rms, 20.0);
  EXPECT_LE(closed_rms, 0.5);
  EXPECT_EQ(loop_->status().state, LoopState::running);
  RecordProperty("open_rms_nT", std::to_string(open_rms));
  RecordProperty("closed_rms_nT", std::to_string(closed_rms));
}

// The facility of issue 28: coil τ 25 ms, the reference at 100 Hz with 0.02 nT noise, and a
// 10 nT disturbance on x at disturbance_hz_ (none at 0). The loop runs with the gains
// loop.tune computes for this plant (model::tune_loop, 60° of phase margin).
class TunedLoopTest : public ::testing::Test, protected ControllerRig {
 protected:
  void configure(drivers::sim::SimulationSettings& sim) override {
    drivers::sim::SimMagnetometerSettings ref;
    ref.rate_hz = 100;
    ref.range_nT = 200000;
    ref.noise_nT = 0.02;
    sim.magnetometers["ref"] = ref;
    if (disturbance_hz_ > 0.0) {
      drivers::sim::BackgroundDisturbance sine;
      sine.amplitude_nT = Vec3(10.0, 0.0, 0.0);
      sine.period_s = 1.0 / disturbance_hz_;
      sim.background_disturbances = {sine};
    }
  }

  // The measured current lags the command by the coil's τ: verify the read-back as a facility
  // would, within 1 mA and 2 s.
  void configure_controller(ControllerSettings& s) override {
    s.readback_tolerance_A = Vec3::Constant(1e-3);
    s.readback_timeout_s = 2.0;
  }

  void start(double disturbance_hz, double plant_tau_s = 0.025, double slew_A_per_s = 0.0) {
    disturbance_hz_ = disturbance_hz;
    build(Policy::hold, slew_A_per_s, 0.025, 50.0);
    tuning_ = model::tune_loop({0.025, 0.0, 0.01});
    LoopSettings s;
    s.kp = tuning_.kp;
    s.ki = tuning_.ki;
    s.plant_tau_s = plant_tau_s;  // loop.tune sets the τ it tuned for
    loop_ = std::make_unique<FieldLoop>(*controller_, *clock_, io_.get_executor(), s);
    ASSERT_TRUE(wait_settled(controller_->set_field(target_).value().generation).ok());
    for (int i = 0; i < 20; ++i) sample();
    ASSERT_TRUE(loop_->set_mode(LoopMode::closed).ok());
    for (int i = 0; i < 300; ++i) sample();  // 3 s: the closing transient is long gone
  }

  void sample() {
    advance(kSample);
    const auto m = facility_->sample_magnetometer("ref");
    drivers::Sample s;
    s.eu = m.eu;
    s.quality = drivers::SampleQuality::valid;
    loop_->on_sample(s, Vec3(m.eu[0], m.eu[1], m.eu[2]));
    run();
  }

  /// The amplitude of the true field's x error at disturbance_hz_ over `periods` periods
  /// (least squares on sine and cosine).
  double error_amplitude(int periods) {
    const int n = static_cast<int>(std::lround(periods / disturbance_hz_ / 0.01));
    Eigen::MatrixXd x(n, 3);
    Eigen::VectorXd y(n);
    for (int i = 0; i < n; ++i) {
      sample();
      const double t = std::chrono::duration<double>(clock_->now().time_since_epoch()).count();
      const double w = 2.0 * std::numbers::pi * disturbance_hz_ * t;
      x.row(i) << std::sin(w), std::cos(w), 1.0;
      y[i] = (facility_->field_at_centre_noise_free() - target_)[0];
    }
    const Eigen::Vector3d c = (x.transpose() * x).ldlt().solve(x.transpose() * y);
    return std::hypot(c[0], c[1]);
  }

  double disturbance_hz_ = 0.0;
  model::LoopTuning tuning_;
  const Vec3 target_{20000.0, -10000.0, 40000.0};
  std::unique_ptr<FieldLoop> loop_;
};

TEST_F(TunedLoopTest, RejectsA1HzDisturbanceByMoreThan20dB) {
  start(1.0);
  const double rejection = 20.0 * std::log10(error_amplitude(5) / 10.0);
  RecordProperty("rejection_1hz_dB", std::to_string(rejection));
  std::printf("tuned loop (kp %.3f, ki %.1f/s): 1 Hz rejected by %.1f dB (predicted %.1f)\n",
              tuning_.kp, tuning_.ki, rejection, tuning_.performance.rejection_1hz_dB);
  EXPECT_LE(rejection, -20.0);
  EXPECT_NEAR(rejection, tuning_.performance.rejection_1hz_dB, 1.0);
  EXPECT_EQ(loop_->status().state, LoopState::running);
}

TEST_F(TunedLoopTest, RejectsA0_1HzDisturbanceByMoreThan40dB) {
  start(0.1);
  const double rejection = 20.0 * std::log10(error_amplitude(2) / 10.0);
  RecordProperty("rejection_0_1hz_dB", std::to_string(rejection));
  std::printf("tuned loop: 0.1 Hz rejected by %.1f dB (predicted %.1f)\n", rejection,
              tuning_.performance.rejection_0_1hz_dB);
  EXPECT_LE(rejection, -40.0);
  EXPECT_NEAR(rejection, tuning_.performance.rejection_0_1hz_dB, 1.5);
}

TEST_F(TunedLoopTest, A100nTStepOvershootsByLessThan10Percent) {
  start(0.0);
  const Vec3 next = target_ + Vec3(100.0, 0.0, 0.0);
  ASSERT_TRUE(controller_->set_field(next).ok());
  double peak = -1e9;
  for (int i = 0; i < 200; ++i) {
    sample();
    peak = std::max(peak, facility_->field_at_centre_noise_free()[0] - target_[0]);
  }
  const double overshoot = (peak - 100.0) / 100.0;
  RecordProperty("step_overshoot", std::to_string(overshoot));
  std::printf("tuned loop: 100 nT step overshoots by %.1f %%\n", 100.0 * overshoot);
  EXPECT_LE(overshoot, 0.10);
  EXPECT_NEAR(facility_->field_at_centre_noise_free()[0] - target_[0], 100.0, 0.1);
}

TEST_F(TunedLoopTest, ARampedStepOf1000nTNeitherOvershootsNorSuspendsTheLoop) {
  // config/sim.json's 2 A/s: 1000 nT (0.1 A) is a 50 ms ramp, which the field ends 2 A/s × τ ×
  // s = 500 nT behind. From there the loop expects the lag's own decay, not the target at once
  // (which winds the correction past max_correction_nT, 1000 nT, and suspends the loop: below).
  start(0.0, 0.025, 2.0);
  ASSERT_TRUE(controller_->set_field(target_ + Vec3(1000.0, 0.0, 0.0)).ok());
  double peak = -1e9, largest_correction = 0.0;
  for (int i = 0; i < 200; ++i) {
    sample();
    peak = std::max(peak, facility_->field_at_centre_noise_free()[0] - target_[0]);
    largest_correction = std::max(largest_correction, loop_->status().correction_nT.norm());
  }
  std::printf("tuned loop, 1000 nT ramped step: overshoot %.2f %%, largest correction %.2f nT\n",
              100.0 * (peak - 1000.0) / 1000.0, largest_correction);
  EXPECT_EQ(loop_->status().state, LoopState::running);
  EXPECT_LE((peak - 1000.0) / 1000.0, 0.10);
  EXPECT_LT(largest_correction, 200.0);
  EXPECT_NEAR(facility_->field_at_centre_noise_free()[0] - target_[0], 1000.0, 0.2);
}

TEST_F(TunedLoopTest, WithoutThePlantTauARampedStepSuspendsTheLoop) {
  start(0.0, 0.0, 2.0);
  ASSERT_TRUE(controller_->set_field(target_ + Vec3(1000.0, 0.0, 0.0)).ok());
  for (int i = 0; i < 200; ++i) sample();
  EXPECT_EQ(loop_->status().state, LoopState::suspended);
  EXPECT_EQ(loop_->status().reason, "correction_limit");
}

TEST_F(TunedLoopTest, WithoutThePlantTauTheSameGainsWindUpOnTheFeedForwardsLag) {
  // Why loop.tune gives the loop τ: acting on the target itself, the PI integrates the coil's
  // lag behind the feed-forward's step and overshoots by about 29 %.
  start(0.0, 0.0);
  ASSERT_TRUE(controller_->set_field(target_ + Vec3(100.0, 0.0, 0.0)).ok());
  double peak = -1e9;
  for (int i = 0; i < 200; ++i) {
    sample();
    peak = std::max(peak, facility_->field_at_centre_noise_free()[0] - target_[0]);
  }
  EXPECT_GT((peak - 100.0) / 100.0, 0.2);
}

}  // namespace
}  // namespace coil::daemon
