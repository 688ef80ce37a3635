// Metrics: Prometheus text exposition. Names follow Prometheus' rules: base units (tesla,
// amperes, seconds) in the name, counters ending in _total, one HELP and TYPE per family.
#include "metrics.hpp"

#include <algorithm>
#include <cmath>
#include <initializer_list>
#include <utility>

#include <fmt/format.h>

#include "coil/daemon/controller.hpp"
#include "coil/daemon/profile.hpp"
#include "coil/daemon/sweep.hpp"
#include "coil/daemon/version.hpp"

namespace coil::daemon {

using nlohmann::json;

namespace {

constexpr double kTeslaPerNanotesla = 1e-9;
constexpr const char* kAxes[3] = {"x", "y", "z"};
constexpr State kStates[] = {State::idle,     State::holding, State::ramping, State::sweeping,
                             State::playing,  State::fault,   State::stopping};

using Labels = std::initializer_list<std::pair<std::string_view, std::string_view>>;

std::string number(double v) {
  if (std::isnan(v)) return "NaN";
  if (std::isinf(v)) return v > 0 ? "+Inf" : "-Inf";
  return fmt::format("{}", v);
}

/// Label values may hold any UTF-8; the format escapes only these three.
void append_escaped(std::string& out, std::string_view value) {
  for (char c : value) {
    if (c == '\\') out += "\\\\";
    else if (c == '"') out += "\\\"";
    else if (c == '\n') out += "\\n";
    else out += c;
  }
}

class Exposition {
 public:
  explicit Exposition(std::string& out) : out_(out) {}

  void family(std::string_view name, std::string_view type, std::string_view help) {
    out_ += fmt::format("# HELP {} {}\n# TYPE {} {}\n", name, help, name, type);
  }

  void sample(std::string_view name, Labels labels, double value) {
    out_ += name;
    if (labels.size() > 0) {
      out_ += '{';
      bool first = true;
      for (const auto& [key, val] : labels) {
        if (!first) out_ += ',';
        first = false;
        out_ += key;
        out_ += "=\"";
        append_escaped(out_, val);
        out_ += '"';
      }
      out_ += '}';
    }
    out_ += ' ';
    out_ += number(value);
    out_ += '\n';
  }

 private:
  std::string& out_;
};

double count(const json& object, const char* key) {
  const auto it = object.find(key);
  return it != object.end() && it->is_number() ? it->get<double>() : 0.0;
}

/// Three fields of a status vector in nT, as tesla samples labelled by axis and source.
void field_samples(Exposition& e, std::string_view source, const json& vector_nT) {
  if (!vector_nT.is_array() || vector_nT.size() != 3) return;
  for (int a = 0; a < 3; ++a) {
    if (vector_nT[a].is_number()) {
      e.sample("coild_field_tesla", {{"axis", kAxes[a]}, {"source", source}},
               vector_nT[a].get<double>() * kTeslaPerNanotesla);
    }
  }
}

}  // namespace

std::optional<double> sweep_progress_ratio(const SweepManager& sweeps) {
  auto last = sweeps.progress(std::nullopt);
  if (!last || last.value().total == 0) return std::nullopt;
  return static_cast<double>(last.value().point) / static_cast<double>(last.value().total);
}

std::optional<double> profile_progress_ratio(const ProfileManager& profiles) {
  const ProfileStatus s = profiles.status();
  if (s.profile_id == 0) return std::nullopt;
  if (s.state == ProfileState::done) return 1.0;
  for (const ProfileInfo& p : profiles.list()) {
    if (p.profile_id == s.profile_id && p.duration_s > 0) {
      return std::clamp(s.t_s / p.duration_s, 0.0, 1.0);
    }
  }
  return std::nullopt;  // deleted since it played
}

void RequestMetrics::observe(std::string_view method, std::chrono::steady_clock::duration duration) {
  const double seconds = std::chrono::duration<double>(duration).count();
  std::lock_guard lock(mutex_);
  auto it = methods_.find(method);
  if (it == methods_.end()) it = methods_.emplace(std::string(method), Histogram{}).first;
  Histogram& h = it->second;
  for (std::size_t i = 0; i < kBuckets.size(); ++i) {
    if (seconds <= kBuckets[i]) {
      ++h.buckets[i];
      break;
    }
  }
  ++h.count;
  h.sum_s += seconds;
}

void RequestMetrics::render(std::string& out) const {
  Exposition e(out);
  e.family("coild_request_duration_seconds", "histogram",
           "Time from a request's dispatch to its reply, per API method.");
  std::lock_guard lock(mutex_);
  for (const auto& [method, h] : methods_) {
    std::uint64_t cumulative = 0;
    for (std::size_t i = 0; i < kBuckets.size(); ++i) {
      cumulative += h.buckets[i];
      const std::string le = number(kBuckets[i]);
      e.sample("coild_request_duration_seconds_bucket", {{"method", method}, {"le", le}},
               static_cast<double>(cumulative));
    }
    e.sample("coild_request_duration_seconds_bucket", {{"method", method}, {"le", "+Inf"}},
             static_cast<double>(h.count));
    e.sample("coild_request_duration_seconds_sum", {{"method", method}}, h.sum_s);
    e.sample("coild_request_duration_seconds_count", {{"method", method}}, static_cast<double>(h.count));
  }
}

std::string render_metrics(const MetricsInputs& in) {
  const json& s = in.status;
  std::string out;
  out.reserve(8192);
  Exposition e(out);

  e.family("coild_build_info", "gauge", "Always 1; the version of coild running, in its label.");
  e.sample("coild_build_info", {{"version", kVersion}}, 1.0);
  e.family("coild_start_time_seconds", "gauge", "When coild started, Unix time.");
  e.sample("coild_start_time_seconds", {}, in.start_time_s);

  e.family("coild_field_tesla", "gauge",
           "Field in the coil frame: source target (the set-point), coils (eq. 8 of the currents the "
           "coils carry) or a magnetometer's name (its calibrated reading).");
  field_samples(e, "target", s.value("target_nT", json()));
  field_samples(e, "coils", s.value("field_nT", json()));
  for (const auto& [name, b] : in.measured_nT) {
    field_samples(e, name, json::array({b[0], b[1], b[2]}));
  }

  e.family("coild_magnetometer_eu", "gauge",
           "Each magnetometer's latest valid output in its engineering units, calibrated or not "
           "(axis x, y, z; a scalar magnetometer's |B| as axis total).");
  for (const auto& [name, m] : in.eu) {
    if (m.scalar) {
      e.sample("coild_magnetometer_eu", {{"name", name}, {"axis", "total"}}, m.eu[0]);
      continue;
    }
    for (int a = 0; a < 3; ++a) {
      e.sample("coild_magnetometer_eu", {{"name", name}, {"axis", kAxes[a]}}, m.eu[a]);
    }
  }

  e.family("coild_current_amperes", "gauge",
           "Current each coil axis carries: the source's measured output, else its set-point read back.");
  const json& measured = s.value("measured_A", json());
  const json& readback = s.value("readback_A", json());
  for (int a = 0; a < 3; ++a) {
    const json* value = nullptr;
    if (measured.is_array() && measured.size() == 3 && measured[a].is_number()) value = &measured[a];
    else if (readback.is_array() && readback.size() == 3 && readback[a].is_number()) value = &readback[a];
    if (value) e.sample("coild_current_amperes", {{"axis", kAxes[a]}}, value->get<double>());
  }
  e.family("coild_current_setpoint_amperes", "gauge", "Current commanded per coil axis.");
  const json& commanded = s.value("commanded_A", json());
  for (int a = 0; a < 3 && commanded.is_array() && commanded.size() == 3; ++a) {
    e.sample("coild_current_setpoint_amperes", {{"axis", kAxes[a]}}, commanded[a].get<double>());
  }
  e.family("coild_current_limit_amperes", "gauge", "Configured |I| limit per coil axis (coil.limits.current_A).");
  for (int a = 0; a < 3; ++a) e.sample("coild_current_limit_amperes", {{"axis", kAxes[a]}}, in.current_limit_A[a]);

  e.family("coild_state", "gauge", "1 for the controller's current state, 0 for the others.");
  const std::string state = s.value("state", "");
  for (State candidate : kStates) {
    const std::string_view name = to_string(candidate);
    e.sample("coild_state", {{"state", name}}, name == state ? 1.0 : 0.0);
  }
  e.family("coild_settled", "gauge", "1 once the output has reached the target and read back within tolerance.");
  e.sample("coild_settled", {}, s.value("settled", false) ? 1.0 : 0.0);
  e.family("coild_faults_latched", "gauge", "Faults latched until fault.clear.");
  e.sample("coild_faults_latched", {}, static_cast<double>(s.value("faults", json::array()).size()));

  const json& devices = s.value("devices", json::array());
  e.family("coild_device_connected", "gauge", "1 while the device answers.");
  for (const auto& d : devices) {
    e.sample("coild_device_connected", {{"device", d.value("name", "")}}, d.value("connected", false) ? 1.0 : 0.0);
  }
  e.family("coild_device_errors_total", "counter",
           "Device errors by kind: failed (not recovered), recovered (by a retry within the fault "
           "budget); for magnetometers also invalid, overload, lost samples and missed deadlines.");
  for (const auto& d : devices) {
    const std::string name = d.value("name", "");
    const json& stats = d.value("stats", json::object());
    const double transient = count(stats, "transient_errors");
    e.sample("coild_device_errors_total", {{"device", name}, {"kind", "failed"}}, count(stats, "errors") - transient);
    e.sample("coild_device_errors_total", {{"device", name}, {"kind", "recovered"}}, transient);
    if (d.value("kind", "") == "magnetometer") {
      e.sample("coild_device_errors_total", {{"device", name}, {"kind", "invalid"}}, count(d, "invalid"));
      e.sample("coild_device_errors_total", {{"device", name}, {"kind", "overload"}}, count(d, "overload"));
      e.sample("coild_device_errors_total", {{"device", name}, {"kind", "lost"}}, count(d, "lost"));
      e.sample("coild_device_errors_total", {{"device", name}, {"kind", "missed_deadline"}},
               count(d, "missed_deadlines"));
    }
  }
  e.family("coild_device_reconnects_total", "counter", "Connections re-established per device.");
  for (const auto& d : devices) {
    e.sample("coild_device_reconnects_total", {{"device", d.value("name", "")}},
             count(d.value("stats", json::object()), "reconnects"));
  }
  e.family("coild_device_io_max_seconds", "gauge", "Longest single device transaction since start.");
  for (const auto& d : devices) {
    e.sample("coild_device_io_max_seconds", {{"device", d.value("name", "")}},
             count(d.value("stats", json::object()), "max_io_s"));
  }

  e.family("coild_sweep_progress_ratio", "gauge",
           "The last sweep's points done over its total (0 before the first sweep).");
  e.sample("coild_sweep_progress_ratio", {}, in.sweep_progress.value_or(0.0));
  e.family("coild_profile_progress_ratio", "gauge",
           "The last playback's profile time over the profile's duration, within the pass of a "
           "looping one (0 before the first playback, 1 once done).");
  e.sample("coild_profile_progress_ratio", {}, in.profile_progress.value_or(0.0));

  in.requests.render(out);

  e.family("coild_sessions", "gauge", "Open API sessions (TCP and WebSocket).");
  e.sample("coild_sessions", {}, static_cast<double>(in.sessions));
  e.family("coild_notifications_dropped_total", "counter",
           "Notifications not delivered because a client read too slowly.");
  e.sample("coild_notifications_dropped_total", {}, static_cast<double>(in.notifications_dropped));

  const json& log = s.value("log", json::object());
  e.family("coild_datalog_rows_total", "counter", "Rows written to the data log since it started.");
  e.sample("coild_datalog_rows_total", {}, count(log, "rows"));
  e.family("coild_datalog_dropped_total", "counter", "Rows the data log could not keep.");
  e.sample("coild_datalog_dropped_total", {}, count(log, "dropped"));

  const json& events = s.value("events", json::object());
  e.family("coild_events_total", "counter", "Events of the event list (event.list) per severity.");
  for (const char* severity : {"info", "minor", "major"}) {
    e.sample("coild_events_total", {{"severity", severity}}, count(events, severity));
  }

  const json& loop = s.value("loop", json());
  if (loop.is_object()) {
    e.family("coild_loop_error_tesla", "gauge",
             "Closed loop: target minus the reference magnetometer's field, at its last sample.");
    const json& error = loop.value("error_nT", json());
    for (int a = 0; a < 3 && error.is_array() && error.size() == 3; ++a) {
      e.sample("coild_loop_error_tesla", {{"axis", kAxes[a]}}, error[a].get<double>() * kTeslaPerNanotesla);
    }
    e.family("coild_loop_correction_tesla", "gauge", "Closed loop: correction added to the set-point.");
    const json& correction = loop.value("correction_nT", json());
    for (int a = 0; a < 3 && correction.is_array() && correction.size() == 3; ++a) {
      e.sample("coild_loop_correction_tesla", {{"axis", kAxes[a]}},
               correction[a].get<double>() * kTeslaPerNanotesla);
    }
    e.family("coild_loop_running", "gauge", "1 while the closed loop corrects.");
    e.sample("coild_loop_running", {}, loop.value("state", "") == "running" ? 1.0 : 0.0);
  }
  return out;
}

}  // namespace coil::daemon
