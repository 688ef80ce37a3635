// Params: strict named-parameter reader.
#include "coil/protocol/params.hpp"

#include <cmath>
#include <cstdio>
#include <limits>
#include <string>

#include "coil/protocol/errors.hpp"

namespace coil::protocol {
namespace {

using nlohmann::json;

std::string pointer_token(std::string_view name) {
  std::string token;
  for (char c : name) {
    if (c == '~') {
      token += "~0";
    } else if (c == '/') {
      token += "~1";
    } else {
      token += c;
    }
  }
  return token;
}

std::string format_number(double value) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.10g", value);
  return buf;
}

[[noreturn]] void fail(std::string message, std::string path) {
  throw RpcError::invalid_params(std::move(message), std::move(path));
}

double number_in(const json& value, std::string_view label, const std::string& path, double min,
                 double max) {
  if (!value.is_number()) {
    fail("'" + std::string(label) + "' must be a number, got " + value.type_name(), path);
  }
  const double x = value.get<double>();
  if (!std::isfinite(x)) fail("'" + std::string(label) + "' must be finite", path);
  if (x < min || x > max) {
    fail("'" + std::string(label) + "' = " + format_number(x) + " is outside [" +
             format_number(min) + ", " + format_number(max) + "]",
         path);
  }
  return x;
}

}  // namespace

Params::Params(const json& params) : Params(params, "/params") {}

Params::Params(const json& params, std::string base) : params_(params), base_(std::move(base)) {
  if (!params_.is_null() && !params_.is_object()) {
    fail(std::string("params must be an object of named parameters, got ") + params_.type_name(), base_);
  }
}

std::string Params::path_of(std::string_view name) { return "/params/" + pointer_token(name); }

std::string Params::path(std::string_view name) const { return base_ + "/" + pointer_token(name); }

const json* Params::optional_raw(std::string_view name) { return find(name); }

const json* Params::find(std::string_view name) {
  allowed_.emplace(name);
  if (params_.is_null()) return nullptr;
  const auto it = params_.find(name);
  return it == params_.end() ? nullptr : &*it;
}

std::optional<std::array<double, 3>> Params::optional_vec3(std::string_view name, double max_abs) {
  const json* value = find(name);
  if (value == nullptr) return std::nullopt;
  const std::string path = this->path(name);
  if (!value->is_array()) {
    fail("'" + std::string(name) + "' must be an array of 3 numbers, got " + value->type_name(),
         path);
  }
  if (value->size() != 3) {
    fail("'" + std::string(name) + "' must have exactly 3 elements, got " +
             std::to_string(value->size()),
         path);
  }
  std::array<double, 3> out{};
  for (std::size_t i = 0; i < 3; ++i) {
    out[i] = number_in((*value)[i], std::string(name) + "[" + std::to_string(i) + "]",
                       path + "/" + std::to_string(i), -max_abs, max_abs);
  }
  return out;
}

std::array<double, 3> Params::require_vec3(std::string_view name, double max_abs) {
  auto value = optional_vec3(name, max_abs);
  if (!value) fail("missing required parameter '" + std::string(name) + "'", path(name));
  return *value;
}

std::optional<double> Params::optional_number(std::string_view name, double min, double max) {
  const json* value = find(name);
  if (value == nullptr) return std::nullopt;
  return number_in(*value, name, path(name), min, max);
}

double Params::require_number(std::string_view name, double min, double max) {
  auto value = optional_number(name, min, max);
  if (!value) fail("missing required parameter '" + std::string(name) + "'", path(name));
  return *value;
}

std::optional<std::int64_t> Params::optional_int(std::string_view name, std::int64_t min,
                                                 std::int64_t max) {
  const json* value = find(name);
  if (value == nullptr) return std::nullopt;
  const std::string path = this->path(name);
  const std::string label(name);
  if (value->is_number_integer()) {
    // Compared in the integer domain: doubles cannot represent every int64 bound.
    const bool too_big = value->is_number_unsigned() &&
                         value->get<std::uint64_t>() >
                             static_cast<std::uint64_t>(std::numeric_limits<std::int64_t>::max());
    const auto i = too_big ? std::int64_t{0} : value->get<std::int64_t>();
    if (too_big || i < min || i > max) {
      fail("'" + label + "' = " + value->dump() + " is outside [" + std::to_string(min) + ", " +
               std::to_string(max) + "]",
           path);
    }
    return i;
  }
  if (!value->is_number())
    fail("'" + label + "' must be an integer, got " + value->type_name(), path);
  const double x = value->get<double>();
  if (!std::isfinite(x) || std::trunc(x) != x) {
    fail("'" + label + "' must be an integer, got " + format_number(x), path);
  }
  if (x < static_cast<double>(min) || x > static_cast<double>(max)) {
    fail("'" + label + "' = " + format_number(x) + " is outside [" + std::to_string(min) + ", " +
             std::to_string(max) + "]",
         path);
  }
  return static_cast<std::int64_t>(x);
}

std::int64_t Params::require_int(std::string_view name, std::int64_t min, std::int64_t max) {
  auto value = optional_int(name, min, max);
  if (!value) fail("missing required parameter '" + std::string(name) + "'", path(name));
  return *value;
}

std::optional<bool> Params::optional_bool(std::string_view name) {
  const json* value = find(name);
  if (value == nullptr) return std::nullopt;
  if (!value->is_boolean()) {
    fail("'" + std::string(name) + "' must be a boolean, got " + value->type_name(), path(name));
  }
  return value->get<bool>();
}

bool Params::require_bool(std::string_view name) {
  auto value = optional_bool(name);
  if (!value) fail("missing required parameter '" + std::string(name) + "'", path(name));
  return *value;
}

std::optional<std::string> Params::optional_string(std::string_view name, std::size_t max_bytes,
                                                   bool allow_empty) {
  const json* value = find(name);
  if (value == nullptr) return std::nullopt;
  const std::string path = this->path(name);
  if (!value->is_string()) {
    fail("'" + std::string(name) + "' must be a string, got " + value->type_name(), path);
  }
  const auto& text = value->get_ref<const std::string&>();
  if (text.size() > max_bytes) {
    fail("'" + std::string(name) + "' is longer than " + std::to_string(max_bytes) + " bytes",
         path);
  }
  if (text.empty() && !allow_empty) fail("'" + std::string(name) + "' must not be empty", path);
  return text;
}

std::string Params::require_string(std::string_view name, std::size_t max_bytes, bool allow_empty) {
  auto value = optional_string(name, max_bytes, allow_empty);
  if (!value) fail("missing required parameter '" + std::string(name) + "'", path(name));
  return *value;
}

std::vector<std::string> Params::require_string_array(std::string_view name, std::size_t max_items,
                                                      std::size_t max_bytes) {
  const json* value = find(name);
  const std::string path = this->path(name);
  if (value == nullptr) fail("missing required parameter '" + std::string(name) + "'", path);
  if (!value->is_array()) {
    fail("'" + std::string(name) + "' must be an array of strings, got " + value->type_name(),
         path);
  }
  if (value->size() > max_items) {
    fail("'" + std::string(name) + "' has more than " + std::to_string(max_items) + " elements",
         path);
  }
  std::vector<std::string> out;
  out.reserve(value->size());
  for (std::size_t i = 0; i < value->size(); ++i) {
    const json& item = (*value)[i];
    const std::string label = std::string(name) + "[" + std::to_string(i) + "]";
    const std::string item_path = path + "/" + std::to_string(i);
    if (!item.is_string())
      fail("'" + label + "' must be a string, got " + item.type_name(), item_path);
    const auto& text = item.get_ref<const std::string&>();
    if (text.empty() || text.size() > max_bytes) {
      fail("'" + label + "' must be 1 to " + std::to_string(max_bytes) + " bytes", item_path);
    }
    out.push_back(text);
  }
  return out;
}

void Params::finish() const {
  if (params_.is_null()) return;
  for (const auto& [key, value] : params_.items()) {
    if (allowed_.count(key) != 0) continue;
    std::string allowed;
    for (const auto& name : allowed_) {
      if (!allowed.empty()) allowed += ", ";
      allowed += name;
    }
    const std::string shown = key.size() > 64 ? key.substr(0, 64) : key;
    fail("unknown parameter " + quote_bounded(key) +
             "; allowed: " + (allowed.empty() ? std::string("none") : allowed),
         path(shown));
  }
}

}  // namespace coil::protocol
