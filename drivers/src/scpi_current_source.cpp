// ScpiCurrentSource (see scpi_current_source.hpp).
#include "coil/drivers/scpi_current_source.hpp"

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstdlib>

#include "text.hpp"

namespace coil::drivers {
namespace {

using detail::trim;

// Transaction durations for IoStats, in real time whatever clock the daemon runs on.
using IoClock = std::chrono::steady_clock;

std::chrono::milliseconds to_ms(double s) {
  return std::chrono::milliseconds(std::max<long long>(1, std::llround(s * 1000.0)));
}

}  // namespace

Result<double> parse_scpi_number(std::string_view text) {
  std::string_view t = trim(text);
  // from_chars rejects a leading '+', which SCPI replies use ("+1.000E+00").
  if (!t.empty() && t.front() == '+') t.remove_prefix(1);
  double v = 0.0;
  const auto [end, ec] = std::from_chars(t.data(), t.data() + t.size(), v);
  if (t.empty() || ec != std::errc() || end != t.data() + t.size() || !std::isfinite(v)) {
    return make_error(Errc::protocol_error, "not a number: \"" + std::string(text) + "\"");
  }
  return v;
}

Result<bool> parse_scpi_bool(std::string_view text) {
  std::string t(trim(text));
  std::transform(t.begin(), t.end(), t.begin(), [](unsigned char c) { return std::toupper(c); });
  if (t == "1" || t == "ON") return true;
  if (t == "0" || t == "OFF") return false;
  return make_error(Errc::protocol_error, "not an on/off state: \"" + std::string(text) + "\"");
}

std::string format_scpi_current(std::string_view tmpl, double amps) {
  char num[32];
  std::snprintf(num, sizeof num, "%.9g", amps);
  std::string out;
  for (std::size_t i = 0; i < tmpl.size();) {
    if (tmpl.substr(i, 3) == "{A}") {
      out += num;
      i += 3;
    } else {
      out += tmpl[i++];
    }
  }
  return out;
}

ScpiCurrentSource::ScpiCurrentSource(std::string name, ScpiSettings settings)
    : name_(std::move(name)),
      settings_(std::move(settings)),
      timeout_(to_ms(settings_.reply_timeout_s)),
      link_(name_, settings_.link, settings_.terminator),
      backoff_(settings_.reconnect_min_s, settings_.reconnect_max_s) {}

Result<void> ScpiCurrentSource::open_and_identify() {
  const auto t0 = IoClock::now();
  if (auto r = link_.open(timeout_); !r) {
    stats_.record_error(IoClock::now() - t0, r.error().message);
    return r;
  }
  stats_.record_ok(IoClock::now() - t0);
  if (!settings_.commands.identify.empty()) {
    auto idn = query(settings_.commands.identify);
    if (!idn) return idn.error();
    identity_ = idn.value();
  }
  if (!settings_.commands.on_connect.empty()) {
    if (auto r = command(settings_.commands.on_connect); !r) return r;
    if (auto r = check_error_queue(settings_.commands.on_connect); !r) return r;
  }
  return {};
}

Result<void> ScpiCurrentSource::connect() {
  backoff_.enable();
  auto r = open_and_identify();
  if (r) {
    backoff_.connected();
    stats_.set_connected(true);
  } else {
    lose_link();
  }
  return r;
}

void ScpiCurrentSource::disconnect() noexcept {
  backoff_.disable();
  link_.close();
  stats_.set_connected(false);
}

void ScpiCurrentSource::lose_link() {
  link_.close();
  backoff_.lost();
  stats_.set_connected(false);
}

Result<void> ScpiCurrentSource::ensure_link() {
  return reopen_if_due(link_, backoff_, stats_, name_, [&] { return open_and_identify(); });
}

Result<void> ScpiCurrentSource::command(const std::string& line) {
  const auto t0 = IoClock::now();
  auto r = link_.write_line(line, timeout_);
  if (r) {
    stats_.record_ok(IoClock::now() - t0);
    return r;
  }
  stats_.record_error(IoClock::now() - t0, r.error().message);
  lose_link();
  return r;
}

Result<std::string> ScpiCurrentSource::query(const std::string& line) {
  const auto t0 = IoClock::now();
  link_.discard_input();
  auto w = link_.write_line(line, timeout_);
  Result<std::string> reply = w ? link_.read_line(timeout_) : Result<std::string>(w.error());
  const auto dt = IoClock::now() - t0;
  if (reply) {
    stats_.record_ok(dt);
    return reply;
  }
  Error e = reply.error();
  e.message += " (query \"" + line + "\")";
  stats_.record_error(dt, e.message);
  if (e.code != Errc::protocol_error) lose_link();
  return e;
}

Result<void> ScpiCurrentSource::check_error_queue(const std::string& after) {
  const std::string& q = settings_.commands.query_error;
  if (q.empty()) return {};
  auto reply = query(q);
  if (!reply) return reply.error();
  // `-222,"Data out of range"`: the code is everything before the comma.
  const std::string_view text = trim(reply.value());
  const auto code = parse_scpi_number(text.substr(0, text.find(',')));
  if (!code) {
    return make_error(Errc::protocol_error,
                      name_ + ": unparsable " + q + " reply \"" + std::string(text) + "\"");
  }
  if (code.value() == 0.0) return {};
  auto e = make_error(Errc::device_exception,
                      name_ + ": \"" + after + "\" refused: " + std::string(text));
  stats_.record_error(IoClock::duration::zero(), e.message);
  return e;
}

Result<double> ScpiCurrentSource::query_number(const std::string& line) {
  auto reply = query(line);
  if (!reply) return reply.error();
  auto v = parse_scpi_number(reply.value());
  if (!v) return make_error(Errc::protocol_error, name_ + ": " + line + ": " + v.error().message);
  return v;
}

Result<void> ScpiCurrentSource::check_channel(std::size_t channel) const {
  if (channel == 0) return {};
  return make_error(Errc::invalid_argument,
                    name_ + ": no channel " + std::to_string(channel) + " (has 1)");
}

Result<void> ScpiCurrentSource::set_current(std::size_t channel, double amps) {
  if (auto r = check_channel(channel); !r) return r;
  if (!std::isfinite(amps)) return make_error(Errc::invalid_argument, name_ + ": non-finite current");
  if (auto r = ensure_link(); !r) return r;
  const std::string line = format_scpi_current(settings_.commands.set_current, amps);
  if (auto r = command(line); !r) return r;
  return check_error_queue(line);
}

double ScpiCurrentSource::quantise(std::size_t, double amps) const {
  const double step = settings_.resolution_A;
  return step > 0.0 && std::isfinite(amps) ? std::round(amps / step) * step : amps;
}

Result<void> ScpiCurrentSource::set_output(std::size_t channel, bool on) {
  if (auto r = check_channel(channel); !r) return r;
  if (auto r = ensure_link(); !r) return r;
  const std::string& line = on ? settings_.commands.output_on : settings_.commands.output_off;
  if (auto r = command(line); !r) return r;
  return check_error_queue(line);
}

Result<ChannelState> ScpiCurrentSource::read_channel(std::size_t channel) {
  if (auto r = check_channel(channel); !r) return r.error();
  if (auto r = ensure_link(); !r) return r.error();
  ChannelState state;
  auto sp = query_number(settings_.commands.query_setpoint);
  if (!sp) return sp.error();
  state.setpoint_A = sp.value();
  if (!settings_.commands.query_measured.empty()) {
    auto m = query_number(settings_.commands.query_measured);
    if (!m) return m.error();
    state.measured_A = m.value();
  }
  if (!settings_.commands.query_output.empty()) {
    auto reply = query(settings_.commands.query_output);
    if (!reply) return reply.error();
    auto on = parse_scpi_bool(reply.value());
    if (!on) {
      return make_error(Errc::protocol_error, name_ + ": " + settings_.commands.query_output +
                                                  ": " + on.error().message);
    }
    state.output_on = on.value();
  }
  return state;
}

}  // namespace coil::drivers
