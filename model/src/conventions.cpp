// The published parametrizations of Table 3 (MATH.md §4) and the named input forms.
#include "coil/model/conventions.hpp"

#include <algorithm>
#include <cmath>
#include <string>

#include "checks.hpp"

namespace coil::model {
namespace {

using detail::require_finite;

constexpr std::array<ConventionInfo, 6> kConventions{{
    {Convention::merayo2000,
     "merayo2000",
     {"gamma1", "xi1", "xi2"},
     false,
     true,
     "Merayo et al. (2000)"},
    {Convention::goedderz1999,
     "goedderz1999",
     {"g12", "g13", "g23"},
     true,
     false,
     "Goedderz et al. (1999)"},
    {Convention::luehr1999a, "luehr1999a", {"v12", "v13", "v23"}, true, true, "Luehr (1999A)"},
    {Convention::luehr1999b,
     "luehr1999b",
     {"alpha", "delta", "gamma"},
     true,
     true,
     "Luehr (1999B), Sabaka et al. (1997) type II"},
    {Convention::olsen1999,
     "olsen1999",
     {"u1", "u2", "u3"},
     true,
     true,
     "Olsen et al. (1999), Risbo & Olsen (1997)"},
    {Convention::langel1994,
     "langel1994",
     {"g1", "g2", "g3"},
     true,
     false,
     "Sabaka et al. (1997) type I, Langel (1994)"},
}};

constexpr std::array<std::string_view, 3> kDeviationParameters{"d12", "d13", "d23"};

double checked_sqrt(double x, const char* convention) {
  if (!(x >= 0.0)) {
    throw ModelError(std::string(convention) +
                     ": parameters outside the convention's domain (square root of " +
                     detail::str(x) + ")");
  }
  return std::sqrt(x);
}

Mat3 upper(double n11, double n22, double n33, double n12, double n13, double n23) {
  Mat3 n;
  n << n11, n12, n13,  //
      0.0, n22, n23,   //
      0.0, 0.0, n33;
  return n;
}

}  // namespace

std::span<const ConventionInfo> conventions() { return kConventions; }

const ConventionInfo& info(Convention convention) {
  for (const ConventionInfo& c : kConventions) {
    if (c.convention == convention) return c;
  }
  throw ModelError("unknown Convention value");
}

std::optional<Convention> parse_convention(std::string_view name) {
  for (const ConventionInfo& c : kConventions) {
    if (c.name == name) return c.convention;
  }
  return std::nullopt;
}

Mat3 convention_matrix(Convention convention, const Vec3& parameters) {
  require_finite(parameters, std::string(info(convention).name) + " parameters");
  const double a = parameters[0], b = parameters[1], c = parameters[2];
  switch (convention) {
    case Convention::merayo2000:
      return Triad::from_skew({a, b, c}).axes();
    case Convention::goedderz1999:
      return upper(1.0, 1.0, 1.0, -std::sin(a), -std::sin(b), -std::sin(c));
    case Convention::luehr1999a:
      return upper(1.0, std::cos(a), std::cos(b) * std::cos(c), std::sin(a),
                   std::sin(b) * std::cos(c), std::sin(c));
    case Convention::luehr1999b:
      return upper(1.0, std::cos(a), std::cos(b), std::sin(a), std::sin(b) * std::cos(c),
                   std::sin(b) * std::sin(c));
    case Convention::olsen1999:
      return upper(
          1.0, std::cos(a),
          checked_sqrt(1.0 - std::sin(b) * std::sin(b) - std::sin(c) * std::sin(c), "olsen1999"),
          -std::sin(a), std::sin(b), std::sin(c));
    case Convention::langel1994: {
      // Sabaka type I: g1, g2, g3 are that paper's γ1, γ2, γ3, not MATH.md §1's.
      const double g1 = a, g2 = b, g3 = c;
      const double t = g2 + g1 * g3;
      return upper(1.0, 1.0 - g1 * g1 / 2.0,
                   checked_sqrt((1.0 - g3 * g3 - t * t) / (1.0 - g1 * g1), "langel1994"), -g1, -g3,
                   -t / (1.0 - g1 * g1 / 2.0));
    }
  }
  throw ModelError("unknown Convention value");
}

double column_norm_error(Convention convention, const Vec3& parameters) {
  const Mat3 n = convention_matrix(convention, parameters);
  return (n.colwise().norm().array() - 1.0).abs().maxCoeff();
}

Triad triad_from_convention(Convention convention, const Vec3& parameters) {
  if (convention == Convention::merayo2000) {
    require_finite(parameters, "merayo2000 parameters");
    return Triad::from_skew({parameters[0], parameters[1], parameters[2]});
  }
  const Mat3 n = convention_matrix(convention, parameters);
  if (!(n.diagonal().array() > 0.0).all()) {
    throw ModelError(std::string(info(convention).name) +
                     ": parameters outside the convention's domain (a diagonal element of N is "
                     "not positive, so the axes would be reversed or degenerate)");
  }
  if (info(convention).exact) return Triad::from_axes_matrix(n);
  return Triad::from_axes_elements(n(0, 1), n(0, 2), n(1, 2));
}

Vec3 convention_parameters(Convention convention, const Triad& triad) {
  const Mat3& u = triad.axes();
  switch (convention) {
    case Convention::merayo2000:
      return {triad.gamma1(), triad.xi1(), triad.xi2()};
    case Convention::goedderz1999:
      return {-std::asin(u(0, 1)), -std::asin(u(0, 2)), -std::asin(u(1, 2))};
    case Convention::luehr1999a:
      // n13 and n33 share the factor cos v23 > 0, so their ratio gives v13.
      return {std::atan2(u(0, 1), u(1, 1)), std::atan2(u(0, 2), u(2, 2)), std::asin(u(1, 2))};
    case Convention::luehr1999b: {
      const double sin_delta = std::hypot(u(0, 2), u(1, 2));
      const double gamma = sin_delta == 0.0 ? 0.0 : std::atan2(u(1, 2), u(0, 2));
      return {std::atan2(u(0, 1), u(1, 1)), std::atan2(sin_delta, u(2, 2)), gamma};
    }
    case Convention::olsen1999:
      return {std::atan2(-u(0, 1), u(1, 1)), std::asin(u(0, 2)), std::asin(u(1, 2))};
    case Convention::langel1994: {
      const double g1 = -u(0, 1);
      const double g3 = -u(0, 2);
      const double g2 = -u(1, 2) * (1.0 - g1 * g1 / 2.0) - g1 * g3;
      if (!(1.0 - g1 * g1 > 0.0)) {
        throw ModelError("langel1994: the triad is outside the convention's domain (|g1| >= 1)");
      }
      return {g1, g2, g3};
    }
  }
  throw ModelError("unknown Convention value");
}

std::array<ConventionValues, 6> all_conventions(const Triad& triad) {
  std::array<ConventionValues, 6> out{};
  std::transform(kConventions.begin(), kConventions.end(), out.begin(),
                 [&triad](const ConventionInfo& c) {
                   const Vec3 params = convention_parameters(c.convention, triad);
                   const Mat3 n = convention_matrix(c.convention, params);
                   return ConventionValues{c.convention, params, n,
                                           (n.colwise().norm().array() - 1.0).abs().maxCoeff()};
                 });
  return out;
}

std::optional<std::array<std::string_view, 3>> form_parameters(std::string_view form) {
  if (form == "deviations") return kDeviationParameters;
  if (const auto c = parse_convention(form)) return info(*c).parameters;
  return std::nullopt;
}

Triad triad_from_form(std::string_view form, const Vec3& values, AngleUnit unit) {
  const auto to_rad3 = [&] {
    return Vec3(to_rad(values[0], unit), to_rad(values[1], unit), to_rad(values[2], unit));
  };
  if (form == "deviations") {
    const Vec3 d = to_rad3();
    return Triad::from_deviations(d[0], d[1], d[2]);
  }
  const auto convention = parse_convention(form);
  if (!convention) {
    std::string known = "deviations";
    for (const ConventionInfo& c : kConventions) known += ", " + std::string(c.name);
    throw ModelError("unknown axes form \"" + std::string(form) + "\" (known: " + known + ")");
  }
  if (!info(*convention).angular) {
    if (unit != AngleUnit::rad) {
      throw ModelError(std::string(form) + " parameters are dimensionless matrix elements, not " +
                       "angles: give them without a unit (rad)");
    }
    return triad_from_convention(*convention, values);
  }
  return triad_from_convention(*convention, to_rad3());
}

}  // namespace coil::model
