// ProfileManager in virtual time: validation before anything moves, playback on the steady
// clock's schedule without drift, loops, interpolation, pause/stop and the notifications.
#include "coil/daemon/profile.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <memory>

#include "daemon_test_support.hpp"

namespace coil::daemon {
namespace {

using namespace std::chrono_literals;
using model::ProfilePoint;

class ProfileTest : public ::testing::Test, protected ControllerRig {
 protected:
  void SetUp() override {
    build();
    data_dir_ = std::filesystem::temp_directory_path() /
                ("coild-profile-test-" + std::to_string(::testing::UnitTest::GetInstance()->random_seed()) + "-" +
                 ::testing::UnitTest::GetInstance()->current_test_info()->name());
    profiles_ = std::make_unique<ProfileManager>(
        io_, *clock_, *controller_, 0.005, data_dir_, [this] { return reference_; },
        [this](const ProfileStatus& s) { notes_.emplace_back(clock_->now(), s); });
  }
  void TearDown() override {
    profiles_.reset();
    std::filesystem::remove_all(data_dir_);
  }

  /// Moves virtual time on by `d` in 1 ms steps, so that each timer fires at its own time
  /// (advance() fires everything due at the end of its jump).
  void step_for(drivers::Clock::duration d) {
    for (auto t = 0ms; t < d; t += 1ms) advance(1ms);
  }

  std::uint64_t load(std::vector<ProfilePoint> points, Interpolation i = Interpolation::hold, bool loop = false) {
    auto r = profiles_->load("test", std::move(points), i, loop, true);
    EXPECT_TRUE(r.ok()) << (r ? "" : r.error().message);
    return r ? r.value().profile_id : 0;
  }

  /// Plays `id` and runs virtual time until it has ended (or `max_timers` timers fired).
  ProfileStatus play_to_end(std::uint64_t id, double speed = 1.0, OnEnd on_end = OnEnd::hold) {
    auto r = profiles_->play(id, speed, on_end);
    EXPECT_TRUE(r.ok()) << (r ? "" : r.error().message);
    run_until([&] { return profiles_->status().state != ProfileState::playing; }, 10'000'000);
    return profiles_->status();
  }

  /// Points at `hz` for `duration_s`: a slow circle of 2000 nT about a 20 µT offset.
  static std::vector<ProfilePoint> circle(double hz, double duration_s) {
    std::vector<ProfilePoint> points;
    const auto n = static_cast<std::size_t>(std::llround(duration_s * hz));
    for (std::size_t k = 0; k <= n; ++k) {
      const double t = static_cast<double>(k) / hz;
      const double phase = 2 * M_PI * t / 60.0;
      points.push_back({t, Vec3(20000 + 2000 * std::cos(phase), 2000 * std::sin(phase), -5000)});
    }
    return points;
  }

  std::filesystem::path data_dir_;
  std::unique_ptr<ProfileManager> profiles_;
  std::optional<Vec3> reference_;
  std::vector<std::pair<drivers::Clock::time_point, ProfileStatus>> notes_;
};

TEST(ProfileSha256, IsOfTheLittleEndianDoublesOfEveryPoint) {
  // Digests from Python: hashlib.sha256(b"".join(struct.pack("<4d", t, *B) for t, B in points)).
  EXPECT_EQ(profile_sha256({}), "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
  const std::vector<ProfilePoint> points{{0.0, Vec3(1, 2, 3)}, {0.5, Vec3(-4, 5.25, 6)}};
  EXPECT_EQ(profile_sha256(points), "4c7bebb696f9f8eab34ce292f2d5b47046f4498150f1a6c175d477dab7179e86");
}

TEST(ProfileCsv, ReadsAHeaderBlankLinesAndCrlf) {
  std::vector<ProfilePoint> points;
  EXPECT_FALSE(parse_profile_csv("t_s,Bx_nT,By_nT,Bz_nT\r\n0,1,2,3\r\n\n0.25, -4 ,5e3,6\n", points));
  ASSERT_EQ(points.size(), 2u);
  EXPECT_EQ(points[1].t_s, 0.25);
  EXPECT_EQ(points[1].B_nT, Vec3(-4, 5000, 6));
}

TEST(ProfileCsv, ErrorsNameTheLine) {
  std::vector<ProfilePoint> points;
  EXPECT_EQ(parse_profile_csv("0,1,2,3\n1,2,3\n", points).value_or(""),
            "line 2: expected 4 columns t_s,Bx_nT,By_nT,Bz_nT");
  EXPECT_EQ(parse_profile_csv("0,1,2,3,4\n", points).value_or(""), "line 1: expected 4 columns t_s,Bx_nT,By_nT,Bz_nT");
  EXPECT_EQ(parse_profile_csv("\n\n0,1,x,3\n", points).value_or(""), "line 3: column 3 is not a finite number");
  EXPECT_EQ(parse_profile_csv("0,1,nan,3\n", points).value_or(""), "line 1: column 3 is not a finite number");
}

TEST_F(ProfileTest, BeforeAnyPlaybackTheStatusIsIdle) {
  EXPECT_EQ(profiles_->status().state, ProfileState::idle);
  EXPECT_EQ(profiles_->status().profile_id, 0u);
}

TEST_F(ProfileTest, TimesMustStartAtZeroAndIncrease) {
  auto late = profiles_->load({}, {{0.5, Vec3::Zero()}}, Interpolation::hold, false, true);
  ASSERT_FALSE(late.ok());
  EXPECT_EQ(late.error().reason, Reason::invalid_argument);
  EXPECT_EQ(late.error().index, 0u);
  auto back = profiles_->load({}, {{0, Vec3::Zero()}, {1, Vec3::Zero()}, {1, Vec3::Zero()}}, Interpolation::hold,
                              false, true);
  ASSERT_FALSE(back.ok());
  EXPECT_EQ(back.error().index, 2u);
  EXPECT_NE(back.error().message.find("point 2"), std::string::npos) << back.error().message;
  EXPECT_TRUE(profiles_->list().empty());
}

TEST_F(ProfileTest, ARefusalNamesTheFirstPointBeyondALimitAndStoresNothing) {
  // 10 A on x is about 100 µT (scale 10 000 nT/A); point 3 asks for 150 µT, point 5 for more.
  const std::uint64_t generation = controller_->status().generation;
  std::vector<ProfilePoint> points;
  for (int k = 0; k < 6; ++k) points.push_back({k * 1.0, Vec3(k >= 3 ? 150000.0 + k : 1000.0, 0, 0)});
  auto r = profiles_->load({}, points, Interpolation::hold, false, true);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.error().reason, Reason::limit);
  EXPECT_EQ(r.error().index, 3u);
  EXPECT_EQ(r.error().limit, "current_A");
  EXPECT_NEAR(r.error().value, std::abs(coil_->currents_for(points[3].B_nT)[0]), 1e-12);
  EXPECT_EQ(r.error().max, 10.0);
  EXPECT_TRUE(profiles_->list().empty());
  EXPECT_EQ(controller_->status().generation, generation);  // nothing was written
}

TEST_F(ProfileTest, EverySegmentMustFitTheSlewLimitAtItsOwnDtAndSpeed) {
  // 0.1 A per 10 ms on x is 10 A/s: within the rig's 20 A/s at speed 1, twice too fast at 4.
  const double dB = 0.1 * coil_->scale_nT_per_A()[0];
  const std::uint64_t generation = controller_->status().generation;
  std::vector<ProfilePoint> points{{0, Vec3::Zero()}, {0.01, Vec3(dB, 0, 0)}, {0.02, Vec3(2 * dB, 0, 0)}};
  const std::uint64_t id = load(points);
  auto fast = profiles_->play(id, 4.0, OnEnd::hold);
  ASSERT_FALSE(fast.ok());
  EXPECT_EQ(fast.error().limit, "slew_A_per_s");
  EXPECT_EQ(fast.error().index, 1u);
  const Vec3 step = coil_->currents_for(points[1].B_nT) - coil_->currents_for(points[0].B_nT);
  EXPECT_NEAR(fast.error().value, std::abs(step[0]) / (0.01 / 4.0), 1e-9);
  EXPECT_EQ(fast.error().max, 20.0);
  EXPECT_EQ(controller_->status().generation, generation);
  // A steeper second step is refused at speed 1 too, naming its index.
  points[2].B_nT[0] = 4 * dB;
  auto steep = profiles_->load({}, points, Interpolation::hold, false, true);
  ASSERT_FALSE(steep.ok());
  EXPECT_EQ(steep.error().index, 2u);
}

TEST_F(ProfileTest, PlaysTenMinutesAt100HzOnScheduleWithoutDrift) {
  const auto points = circle(100.0, 600.0);
  const std::uint64_t id = load(points);
  reference_ = Vec3(1, 2, 3);
  const ProfileStatus end = play_to_end(id);
  EXPECT_EQ(end.state, ProfileState::done);
  const ProfileResult r = profiles_->result(id, 0, SIZE_MAX).value();
  ASSERT_EQ(r.records.size(), points.size());
  double worst = 0.0;
  for (std::size_t k = 0; k < r.records.size(); ++k) {
    const ProfileRecord& rec = r.records[k];
    ASSERT_EQ(rec.index, k);
    // The schedule is t_k from one start: no sum of steps, so no drift at point 60 000.
    ASSERT_EQ(rec.t_scheduled_s, points[k].t_s);
    worst = std::max(worst, std::abs(*rec.t_applied_s - rec.t_scheduled_s));
    ASSERT_TRUE(rec.I_A && rec.I_A->isApprox(coil_->currents_for(points[k].B_nT), 1e-12));
    ASSERT_TRUE(rec.readback_A.has_value());
    ASSERT_EQ(rec.reference_nT, Vec3(1, 2, 3));
  }
  EXPECT_LE(worst, 1.5e-9);  // virtual time: the timer fires at the due nanosecond (the clock's unit)
  // The read-back recorded with a point is the current that point produced.
  const ProfileRecord& last = r.records.back();
  EXPECT_LT((*last.readback_A - *last.I_A).cwiseAbs().maxCoeff(), 1e-4);
  // The result file has every record.
  std::ifstream file(r.file);
  std::size_t lines = 0;
  for (std::string line; std::getline(file, line);) ++lines;
  EXPECT_EQ(lines, points.size() + 2);  // a comment and the header
}

TEST_F(ProfileTest, ALoopJoinsItsPassesAtTheSharedInstant) {
  const Vec3 a(1000, 0, 0), b(0, 1000, 0);
  const std::uint64_t id = load({{0, a}, {1, b}, {2, a}}, Interpolation::hold, true);
  ASSERT_TRUE(profiles_->play(id, 1.0, OnEnd::hold).ok());
  run_until([&] { return profiles_->result(id, 0, SIZE_MAX).value().total_records >= 5; });
  const ProfileResult r = profiles_->result(id, 0, SIZE_MAX).value();
  ASSERT_GE(r.records.size(), 4u);
  // Passes play points 0 and 1; the first point of the next pass stands for the last.
  const std::size_t index[] = {0, 1, 0, 1};
  for (std::size_t i = 0; i < 4; ++i) {
    EXPECT_EQ(r.records[i].index, index[i]);
    EXPECT_EQ(r.records[i].pass, i / 2);
    EXPECT_DOUBLE_EQ(r.records[i].t_scheduled_s, static_cast<double>(i));
  }
  EXPECT_EQ(profiles_->status().loops_done, 2u);
  EXPECT_EQ(profiles_->stop("alice").value().state, ProfileState::stopped);
}

TEST_F(ProfileTest, LinearInterpolationMovesEveryTickInsideASegment) {
  const Vec3 end(4000, -2000, 1000);
  const std::uint64_t id = load({{0, Vec3::Zero()}, {1, end}}, Interpolation::linear);
  ASSERT_TRUE(profiles_->play(id, 1.0, OnEnd::hold).ok());
  run_until([&] { return profiles_->result(id, 0, SIZE_MAX).value().total_records >= 1; });
  const drivers::Clock::time_point start = clock_->now();
  advance(500ms);
  // Half-way in time, half-way in field: the set-point of the tick at 0.5 s.
  EXPECT_TRUE(controller_->target_nT()->isApprox(0.5 * end, 1e-9)) << controller_->target_nT()->transpose();
  run_until([&] { return profiles_->status().state == ProfileState::done; });
  EXPECT_EQ(*controller_->target_nT(), end);
  // The last point at 1 s, and the end one tick (5 ms) later, with its read-back.
  EXPECT_NEAR(std::chrono::duration<double>(clock_->now() - start).count(), 1.005, 1e-9);
}

TEST_F(ProfileTest, APauseShiftsTheScheduleAndStopHoldsTheField) {
  const std::uint64_t id = load(circle(10.0, 10.0));
  ASSERT_TRUE(profiles_->play(id, 1.0, OnEnd::hold).ok());
  run_until([&] { return profiles_->result(id, 0, SIZE_MAX).value().total_records >= 1; });
  step_for(2050ms);
  ASSERT_EQ(profiles_->pause().value().state, ProfileState::paused);
  // While paused the operator may write; a playing profile refuses them.
  EXPECT_TRUE(controller_->set_field(Vec3(100, 0, 0)).ok());
  advance(5s);
  ASSERT_EQ(profiles_->resume().value().state, ProfileState::playing);
  EXPECT_EQ(controller_->set_field(Vec3::Zero()).error().reason, Reason::busy);
  step_for(1s);
  const ProfileResult r = profiles_->result(id, 0, SIZE_MAX).value();
  // Points 0..20 before the pause, 21..30 after it, each on its schedule (the pause excluded).
  ASSERT_EQ(r.records.size(), 31u);
  for (const auto& rec : r.records) EXPECT_NEAR(*rec.t_applied_s, rec.t_scheduled_s, 1e-3);  // the 1 ms steps
  const Vec3 held = *controller_->target_nT();
  EXPECT_EQ(profiles_->stop("alice").value().state, ProfileState::stopped);
  advance(2s);
  EXPECT_EQ(*controller_->target_nT(), held);
  EXPECT_TRUE(controller_->set_field(Vec3::Zero()).ok());
}

TEST_F(ProfileTest, OnEndZeroRampsTheCurrentsToZero) {
  const std::uint64_t id = load({{0, Vec3(5000, 0, 0)}, {0.5, Vec3(6000, 0, 0)}});
  EXPECT_EQ(play_to_end(id, 1.0, OnEnd::zero).state, ProfileState::done);
  run_until([&] { return controller_->status().settled; });
  EXPECT_LT(commanded().cwiseAbs().maxCoeff(), 1e-12);
}

TEST_F(ProfileTest, NotificationsComeAtMostTenPerSecondAndTheLastIsTheEnd) {
  const std::uint64_t id = load(circle(100.0, 5.0));
  play_to_end(id);
  run_until([&] { return false; }, 100);  // let a deferred notification fire
  ASSERT_GE(notes_.size(), 40u);
  for (std::size_t i = 1; i < notes_.size(); ++i) {
    EXPECT_GE(notes_[i].first - notes_[i - 1].first, 100ms) << "notification " << i;
  }
  EXPECT_EQ(notes_.back().second.state, ProfileState::done);
  EXPECT_EQ(notes_.back().second.index, 500u);
}

TEST_F(ProfileTest, ASweepAndAProfileExcludeEachOther) {
  const std::uint64_t id = load(circle(10.0, 1.0));
  ASSERT_TRUE(controller_->set_program(Origin::sweep, true).ok());
  EXPECT_EQ(profiles_->play(id, 1.0, OnEnd::hold).error().reason, Reason::busy);
  ASSERT_TRUE(controller_->set_program(Origin::sweep, false).ok());
  ASSERT_TRUE(profiles_->play(id, 1.0, OnEnd::hold).ok());
  EXPECT_EQ(controller_->state(), State::playing);
  EXPECT_EQ(profiles_->play(id, 1.0, OnEnd::hold).error().reason, Reason::busy);
  EXPECT_EQ(profiles_->remove(id).error().reason, Reason::busy);
}

TEST_F(ProfileTest, AChunkedProfileIsValidatedAtSealAndNotBefore) {
  auto open = profiles_->load("chunks", {{0, Vec3::Zero()}}, Interpolation::hold, false, false);
  ASSERT_TRUE(open.ok());
  const std::uint64_t id = open.value().profile_id;
  EXPECT_EQ(profiles_->play(id, 1.0, OnEnd::hold).error().reason, Reason::invalid_state);
  EXPECT_EQ(profiles_->append(id, {{0.5, Vec3::Zero()}}).value().points, 2u);
  EXPECT_EQ(profiles_->append(id, {{0.5, Vec3::Zero()}}).error().index, 2u);  // not after 0.5
  ASSERT_TRUE(profiles_->append(id, {{1.0, Vec3(500000, 0, 0)}}).ok());
  auto refused = profiles_->seal(id);
  ASSERT_FALSE(refused.ok());
  EXPECT_EQ(refused.error().index, 2u);
  EXPECT_FALSE(profiles_->list().front().sealed);
}

}  // namespace
}  // namespace coil::daemon
