#include "coil/daemon/profile.hpp"

#include <algorithm>
#include <array>
#include <bit>
#include <charconv>
#include <cmath>
#include <cstring>

#include <fmt/chrono.h>
#include <fmt/format.h>
#include <openssl/evp.h>
#include <spdlog/spdlog.h>

namespace coil::daemon {

namespace {

constexpr auto kNotifyInterval = std::chrono::milliseconds(100);  // at most 10 notifications/s

double seconds(drivers::Clock::duration d) { return std::chrono::duration<double>(d).count(); }

void put_le(double v, unsigned char* out) {
  auto bits = std::bit_cast<std::uint64_t>(v);
  for (int i = 0; i < 8; ++i) out[i] = static_cast<unsigned char>(bits >> (8 * i));
}

std::string_view trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t' || s.front() == '\r')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t' || s.back() == '\r')) s.remove_suffix(1);
  return s;
}

std::string csv_value(const std::optional<double>& v) { return v ? fmt::format("{:.9g}", *v) : std::string(); }

}  // namespace

std::string_view to_string(Interpolation i) noexcept { return i == Interpolation::hold ? "hold" : "linear"; }

std::optional<Interpolation> parse_interpolation(std::string_view name) {
  if (name == "hold") return Interpolation::hold;
  if (name == "linear") return Interpolation::linear;
  return std::nullopt;
}

std::optional<OnEnd> parse_on_end(std::string_view name) {
  if (name == "hold") return OnEnd::hold;
  if (name == "zero") return OnEnd::zero;
  return std::nullopt;
}

std::string_view to_string(ProfileState s) noexcept {
  switch (s) {
    case ProfileState::idle: return "idle";
    case ProfileState::playing: return "playing";
    case ProfileState::paused: return "paused";
    case ProfileState::done: return "done";
    case ProfileState::stopped: return "stopped";
  }
  return "?";
}

std::string profile_sha256(std::span<const model::ProfilePoint> points) {
  std::unique_ptr<EVP_MD_CTX, decltype(&EVP_MD_CTX_free)> ctx(EVP_MD_CTX_new(), &EVP_MD_CTX_free);
  if (!ctx || EVP_DigestInit_ex(ctx.get(), EVP_sha256(), nullptr) != 1) throw std::runtime_error("OpenSSL: no SHA-256");
  std::array<unsigned char, 32 * 512> buffer;
  std::size_t used = 0;
  for (const auto& p : points) {
    if (used == buffer.size()) {
      EVP_DigestUpdate(ctx.get(), buffer.data(), used);
      used = 0;
    }
    put_le(p.t_s, &buffer[used]);
    for (int i = 0; i < 3; ++i) put_le(p.B_nT[i], &buffer[used + 8 * (i + 1)]);
    used += 32;
  }
  EVP_DigestUpdate(ctx.get(), buffer.data(), used);
  std::array<unsigned char, EVP_MAX_MD_SIZE> digest;
  unsigned int length = 0;
  EVP_DigestFinal_ex(ctx.get(), digest.data(), &length);
  std::string hex;
  hex.reserve(2 * length);
  for (unsigned int i = 0; i < length; ++i) fmt::format_to(std::back_inserter(hex), "{:02x}", digest[i]);
  return hex;
}

std::optional<std::string> parse_profile_csv(std::string_view csv, std::vector<model::ProfilePoint>& points) {
  std::size_t line_no = 0;
  while (!csv.empty()) {
    const std::size_t end = csv.find('\n');
    std::string_view line = trim(csv.substr(0, end));
    csv.remove_prefix(end == std::string_view::npos ? csv.size() : end + 1);
    ++line_no;
    if (line.empty()) continue;
    if (line == "t_s,Bx_nT,By_nT,Bz_nT") continue;
    std::array<double, 4> v{};
    std::string_view rest = line;
    for (std::size_t i = 0; i < v.size(); ++i) {
      const std::size_t comma = rest.find(',');
      std::string_view cell = trim(rest.substr(0, comma));
      auto [ptr, ec] = std::from_chars(cell.data(), cell.data() + cell.size(), v[i]);
      if (ec != std::errc() || ptr != cell.data() + cell.size() || !std::isfinite(v[i])) {
        return fmt::format("line {}: column {} is not a finite number", line_no, i + 1);
      }
      if ((i + 1 < v.size()) == (comma == std::string_view::npos)) {
        return fmt::format("line {}: expected 4 columns t_s,Bx_nT,By_nT,Bz_nT", line_no);
      }
      rest.remove_prefix(comma == std::string_view::npos ? rest.size() : comma + 1);
    }
    if (points.size() >= model::kMaxProfilePoints) {
      return fmt::format("line {}: more than {} points", line_no, model::kMaxProfilePoints);
    }
    points.push_back({v[0], Vec3(v[1], v[2], v[3])});
  }
  return std::nullopt;
}

struct ProfileManager::Profile {
  std::uint64_t id = 0;
  std::string name;
  std::vector<model::ProfilePoint> points;
  Interpolation interpolation = Interpolation::hold;
  bool loop = false;
  bool sealed = false;
  std::string sha256;
  /// The records of the latest playback; empty until one has applied a point.
  std::vector<ProfileRecord> records;
  std::size_t total_records = 0;
  std::string file;
};

struct ProfileManager::Playback {
  Profile* profile = nullptr;
  ProfileState state = ProfileState::playing;
  double speed = 1.0;
  OnEnd on_end = OnEnd::hold;
  std::uint64_t epoch = 0;  ///< bumped by pause/stop so a stale timer or wait does nothing
  bool started = false;     ///< the lead-in ramp has settled and the clock runs
  drivers::Clock::time_point start{};
  drivers::Clock::time_point paused_at{};
  Cursor cursor;
  std::uint64_t loops_done = 0;
  std::optional<ProfileRecord> last;  ///< applied, waiting for its read-back and reference
  drivers::Clock::time_point last_applied{};  ///< when `last` was applied
  std::string error;
  std::string stopped_by;
  std::ofstream file;
};

ProfileManager::ProfileManager(asio::io_context& io, drivers::Clock& clock, Controller& controller,
                               double tick_s, std::filesystem::path data_dir, ReferenceReading reference,
                               ProgressListener listener)
    : clock_(clock),
      controller_(controller),
      tick_s_(tick_s),
      data_dir_(std::move(data_dir)),
      reference_(std::move(reference)),
      listener_(std::move(listener)),
      timer_(clock, io.get_executor()),
      notify_timer_(clock, io.get_executor()) {}

ProfileManager::~ProfileManager() = default;

Outcome<ProfileManager::Profile*> ProfileManager::find(std::uint64_t id) const {
  auto it = profiles_.find(id);
  if (it == profiles_.end()) {
    Error e = make_error(Reason::invalid_argument, fmt::format("no profile {}", id));
    e.path = "/params/profile_id";
    return e;
  }
  return it->second.get();
}

Outcome<> ProfileManager::check_times(const Profile& p, const std::vector<model::ProfilePoint>& more) const {
  const std::size_t base = p.points.size();
  if (base + more.size() > model::kMaxProfilePoints) {
    return make_error(Reason::invalid_argument,
                      fmt::format("a profile holds at most {} points; this one would have {}",
                                  model::kMaxProfilePoints, base + more.size()));
  }
  std::size_t stored = 0;
  for (const auto& [id, q] : profiles_) stored += q->points.size();
  if (stored + more.size() > kMaxStoredPoints) {
    return make_error(Reason::invalid_state, fmt::format("the profile store is full ({} of {} points); "
                                                         "profile.delete one first", stored, kMaxStoredPoints));
  }
  std::optional<double> previous = base ? std::optional(p.points.back().t_s) : std::nullopt;
  for (std::size_t i = 0; i < more.size(); ++i) {
    const auto& point = more[i];
    const std::size_t index = base + i;
    auto refuse = [&](std::string why) {
      Error e = make_error(Reason::invalid_argument, fmt::format("point {}: {}", index, why));
      e.index = index;
      return e;
    };
    if (!std::isfinite(point.t_s) || !point.B_nT.allFinite()) return refuse("not finite");
    if (!previous && point.t_s != 0.0) return refuse(fmt::format("t_s = {} s; a profile starts at 0", point.t_s));
    if (previous && !(point.t_s > *previous)) {
      return refuse(fmt::format("t_s = {} s is not after the previous point's {} s", point.t_s, *previous));
    }
    previous = point.t_s;
  }
  return {};
}

ProfileInfo ProfileManager::info(const Profile& p) const {
  return ProfileInfo{p.id, p.name, p.points.size(), p.points.empty() ? 0.0 : p.points.back().t_s,
                     p.interpolation, p.loop, p.sealed, p.sha256};
}

Outcome<ProfileInfo> ProfileManager::load(std::optional<std::string> name, std::vector<model::ProfilePoint> points,
                                          Interpolation interpolation, bool loop, bool seal) {
  if (profiles_.size() >= kMaxProfiles) {
    return make_error(Reason::invalid_state,
                      fmt::format("{} profiles are stored, the most there may be; profile.delete one first", kMaxProfiles));
  }
  auto p = std::make_unique<Profile>();
  p->id = next_id_;
  p->name = name.value_or(fmt::format("profile-{}", p->id));
  p->interpolation = interpolation;
  p->loop = loop;
  if (auto t = check_times(*p, points); !t) return t.error();
  p->points = std::move(points);
  Profile& stored = *p;
  profiles_.emplace(p->id, std::move(p));
  if (seal) {
    if (auto s = this->seal(stored.id); !s) {
      profiles_.erase(stored.id);  // a refused profile is not stored
      return s.error();
    }
  }
  ++next_id_;
  return info(stored);
}

Outcome<ProfileInfo> ProfileManager::append(std::uint64_t id, std::vector<model::ProfilePoint> points) {
  auto p = find(id);
  if (!p) return p.error();
  Profile& profile = *p.value();
  if (profile.sealed) return make_error(Reason::invalid_state, fmt::format("profile {} is sealed", id));
  if (auto t = check_times(profile, points); !t) return t.error();
  profile.points.insert(profile.points.end(), points.begin(), points.end());
  return info(profile);
}

Outcome<ProfileInfo> ProfileManager::seal(std::uint64_t id) {
  auto p = find(id);
  if (!p) return p.error();
  Profile& profile = *p.value();
  if (profile.sealed) return info(profile);
  if (profile.points.empty()) return make_error(Reason::invalid_state, fmt::format("profile {} has no points", id));
  if (profile.loop && profile.points.size() < 2) {
    return make_error(Reason::invalid_state, "a looping profile needs at least 2 points (its duration is its period)");
  }
  if (auto v = controller_.validate_profile(profile.points, 1.0, profile.loop); !v) return v.error();
  profile.sha256 = profile_sha256(profile.points);
  profile.sealed = true;
  spdlog::info("profile {} ({}): {} points, {:.6g} s, sha256 {}", id, profile.name, profile.points.size(),
               profile.points.back().t_s, profile.sha256);
  return info(profile);
}

Outcome<> ProfileManager::remove(std::uint64_t id) {
  auto p = find(id);
  if (!p) return p.error();
  if (playback_ && playback_->profile == p.value()) {
    if (playback_->state == ProfileState::playing || playback_->state == ProfileState::paused) {
      return make_error(Reason::busy, fmt::format("profile {} is playing; profile.stop it first", id));
    }
    playback_.reset();
  }
  profiles_.erase(id);
  return {};
}

std::vector<ProfileInfo> ProfileManager::list() const {
  std::vector<ProfileInfo> out;
  for (const auto& [id, p] : profiles_) out.push_back(info(*p));
  return out;
}

Outcome<ProfileStatus> ProfileManager::play(std::uint64_t id, double speed, OnEnd on_end) {
  auto p = find(id);
  if (!p) return p.error();
  Profile& profile = *p.value();
  if (!profile.sealed) return make_error(Reason::invalid_state, fmt::format("profile {} is not sealed", id));
  if (playback_ && (playback_->state == ProfileState::playing || playback_->state == ProfileState::paused)) {
    return make_error(Reason::busy, fmt::format("profile {} is {}; profile.stop it first", playback_->profile->id,
                                                to_string(playback_->state)));
  }
  if (auto v = controller_.validate_profile(profile.points, speed, profile.loop); !v) return v.error();
  if (auto w = controller_.set_program(Origin::profile, true); !w) return w.error();
  std::uint64_t epoch = playback_ ? playback_->epoch + 1 : 0;
  playback_ = std::make_unique<Playback>();
  playback_->profile = &profile;
  playback_->speed = speed;
  playback_->on_end = on_end;
  playback_->epoch = epoch;
  profile.records.clear();
  profile.total_records = 0;
  std::error_code ec;
  std::filesystem::create_directories(data_dir_, ec);
  profile.file = (std::filesystem::absolute(data_dir_) / fmt::format("profile-{}-{:%Y%m%dT%H%M%SZ}.csv", id,
                                          std::chrono::floor<std::chrono::seconds>(clock_.utc())))
                     .string();
  playback_->file.open(profile.file);
  if (!playback_->file) spdlog::error("profile {}: cannot write {}", id, profile.file);
  playback_->file << "# coild profile " << id << " (" << profile.name << "), sha256 " << profile.sha256
                  << ", speed " << speed << ", " << to_string(profile.interpolation)
                  << (profile.loop ? ", loop" : "") << "\n"
                  << "index,pass,t_scheduled_s,t_applied_s,Bx_nT,By_nT,Bz_nT,Ix_A,Iy_A,Iz_A,"
                     "readback_x_A,readback_y_A,readback_z_A,reference_x_nT,reference_y_nT,reference_z_nT\n";
  spdlog::info("profile {}: playing at speed {} (records: {})", id, speed, profile.file);
  lead_in();
  publish();
  return status_of(*playback_);
}

void ProfileManager::lead_in() {
  Playback& pb = *playback_;
  auto r = controller_.set_field(pb.profile->points.front().B_nT, Origin::profile);
  if (!r) return finish(ProfileState::stopped, "the ramp to the first point was refused: " + r.error().message);
  const auto timeout = drivers::seconds(2 * r.value().ramp_s + 30.0);
  controller_.async_wait_settled(r.value().generation, timeout, [this, epoch = pb.epoch](Outcome<> settled) {
    if (!playback_ || playback_->epoch != epoch) return;
    if (!settled) return finish(ProfileState::stopped, "the ramp to the first point failed: " + settled.error().message);
    begin();
  });
}

void ProfileManager::begin() {
  Playback& pb = *playback_;
  pb.started = true;
  pb.start = clock_.now();
  pb.cursor = Cursor{};
  arm();
}

drivers::Clock::time_point ProfileManager::due(const Cursor& c) const {
  return playback_->start + drivers::seconds(c.time / playback_->speed);
}

void ProfileManager::arm() {
  timer_.expires_at(due(playback_->cursor));
  timer_.async_wait([this, epoch = playback_->epoch](boost::system::error_code ec) {
    if (ec || !playback_ || playback_->epoch != epoch) return;
    on_timer();
  });
}

double ProfileManager::previous_time(std::uint64_t pass, std::size_t k) const {
  const auto& points = playback_->profile->points;
  const double period = points.back().t_s;
  // The first point of a later pass follows the last point but one of the pass before.
  if (k == 0) return static_cast<double>(pass - 1) * period + points[points.size() - 2].t_s;
  return static_cast<double>(pass) * period + points[k - 1].t_s;
}

std::optional<ProfileManager::Cursor> ProfileManager::next(const Cursor& c) const {
  const Profile& p = *playback_->profile;
  const std::size_t n = p.points.size();
  // A loop's passes play points 0..n-2: the first point of the next pass stands for the last.
  const std::size_t per_pass = p.loop ? n - 1 : n;
  Cursor to = c;
  if (c.at_point) {
    to.substep = 0;
    if (c.k + 1 < per_pass) {
      to.k = c.k + 1;
    } else if (p.loop) {
      to.pass = c.pass + 1;
      to.k = 0;
    } else {
      return std::nullopt;
    }
  }
  const double point_time = static_cast<double>(to.pass) * p.points.back().t_s + p.points[to.k].t_s;
  const double from_time = previous_time(to.pass, to.k);
  const double step = tick_s_ * playback_->speed;  // a linear segment gets a set-point every tick
  const double sub_time = from_time + static_cast<double>(to.substep + 1) * step;
  if (p.interpolation == Interpolation::linear && point_time - sub_time > 0.5 * step) {
    ++to.substep;
    to.time = sub_time;
    to.at_point = false;
  } else {
    to.time = point_time;
    to.at_point = true;
  }
  return to;
}

void ProfileManager::on_timer() {
  Playback& pb = *playback_;
  const Profile& p = *pb.profile;
  const Cursor c = pb.cursor;
  Vec3 target = p.points[c.k].B_nT;
  if (!c.at_point) {
    // Between the previous point and point k, in proportion to the time.
    const std::size_t prev = c.k == 0 ? p.points.size() - 2 : c.k - 1;
    const double prev_time = previous_time(c.pass, c.k);
    const double point_time = static_cast<double>(c.pass) * p.points.back().t_s + p.points[c.k].t_s;
    const double s = (c.time - prev_time) / (point_time - prev_time);
    target = p.points[prev].B_nT + s * (p.points[c.k].B_nT - p.points[prev].B_nT);
  }
  auto r = controller_.set_field(target, Origin::profile);
  const auto now = clock_.now();
  if (!r) return finish(ProfileState::stopped, fmt::format("point {}: {}", c.k, r.error().message));
  if (c.at_point) record(c, r.value(), now);
  auto following = next(c);
  if (!following) {
    // The last point's read-back comes with the devices' next report: end one tick later.
    timer_.expires_after(drivers::seconds(tick_s_));
    timer_.async_wait([this, epoch = pb.epoch](boost::system::error_code ec) {
      if (ec || !playback_ || playback_->epoch != epoch) return;
      end_of_profile();
    });
    publish();
    return;
  }
  if (following->pass > c.pass) ++pb.loops_done;
  pb.cursor = *following;
  arm();
  if (c.at_point) publish();
}

void ProfileManager::end_of_profile() {
  complete_last_record();
  if (playback_->on_end == OnEnd::zero) {
    if (auto z = controller_.set_currents(Vec3::Zero(), Origin::profile); !z) {
      return finish(ProfileState::stopped, "on_end zero was refused: " + z.error().message);
    }
  }
  finish(ProfileState::done);
}

void ProfileManager::record(const Cursor& c, const SetResult& r, drivers::Clock::time_point now) {
  complete_last_record();
  Playback& pb = *playback_;
  ProfileRecord rec;
  rec.index = c.k;
  rec.pass = c.pass;
  rec.t_scheduled_s = c.time / pb.speed;
  rec.t_s = c.time - static_cast<double>(c.pass) * pb.profile->points.back().t_s;
  rec.t_applied_s = seconds(now - pb.start);
  rec.B_nT = r.target_nT;
  rec.I_A = r.currents_A;
  pb.last = rec;
  pb.last_applied = now;
}

void ProfileManager::complete_last_record() {
  Playback& pb = *playback_;
  if (!pb.last) return;
  pb.last->readback_A = controller_.readback_A();
  if (reference_) pb.last->reference_nT = reference_();
  write_record(*pb.last);
  if (record_listener_) record_listener_(pb.profile->id, *pb.last, pb.last_applied);
  Profile& p = *pb.profile;
  if (p.records.size() < kMaxRecords) p.records.push_back(*pb.last);
  ++p.total_records;
  pb.last.reset();
}

void ProfileManager::write_record(const ProfileRecord& r) {
  auto& out = playback_->file;
  if (!out) return;
  auto opt = [](const std::optional<Vec3>& v, int i) { return csv_value(v ? std::optional((*v)[i]) : std::nullopt); };
  out << fmt::format("{},{},{:.9f},{:.9f},{:.9g},{:.9g},{:.9g},{},{},{},{},{},{},{},{},{}\n", r.index, r.pass,
             r.t_scheduled_s, r.t_applied_s.value_or(NAN), r.B_nT[0], r.B_nT[1], r.B_nT[2], opt(r.I_A, 0),
             opt(r.I_A, 1), opt(r.I_A, 2), opt(r.readback_A, 0), opt(r.readback_A, 1), opt(r.readback_A, 2),
             opt(r.reference_nT, 0), opt(r.reference_nT, 1), opt(r.reference_nT, 2));
}

void ProfileManager::finish(ProfileState state, std::string error) {
  Playback& pb = *playback_;
  ++pb.epoch;
  timer_.cancel();
  complete_last_record();
  pb.file.close();
  (void)controller_.set_program(Origin::profile, false);
  pb.state = state;
  pb.error = std::move(error);
  if (pb.error.empty()) {
    spdlog::info("profile {} {}: {} points applied", pb.profile->id, to_string(state), pb.profile->total_records);
  } else {
    spdlog::error("profile {} {}: {}", pb.profile->id, to_string(state), pb.error);
  }
  publish();
}

Outcome<ProfileStatus> ProfileManager::pause() {
  if (!playback_ || playback_->state != ProfileState::playing) {
    return make_error(Reason::invalid_state, "no profile is playing");
  }
  Playback& pb = *playback_;
  ++pb.epoch;
  timer_.cancel();
  pb.paused_at = clock_.now();
  pb.state = ProfileState::paused;
  (void)controller_.set_program(Origin::profile, false);  // the field is the operator's while paused
  spdlog::info("profile {} paused", pb.profile->id);
  publish();
  return status_of(pb);
}

Outcome<ProfileStatus> ProfileManager::resume() {
  if (!playback_ || playback_->state != ProfileState::paused) {
    return make_error(Reason::invalid_state, "no profile is paused");
  }
  Playback& pb = *playback_;
  if (auto w = controller_.set_program(Origin::profile, true); !w) return w.error();
  pb.state = ProfileState::playing;
  if (pb.started) {
    pb.start += clock_.now() - pb.paused_at;  // the schedule continues where it stopped
    arm();
  } else {
    lead_in();
  }
  spdlog::info("profile {} resumed", pb.profile->id);
  publish();
  return status_of(pb);
}

Outcome<ProfileStatus> ProfileManager::stop(std::string by) {
  if (!playback_ || (playback_->state != ProfileState::playing && playback_->state != ProfileState::paused)) {
    return make_error(Reason::invalid_state, "no profile is playing or paused");
  }
  playback_->stopped_by = std::move(by);
  finish(ProfileState::stopped);
  return status_of(*playback_);
}

void ProfileManager::shutdown() {
  if (playback_ && (playback_->state == ProfileState::playing || playback_->state == ProfileState::paused)) {
    finish(ProfileState::stopped, "coild is stopping");
  }
  notify_timer_.cancel();
}

ProfileStatus ProfileManager::status_of(const Playback& pb) const {
  ProfileStatus s;
  s.profile_id = pb.profile->id;
  s.state = pb.state;
  s.speed = pb.speed;
  s.lead_in = pb.state == ProfileState::playing && !pb.started;
  s.loops_done = pb.loops_done;
  s.error = pb.error;
  s.stopped_by = pb.stopped_by;
  const auto& records = pb.profile->records;
  if (!records.empty()) {
    const ProfileRecord& r = records.back();
    s.index = r.index;
    s.t_s = pb.profile->points[r.index].t_s;
    s.lag_s = r.t_applied_s.value_or(0.0) - r.t_scheduled_s;
  }
  if (pb.last) {
    s.index = pb.last->index;
    s.t_s = pb.profile->points[pb.last->index].t_s;
    s.lag_s = pb.last->t_applied_s.value_or(0.0) - pb.last->t_scheduled_s;
  }
  return s;
}

ProfileStatus ProfileManager::status() const { return playback_ ? status_of(*playback_) : ProfileStatus{}; }

Outcome<ProfileResult> ProfileManager::result(std::uint64_t id, std::size_t from, std::size_t count) const {
  auto p = find(id);
  if (!p) return p.error();
  const Profile& profile = *p.value();
  ProfileResult r;
  r.profile_id = id;
  const bool played = playback_ && playback_->profile == &profile;
  r.state = played ? playback_->state : ProfileState::idle;
  r.file = profile.file;
  if (played || profile.total_records) {
    // The point applied last is in, without its read-back until the next one.
    const bool pending = played && playback_->last;
    r.total_records = profile.total_records + (pending ? 1 : 0);
    for (std::size_t i = from; i < profile.records.size() && r.records.size() < count; ++i) {
      r.records.push_back(profile.records[i]);
    }
    if (pending && from <= profile.records.size() && r.records.size() < count) r.records.push_back(*playback_->last);
  } else {
    // Not played: the points as they would be scheduled at speed 1.
    r.total_records = profile.points.size();
    for (std::size_t i = from; i < profile.points.size() && r.records.size() < count; ++i) {
      ProfileRecord rec;
      rec.index = i;
      rec.t_scheduled_s = profile.points[i].t_s;
      rec.t_s = profile.points[i].t_s;
      rec.B_nT = profile.points[i].B_nT;
      r.records.push_back(rec);
    }
  }
  return r;
}

std::optional<std::pair<std::uint64_t, std::size_t>> ProfileManager::current_point() const {
  if (!playback_ || playback_->state != ProfileState::playing || !playback_->last) return std::nullopt;
  return std::pair{playback_->profile->id, playback_->last->index};
}

void ProfileManager::publish() {
  if (!listener_) return;
  const auto now = clock_.now();
  if (now - last_notify_ >= kNotifyInterval && !notify_pending_) {
    last_notify_ = now;
    listener_(status_of(*playback_));
    return;
  }
  if (notify_pending_) return;  // the one pending sends the latest status when it fires
  notify_pending_ = true;
  notify_timer_.expires_at(last_notify_ + kNotifyInterval);
  notify_timer_.async_wait([this](boost::system::error_code ec) {
    notify_pending_ = false;
    if (ec || !playback_) return;
    last_notify_ = clock_.now();
    listener_(status_of(*playback_));
  });
}

}  // namespace coil::daemon
