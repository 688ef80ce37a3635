/// Params: a strict reader over a request's named params, so that handlers stay short and every
/// bad input is a -32602 with a precise message and `data.path`.
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <set>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

namespace coil::protocol {

/// The default bound for physical values: anything beyond is a typo or an attack, not a field.
inline constexpr double kMaxAbsNumber = 1e12;

/// Reads named params; each getter records the name as allowed, `finish()` rejects the rest.
/// All errors are `RpcError` -32602 with `data.path` like "/params/B_nT/1"; messages never echo
/// client strings beyond a short bounded quote. Not thread-safe; use one per request.
///
/// Typical handler:
///   Params p(params);
///   auto B = p.require_vec3("B_nT");
///   bool wait = p.optional_bool("wait").value_or(false);
///   double timeout_s = p.optional_number("timeout_s", 0.0, 3600.0).value_or(30.0);
///   p.finish();
class Params {
 public:
  /// `params` must be an object or null (absent); positional (array) params are rejected,
  /// because every coild method takes named params. Keeps a reference: `params` must outlive this.
  explicit Params(const nlohmann::json& params);
  /// A reader for an object nested in the params (e.g. sweep.start's `directions`) whose errors
  /// name paths below `base`, such as "/params/directions".
  Params(const nlohmann::json& params, std::string base);

  /// An array of exactly three finite numbers, each within ±max_abs. Rejects strings (also
  /// "NaN"/"inf"), booleans, null and nested values, naming the element ("/params/B_nT/1").
  std::array<double, 3> require_vec3(std::string_view name, double max_abs = kMaxAbsNumber);
  std::optional<std::array<double, 3>> optional_vec3(std::string_view name,
                                                     double max_abs = kMaxAbsNumber);

  /// A finite number within [min, max].
  double require_number(std::string_view name, double min, double max);
  std::optional<double> optional_number(std::string_view name, double min, double max);

  /// An integral number (3 or 3.0) within [min, max].
  std::int64_t require_int(std::string_view name, std::int64_t min, std::int64_t max);
  std::optional<std::int64_t> optional_int(std::string_view name, std::int64_t min,
                                           std::int64_t max);

  /// A boolean (not 0/1, not "true").
  bool require_bool(std::string_view name);
  std::optional<bool> optional_bool(std::string_view name);

  /// A string of at most `max_bytes` bytes (may be empty unless `allow_empty` is false).
  std::string require_string(std::string_view name, std::size_t max_bytes = 256,
                             bool allow_empty = false);
  std::optional<std::string> optional_string(std::string_view name, std::size_t max_bytes = 256,
                                             bool allow_empty = false);

  /// An array of 0..max_items strings, each 1..max_bytes bytes (e.g. `subscribe {topics}`).
  std::vector<std::string> require_string_array(std::string_view name, std::size_t max_items = 16,
                                                std::size_t max_bytes = 64);

  /// The raw value of a structured param (an object or array the handler reads itself, e.g.
  /// sweep directions), or null when absent; its errors should use `path_of(name)`.
  const nlohmann::json* optional_raw(std::string_view name);
  /// The JSON pointer of param `name`: "/params/name".
  static std::string path_of(std::string_view name);
  /// The JSON pointer of param `name` of this reader: base + "/name".
  std::string path(std::string_view name) const;
  /// Throws -32602 "unknown parameter 'foo'; allowed: a, b" for the first param no getter asked
  /// for. Call after all getters. `null` counts as given: an optional param that is null is a
  /// type error, never silently "absent".
  void finish() const;

 private:
  const nlohmann::json* find(std::string_view name);

  const nlohmann::json& params_;
  std::string base_ = "/params";
  std::set<std::string, std::less<>> allowed_;
};

}  // namespace coil::protocol
