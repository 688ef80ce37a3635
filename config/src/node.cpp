// The path-tracking JSON reader.
#include "node.hpp"

#include <algorithm>
#include <charconv>
#include <cmath>

namespace coil::config::detail {

namespace {

constexpr std::size_t kShowMax = 40;

std::string type_name(const json& value) {
  if (value.is_object()) return "an object";
  if (value.is_array()) return "an array";
  if (value.is_string()) return "a string";
  if (value.is_boolean()) return "a boolean";
  if (value.is_null()) return "null";
  return "a number";
}

}  // namespace

void Issues::add(std::string path, std::string message) {
  issues_.push_back({std::move(path), std::move(message)});
}

std::string show(const json& value) {
  std::string text = value.dump(-1, ' ', false, json::error_handler_t::replace);
  if (text.size() <= kShowMax) return text;
  text.resize(kShowMax);
  // Never cut a UTF-8 sequence in half.
  while (!text.empty() && (static_cast<unsigned char>(text.back()) & 0xC0) == 0x80) {
    text.pop_back();
  }
  if (!text.empty() && (static_cast<unsigned char>(text.back()) & 0x80) != 0) text.pop_back();
  return text + "…";
}

std::string show(double value) {
  // Integers in full ("4000000", not to_chars' shortest "4e+06").
  if (value == std::floor(value) && std::abs(value) < 1e15) {
    return std::to_string(static_cast<long long>(value));
  }
  char buffer[32];
  auto [end, ec] = std::to_chars(buffer, buffer + sizeof buffer, value);
  return ec == std::errc{} ? std::string(buffer, end) : std::string("?");
}

std::string pointer_token(std::string_view key) {
  // A path is for reading: a key of 100 kB (a typo? an attack?) shows as its first 64 bytes.
  constexpr std::size_t kKeyMax = 64;
  const bool cut = key.size() > kKeyMax;
  if (cut) {
    std::size_t end = kKeyMax;
    while (end > 0 && (static_cast<unsigned char>(key[end]) & 0xC0) == 0x80) --end;
    key = key.substr(0, end);
  }
  std::string token;
  for (char c : key) {
    if (c == '~') {
      token += "~0";
    } else if (c == '/') {
      token += "~1";
    } else {
      token += c;
    }
  }
  if (cut) token += "…";
  return token;
}

std::string join(const std::vector<std::string>& names) {
  std::string text;
  for (const auto& name : names) {
    if (!text.empty()) text += ", ";
    text += name;
  }
  return text;
}

std::string NumberRule::allowed() const {
  const bool has_min = std::isfinite(min);
  const bool has_max = std::isfinite(max);
  std::string kind = integer ? "an integer" : "a number";
  if (has_min && has_max && !min_exclusive) return show(min) + ".." + show(max);
  if (has_min && has_max) return "> " + show(min) + " and <= " + show(max);
  if (has_min) return (min_exclusive ? "> " : ">= ") + show(min);
  if (has_max) return "<= " + show(max);
  if (nonzero) return "a finite non-zero " + kind.substr(kind.find(' ') + 1);
  return kind;
}

void Node::fail(std::string_view problem, std::string_view allowed) const {
  std::string message = show(*value_);
  message += ' ';
  message += problem;
  message += "; allowed: ";
  message += allowed;
  issues_->add(path_, std::move(message));
}

void Node::note(std::string message) const { issues_->add(path_, std::move(message)); }

std::optional<std::vector<Node>> Node::elements(std::optional<std::size_t> size,
                                                std::string_view allowed) const {
  if (!value_->is_array()) {
    fail("is not an array", allowed);
    return std::nullopt;
  }
  if (size && value_->size() != *size) {
    fail("has " + std::to_string(value_->size()) + " elements", allowed);
    return std::nullopt;
  }
  std::vector<Node> nodes;
  nodes.reserve(value_->size());
  for (std::size_t i = 0; i < value_->size(); ++i) {
    nodes.emplace_back((*value_)[i], path_ + "/" + std::to_string(i), *issues_);
  }
  return nodes;
}

std::optional<double> Node::number(const NumberRule& rule) const {
  if (!value_->is_number()) {
    fail("is not a number", rule.allowed());
    return std::nullopt;
  }
  const double value = value_->get<double>();
  if (rule.integer && !value_->is_number_integer() && value != std::floor(value)) {
    fail("is not an integer", rule.allowed());
    return std::nullopt;
  }
  // A JSON literal beyond double range parses as ±inf.
  if (!std::isfinite(value)) {
    fail("is not finite", rule.allowed());
    return std::nullopt;
  }
  const bool below = rule.min_exclusive ? value <= rule.min : value < rule.min;
  if (below || value > rule.max) {
    fail("is out of range", rule.allowed());
    return std::nullopt;
  }
  if (rule.nonzero && value == 0.0) {
    fail("is zero", rule.allowed());
    return std::nullopt;
  }
  return value;
}

std::optional<std::string> Node::string(bool allow_empty) const {
  if (!value_->is_string()) {
    fail("is not a string", allow_empty ? "a string" : "a non-empty string");
    return std::nullopt;
  }
  const auto& text = value_->get_ref<const std::string&>();
  if (!allow_empty && text.empty()) {
    fail("is empty", "a non-empty string");
    return std::nullopt;
  }
  return text;
}

std::optional<bool> Node::boolean() const {
  if (!value_->is_boolean()) {
    fail("is not a boolean", "true, false");
    return std::nullopt;
  }
  return value_->get<bool>();
}

std::optional<std::uint64_t> Node::unsigned_integer(std::uint64_t max) const {
  const std::string allowed = "0.." + std::to_string(max);
  if (!value_->is_number_integer()) {
    fail(value_->is_number() ? "is not an integer" : "is not a number", allowed);
    return std::nullopt;
  }
  if (value_->is_number_unsigned()) {
    const auto value = value_->get<std::uint64_t>();
    if (value <= max) return value;
  }
  fail("is out of range", allowed);
  return std::nullopt;
}

std::optional<model::Vec3> Node::vec3(const NumberRule& rule) const {
  auto items = elements(3, "[3 numbers, each " + rule.allowed() + "]");
  if (!items) return std::nullopt;
  model::Vec3 out;
  bool ok = true;
  for (int i = 0; i < 3; ++i) {
    if (auto v = (*items)[static_cast<std::size_t>(i)].number(rule)) {
      out[i] = *v;
    } else {
      ok = false;
    }
  }
  return ok ? std::optional(out) : std::nullopt;
}

std::optional<model::Vec3> Node::number_or_vec3(const NumberRule& rule) const {
  if (value_->is_array()) return vec3(rule);
  if (!value_->is_number()) {
    fail("is not a number or an array", rule.allowed() + ", or [3 such numbers] per axis");
    return std::nullopt;
  }
  if (auto v = number(rule)) return model::Vec3::Constant(*v);
  return std::nullopt;
}

std::optional<model::Mat3> Node::mat3(const NumberRule& rule) const {
  auto rows = elements(3, "[[3 numbers], [3 numbers], [3 numbers]], row by row");
  if (!rows) return std::nullopt;
  model::Mat3 out;
  bool ok = true;
  for (int r = 0; r < 3; ++r) {
    if (auto row = (*rows)[static_cast<std::size_t>(r)].vec3(rule)) {
      out.row(r) = row->transpose();
    } else {
      ok = false;
    }
  }
  return ok ? std::optional(out) : std::nullopt;
}

Object::Object(const Node& node, std::string_view allowed)
    : node_(node), valid_(node.value().is_object()) {
  if (!valid_) {
    node_.fail("is " + type_name(node.value()) + ", not an object", allowed);
    finished_ = true;
  }
}

std::optional<Node> Object::get(std::string_view key) {
  if (std::find(known_.begin(), known_.end(), key) == known_.end()) known_.emplace_back(key);
  if (!valid_) return std::nullopt;
  auto it = node_.value().find(key);
  if (it == node_.value().end()) return std::nullopt;
  return Node(*it, child_path(key), node_.issues());
}

std::optional<Node> Object::require(std::string_view key, std::string_view what) {
  auto node = get(key);
  if (!node && valid_) {
    node_.issues().add(child_path(key), "missing; required: " + std::string(what));
  }
  return node;
}

bool Object::has(std::string_view key) const { return valid_ && node_.value().contains(key); }

std::string Object::child_path(std::string_view key) const {
  return node_.path() + "/" + pointer_token(key);
}

void Object::finish() {
  if (finished_) return;
  finished_ = true;
  for (const auto& [key, value] : node_.value().items()) {
    if (std::find(known_.begin(), known_.end(), key) == known_.end()) {
      node_.issues().add(child_path(key), "unknown key; allowed: " + join(known_));
    }
  }
}

void read(Object& obj, std::string_view key, double& out, const NumberRule& rule) {
  if (auto node = obj.get(key)) {
    if (auto v = node->number(rule)) out = *v;
  }
}

void read(Object& obj, std::string_view key, int& out, const NumberRule& rule) {
  NumberRule integer = rule;
  integer.integer = true;
  if (auto node = obj.get(key)) {
    if (auto v = node->number(integer)) out = static_cast<int>(*v);
  }
}

void read(Object& obj, std::string_view key, std::string& out, bool allow_empty) {
  if (auto node = obj.get(key)) {
    if (auto v = node->string(allow_empty)) out = *v;
  }
}

void read(Object& obj, std::string_view key, bool& out) {
  if (auto node = obj.get(key)) {
    if (auto v = node->boolean()) out = *v;
  }
}

void read(Object& obj, std::string_view key, model::Vec3& out, const NumberRule& rule) {
  if (auto node = obj.get(key)) {
    if (auto v = node->vec3(rule)) out = *v;
  }
}

std::optional<double> require_number(Object& obj, std::string_view key, const NumberRule& rule) {
  auto node = obj.require(key, rule.allowed());
  return node ? node->number(rule) : std::nullopt;
}

std::optional<std::string> require_string(Object& obj, std::string_view key) {
  auto node = obj.require(key, "a non-empty string");
  return node ? node->string() : std::nullopt;
}

std::optional<model::Vec3> require_vec3(Object& obj, std::string_view key, const NumberRule& rule) {
  auto node = obj.require(key, "[3 numbers, each " + rule.allowed() + "]");
  return node ? node->vec3(rule) : std::nullopt;
}

}  // namespace coil::config::detail
