// `coilctl convert`: check a calibration certificate offline. Takes a triad of coil or sensor
// axes in any form coil_model knows and prints it in every other form.
#include <CLI/CLI.hpp>
#include <array>
#include <cstdio>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "coil/model/conventions.hpp"
#include "coil/model/sensor.hpp"
#include "coil/model/triad.hpp"
#include "coil/model/types.hpp"
#include "commands.hpp"

namespace coil::coilctl {
namespace {

using model::AngleUnit;
using model::Mat3;
using model::Triad;
using model::Vec3;
using Json = nlohmann::ordered_json;

// What the user typed, filled in by CLI11 and read by the callback. Shared because the
// callback runs after parsing, when add_convert_command has long returned.
struct ConvertArgs {
  std::string form;
  std::array<double, 3> values{};
  std::array<std::vector<double>, 3> unit_vectors;
  std::string unit = "rad";
  std::string output_unit = "arcsec";
  bool json = false;
};

// The options of one three-number form, named after its parameters (e.g. --u1 --u2 --u3), or
// the three values in that order without the names (`olsen1999 -299.3 -98.2 -85.5`).
void add_form(CLI::App& convert, const std::shared_ptr<ConvertArgs>& args, std::string_view form,
              const std::array<std::string_view, 3>& names, bool angular,
              const std::string& description) {
  CLI::App* sub = convert.add_subcommand(std::string(form), description);
  for (std::size_t i = 0; i < 3; ++i) {
    const std::string name(names[i]);
    sub->add_option("--" + name + "," + name, args->values[i],
                    std::string(names[i]) + (angular ? ", an angle in --unit" : ", dimensionless"))
        ->required();
  }
  sub->callback([args, form] { args->form = std::string(form); });
}

Json matrix_json(const Mat3& m) {
  Json rows = Json::array();
  for (int r = 0; r < 3; ++r) rows.push_back({m(r, 0), m(r, 1), m(r, 2)});
  return rows;
}

Json named(const std::array<std::string_view, 3>& names, const Vec3& v) {
  Json out = Json::object();
  for (std::size_t i = 0; i < 3; ++i) out[std::string(names[i])] = v[static_cast<int>(i)];
  return out;
}

Vec3 angles_in(const Vec3& rad, AngleUnit unit) {
  return {model::from_rad(rad[0], unit), model::from_rad(rad[1], unit),
          model::from_rad(rad[2], unit)};
}

constexpr std::array<std::string_view, 3> kDeviationNames{"d12", "d13", "d23"};
constexpr std::array<std::string_view, 3> kCosineNames{"n12", "n13", "n23"};

// Everything convert prints, computed once and rendered as JSON or as a table.
Json describe(const Triad& t, AngleUnit out_unit) {
  Json j;
  j["angle_unit"] = std::string(model::to_string(out_unit));
  j["skew"] = {{"gamma1", t.gamma1()},
               {"gamma2", t.gamma2()},
               {"xi1", t.xi1()},
               {"xi2", t.xi2()},
               {"xi3", t.xi3()}};
  j["U"] = matrix_json(t.axes());
  j["U_inverse"] = matrix_json(t.u_inverse());
  j["cosines"] = named(kCosineNames, t.cosines());
  j["deviations"] = named(kDeviationNames, angles_in(t.deviations(), out_unit));
  j["volume"] = model::coil_volume(t);
  const Triad m_hat = model::magnetic_triad(t);
  j["reciprocal"] = {
      {"axes", matrix_json(model::magnetic_axes(t).transpose())},
      {"volume", model::magnetic_volume(t)},
      {"normalised_deviations", named(kDeviationNames, angles_in(m_hat.deviations(), out_unit))},
      {"rotation", matrix_json(model::coil_to_magnetic_rotation(t))},
      {"rotation_angle",
       model::from_rad(model::rotation_angle(model::coil_to_magnetic_rotation(t)), out_unit)},
      {"psi", model::from_rad(model::psi(t.skew()), out_unit)},
  };
  Json conventions = Json::object();
  for (const model::ConventionValues& c : model::all_conventions(t)) {
    const model::ConventionInfo& info = model::info(c.convention);
    conventions[std::string(info.name)] = {
        {"reference", std::string(info.reference)},
        {"angular", info.angular},
        {"exact", info.exact},
        {"parameters",
         named(info.parameters, info.angular ? angles_in(c.parameters, out_unit) : c.parameters)},
        {"matrix", matrix_json(c.matrix)},
        {"column_norm_error", c.column_norm_error},
    };
  }
  j["conventions"] = conventions;
  return j;
}

std::string num(double v, const char* format) {
  char buf[64];
  std::snprintf(buf, sizeof buf, format, v);
  return buf;
}

const char* angle_format(AngleUnit unit) {
  switch (unit) {
    case AngleUnit::rad:
      return "%+.10f";
    case AngleUnit::deg:
      return "%+.7f";
    case AngleUnit::arcsec:
      return "%+.3f";
  }
  return "%g";
}

void print_matrix(std::ostream& os, const Json& m) {
  for (const Json& row : m) {
    os << "    [";
    for (const Json& v : row) os << ' ' << num(v.get<double>(), "%+.12f");
    os << " ]\n";
  }
}

void print_named(std::ostream& os, const Json& values, const char* format) {
  for (const auto& [name, v] : values.items()) {
    os << "  " << name << " " << num(v.get<double>(), format);
  }
}

void print_table(std::ostream& os, const Json& j, const std::string& source) {
  const std::string unit = j["angle_unit"];
  const char* af = angle_format(*model::parse_angle_unit(unit));
  const Json& s = j["skew"];
  os << "axes: " << source << "\n\n";
  os << "skew terms of U^-1 (dimensionless)\n";
  os << "  gamma1 " << num(s["gamma1"], "%+.10f") << "   gamma2 " << num(s["gamma2"], "%.10f")
     << "\n  xi1    " << num(s["xi1"], "%+.10f") << "   xi2    " << num(s["xi2"], "%+.10f")
     << "   xi3 " << num(s["xi3"], "%.10f") << "\n\n";
  os << "U (axes as columns in the orthogonal frame {i, j, k})\n";
  print_matrix(os, j["U"]);
  os << "U^-1 (field -> currents, eq. 7)\n";
  print_matrix(os, j["U_inverse"]);
  os << "\ninter-axis deviations from 90 deg (" << unit << "; positive = axes lean together)\n";
  print_named(os, j["deviations"], af);
  os << "\ncosines\n";
  print_named(os, j["cosines"], "%+.12f");
  os << "\nvolume det U = 1/(gamma2 xi3)  " << num(j["volume"], "%.12f") << "\n\n";
  const Json& r = j["reciprocal"];
  os << "reciprocal (magnetic) axes m_i = rows of U^-1\n";
  print_matrix(os, r["axes"]);
  os << "  volume V_M = gamma2 xi3  " << num(r["volume"], "%.12f") << "\n";
  os << "  deviations of the normalised reciprocal axes (" << unit << ")\n";
  print_named(os, r["normalised_deviations"], af);
  os << "\n  rotation angle of R (exact) " << num(r["rotation_angle"], af) << "   psi (eq. 29) "
     << num(r["psi"], af) << "  (" << unit << ")\n\n";
  os << "Table 3 conventions (angles in " << unit << ")\n";
  for (const auto& [name, c] : j["conventions"].items()) {
    char label[16];
    std::snprintf(label, sizeof label, "%-13s", name.c_str());
    os << "  " << label;
    print_named(os, c["parameters"], c["angular"].get<bool>() ? af : "%+.10f");
    if (name == "luehr1999b") {
      // Its gamma stands out among small angles: it is a direction, not a deviation.
      os << "   (exact; gamma: the direction of the tilt delta, any angle)\n";
    } else if (c["exact"].get<bool>()) {
      os << "   (exact)\n";
    } else {
      os << "   (first order: column-norm error " << num(c["column_norm_error"], "%.3g") << ")\n";
    }
  }
}

void run_convert(const ConvertArgs& args) {
  // Both unit options are checked against these names while parsing.
  const AngleUnit out_unit = *model::parse_angle_unit(args.output_unit);
  Json input;
  std::optional<Triad> triad;
  if (args.form == "unit_vectors") {
    const auto v = [&](int i) {
      const auto& c = args.unit_vectors[static_cast<std::size_t>(i)];
      return Vec3(c[0], c[1], c[2]);
    };
    triad = Triad::from_unit_vectors(v(0), v(1), v(2));
    input = {{"form", "unit_vectors"},
             {"values",
              {{"c1", args.unit_vectors[0]},
               {"c2", args.unit_vectors[1]},
               {"c3", args.unit_vectors[2]}}}};
  } else {
    const AngleUnit in_unit = *model::parse_angle_unit(args.unit);
    const Vec3 values(args.values[0], args.values[1], args.values[2]);
    // Read as the facility config reads them (config/README.md), so that a certificate checked
    // here means what it means in facility.json: merayo2000's terms are matrix elements, and
    // given in deg or arcsec they are the small angles they equal to first order.
    Vec3 rad;
    for (int i = 0; i < 3; ++i) rad[i] = model::to_rad(values[i], in_unit);
    triad = model::triad_from_form(args.form, rad, AngleUnit::rad);
    input = {{"form", args.form},
             {"values", named(*model::form_parameters(args.form), values)},
             {"unit", args.unit}};
  }
  Json out = describe(*triad, out_unit);
  if (args.json) {
    Json doc;
    doc["input"] = input;
    for (auto& [k, v] : out.items()) doc[k] = v;
    std::cout << doc.dump(2) << '\n';
    return;
  }
  std::string source = args.form;
  for (const auto& [name, v] : input["values"].items()) source += " " + name + "=" + v.dump();
  if (input.contains("unit")) source += " (" + args.unit + ")";
  print_table(std::cout, out, source);
}

}  // namespace

void add_convert_command(CLI::App& app) {
  auto args = std::make_shared<ConvertArgs>();
  const CLI::IsMember kUnits({"rad", "deg", "arcsec"});
  CLI::App* convert = app.add_subcommand(
      "convert",
      "Offline: show coil or sensor axes given in one form (a subcommand below) as gamma/xi, U, "
      "U^-1, deviations, reciprocal axes and every Table 3 convention");
  // The form subcommands inherit this, so --json etc. may come after the parameters.
  convert->fallthrough();
  convert->require_subcommand(1);
  convert
      ->add_option("--unit", args->unit,
                   "unit of the input angles: rad, deg or arcsec (merayo2000 terms are "
                   "dimensionless; with deg or arcsec they are read as the small angles they "
                   "equal to first order, as in the config)")
      ->capture_default_str()
      ->check(kUnits);
  convert->add_option("--output-unit", args->output_unit, "unit of printed angles")
      ->capture_default_str()
      ->check(kUnits);
  convert->add_flag("--json", args->json, "print JSON instead of a table");

  add_form(*convert, args, "deviations", *model::form_parameters("deviations"), true,
           "inter-axis deviations d_ij = 90 deg - angle(a_i, a_j)");
  for (const model::ConventionInfo& c : model::conventions()) {
    add_form(*convert, args, c.name, c.parameters, c.angular, std::string(c.reference));
  }
  CLI::App* vectors =
      convert->add_subcommand("unit_vectors", "the three axes as vectors in any frame");
  for (std::size_t i = 0; i < 3; ++i) {
    vectors
        ->add_option("--c" + std::to_string(i + 1), args->unit_vectors[i],
                     "axis " + std::to_string(i + 1) + " as x,y,z (normalised; length ignored)")
        ->required()
        ->expected(3)
        ->delimiter(',');
  }
  vectors->callback([args] { args->form = "unit_vectors"; });

  convert->callback([args] { run_convert(*args); });
}

}  // namespace coil::coilctl
