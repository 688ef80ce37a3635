// profile.load, profile.append, profile.seal, profile.generate, profile.list, profile.delete,
// profile.play, profile.pause, profile.resume, profile.stop, profile.status, profile.result.
#include <charconv>
#include <chrono>
#include <cmath>
#include <limits>
#include <numbers>

#include <fmt/format.h>

#include "api/errors.hpp"
#include "coil/daemon/api.hpp"
#include "coil/daemon/json.hpp"
#include "coil/model/profile.hpp"
#include "coil/protocol/params.hpp"

namespace coil::daemon {

using nlohmann::json;
using protocol::Params;
using protocol::RpcError;
using protocol::SessionContext;

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;
constexpr double kMaxDuration_s = 1e7;  // ~116 days: far beyond any test, short of overflow

std::uint64_t require_profile_id(Params& p) {
  return static_cast<std::uint64_t>(p.require_int("profile_id", 1, std::numeric_limits<std::int64_t>::max()));
}

/// "YYYY-MM-DDTHH:MM:SS[.fff](Z|+00:00)" (or a date alone, midnight) → seconds since the Unix
/// epoch, UTC. nullopt for anything else, including dates that do not exist.
std::optional<double> parse_utc(std::string_view text) {
  auto number = [&](std::size_t pos, std::size_t len) -> std::optional<int> {
    if (pos + len > text.size()) return std::nullopt;
    int v = 0;
    auto [ptr, ec] = std::from_chars(text.data() + pos, text.data() + pos + len, v);
    if (ec != std::errc() || ptr != text.data() + pos + len) return std::nullopt;
    return v;
  };
  auto at = [&](std::size_t pos, char c) { return pos < text.size() && text[pos] == c; };
  auto y = number(0, 4), mo = number(5, 2), d = number(8, 2);
  if (!y || !mo || !d || !at(4, '-') || !at(7, '-')) return std::nullopt;
  const std::chrono::year_month_day date{std::chrono::year(*y), std::chrono::month(static_cast<unsigned>(*mo)),
                                         std::chrono::day(static_cast<unsigned>(*d))};
  if (!date.ok()) return std::nullopt;
  double seconds = std::chrono::duration<double>(std::chrono::sys_days(date).time_since_epoch()).count();
  if (text.size() == 10) return seconds;
  auto h = number(11, 2), mi = number(14, 2), s = number(17, 2);
  if (!at(10, 'T') || !h || !mi || !s || !at(13, ':') || !at(16, ':') || *h > 23 || *mi > 59 || *s > 59) {
    return std::nullopt;
  }
  seconds += *h * 3600.0 + *mi * 60.0 + *s;
  std::size_t pos = 19;
  if (at(pos, '.')) {
    std::size_t end = pos + 1;
    while (end < text.size() && text[end] >= '0' && text[end] <= '9') ++end;
    if (end == pos + 1) return std::nullopt;
    double frac = 0;
    std::from_chars(text.data() + pos, text.data() + end, frac);
    seconds += frac;
    pos = end;
  }
  const std::string_view zone = text.substr(pos);
  if (zone != "Z" && zone != "+00:00") return std::nullopt;
  return seconds;
}

std::vector<model::ProfilePoint> read_points(const json& raw, const std::string& path) {
  if (!raw.is_array() || raw.size() > model::kMaxProfilePoints) {
    throw RpcError::invalid_params(
        fmt::format("'points' must be an array of at most {} {{t_s, B_nT}} objects", model::kMaxProfilePoints), path);
  }
  std::vector<model::ProfilePoint> points;
  points.reserve(raw.size());
  for (std::size_t i = 0; i < raw.size(); ++i) {
    Params point(raw[i], fmt::format("{}/{}", path, i));
    const double t = point.require_number("t_s", 0.0, kMaxDuration_s);
    points.push_back({t, vec(point.require_vec3("B_nT"))});
    point.finish();
  }
  return points;
}

/// The points of profile.load or profile.append: exactly one of `points` and `csv`.
std::vector<model::ProfilePoint> read_points_or_csv(Params& p) {
  const json* raw = p.optional_raw("points");
  std::optional<std::string> csv = p.optional_string("csv", std::numeric_limits<std::size_t>::max());
  if ((raw != nullptr) == csv.has_value()) throw RpcError::invalid_params("give exactly one of 'points' and 'csv'", "/params");
  if (raw) return read_points(*raw, p.path("points"));
  std::vector<model::ProfilePoint> points;
  if (auto error = parse_profile_csv(*csv, points)) throw RpcError::invalid_params(*error, p.path("csv"));
  return points;
}

/// Runs a generator; its ModelError (a value it cannot use) becomes invalid params.
template <class Generate>
std::vector<model::ProfilePoint> generated(Generate&& generate) {
  try {
    return generate();
  } catch (const model::ModelError& e) {
    throw RpcError::invalid_params(e.what(), "/params");
  }
}

/// A number or [x, y, z] (a per-axis value given once for all axes).
Vec3 read_per_axis(Params& p, std::string_view name, double min, double max, std::optional<double> fallback) {
  const json* raw = p.optional_raw(name);
  if (!raw) {
    if (!fallback) throw RpcError::invalid_params(fmt::format("missing required parameter '{}'", name), p.path(name));
    return Vec3::Constant(*fallback);
  }
  if (raw->is_number()) return Vec3::Constant(p.require_number(name, min, max));
  return vec(p.require_vec3(name, std::max(std::abs(min), std::abs(max))));
}

std::vector<model::ProfilePoint> generate_sine(Params& p, double duration, double step) {
  model::SineProfile s{};
  s.amplitude_nT = read_per_axis(p, "amplitude_nT", -1e7, 1e7, std::nullopt);
  s.offset_nT = read_per_axis(p, "offset_nT", -1e7, 1e7, 0.0);
  s.period_s = read_per_axis(p, "period_s", 1e-6, kMaxDuration_s, std::nullopt);
  s.phase_rad = read_per_axis(p, "phase_deg", -360.0, 360.0, 0.0) * kDeg;
  s.duration_s = duration;
  s.step_s = step;
  return generated([&] { return model::generate(s); });
}

std::vector<model::ProfilePoint> generate_rotation(Params& p, double duration, double step) {
  model::RotationProfile r{};
  r.magnitude_nT = p.require_number("magnitude_nT", 0.0, 1e7);
  r.axis = vec(p.require_vec3("axis"));
  r.start = vec(p.require_vec3("start"));
  r.rate_rad_s = p.require_number("rate_deg_s", -3600.0, 3600.0) * kDeg;
  r.duration_s = duration;
  r.step_s = step;
  return generated([&] { return model::generate(r); });
}

std::vector<model::ProfilePoint> generate_orbit(Params& p, double duration, double step) {
  model::OrbitProfile o{};
  auto altitude = p.optional_number("altitude_km", 100.0, 1e6);
  auto a = p.optional_number("a_km", 6478.0, 1e6);
  if (altitude.has_value() == a.has_value()) {
    throw RpcError::invalid_params("give exactly one of 'altitude_km' (circular) and 'a_km' with 'e'", "/params");
  }
  o.elements.a_km = a ? *a : model::kEarthEquatorialRadius_km + *altitude;
  o.elements.e = a ? p.optional_number("e", 0.0, 0.99).value_or(0.0) : 0.0;
  if (altitude && p.optional_raw("e")) throw RpcError::invalid_params("'e' goes with 'a_km', not 'altitude_km'", "/params/e");
  o.elements.inclination_rad = p.require_number("inclination_deg", 0.0, 180.0) * kDeg;
  o.elements.raan_rad = p.optional_number("raan_deg", -360.0, 360.0).value_or(0.0) * kDeg;
  o.elements.arg_perigee_rad = p.optional_number("arg_perigee_deg", -360.0, 360.0).value_or(0.0) * kDeg;
  o.elements.mean_anomaly_rad = p.optional_number("mean_anomaly_deg", -360.0, 360.0).value_or(0.0) * kDeg;
  const std::string epoch = p.require_string("epoch", 64);
  auto t0 = parse_utc(epoch);
  if (!t0) throw RpcError::invalid_params("'epoch' must be ISO 8601 UTC, e.g. 2026-12-16T00:00:00Z", p.path("epoch"));
  o.epoch_unix_s = *t0;
  o.j2 = p.optional_bool("j2").value_or(false);
  const std::string frame = p.optional_string("frame", 16).value_or("ned");
  auto f = model::parse_field_frame(frame);
  if (!f)
    throw RpcError::invalid_params("unknown frame; allowed: ned, ned-geodetic, lvlh, eci",
                                   p.path("frame"));
  o.frame = *f;
  o.scale = p.optional_number("scale", -10.0, 10.0).value_or(1.0);
  o.duration_s = duration;
  o.step_s = step;
  return generated([&] { return model::generate(o, model::Igrf::igrf14()); });
}

Interpolation read_interpolation(Params& p) {
  const std::string name = p.optional_string("interpolation", 16).value_or("hold");
  auto i = parse_interpolation(name);
  if (!i) throw RpcError::invalid_params("unknown interpolation; allowed: hold, linear", p.path("interpolation"));
  return *i;
}

}  // namespace

void Api::add_profile_methods(protocol::Dispatcher& d) {
  ProfileManager& profiles = facility_.profiles;

  d.add("profile.load", [&profiles](SessionContext&, const json& params) {
    Params p(params);
    auto name = p.optional_string("name", 64);
    const Interpolation interpolation = read_interpolation(p);
    const bool loop = p.optional_bool("loop").value_or(false);
    const bool seal = p.optional_bool("sealed").value_or(true);
    auto points = read_points_or_csv(p);
    p.finish();
    return to_json(unwrap(profiles.load(std::move(name), std::move(points), interpolation, loop, seal)));
  });
  d.add("profile.append", [&profiles](SessionContext&, const json& params) {
    Params p(params);
    const std::uint64_t id = require_profile_id(p);
    auto points = read_points_or_csv(p);
    p.finish();
    return to_json(unwrap(profiles.append(id, std::move(points))));
  });
  d.add("profile.seal", [&profiles](SessionContext&, const json& params) {
    Params p(params);
    const std::uint64_t id = require_profile_id(p);
    p.finish();
    return to_json(unwrap(profiles.seal(id)));
  });
  d.add("profile.generate", [&profiles](SessionContext&, const json& params) {
    Params p(params);
    const std::string kind = p.require_string("kind", 16);
    auto name = p.optional_string("name", 64);
    const Interpolation interpolation = read_interpolation(p);
    const bool loop = p.optional_bool("loop").value_or(false);
    const double duration = p.require_number("duration_s", 0.0, kMaxDuration_s);
    const double step = p.require_number("step_s", 1e-6, kMaxDuration_s);
    std::vector<model::ProfilePoint> points;
    if (kind == "sine") points = generate_sine(p, duration, step);
    else if (kind == "rotation") points = generate_rotation(p, duration, step);
    else if (kind == "orbit") points = generate_orbit(p, duration, step);
    else throw RpcError::invalid_params("unknown kind; allowed: sine, rotation, orbit", p.path("kind"));
    p.finish();
    return to_json(unwrap(profiles.load(std::move(name), std::move(points), interpolation, loop, true)));
  });
  d.add("profile.list", [&profiles](SessionContext&, const json& params) {
    Params(params).finish();
    json list = json::array();
    for (const auto& info : profiles.list()) list.push_back(to_json(info));
    return json{{"profiles", list}};
  });
  d.add("profile.delete", [this, &profiles](SessionContext& session, const json& params) {
    Params p(params);
    const std::uint64_t id = require_profile_id(p);
    p.finish();
    auto claim = require_control(session);
    unwrap(profiles.remove(id));
    claim.commit();
    return json{{"profile_id", id}, {"deleted", true}};
  });
  d.add("profile.play", [this, &profiles](SessionContext& session, const json& params) {
    Params p(params);
    const std::uint64_t id = require_profile_id(p);
    const double speed = p.optional_number("speed", 0.1, 10.0).value_or(1.0);
    const std::string end = p.optional_string("on_end", 16).value_or("hold");
    auto on_end = parse_on_end(end);
    if (!on_end) throw RpcError::invalid_params("unknown on_end; allowed: hold, zero", p.path("on_end"));
    p.finish();
    auto claim = require_control(session);
    json played = to_json(unwrap(profiles.play(id, speed, *on_end)));
    claim.commit();
    return played;
  });
  using Action = std::function<Outcome<ProfileStatus>(std::string by)>;
  auto control_method = [this](Action action) {
    return [this, action](SessionContext& session, const json& params) {
      Params(params).finish();
      auto claim = require_control(session);
      json status = to_json(unwrap(action(who(session))));
      claim.commit();
      return status;
    };
  };
  d.add("profile.pause", control_method([&profiles](std::string) { return profiles.pause(); }));
  d.add("profile.resume", control_method([&profiles](std::string) { return profiles.resume(); }));
  d.add("profile.stop",
        control_method([&profiles](std::string by) { return profiles.stop(std::move(by)); }));
  d.add("profile.status", [&profiles](SessionContext&, const json& params) {
    Params(params).finish();
    return to_json(profiles.status());
  });
  d.add("profile.result", [&profiles](SessionContext&, const json& params) {
    Params p(params);
    const std::uint64_t id = require_profile_id(p);
    const auto from = static_cast<std::size_t>(p.optional_int("from", 0, std::numeric_limits<std::int64_t>::max()).value_or(0));
    const auto count = static_cast<std::size_t>(
        p.optional_int("count", 0, std::numeric_limits<std::int64_t>::max()).value_or(std::numeric_limits<std::int64_t>::max()));
    p.finish();
    return to_json(unwrap(profiles.result(id, from, count)));
  });
}

}  // namespace coil::daemon
