// LineMagnetometer (see line_magnetometer.hpp).
#include "coil/drivers/line_magnetometer.hpp"

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <vector>

#include "text.hpp"

namespace coil::drivers {
namespace {

using detail::trim;

// Transaction durations for IoStats, in real time whatever clock the daemon runs on.
using IoClock = std::chrono::steady_clock;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

std::vector<std::string_view> split(std::string_view line, std::string_view sep) {
  std::vector<std::string_view> fields;
  if (sep == " ") {
    // A blank separator means "columns of whitespace", as instruments pad for alignment.
    std::size_t i = 0;
    while (i < line.size()) {
      while (i < line.size() && (line[i] == ' ' || line[i] == '\t')) ++i;
      if (i == line.size()) break;
      const std::size_t start = i;
      while (i < line.size() && line[i] != ' ' && line[i] != '\t') ++i;
      fields.push_back(line.substr(start, i - start));
    }
    return fields;
  }
  std::size_t start = 0;
  for (;;) {
    const std::size_t pos = line.find(sep, start);
    fields.push_back(trim(line.substr(start, pos - start)));
    if (pos == std::string_view::npos) break;
    start = pos + sep.size();
  }
  return fields;
}

bool parse_field(std::string_view field, double& out) {
  if (!field.empty() && field.front() == '+') field.remove_prefix(1);
  const auto [end, ec] = std::from_chars(field.data(), field.data() + field.size(), out);
  return !field.empty() && ec == std::errc() && end == field.data() + field.size() &&
         std::isfinite(out);
}

/// The columns a line's numbers come from: |B| (and its quality) or x, y, z; then temperature.
std::vector<int> mapped_columns(const StreamColumns& c) {
  std::vector<int> columns;
  if (c.total) {
    columns.push_back(*c.total);
    if (c.quality) columns.push_back(*c.quality);
  } else {
    columns.assign(c.xyz.begin(), c.xyz.end());
  }
  if (c.temperature) columns.push_back(*c.temperature);
  return columns;
}

int expected_columns(const StreamColumns& c) {
  if (c.column_count) return *c.column_count;
  const auto columns = mapped_columns(c);
  return *std::max_element(columns.begin(), columns.end()) + 1;
}

ParsedLine invalid(std::string why) {
  ParsedLine p;
  p.eu = {kNaN, kNaN, kNaN};
  p.quality = SampleQuality::invalid;
  p.problem = std::move(why);
  return p;
}

}  // namespace

ParsedLine parse_magnetometer_line(std::string_view line, const LineMagnetometerSettings& s) {
  const auto fields = split(trim(line), s.separator);
  const int want = expected_columns(s.columns);
  if (static_cast<int>(fields.size()) != want) {
    return invalid("expected " + std::to_string(want) + " fields, got " +
                   std::to_string(fields.size()));
  }
  // A `count` below a mapped column is refused by the constructor and the config; checked here
  // too, so that this function reads within the line for any settings (fuzz_line_magnetometer).
  auto column = [&](int c) -> std::optional<std::string_view> {
    if (c < 0 || static_cast<std::size_t>(c) >= fields.size()) return std::nullopt;
    return fields[static_cast<std::size_t>(c)];
  };
  ParsedLine p;
  if (s.columns.total) {
    double total = 0.0;
    const auto mapped = column(*s.columns.total);
    if (!mapped) return invalid("column " + std::to_string(*s.columns.total) + " is beyond the line's fields");
    if (!parse_field(*mapped, total)) return invalid("total \"" + std::string(*mapped) + "\" is not a number");
    p.eu = {total * s.columns.scale[0], 0.0, 0.0};
    if (s.columns.quality) {
      double q = 0.0;
      const auto quality = column(*s.columns.quality);
      if (!quality) return invalid("column " + std::to_string(*s.columns.quality) + " is beyond the line's fields");
      if (!parse_field(*quality, q)) return invalid("quality \"" + std::string(*quality) + "\" is not a number");
      if (q < s.columns.min_quality) {
        return invalid("quality " + std::string(*quality) + " is below min_quality");
      }
    }
  }
  for (std::size_t axis = 0; axis < 3 && !s.columns.total; ++axis) {
    double v = 0.0;
    const auto mapped = column(s.columns.xyz[axis]);
    if (!mapped) return invalid("column " + std::to_string(s.columns.xyz[axis]) + " is beyond the line's fields");
    const std::string_view field = *mapped;
    if (!parse_field(field, v)) return invalid("field \"" + std::string(field) + "\" is not a number");
    p.eu[axis] = v * s.columns.scale[axis];
  }
  if (s.columns.temperature) {
    double t = 0.0;
    const auto mapped = column(*s.columns.temperature);
    if (!mapped) return invalid("column " + std::to_string(*s.columns.temperature) + " is beyond the line's fields");
    const std::string_view field = *mapped;
    if (!parse_field(field, t)) return invalid("temperature \"" + std::string(field) + "\" is not a number");
    p.temperature_C = t * s.columns.temperature_scale;
  }
  p.quality = SampleQuality::valid;
  if (s.range_nT) {
    for (double v : p.eu) {
      if (std::fabs(v) > *s.range_nT) p.quality = SampleQuality::overload;
    }
  }
  return p;
}

LineMagnetometer::LineMagnetometer(std::string name, LineMagnetometerSettings settings)
    : name_(std::move(name)),
      settings_(std::move(settings)),
      link_(name_, settings_.link, settings_.terminator),
      backoff_(settings_.reconnect_min_s, settings_.reconnect_max_s) {
  if (settings_.separator.empty()) throw std::invalid_argument(name_ + ": empty separator");
  const auto& c = settings_.columns;
  const int want = expected_columns(c);
  for (int col : mapped_columns(c)) {
    if (col < 0 || col >= want) {
      throw std::invalid_argument(name_ + ": column " + std::to_string(col) + " outside 0.." +
                                  std::to_string(want - 1));
    }
  }
}

std::string LineMagnetometer::identity() const {
  std::lock_guard lock(identity_mutex_);
  return identity_;
}

Result<void> LineMagnetometer::open_link(std::chrono::milliseconds timeout) {
  const auto t0 = IoClock::now();
  if (auto r = link_.open(timeout); !r) {
    stats_.record_error(IoClock::now() - t0, r.error().message);
    return r;
  }
  std::string id = link_.describe();
  if (query_mode() && !settings_.identify.empty()) {
    auto w = link_.write_line(settings_.identify, timeout);
    auto reply = w ? link_.read_line(timeout) : Result<std::string>(w.error());
    if (!reply) {
      stats_.record_error(IoClock::now() - t0, reply.error().message);
      link_.close();
      return reply.error();
    }
    id = reply.value();
  }
  stats_.record_ok(IoClock::now() - t0);
  drop_partial_line_ = !query_mode() && link_.is_serial();
  std::lock_guard lock(identity_mutex_);
  identity_ = std::move(id);
  return {};
}

Result<void> LineMagnetometer::connect() {
  backoff_.enable();
  // The reply timeout is not a magnetometer setting; connecting gets the slowest sensible one.
  auto r = open_link(std::chrono::milliseconds(1000));
  stats_.set_connected(r.ok());
  if (r) {
    backoff_.connected();
  } else {
    backoff_.lost();
  }
  return r;
}

void LineMagnetometer::disconnect() noexcept {
  backoff_.disable();
  link_.close();
  stats_.set_connected(false);
}

void LineMagnetometer::lose_link() {
  link_.close();
  backoff_.lost();
  stats_.set_connected(false);
}

Result<void> LineMagnetometer::ensure_link(std::chrono::milliseconds timeout) {
  return reopen_if_due(link_, backoff_, stats_, name_, [&] { return open_link(timeout); });
}

Result<Sample> LineMagnetometer::read_sample(std::chrono::milliseconds timeout) {
  if (auto r = ensure_link(timeout); !r) return r.error();
  const auto t0 = IoClock::now();
  const auto deadline = t0 + timeout;
  auto remaining = [&] {
    return std::max(std::chrono::milliseconds(0), std::chrono::duration_cast<std::chrono::milliseconds>(
                                                      deadline - IoClock::now()));
  };
  if (query_mode()) {
    link_.discard_input();
    if (auto w = link_.write_line(settings_.query, timeout); !w) {
      stats_.record_error(IoClock::now() - t0, w.error().message);
      lose_link();
      return w.error();
    }
  }
  auto line = link_.read_line(remaining());
  if (line && drop_partial_line_) {
    drop_partial_line_ = false;
    line = link_.read_line(remaining());
  }
  const auto received = IoClock::now();
  if (!line) {
    stats_.record_error(received - t0, line.error().message);
    // In query mode a late reply would answer the next query; on a stream a timeout is only
    // a slow instrument, but a broken link is gone either way.
    if (line.error().code == Errc::io_error || (query_mode() && line.error().code == Errc::timeout)) {
      lose_link();
    }
    return line.error();
  }
  ParsedLine parsed = parse_magnetometer_line(line.value(), settings_);
  Sample s;
  s.utc = std::chrono::system_clock::now();
  s.monotonic = received;
  s.eu = parsed.eu;
  s.temperature_C = parsed.temperature_C;
  s.quality = parsed.quality;
  s.sequence = ++sequence_;
  if (parsed.quality == SampleQuality::invalid) {
    stats_.record_error(received - t0, name_ + ": malformed line: " + parsed.problem);
  } else {
    stats_.record_ok(received - t0);
  }
  return s;
}

}  // namespace coil::drivers
