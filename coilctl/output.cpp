// Formatting helpers shared by the remote subcommands.
#include "output.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <iomanip>

namespace coil::coilctl {

using nlohmann::json;

namespace {

constexpr int kLabelWidth = 16;
constexpr int kColumnWidth = 16;

bool ends_with(std::string_view s, std::string_view suffix) {
  return s.size() >= suffix.size() && s.substr(s.size() - suffix.size()) == suffix;
}

bool is_number_array(const json& j) {
  if (!j.is_array() || j.empty()) return false;
  for (const auto& v : j) {
    if (!v.is_number() && !v.is_null()) return false;
  }
  return true;
}

bool is_matrix(const json& j) {
  if (!j.is_array() || j.empty() || j.size() > 6) return false;
  for (const auto& row : j) {
    if (!is_number_array(row) || row.size() > 6) return false;
  }
  return true;
}

std::string scalar_text(const json& v) {
  if (v.is_number_integer() || v.is_number_unsigned()) return v.dump();
  if (v.is_number_float()) return num(v, "%.9g");
  if (v.is_string()) return v.get<std::string>();
  return v.dump();
}

std::string with_unit(std::string text, const std::string& unit) {
  return unit.empty() ? text : text + " " + unit;
}

}  // namespace

std::string num(const json& value, const char* format) {
  if (value.is_null()) return "-";
  if (!value.is_number()) return value.dump();
  char buf[64];
  std::snprintf(buf, sizeof buf, format, value.get<double>());
  return buf;
}

std::string num_with_sigma(double value, double sigma) {
  if (!(sigma > 0) || !std::isfinite(sigma)) return num(value, "%.9g");
  const int decimals = std::clamp(1 - static_cast<int>(std::floor(std::log10(sigma))), 0, 15);
  char buf[96];
  std::snprintf(buf, sizeof buf, "%.*f ± %.*f", decimals, value, decimals, sigma);
  return buf;
}

std::string unit_of(std::string_view key) {
  static constexpr std::pair<std::string_view, std::string_view> kSuffixes[] = {
      {"_nT", "nT"}, {"_A", "A"},         {"_arcsec", "arcsec"}, {"_ppm", "ppm"},
      {"_s", "s"},   {"_C", "°C"},        {"_V", "V"},           {"_H", "H"},
      {"_ohm", "Ω"}, {"_deg", "°"},       {"_rad", "rad"},       {"_EU", "EU"},
      {"_us", "µs"}, {"_A_per_s", "A/s"}, {"_nT_per_A", "nT/A"}};
  std::string_view best;
  std::size_t best_len = 0;
  for (const auto& [suffix, unit] : kSuffixes) {
    if (ends_with(key, suffix) && suffix.size() > best_len) {
      best = unit;
      best_len = suffix.size();
    }
  }
  return std::string(best);
}

void print_vec3_header(std::ostream& os) {
  os << std::left << std::setw(kLabelWidth) << "" << std::right;
  for (const char* axis : {"x", "y", "z"}) os << std::setw(kColumnWidth) << axis;
  os << '\n';
}

void print_vec3(std::ostream& os, std::string_view label, const json& v, std::string_view unit,
                const char* format) {
  os << std::left << std::setw(kLabelWidth) << label << std::right;
  for (std::size_t i = 0; i < 3; ++i) {
    os << std::setw(kColumnWidth) << (v.is_array() && i < v.size() ? num(v[i], format) : "-");
  }
  if (!unit.empty()) os << "  " << unit;
  os << '\n';
}

void print_field(std::ostream& os, std::string_view label, const std::string& value) {
  os << std::left << std::setw(kLabelWidth) << (std::string(label) + ":") << std::right << value
     << '\n';
}

void print_generic(std::ostream& os, const json& j, int indent, std::size_t max_items) {
  const std::string pad(static_cast<std::size_t>(indent) * 2, ' ');
  if (!j.is_object()) {
    os << pad << scalar_text(j) << '\n';
    return;
  }
  for (const auto& [key, value] : j.items()) {
    const std::string unit = unit_of(key);
    if (value.is_object()) {
      os << pad << key << ":\n";
      print_generic(os, value, indent + 1, max_items);
    } else if (is_matrix(value)) {
      os << pad << key << ":" << (unit.empty() ? "" : " [" + unit + "]") << '\n';
      for (const auto& row : value) {
        os << pad << "  ";
        for (const auto& x : row) os << std::setw(kColumnWidth) << num(x, "%.9g");
        os << '\n';
      }
    } else if (is_number_array(value) && value.size() <= 9) {
      os << pad << key << ":";
      for (const auto& x : value) os << ' ' << scalar_text(x);
      os << (unit.empty() ? "" : " " + unit) << '\n';
    } else if (value.is_array()) {
      if (value.size() > max_items) {
        os << pad << key << ": [" << value.size() << " entries]\n";
        continue;
      }
      os << pad << key << ":" << (value.empty() ? " (none)" : "") << '\n';
      for (const auto& item : value) {
        if (item.is_object()) {
          os << pad << "  -\n";
          print_generic(os, item, indent + 2, max_items);
        } else {
          os << pad << "  - " << with_unit(scalar_text(item), unit) << '\n';
        }
      }
    } else {
      os << pad << key << ": " << with_unit(scalar_text(value), value.is_number() ? unit : "")
         << '\n';
    }
  }
}

void print_rpc_error(std::ostream& os, const RpcFailure& e) {
  os << "coilctl: error " << e.code;
  if (!e.reason().empty()) os << " (" << e.reason() << ")";
  os << ": " << e.message;
  if (e.data.is_object()) {
    json rest = e.data;
    rest.erase("reason");
    if (!rest.empty()) os << "; data: " << rest.dump();
  }
  os << '\n';
}

}  // namespace coil::coilctl
