// Parsing a facility config: syntax, the top-level object, the cross-section checks, the hash.
#include "coil/config/load.hpp"

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <set>
#include <sstream>
#include <utility>
#include <variant>

#include "node.hpp"
#include "sections.hpp"

namespace coil::config {

namespace {

using detail::Issues;
using detail::json;
using detail::Node;
using detail::Object;

std::string what_of(const std::string& source_name, const std::vector<ConfigIssue>& issues) {
  std::string text;
  for (const auto& issue : issues) {
    if (!text.empty()) text += '\n';
    text += source_name;
    text += ": ";
    if (!issue.path.empty()) {
      text += issue.path;
      text += ": ";
    }
    text += issue.message;
  }
  return text;
}

/// FNV-1a, 64 bit, as 16 lower-case hex digits.
std::string fnv1a_hex(std::string_view bytes) {
  std::uint64_t hash = 0xcbf29ce484222325ull;
  for (char c : bytes) {
    hash ^= static_cast<unsigned char>(c);
    hash *= 0x100000001b3ull;
  }
  char text[17];
  std::snprintf(text, sizeof text, "%016llx", static_cast<unsigned long long>(hash));
  return text;
}

/// nlohmann's message without its "[json.exception.parse_error.101] " prefix.
std::string without_prefix(const json::exception& e) {
  std::string message = e.what();
  if (const auto end = message.find("] ");
      message.starts_with("[json.") && end != std::string::npos) {
    message.erase(0, end + 2);
  }
  return message;
}

/// Parses the text, recording duplicate keys (which nlohmann::json would silently collapse to
/// the last one) with their paths. Throws ConfigError on a syntax error, a number beyond double
/// range (with the path of the value) and nesting deeper than kMaxConfigDepth: the parser keeps
/// one path per open level, so an unbounded depth costs memory quadratic in it.
json parse_document(std::string_view text, const std::string& source_name, Issues& issues) {
  struct Frame {
    bool array = false;
    std::string path;
    std::size_t next_index = 0;
    std::string last_key;
    std::set<std::string> keys;
  };
  std::vector<Frame> stack;
  auto container_path = [&stack]() -> std::string {
    if (stack.empty()) return "";
    Frame& top = stack.back();
    if (top.array) return top.path + "/" + std::to_string(top.next_index++);
    return top.path + "/" + detail::pointer_token(top.last_key);
  };
  json::parser_callback_t callback = [&](int, json::parse_event_t event, json& parsed) {
    switch (event) {
      case json::parse_event_t::object_start:
      case json::parse_event_t::array_start: {
        if (stack.size() >= kMaxConfigDepth) {
          throw ConfigError(source_name,
                            {{container_path(), "nesting deeper than " +
                                                    std::to_string(kMaxConfigDepth) +
                                                    " levels; allowed: at most " +
                                                    std::to_string(kMaxConfigDepth)}});
        }
        Frame frame;
        frame.array = event == json::parse_event_t::array_start;
        frame.path = container_path();
        stack.push_back(std::move(frame));
        break;
      }
      case json::parse_event_t::object_end:
      case json::parse_event_t::array_end:
        if (!stack.empty()) stack.pop_back();
        break;
      case json::parse_event_t::key:
        if (!stack.empty()) {
          Frame& top = stack.back();
          top.last_key = parsed.get<std::string>();
          if (!top.keys.insert(top.last_key).second) {
            issues.add(top.path + "/" + detail::pointer_token(top.last_key),
                       "duplicate key; allowed: each key once per object");
          }
        }
        break;
      case json::parse_event_t::value:
        if (!stack.empty() && stack.back().array) ++stack.back().next_index;
        break;
    }
    return true;
  };
  try {
    return json::parse(text.begin(), text.end(), callback, /*allow_exceptions=*/true,
                       /*ignore_comments=*/true);
  } catch (const json::parse_error& e) {
    // The message says "… at line L, column C", which locates a syntax error better than a path.
    throw ConfigError(source_name, {{"", without_prefix(e)}});
  } catch (const json::exception& e) {
    // A number beyond double range (out_of_range.406) fails after its key or array slot was
    // seen, so the innermost frame names the value.
    std::string path;
    if (!stack.empty()) {
      const Frame& top = stack.back();
      path = top.array ? top.path + "/" + std::to_string(top.next_index)
                       : top.path + "/" + detail::pointer_token(top.last_key);
    }
    throw ConfigError(source_name,
                      {{path, without_prefix(e) + "; allowed: a number within ±1.7976931348623157e308"}});
  }
}

}  // namespace

ConfigError::ConfigError(std::string source_name, std::vector<ConfigIssue> issues)
    : std::runtime_error(what_of(source_name, issues)),
      source_name_(std::move(source_name)),
      issues_(std::move(issues)) {}

std::string_view to_string(MagnetometerRole role) {
  return role == MagnetometerRole::dut ? "dut" : "reference";
}

std::string_view to_string(StartPolicy policy) {
  return policy == StartPolicy::adopt ? "adopt" : "ramp_to_zero";
}

std::string_view to_string(SafePolicy policy) {
  return policy == SafePolicy::hold ? "hold" : "ramp_to_zero";
}

namespace {

/// [lowest, highest] current a Modbus set-point register can carry (raw range · scale + offset).
std::pair<double, double> register_range_A(const drivers::RegisterSpec& spec) {
  double lo = 0.0, hi = 0.0;
  switch (spec.type) {
    case drivers::RegisterType::int16:
      lo = -32768.0, hi = 32767.0;
      break;
    case drivers::RegisterType::uint16:
      lo = 0.0, hi = 65535.0;
      break;
    case drivers::RegisterType::int32:
      lo = -2147483648.0, hi = 2147483647.0;
      break;
    case drivers::RegisterType::uint32:
      lo = 0.0, hi = 4294967295.0;
      break;
    case drivers::RegisterType::float32:
      lo = -3.4e38, hi = 3.4e38;
      break;
  }
  if (spec.table == drivers::RegisterTable::coil) lo = 0.0, hi = 1.0;
  const double a = lo * spec.scale + spec.offset, b = hi * spec.scale + spec.offset;
  return {std::min(a, b), std::max(a, b)};
}

/// A current limit a source cannot deliver (or its set-point register cannot even carry) is a
/// limit that protects nothing: the device would refuse the write, or it would wrap.
void check_limits_against_sources(const FacilityConfig& config, Issues& issues) {
  for (int a = 0; a < 3; ++a) {
    const AxisChannel& ch = config.axis_channels[a];
    if (ch.source >= config.current_sources.size()) continue;
    const auto& source = config.current_sources[ch.source];
    const double limit = config.coil.limits.current_A[a];
    std::optional<std::pair<double, double>> range;
    std::string what;
    if (std::holds_alternative<drivers::SimulatedSourceSettings>(source.settings) &&
        config.simulation) {
      const double r = config.simulation->sources.range_A;
      range = {-r, r};
      what = "/simulation/sources/range_A";
    } else if (const auto* modbus = std::get_if<drivers::ModbusSettings>(&source.settings);
               modbus && ch.channel < modbus->channels.size()) {
      range = register_range_A(modbus->channels[ch.channel].setpoint);
      what = "its set-point register";
    }
    if (!range || (-limit >= range->first && limit <= range->second)) continue;
    issues.add("/coil/limits/current_A",
               detail::show(limit) + " A on axis " + "xyz"[a] +
                   " is beyond the range of current source " + detail::show(json(source.name)) +
                   " (" + detail::show(range->first) + " .. " + detail::show(range->second) +
                   " A, " + what +
                   "); allowed: <= " + detail::show(std::min(-range->first, range->second)) + " A");
  }
}

FacilityConfig parse_checked(std::string_view text, const std::string& source) {
  Issues issues;
  const json document = parse_document(text, source, issues);
  Node root(document, "", issues);
  Object obj(root,
             "an object { api, data_dir, coil, control, current_sources, magnetometers, "
             "policy, simulation }");
  if (!obj.valid()) throw ConfigError(source, issues.take());

  FacilityConfig config;
  config.source_name = source;
  if (auto n = obj.get("api")) detail::read_api(*n, config.api);
  detail::read(obj, "data_dir", config.data_dir);
  if (auto n = obj.require("coil", "an object { scale_nT_per_A, axes, background_nT, limits }")) {
    detail::read_coil(*n, config.coil);
  }
  if (auto n = obj.get("control")) detail::read_control(*n, config.control);
  detail::DeviceRefs refs;
  if (auto n = obj.require("current_sources", "an array of current sources driving axes x, y, z")) {
    detail::read_current_sources(*n, config, refs);
  }
  if (auto n = obj.get("magnetometers")) detail::read_magnetometers(*n, config, refs);
  if (auto n = obj.get("policy")) detail::read_policy(*n, config.policy);
  if (auto n = obj.get("simulation")) {
    detail::read_simulation(*n, config.coil, config.simulation.emplace());
  }
  obj.finish();

  if (const auto& loop = config.control.loop; loop && !loop->magnetometer.empty()) {
    const MagnetometerEntry* ref = nullptr;
    for (const auto& m : config.magnetometers) {
      if (m.device.name == loop->magnetometer) ref = &m;
    }
    const std::string path = "/control/loop/magnetometer";
    if (!ref) {
      issues.add(path, detail::show(json(loop->magnetometer)) + " is not in /magnetometers; allowed: the name of "
                                                                 "a reference magnetometer there");
    } else if (ref->role != MagnetometerRole::reference || !ref->calibration) {
      issues.add(path, detail::show(json(loop->magnetometer)) +
                           " is not a reference with a calibration; allowed: a magnetometer with role "
                           "\"reference\" and a calibration into the coil frame");
    }
  }
  check_limits_against_sources(config, issues);
  if (refs.first_simulated && !obj.has("simulation")) {
    issues.add("/simulation", "missing; required by " + *refs.first_simulated +
                                  " (driver simulated): an object { seed, coil, "
                                  "background_nT, sources, magnetometers, … }");
  }
  if (config.simulation) {
    std::vector<std::string> models;
    for (const auto& [name, settings] : config.simulation->magnetometers) models.push_back(name);
    for (const auto& [path, model, kind] : refs.simulated_models) {
      const auto it = config.simulation->magnetometers.find(model);
      if (it == config.simulation->magnetometers.end()) {
        issues.add(
            path,
            detail::show(json(model)) + " is not a model in /simulation/magnetometers; allowed: " +
                (models.empty() ? std::string("a name defined there") : detail::join(models)));
      } else if ((it->second.model == drivers::sim::SensorModel::scalar) != (kind == MagnetometerKind::scalar)) {
        issues.add(path, detail::show(json(model)) +
                             (kind == MagnetometerKind::scalar ? " is a vector model for a scalar magnetometer"
                                                               : " is a scalar model for a vector magnetometer") +
                             "; allowed: kind \"scalar\" with model \"scalar\", else a vector model");
      }
    }
  }
  if (!issues.empty()) throw ConfigError(source, issues.take());
  config.hash = fnv1a_hex(document.dump());
  return config;
}

}  // namespace

FacilityConfig parse(std::string_view text, std::string_view source_name) {
  const std::string source(source_name);
  try {
    return parse_checked(text, source);
  } catch (const json::exception& e) {
    // The readers check every type before they convert, so this is a defect of theirs; it
    // still must reach the caller as a config error, never as an unknown exception.
    throw ConfigError(source, {{"", "cannot read: " + without_prefix(e)}});
  }
}

FacilityConfig load_file(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    throw ConfigError(path.string(), {{"", std::string("cannot open: ") + std::strerror(errno)}});
  }
  std::ostringstream text;
  text << in.rdbuf();
  if (in.bad()) {
    throw ConfigError(path.string(), {{"", std::string("cannot read: ") + std::strerror(errno)}});
  }
  return parse(text.str(), path.string());
}

FacilityConfig builtin_sim() { return parse(builtin_sim_json(), "builtin sim.json"); }

}  // namespace coil::config
