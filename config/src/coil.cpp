// The api, coil, control and policy sections, and the axes conventions.
#include <algorithm>
#include <array>
#include <cctype>
#include <string>

#include "coil/config/load.hpp"
#include "coil/model/conventions.hpp"
#include "sections.hpp"

namespace coil::config {

std::optional<HostPort> parse_host_port(std::string_view text) {
  const auto colon = text.rfind(':');
  if (colon == std::string_view::npos) return std::nullopt;
  std::string_view host = text.substr(0, colon);
  const std::string_view port = text.substr(colon + 1);
  if (host.size() >= 2 && host.front() == '[' && host.back() == ']') {
    host = host.substr(1, host.size() - 2);
  } else if (host.find_first_of("[]:") != std::string_view::npos) {
    // An IPv6 address needs brackets, or its last group would read as the port.
    return std::nullopt;
  }
  if (host.empty() || port.empty() || port.size() > 5) return std::nullopt;
  if (host.find_first_of(" \t/") != std::string_view::npos) return std::nullopt;
  unsigned value = 0;
  for (char c : port) {
    if (c < '0' || c > '9') return std::nullopt;
    value = value * 10 + static_cast<unsigned>(c - '0');
  }
  if (value > 65535) return std::nullopt;
  return HostPort{std::string(host), static_cast<std::uint16_t>(value)};
}

bool is_loopback_host(std::string_view host) {
  if (host == "localhost" || host == "::1") return true;
  int parts = 0;
  unsigned first = 0;
  while (true) {
    const auto dot = host.find('.');
    const std::string_view part = host.substr(0, dot);
    if (part.empty() || part.size() > 3) return false;
    unsigned value = 0;
    for (char c : part) {
      if (c < '0' || c > '9') return false;
      value = value * 10 + static_cast<unsigned>(c - '0');
    }
    if (value > 255) return false;
    if (parts == 0) first = value;
    ++parts;
    if (dot == std::string_view::npos) break;
    host.remove_prefix(dot + 1);
  }
  return parts == 4 && first == 127;
}

}  // namespace coil::config

namespace coil::config::detail {

namespace {

constexpr std::string_view kAxesShape = "an object { convention, …parameters, unit }";

void read_limits(const Node& node, CoilLimits& limits) {
  Object obj(node);
  const std::string per_axis = ", or [3 such numbers] per axis";
  if (auto n = obj.require("current_A", NumberRule::positive().allowed() + per_axis)) {
    if (auto v = n->number_or_vec3(NumberRule::positive())) limits.current_A = *v;
  }
  if (auto n = obj.require("field_nT", NumberRule::positive().allowed() + per_axis)) {
    if (auto v = n->number_or_vec3(NumberRule::positive())) limits.field_nT = *v;
  }
  if (auto n = obj.get("slew_A_per_s")) {
    if (auto v = n->number_or_vec3(NumberRule::non_negative())) limits.slew_A_per_s = *v;
  }
  auto compliance = obj.get("compliance_V");
  if (compliance) {
    if (auto v = compliance->number_or_vec3(NumberRule::positive())) limits.compliance_V = *v;
  }
  if (auto n = obj.get("inductance_H")) {
    if (auto v = n->number_or_vec3(NumberRule::non_negative())) limits.inductance_H = *v;
  }
  if (auto n = obj.get("resistance_ohm")) {
    if (auto v = n->number_or_vec3(NumberRule::non_negative())) limits.resistance_ohm = *v;
  }
  obj.finish();
  if (!limits.compliance_V) return;
  // The source must be able to drive the full current at the full slew rate; a compliance
  // below that makes the other limits unreachable, which is a config mistake, not a runtime one.
  static constexpr std::array<std::string_view, 3> kAxis{"x", "y", "z"};
  std::string short_axes;
  double worst = 0.0;
  for (std::size_t i = 0; i < 3; ++i) {
    const auto a = static_cast<Eigen::Index>(i);
    const double needed = limits.resistance_ohm[a] * limits.current_A[a] +
                          limits.inductance_H[a] * limits.slew_A_per_s[a];
    worst = std::max(worst, needed);
    if (needed > (*limits.compliance_V)[a] * (1.0 + 1e-12)) {
      if (!short_axes.empty()) short_axes += ", ";
      short_axes += std::string(kAxis[i]) + " " + show(needed) + " V";
    }
  }
  if (!short_axes.empty()) {
    compliance->fail(
        "is below resistance_ohm·current_A + inductance_H·slew_A_per_s (" + short_axes + ")",
        ">= " + show(worst));
  }
}

}  // namespace

const std::vector<std::string>& axes_convention_names() {
  static const std::vector<std::string> names{"merayo2000",   "deviations", "unit_vectors",
                                              "olsen1999",    "luehr1999a", "luehr1999b",
                                              "goedderz1999", "langel1994"};
  return names;
}

std::optional<model::AngleUnit> read_angle_unit(Object& obj, bool required) {
  auto node = required ? obj.require("unit", "rad, deg, arcsec") : obj.get("unit");
  if (!node) return required ? std::nullopt : std::optional(model::AngleUnit::rad);
  return choose(*node, {std::pair{std::string_view("rad"), model::AngleUnit::rad},
                        std::pair{std::string_view("deg"), model::AngleUnit::deg},
                        std::pair{std::string_view("arcsec"), model::AngleUnit::arcsec}});
}

std::optional<model::Triad> read_axes(const Node& node, std::string* convention) {
  Object obj(node, kAxesShape);
  if (!obj.valid()) return std::nullopt;
  const auto& names = axes_convention_names();
  std::optional<std::string> name;
  if (auto n = obj.require("convention", join(names))) {
    if (!n->value().is_string()) {
      n->fail("is not a string", join(names));
    } else if (const auto& text = n->value().get_ref<const std::string&>();
               std::find(names.begin(), names.end(), text) == names.end()) {
      n->fail("unknown", join(names));
    } else {
      name = text;
    }
  }
  if (!name) {
    obj.accept_rest();
    return std::nullopt;
  }
  if (convention) *convention = *name;

  if (*name == "unit_vectors") {
    auto c1 = require_vec3(obj, "c1", NumberRule::finite());
    auto c2 = require_vec3(obj, "c2", NumberRule::finite());
    auto c3 = require_vec3(obj, "c3", NumberRule::finite());
    obj.finish();
    if (!c1 || !c2 || !c3) return std::nullopt;
    try {
      return model::Triad::from_unit_vectors(*c1, *c2, *c3);
    } catch (const model::ModelError& e) {
      node.fail(std::string("is not a valid triad (") + e.what() + ")",
                "three non-coplanar, right-handed axes");
      return std::nullopt;
    }
  }

  const auto parameters = model::form_parameters(*name);
  if (!parameters) {
    node.fail("has a convention the model does not know", join(names));
    obj.accept_rest();
    return std::nullopt;
  }
  model::Vec3 values;
  bool ok = true;
  for (int i = 0; i < 3; ++i) {
    if (auto v =
            require_number(obj, (*parameters)[static_cast<std::size_t>(i)], NumberRule::finite())) {
      values[i] = *v;
    } else {
      ok = false;
    }
  }
  const auto unit = read_angle_unit(obj, true);
  obj.finish();
  if (!ok || !unit) return std::nullopt;
  // merayo2000 terms are matrix elements, equal to the skew angles in rad to first order; a
  // unit other than rad scales them as such angles.
  for (int i = 0; i < 3; ++i) values[i] = model::to_rad(values[i], *unit);
  try {
    return model::triad_from_form(*name, values, model::AngleUnit::rad);
  } catch (const model::ModelError& e) {
    node.fail(std::string("is not a valid triad (") + e.what() + ")",
              "parameters of non-coplanar, right-handed axes");
    return std::nullopt;
  }
}

/// Reads a "HOST:PORT" member into `out`; the endpoint, or nothing if absent or invalid.
std::optional<HostPort> read_endpoint(const std::optional<Node>& node, std::string& out) {
  if (!node) return std::nullopt;
  auto text = node->string();
  if (!text) return std::nullopt;
  auto endpoint = parse_host_port(*text);
  if (endpoint) {
    out = *text;
  } else {
    node->fail("is not HOST:PORT", "HOST:PORT with PORT 0..65535, IPv6 as [ADDR]:PORT");
  }
  return endpoint;
}

void read_api(const Node& node, ApiConfig& api) {
  Object obj(node);
  auto listen = obj.get("listen");
  std::optional<HostPort> endpoint = listen ? read_endpoint(listen, api.listen) : parse_host_port(api.listen);
  auto http_listen = obj.get("http_listen");
  std::string http_text;
  const std::optional<HostPort> http_endpoint = read_endpoint(http_listen, http_text);
  if (http_endpoint) api.http_listen = http_text;
  if (auto hosts = obj.get("http_hosts")) {
    constexpr std::string_view kHostRule = "host names of 1..253 letters, digits, '.', '-', ':'";
    for (const auto& element :
         hosts->elements(std::nullopt, "an array of host names").value_or(std::vector<Node>{})) {
      const auto name = element.string();
      if (!name) continue;
      const bool valid =
          name->size() <= 253 && std::all_of(name->begin(), name->end(), [](unsigned char c) {
            return std::isalnum(c) || c == '.' || c == '-' || c == ':';
          });
      if (valid) {
        api.http_hosts.push_back(*name);
      } else {
        element.fail("is not a host name", kHostRule);
      }
    }
  }
  if (auto token = obj.get("token")) {
    if (auto text = token->string()) api.token = *text;
  }
  read(obj, "max_clients", api.max_clients, NumberRule::integer_between(1, 1024));
  double max_line_bytes = static_cast<double>(api.max_line_bytes);
  read(obj, "max_line_bytes", max_line_bytes, NumberRule::integer_between(256, 16 << 20));
  api.max_line_bytes = static_cast<std::size_t>(max_line_bytes);
  obj.finish();
  const bool token = api.token || obj.has("token");
  if (listen && endpoint && !token && !is_loopback_host(endpoint->host)) {
    listen->fail("is not a loopback address and /api/token is not set",
                 "a loopback host (127.0.0.1, ::1, localhost), or set /api/token");
  }
  if (http_endpoint && !token && !is_loopback_host(http_endpoint->host)) {
    http_listen->fail("is not a loopback address and /api/token is not set",
                      "a loopback host (127.0.0.1, ::1, localhost), or set /api/token");
  }
}

void read_coil(const Node& node, CoilConfig& coil) {
  Object obj(node);
  if (auto v = require_vec3(obj, "scale_nT_per_A", NumberRule::nonzero_finite())) {
    coil.scale_nT_per_A = *v;
  }
  if (auto axes = obj.require("axes", kAxesShape)) {
    if (auto triad = read_axes(*axes, &coil.convention)) coil.triad = *triad;
  }
  read(obj, "background_nT", coil.background_nT, NumberRule::finite());
  if (auto limits = obj.require("limits", "an object { current_A, field_nT, … }")) {
    read_limits(*limits, coil.limits);
  }
  if (auto n = obj.get("load_applied")) {
    if (auto b = n->boolean()) coil.load_applied = *b;
  }
  obj.finish();
}

void read_control(const Node& node, ControlConfig& control) {
  Object obj(node);
  read(obj, "tick_s", control.tick_s, NumberRule::between(0.001, 1.0));
  read(obj, "readback_tolerance_nT", control.readback_tolerance_nT, NumberRule::positive_up_to(10000));
  if (auto n = obj.get("readback_tolerance_A")) {
    if (obj.has("readback_tolerance_nT")) {
      n->fail("is not allowed together with readback_tolerance_nT", "one of the two tolerances");
    } else if (auto v = n->number(NumberRule::positive_up_to(10))) {
      control.readback_tolerance_A = *v;
    }
  }
  read(obj, "settle_time_s", control.settle_time_s, NumberRule::between(0.0, 60.0));
  read(obj, "readback_timeout_s", control.readback_timeout_s, NumberRule::positive_up_to(3600));
  read(obj, "hold_tolerance_time_s", control.hold_tolerance_time_s, NumberRule::positive_up_to(3600));
  if (auto n = obj.get("loop")) {
    Object loop(*n, "an object { magnetometer, kp, ki, max_correction_nT, tolerance_nT, settle_time_s, "
                    "stale_after_s }");
    if (loop.valid()) {
      LoopConfig& l = control.loop.emplace();
      if (auto m = loop.require("magnetometer", "the name of a reference magnetometer with a calibration")) {
        if (auto text = m->string()) l.magnetometer = *text;
      }
      read(loop, "kp", l.kp, NumberRule::between(0.0, 1.0));
      read(loop, "ki", l.ki, NumberRule::between(0.0, 1000.0));
      read(loop, "max_correction_nT", l.max_correction_nT, NumberRule::positive_up_to(1e6));
      read(loop, "tolerance_nT", l.tolerance_nT, NumberRule::positive_up_to(1e4));
      read(loop, "settle_time_s", l.settle_time_s, NumberRule::between(0.0, 60.0));
      read(loop, "stale_after_s", l.stale_after_s, NumberRule::positive_up_to(60));
      loop.finish();
    }
  }
  if (auto n = obj.get("settle_time_s"); n && control.settle_time_s >= control.readback_timeout_s) {
    n->fail("is not below readback_timeout_s " + show(control.readback_timeout_s),
            "< readback_timeout_s (a write must be able to settle before it is a fault)");
  }
  obj.finish();
}

void read_policy(const Node& node, PolicyConfig& policy) {
  Object obj(node);
  read_enum(obj, "on_start", policy.on_start,
            {std::pair{std::string_view("adopt"), StartPolicy::adopt},
             std::pair{std::string_view("ramp_to_zero"), StartPolicy::ramp_to_zero}});
  for (auto [key, field] :
       {std::pair{"on_stop", &policy.on_stop}, std::pair{"on_fault", &policy.on_fault},
        std::pair{"on_client_loss", &policy.on_client_loss}}) {
    read_enum(obj, key, *field,
              {std::pair{std::string_view("hold"), SafePolicy::hold},
               std::pair{std::string_view("ramp_to_zero"), SafePolicy::ramp_to_zero}});
  }
  obj.finish();
}

}  // namespace coil::config::detail
