// The JSON encoders.
#include "coil/daemon/json.hpp"

#include <cstdio>
#include <ctime>
#include <string_view>

#include <fmt/chrono.h>
#include <fmt/format.h>

#include "api/errors.hpp"
#include "coil/protocol/errors.hpp"

namespace coil::daemon {

using nlohmann::json;

json vec_json(const Vec3& v) { return json::array({v[0], v[1], v[2]}); }

json optional_vec(const std::optional<Vec3>& v) { return v ? vec_json(*v) : json(nullptr); }

std::string iso_time(std::chrono::system_clock::time_point t) {
  auto us = std::chrono::duration_cast<std::chrono::microseconds>(t.time_since_epoch()).count();
  auto secs = static_cast<std::time_t>(us / 1'000'000);
  return fmt::format("{:%Y-%m-%dT%H:%M:%S}.{:06d}Z", fmt::gmtime(secs), us % 1'000'000);
}

std::optional<std::chrono::system_clock::time_point> parse_iso_time(const std::string& text) {
  std::tm tm{};
  int used = 0;
  if (std::sscanf(text.c_str(), "%4d-%2d-%2dT%2d:%2d:%2d%n", &tm.tm_year, &tm.tm_mon, &tm.tm_mday, &tm.tm_hour,
                  &tm.tm_min, &tm.tm_sec, &used) != 6) {
    return std::nullopt;
  }
  std::string_view rest(text.c_str() + used);
  long long micros = 0;
  if (!rest.empty() && rest.front() == '.') {
    rest.remove_prefix(1);
    int digits = 0;
    while (!rest.empty() && rest.front() >= '0' && rest.front() <= '9') {
      if (digits++ < 6) micros = micros * 10 + (rest.front() - '0');
      rest.remove_prefix(1);
    }
    if (digits == 0) return std::nullopt;
    for (; digits < 6; ++digits) micros *= 10;
  }
  if (rest != "Z") return std::nullopt;
  tm.tm_year -= 1900;
  tm.tm_mon -= 1;
  const std::time_t secs = ::timegm(&tm);
  if (secs == static_cast<std::time_t>(-1)) return std::nullopt;
  return std::chrono::system_clock::from_time_t(secs) + std::chrono::microseconds(micros);
}

json to_json(const Average& a) {
  json j{{"count", a.count},
         {"invalid", a.invalid},
         {"overload", a.overload},
         {"eu_mean", vec_json(a.eu_mean)},
         {"eu_std", vec_json(a.eu_std)},
         {"temperature_C", a.temperature_C ? json(*a.temperature_C) : json(nullptr)},
         {"field_nT", optional_vec(a.field_mean_nT)},
         {"field_std_nT", optional_vec(a.field_std_nT)},
         {"total_nT", a.total_mean_nT ? json(*a.total_mean_nT) : json(nullptr)},
         {"total_std_nT", a.total_std_nT ? json(*a.total_std_nT) : json(nullptr)}};
  if (a.count) {
    j["t_first"] = iso_time(a.first);
    j["t_last"] = iso_time(a.last);
  }
  return j;
}

json to_json(const ProfileInfo& p) {
  return json{{"profile_id", p.profile_id},  {"name", p.name},
              {"points", p.points},          {"duration_s", p.duration_s},
              {"interpolation", to_string(p.interpolation)}, {"loop", p.loop},
              {"sealed", p.sealed},          {"sha256", p.sealed ? json(p.sha256) : json(nullptr)}};
}

json to_json(const Event& e) {
  json j{{"id", e.id},
         {"time", iso_time(e.time)},
         {"severity", to_string(e.severity)},
         {"source", e.source},
         {"message", e.message}};
  if (e.code) j["code"] = *e.code;
  if (e.acknowledged_by) j["acknowledged_by"] = *e.acknowledged_by;
  if (e.acknowledged_at) j["acknowledged_at"] = iso_time(*e.acknowledged_at);
  return j;
}

json to_json(const ProfileStatus& s) {
  json j{{"profile_id", s.profile_id ? json(s.profile_id) : json(nullptr)},
         {"state", to_string(s.state)},
         {"index", s.index},
         {"t_s", s.t_s},               {"lag_s", s.lag_s},              {"loops_done", s.loops_done},
         {"speed", s.speed},           {"lead_in", s.lead_in}};
  if (!s.error.empty()) j["error"] = s.error;
  if (!s.stopped_by.empty()) j["stopped_by"] = s.stopped_by;
  return j;
}

json to_json(const ProfileRecord& r) {
  json j{{"index", r.index},
         {"t_scheduled_s", r.t_scheduled_s},
         {"t_s", r.t_s},
         {"B_nT", vec_json(r.B_nT)}};
  if (r.t_applied_s) {
    j["pass"] = r.pass;
    j["t_applied_s"] = *r.t_applied_s;
    j["I_A"] = optional_vec(r.I_A);
    j["readback_A"] = optional_vec(r.readback_A);
    j["reference_nT"] = optional_vec(r.reference_nT);
  }
  return j;
}

json to_json(const ProfileResult& r) {
  json records = json::array();
  for (const auto& rec : r.records) records.push_back(to_json(rec));
  json j{{"profile_id", r.profile_id}, {"state", to_string(r.state)}, {"total_records", r.total_records},
         {"records", std::move(records)}};
  if (!r.file.empty()) j["file"] = r.file;
  return j;
}

json to_json(const Fault& f) {
  const auto code = rpc_code(f.reason);
  return json{{"id", f.id},
              {"device", f.device},
              {"code", protocol::to_int(code)},
              {"reason", protocol::to_string(code)},
              {"message", f.message},
              {"time", iso_time(f.time)}};
}

json to_json(const SetResult& r, bool settled) {
  return json{{"target_nT", vec_json(r.target_nT)},
              {"currents_A", vec_json(r.currents_A)},
              {"field_nT", vec_json(r.field_nT)},
              {"ramp_s", r.ramp_s},
              {"settled", settled}};
}

json to_json(const LoopStatus& s, const LoopLatency& latency) {
  auto vec = [](const Vec3& v) { return json::array({v[0], v[1], v[2]}); };
  return json{
      {"mode", to_string(s.mode)},
      {"state", to_string(s.state)},
      {"reason", s.reason.empty() ? json(nullptr) : json(s.reason)},
      {"error_nT", vec(s.error_nT)},
      {"correction_nT", vec(s.correction_nT)},
      {"limit", s.limit.empty() ? json(nullptr) : json(s.limit)},
      {"clamped_s", s.clamped_s},
      {"kp", s.kp},
      {"ki", s.ki},
      {"sample_period_s", s.sample_period_s ? json(*s.sample_period_s) : json(nullptr)},
      {"samples", s.samples},
      {"last_sample_age_s", s.last_sample_age_s ? json(*s.last_sample_age_s) : json(nullptr)},
      {"settled", s.settled},
      {"latency_s", s.last_latency_s ? json(*s.last_latency_s) : json(nullptr)},
      {"latency", latency.count ? json{{"samples", latency.count},
                                       {"p50_s", latency.p50_s},
                                       {"p99_s", latency.p99_s},
                                       {"max_s", latency.max_s}}
                                : json(nullptr)}};
}

json to_json(const drivers::IoStats& s) {
  return json{{"ok", s.ok},
              {"errors", s.errors},
              {"reconnects", s.reconnects},
              {"transient_errors", s.transient_errors},
              {"last_io_s", s.last_io_s},
              {"max_io_s", s.max_io_s},
              {"connected", s.connected},
              {"last_error", s.last_error}};
}

json to_json(const SweepPoint& p) {
  return json{{"index", p.index},
              {"shell_nT", p.shell_nT},
              {"direction", vec_json(p.direction)},
              {"zero", p.zero},
              {"target_nT", vec_json(p.target_nT)},
              {"commanded_A", vec_json(p.commanded_A)},
              {"readback_A", optional_vec(p.readback_A)},
              {"field_nT", optional_vec(p.field_nT)},
              {"eu_mean", vec_json(p.eu_mean)},
              {"eu_std", vec_json(p.eu_std)},
              {"count", p.count},
              {"temperature_C", p.temperature_C ? json(*p.temperature_C) : json(nullptr)},
              {"t_start", iso_time(p.t_start)},
              {"t_end", iso_time(p.t_end)},
              {"unstable", p.unstable},
              {"spread_EU", vec_json(p.spread_EU)}};
}

json to_json(const SweepProgress& s) {
  json j{{"sweep_id", s.id}, {"state", to_string(s.state)}, {"point", s.point}, {"total", s.total},
         {"eta_s", s.eta_s}, {"unstable", s.unstable}};
  if (!s.error.empty()) j["error"] = s.error;
  if (!s.stopped_by.empty()) j["stopped_by"] = s.stopped_by;
  return j;
}

json to_json(const SweepResult& r) {
  json points = json::array();
  for (const auto& p : r.points) points.push_back(to_json(p));
  const auto& q = r.request;
  return json{{"sweep_id", r.progress.id},
              {"state", to_string(r.progress.state)},
              {"error", r.progress.error},
              {"started", iso_time(r.started)},
              {"file", r.file},
              {"request",
               {{"shells_nT", q.shells_nT},
                {"directions", q.directions_spec},
                {"settle_s", q.settle_s},
                {"samples", q.samples},
                {"magnetometer", q.magnetometer},
                {"zero_every", q.zero_every ? json(*q.zero_every) : json(nullptr)},
                {"on_end", q.on_end == SweepEnd::hold           ? "hold"
                           : q.on_end == SweepEnd::zero_current ? "zero_current"
                                                                : "zero_field"}}},
              {"total", r.progress.total},
              {"points", points}};
}

json reading_json(const std::string& name, const drivers::Sample& s, const std::optional<Vec3>& calibrated) {
  json j{{"name", name},
         {"sequence", s.sequence},
         {"utc_us", std::chrono::duration_cast<std::chrono::microseconds>(s.utc.time_since_epoch()).count()},
         {"eu", s.quality == drivers::SampleQuality::invalid ? json(nullptr)
                                                             : json::array({s.eu[0], s.eu[1], s.eu[2]})},
         {"quality", drivers::to_string(s.quality)}};
  if (s.temperature_C) j["temperature_C"] = *s.temperature_C;
  if (calibrated) j["field_nT"] = vec_json(*calibrated);
  return j;
}

}  // namespace coil::daemon
