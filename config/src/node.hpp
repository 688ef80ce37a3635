// A path-tracking reader over nlohmann::json: every read knows its JSON pointer, every problem
// is collected (never thrown), and objects reject the keys nobody asked for.
#pragma once

#include <cstdint>
#include <initializer_list>
#include <limits>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "coil/config/config_error.hpp"
#include "coil/model/types.hpp"

namespace coil::config::detail {

using nlohmann::json;

/// The problems found so far in one document.
class Issues {
 public:
  void add(std::string path, std::string message);
  bool empty() const noexcept { return issues_.empty(); }
  std::size_t size() const noexcept { return issues_.size(); }
  std::vector<ConfigIssue> take() { return std::move(issues_); }

 private:
  std::vector<ConfigIssue> issues_;
};

/// A JSON value as it appears in a message: its dump, cut to a readable length.
std::string show(const json& value);

/// A number as it appears in a message (shortest round-trip form).
std::string show(double value);

/// `key` escaped as one JSON pointer reference token (RFC 6901: ~ → ~0, / → ~1).
std::string pointer_token(std::string_view key);

/// "a, b, c".
std::string join(const std::vector<std::string>& names);

/// What a number must satisfy, and how to say so.
struct NumberRule {
  double min = -std::numeric_limits<double>::infinity();
  double max = std::numeric_limits<double>::infinity();
  bool min_exclusive = false;
  bool nonzero = false;
  bool integer = false;

  /// Any finite number.
  static NumberRule finite() { return {}; }
  /// Finite and ≠ 0.
  static NumberRule nonzero_finite() { return {.nonzero = true}; }
  /// > 0.
  static NumberRule positive() { return {.min = 0.0, .min_exclusive = true}; }
  /// > 0 and ≤ max.
  static NumberRule positive_up_to(double max) {
    return {.min = 0.0, .max = max, .min_exclusive = true};
  }
  /// ≥ 0.
  static NumberRule non_negative() { return {.min = 0.0}; }
  /// min..max inclusive.
  static NumberRule between(double min, double max) { return {.min = min, .max = max}; }
  /// An integer in min..max inclusive.
  static NumberRule integer_between(double min, double max) {
    return {.min = min, .max = max, .integer = true};
  }

  /// The "allowed: …" text, e.g. "50..4000000", "> 0", "a finite non-zero number".
  std::string allowed() const;
};

/// One value in the document and its JSON pointer.
class Node {
 public:
  Node(const json& value, std::string path, Issues& issues)
      : value_(&value), path_(std::move(path)), issues_(&issues) {}

  const json& value() const noexcept { return *value_; }
  const std::string& path() const noexcept { return path_; }
  Issues& issues() const noexcept { return *issues_; }

  /// Records "VALUE PROBLEM; allowed: ALLOWED" at this path.
  void fail(std::string_view problem, std::string_view allowed) const;
  /// Records `message` verbatim at this path.
  void note(std::string message) const;

  /// The element nodes when this is an array (of `size` elements, when given); else records
  /// the problem and returns nullopt.
  std::optional<std::vector<Node>> elements(std::optional<std::size_t> size = std::nullopt,
                                            std::string_view allowed = "an array") const;

  /// Typed reads of this value; on a problem they record it and return nullopt.
  std::optional<double> number(const NumberRule& rule) const;
  std::optional<std::string> string(bool allow_empty = false) const;
  std::optional<bool> boolean() const;
  std::optional<std::uint64_t> unsigned_integer(std::uint64_t max) const;
  /// An array of 3 numbers.
  std::optional<model::Vec3> vec3(const NumberRule& rule) const;
  /// One number (used for all three) or an array of 3.
  std::optional<model::Vec3> number_or_vec3(const NumberRule& rule) const;
  /// A 3×3 array of arrays, row by row.
  std::optional<model::Mat3> mat3(const NumberRule& rule) const;

 private:
  const json* value_;
  std::string path_;
  Issues* issues_;
};

/// An object in the document: hands out its members by name, remembers which names were asked
/// for, and reports every other key on finish(). A value that is not an object is reported
/// once on construction; such a reader then yields nothing.
class Object {
 public:
  explicit Object(const Node& node, std::string_view allowed = "an object { … }");

  bool valid() const noexcept { return valid_; }
  const Node& node() const noexcept { return node_; }
  const std::string& path() const noexcept { return node_.path(); }

  /// The member `key`, or nullopt when absent. The key becomes an allowed one.
  std::optional<Node> get(std::string_view key);
  /// The member `key`; when absent records "missing; required: WHAT" at its path.
  std::optional<Node> require(std::string_view key, std::string_view what);
  /// Whether the member is present (does not make the key allowed).
  bool has(std::string_view key) const;
  /// The JSON pointer of member `key`.
  std::string child_path(std::string_view key) const;

  /// Reports every key not asked for: "unknown key; allowed: …".
  void finish();
  /// Accepts whatever keys remain (when an earlier error, e.g. an unknown driver, means the
  /// allowed keys are not known).
  void accept_rest() { finished_ = true; }

  Object(const Object&) = delete;
  Object& operator=(const Object&) = delete;

 private:
  Node node_;
  bool valid_;
  bool finished_ = false;
  std::vector<std::string> known_;
};

// ---- key-level helpers: assign `out` when the key is present and valid ----------------------

/// Optional number.
void read(Object& obj, std::string_view key, double& out, const NumberRule& rule);
/// Optional integer.
void read(Object& obj, std::string_view key, int& out, const NumberRule& rule);
/// Optional string (non-empty unless `allow_empty`).
void read(Object& obj, std::string_view key, std::string& out, bool allow_empty = false);
/// Optional boolean.
void read(Object& obj, std::string_view key, bool& out);
/// Optional array of 3 numbers.
void read(Object& obj, std::string_view key, model::Vec3& out, const NumberRule& rule);

/// Required number; nullopt when missing or invalid (recorded).
std::optional<double> require_number(Object& obj, std::string_view key, const NumberRule& rule);
/// Required string.
std::optional<std::string> require_string(Object& obj, std::string_view key);
/// Required array of 3 numbers.
std::optional<model::Vec3> require_vec3(Object& obj, std::string_view key, const NumberRule& rule);

/// The value `table` maps this string to; every name in `table` is an allowed one.
template <typename E>
std::optional<E> choose(const Node& node,
                        std::initializer_list<std::pair<std::string_view, E>> table) {
  if (!node.value().is_string()) {
    std::vector<std::string> names;
    for (const auto& [name, value] : table) names.emplace_back(name);
    node.fail("is not a string", join(names));
    return std::nullopt;
  }
  const auto& text = node.value().get_ref<const std::string&>();
  for (const auto& [name, value] : table) {
    if (name == text) return value;
  }
  std::vector<std::string> names;
  for (const auto& [name, value] : table) names.emplace_back(name);
  node.fail("unknown", join(names));
  return std::nullopt;
}

/// Optional enumerated key.
template <typename E>
void read_enum(Object& obj, std::string_view key, E& out,
               std::initializer_list<std::pair<std::string_view, E>> table) {
  if (auto node = obj.get(key)) {
    if (auto value = choose(*node, table)) out = *value;
  }
}

}  // namespace coil::config::detail
