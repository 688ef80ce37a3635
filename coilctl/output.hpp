// Human-readable output of coilctl: numbers with units, aligned vector tables, generic JSON.
#pragma once

#include <nlohmann/json.hpp>
#include <ostream>
#include <string>
#include <string_view>

#include "client.hpp"

namespace coil::coilctl {

/// `value` printed with printf `format` (e.g. "%.3f"); "-" for a JSON null.
std::string num(const nlohmann::json& value, const char* format = "%.3f");

/// `value ± sigma` as a metrologist writes it (GUM 7.2.6): σ to two significant digits and the
/// value to the same decimal place, so that no digit shows that σ does not support; the value
/// alone ("%.9g") when σ is not positive and finite.
std::string num_with_sigma(double value, double sigma);

/// The unit a key's name announces: "B_nT", "field_nT" → "nT"; "_A" → "A"; "_s" → "s";
/// "_arcsec", "_ppm", "_C" (°C), "_V", "_H", "_ohm". "" when the name says nothing.
std::string unit_of(std::string_view key);

/// One row of an x/y/z table: `label` left-aligned, three right-aligned numbers, then the unit.
/// A null vector prints as dashes.
void print_vec3(std::ostream& os, std::string_view label, const nlohmann::json& v,
                std::string_view unit, const char* format = "%.3f");

/// The header line ("x y z") matching print_vec3's columns.
void print_vec3_header(std::ostream& os);

/// `label: value` with the label padded so that values align.
void print_field(std::ostream& os, std::string_view label, const std::string& value);

/// Any JSON, readable: objects as indented `key: value` lines with the unit the key names,
/// short number arrays on one line, matrices row by row, long arrays summarised by their length
/// beyond `max_items` entries.
void print_generic(std::ostream& os, const nlohmann::json& j, int indent = 0,
                   std::size_t max_items = 20);

/// "error -32004 (limit): |B_x| = ... ; data: {...}" on stderr.
void print_rpc_error(std::ostream& os, const RpcFailure& e);

}  // namespace coil::coilctl
