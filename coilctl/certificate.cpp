#include "certificate.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <map>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

#include "coil/model/types.hpp"
#include "output.hpp"
#include "svg.hpp"
#include "sweep.hpp"

namespace coil::coilctl {
namespace {

using nlohmann::json;

double arcsec(double rad) { return model::from_rad(rad, model::AngleUnit::arcsec); }

bool is_coil_fit(const json& fit) { return fit.value("method", "").rfind("coil-", 0) == 0; }

// ---- reading the reply ----

const json* at_pointer(const json& j, const std::string& pointer) {
  const json::json_pointer p(pointer);
  return j.contains(p) ? &j.at(p) : nullptr;
}

std::string list_text(const json& v, const char* format) {
  std::string out;
  for (const auto& x : v)
    out += (out.empty() ? "" : ", ") + (x.is_number() ? number(x.get<double>(), format) : x.dump());
  return out;
}

std::string text_or(const json& j, const char* key, const std::string& otherwise) {
  if (!j.is_object() || !j.contains(key) || j[key].is_null()) return otherwise;
  return j[key].is_string() ? j[key].get<std::string>() : j[key].dump();
}

// ---- table cells ----

std::string esc(const std::string& s) { return xml_escape(s); }

// A number (± its σ) for a cell, which may wrap before the "±" but nowhere else.
std::string cell_number(double value, std::optional<double> sigma) {
  if (!sigma) return number(value, "%.9g");
  std::string text = num_with_sigma(value, *sigma);
  if (const auto at = text.find("± "); at != std::string::npos) text.replace(at, 3, "±&nbsp;");
  return text;
}

// A cell holding a number of the fit, named by its JSON pointer (and its 1σ's), so that every
// fitted number on the page can be traced back to the reply.
std::string fit_cell(const json& fit, const std::string& pointer,
                     const std::string& sigma_pointer = {}, int colspan = 1) {
  const std::string span = colspan > 1 ? " colspan=\"" + std::to_string(colspan) + "\"" : "";
  const json* value = at_pointer(fit, pointer);
  if (value == nullptr || !value->is_number()) return "<td class=\"num\"" + span + ">–</td>";
  const json* sigma = sigma_pointer.empty() ? nullptr : at_pointer(fit, sigma_pointer);
  std::string attributes = " data-fit=\"" + esc(pointer) + "\"";
  std::string text;
  if (sigma != nullptr && sigma->is_number()) {
    attributes += " data-sigma=\"" + esc(sigma_pointer) + "\"";
    text = cell_number(value->get<double>(), sigma->get<double>());
  } else {
    text = cell_number(value->get<double>(), std::nullopt);
  }
  return "<td class=\"num\"" + span + attributes + ">" + text + "</td>";
}

// A cell holding a number derived here from the fit (a conversion, a difference): no pointer.
std::string derived_cell(double value, std::optional<double> sigma = std::nullopt) {
  return "<td class=\"num\">" + cell_number(value, sigma) + "</td>";
}

// ---- what the fit says about its points ----

struct PointFit {
  std::vector<double> residual;  ///< one value (|B|) or three (x, y, z)
  std::optional<double> weight;  ///< the robust fit's weight, where the reply gives weights
};

// The fitted points by their sweep index (calibration.fit's `residuals` name them so; `weights`,
// where given, follow the same order).
std::map<long, PointFit> point_fits(const json& fit) {
  std::map<long, PointFit> out;
  const json residuals = fit.value("residuals", json::array());
  const json weights = fit.value("weights", json::array());
  const bool weighted = weights.is_array() && weights.size() == residuals.size();
  for (std::size_t i = 0; i < residuals.size(); ++i) {
    const json& r = residuals[i];
    if (!r.is_array() || r.size() < 2 || !r[0].is_number()) continue;
    PointFit p;
    for (std::size_t c = 1; c < r.size(); ++c)
      p.residual.push_back(r[c].is_number() ? r[c].get<double>() : NAN);
    if (weighted && weights[i].is_number()) p.weight = weights[i].get<double>();
    out[r[0].get<long>()] = std::move(p);
  }
  return out;
}

double magnitude(const std::vector<double>& v) {
  double sum = 0;
  for (double x : v) sum += x * x;
  return std::sqrt(sum);
}

// Which points the fit down-weighted, as far as its reply tells, and what the page says of it.
struct Downweighting {
  std::set<long> indices;  ///< sweep indices of the points marked
  std::string note;
};

Downweighting downweighting(const json& fit, const std::map<long, PointFit>& points) {
  const long count = fit.value("downweighted_points", 0L);
  const long fitted = fit.value("points", 0L);
  Downweighting d;
  const bool weighted = std::any_of(points.begin(), points.end(),
                                    [](const auto& p) { return p.second.weight.has_value(); });
  if (weighted) {
    for (const auto& [index, p] : points) {
      if (p.weight && *p.weight < 1.0) d.indices.insert(index);
    }
    d.note =
        std::to_string(d.indices.size()) + " of " + std::to_string(fitted) +
        " fitted points were down-weighted by the robust (Huber) fit, i.e. have a weight "
        "below 1; they are ringed in the charts and shaded in the table of points, which gives "
        "every weight.";
    return d;
  }
  // Sensor fits name the down-weighted points by their position among the fitted points, which
  // is also the order of `residuals`, whose rows start with the sweep index.
  const json* positions = at_pointer(fit, "/values/downweighted/values");
  const json* residuals = at_pointer(fit, "/residuals");
  d.note = "The fit down-weighted " + std::to_string(count) + " of " + std::to_string(fitted) +
           " points. ";
  if (positions != nullptr && positions->is_array() && !positions->empty() && residuals != nullptr &&
      residuals->is_array()) {
    for (const auto& position : *positions) {
      if (!position.is_number()) continue;
      const auto k = static_cast<std::size_t>(position.get<double>());
      if (k < residuals->size() && (*residuals)[k].is_array() && !(*residuals)[k].empty() &&
          (*residuals)[k][0].is_number()) {
        d.indices.insert((*residuals)[k][0].get<long>());
      }
    }
    d.note += "They are ringed in the charts and shaded in the table of points.";
  } else if (count > 0) {
    d.note += "This method's reply gives only that count, not which points, so none is marked.";
  }
  return d;
}

// The unit of the residuals: |B| residuals are in nT; a vector sensor's in its own output units.
std::string residual_unit(const json& fit) {
  const std::string method = fit.value("method", "");
  return method == "coil-scalar" || method == "scalar" ? "nT" : "EU";
}

// ---- the sweep ----

struct Direction {
  double latitude_deg, longitude_deg, magnitude_nT;
};

// A point's field direction, from its target (zero-field points have none).
std::optional<Direction> direction_of(const json& point) {
  const json t = point.value("target_nT", json(nullptr));
  if (!t.is_array() || t.size() != 3 || point.value("zero", false)) return std::nullopt;
  const double x = t[0].get<double>(), y = t[1].get<double>(), z = t[2].get<double>();
  const double b = std::sqrt(x * x + y * y + z * z);
  if (!(b > 0)) return std::nullopt;
  auto deg = [](double rad) { return model::from_rad(rad, model::AngleUnit::deg); };
  return Direction{deg(std::asin(std::clamp(z / b, -1.0, 1.0))), deg(std::atan2(y, x)), b};
}

std::string sweep_ended(const json& points) {
  std::string last;
  for (const auto& p : points) last = std::max(last, p.value("t_end", std::string()));
  return last;
}

std::string directions_text(const json& d) {
  if (!d.is_object()) return "not in the sweep file";
  const std::string kind = d.value("kind", "?");
  if (kind == "fibonacci") return "Fibonacci sphere, " + text_or(d, "count", "?") + " directions";
  if (kind == "gauss-legendre") return "Gauss–Legendre grid of degree " + text_or(d, "degree", "?");
  if (kind == "list")
    return "a list of " + std::to_string(d.value("points", json::array()).size()) + " directions";
  return kind;
}

std::string time_of_day(const std::string& iso) {
  const auto t = iso.find('T');
  return t == std::string::npos ? iso : iso.substr(t + 1, 12);
}

const json& device(const json& status, const std::string& name) {
  static const json none = json::object();
  if (!status.contains("devices")) return none;
  for (const auto& d : status["devices"]) {
    if (d.value("name", "") == name) return d;
  }
  return none;
}

std::string method_description(const std::string& method) {
  if (method == "coil-scalar") {
    return "coil scale factors, axes (γ1, ξ1, ξ2) and background from the field magnitude |B| "
           "a scalar magnetometer measured: the nine parameters of |B_bg + U·diag(s)·I|, "
           "Gauss–Newton from the configured coil with Huber weights";
  }
  if (method == "coil-vector") {
    return "the full 3×3 coil matrix and the background from a calibrated vector magnetometer "
           "(linear), factored into scales, axes and a rotation";
  }
  if (method == "vector")
    return "the sensor's scales, offsets and axes from its vector readings in the coil field";
  if (method == "scalar")
    return "the sensor's scales, offsets and axes from the magnitude of its readings only";
  if (method == "thin-shell")
    return "the vector fit with the thin-shell spherical-harmonic terms of the sensor's "
           "non-linearity";
  return method;
}

// ---- sections ----

constexpr const char* kAxes[] = {"x", "y", "z"};

void coil_result(std::ostream& out, const json& fit) {
  const json& before = fit.value("coil_before", json::object());
  out << "<h2>1. Result: coil model</h2>\n<table><tr><th>Scale factor</th><th>fitted (nT/A)</th>"
         "<th>configured before (nT/A)</th><th>fitted − configured (ppm)</th></tr>\n";
  for (int i = 0; i < 3; ++i) {
    const std::string k = std::to_string(i);
    out << "<tr><th>s<sub>" << kAxes[i] << "</sub></th>"
        << fit_cell(fit, "/scale_nT_per_A/" + k, "/scale_sigma_nT_per_A/" + k)
        << fit_cell(fit, "/coil_before/scale_nT_per_A/" + k);
    const json* s = at_pointer(fit, "/scale_nT_per_A/" + k);
    const json* sigma = at_pointer(fit, "/scale_sigma_nT_per_A/" + k);
    const json* s0 = at_pointer(before, "/scale_nT_per_A/" + k);
    if (s && sigma && s0 && s0->get<double>() != 0.0) {
      const double configured = s0->get<double>();
      out << derived_cell((s->get<double>() / configured - 1.0) * 1e6,
                          sigma->get<double>() / configured * 1e6);
    } else {
      out << "<td class=\"num\">–</td>";
    }
    out << "</tr>\n";
  }
  out << "</table>\n<table><tr><th>Axes (merayo2000)</th><th>fitted (arcsec)</th>"
         "<th>configured before (arcsec)</th></tr>\n";
  const char* names[] = {"gamma1", "xi1", "xi2"};
  const char* labels[] = {"γ<sub>1</sub>", "ξ<sub>1</sub>", "ξ<sub>2</sub>"};
  for (int i = 0; i < 3; ++i) {
    out << "<tr><th>" << labels[i] << "</th>"
        << fit_cell(fit, std::string("/axes/") + names[i], "/axes/sigma/" + std::to_string(i));
    const json* rad = at_pointer(before, std::string("/axes/") + names[i]);
    out << (rad && rad->is_number() ? derived_cell(arcsec(rad->get<double>()))
                                    : "<td class=\"num\">–</td>")
        << "</tr>\n";
  }
  const char* deviations[] = {"d<sub>12</sub> (x, y)", "d<sub>13</sub> (x, z)",
                              "d<sub>23</sub> (y, z)"};
  for (int i = 0; i < 3; ++i) {
    const std::string k = std::to_string(i);
    out << "<tr><th>axis deviation " << deviations[i] << "</th>"
        << fit_cell(fit, "/axes/deviations_arcsec/" + k, "/axes/deviations_sigma_arcsec/" + k)
        << "<td class=\"num\">–</td></tr>\n";
  }
  out << "</table>\n<p class=\"note\">Axis deviation d<sub>ij</sub> = 90° − "
         "∠(a<sub>i</sub>, a<sub>j</sub>), positive when the axes lean together. The axes in "
         "every other convention are in section 3.</p>\n"
         "<table><tr><th>Background field</th><th>fitted (nT)</th>"
         "<th>configured before (nT)</th></tr>\n";
  for (int i = 0; i < 3; ++i) {
    const std::string k = std::to_string(i);
    out << "<tr><th>B<sub>bg," << kAxes[i] << "</sub></th>"
        << fit_cell(fit, "/background_nT/" + k, "/background_sigma_nT/" + k)
        << fit_cell(fit, "/coil_before/background_nT/" + k) << "</tr>\n";
  }
  out << "</table>\n";
  if (fit.contains("rotation_rad")) {
    out << "<table><tr><th>Rotation of the coil frame to the magnetometer's</th><th>x (arcsec)</th>"
           "<th>y (arcsec)</th><th>z (arcsec)</th></tr><tr><th>θ</th>";
    for (const auto& r : fit["rotation_rad"]) out << derived_cell(arcsec(r.get<double>()));
    out << "</tr></table>\n";
  }
  out << "<table><tr><th>Fit</th><th colspan=\"3\">value</th></tr>\n"
      << "<tr><th>points fitted</th>" << fit_cell(fit, "/points", {}, 3) << "</tr>\n";
  if (fit["residual_rms_nT"].is_array()) {
    out << "<tr><th>residual RMS x, y, z (nT)</th>";
    for (int i = 0; i < 3; ++i) out << fit_cell(fit, "/residual_rms_nT/" + std::to_string(i));
    out << "</tr>\n";
  } else {
    out << "<tr><th>residual RMS of |B| (nT)</th>" << fit_cell(fit, "/residual_rms_nT", {}, 3)
        << "</tr>\n";
  }
  for (const auto& [key, label] : {std::pair{"/sigma_nT", "robust σ of the residuals (nT)"},
                                   std::pair{"/iterations", "iterations"},
                                   std::pair{"/conditioning", "conditioning of the Jacobian"},
                                   std::pair{"/downweighted_points", "down-weighted points"}}) {
    if (at_pointer(fit, key))
      out << "<tr><th>" << label << "</th>" << fit_cell(fit, key, {}, 3) << "</tr>\n";
  }
  out << "</table>\n";
}

void sensor_result(std::ostream& out, const json& fit) {
  out << "<h2>1. Result: magnetometer calibration</h2>\n"
         "<table><tr><th></th><th>x</th><th>y</th><th>z</th><th>unit</th></tr>\n"
         "<tr><th>scale p</th>";
  for (int i = 0; i < 3; ++i)
    out << fit_cell(fit, "/p/" + std::to_string(i),
                    "/values/lower.p_sigma/values/" + std::to_string(i));
  out << "<td>nT/EU</td></tr>\n<tr><th>scale p − 1</th>";
  for (int i = 0; i < 3; ++i) {
    const json* p = at_pointer(fit, "/p/" + std::to_string(i));
    const json* s = at_pointer(fit, "/values/lower.p_sigma/values/" + std::to_string(i));
    out << (p ? derived_cell((p->get<double>() - 1.0) * 1e6,
                             s ? std::optional(s->get<double>() * 1e6) : std::nullopt)
              : "<td class=\"num\">–</td>");
  }
  out << "<td>ppm</td></tr>\n<tr><th>offset O</th>";
  for (int i = 0; i < 3; ++i)
    out << fit_cell(fit, "/offsets_EU/" + std::to_string(i),
                    "/values/offset_sigma/values/" + std::to_string(i));
  out << "<td>EU</td></tr>\n</table>\n"
         "<table><tr><th>Axes (lower representation)</th><th>γ<sub>1</sub></th>"
         "<th>ξ<sub>1</sub></th><th>ξ<sub>2</sub></th><th>unit</th></tr>\n<tr><th>fitted</th>";
  for (int i = 0; i < 3; ++i) {
    out << fit_cell(fit, "/values/lower.gamma1_xi1_xi2/values/" + std::to_string(i),
                    "/values/lower.gamma1_xi1_xi2_sigma/values/" + std::to_string(i));
  }
  out << "<td>1 (rad)</td></tr>\n<tr><th>in arcsec</th>";
  for (int i = 0; i < 3; ++i) {
    const json* v = at_pointer(fit, "/values/lower.gamma1_xi1_xi2/values/" + std::to_string(i));
    const json* s =
        at_pointer(fit, "/values/lower.gamma1_xi1_xi2_sigma/values/" + std::to_string(i));
    out << (v ? derived_cell(arcsec(v->get<double>()),
                             s ? std::optional(arcsec(s->get<double>())) : std::nullopt)
              : "<td class=\"num\">–</td>");
  }
  out << "<td>arcsec</td></tr>\n</table>\n"
         "<table><tr><th>Fit</th><th colspan=\"3\">value</th><th>unit</th></tr>\n"
      << "<tr><th>points fitted</th>" << fit_cell(fit, "/points", {}, 3) << "<td></td></tr>\n"
      << "<tr><th>residual RMS x, y, z</th>";
  for (int i = 0; i < 3; ++i) out << fit_cell(fit, "/residual_rms_EU/" + std::to_string(i));
  out << "<td>EU</td></tr>\n<tr><th>residual RMS of |B|</th>"
      << fit_cell(fit, "/scalar_residual_rms_nT", {}, 3)
      << "<td>nT</td></tr>\n<tr><th>non-orthogonality ψ</th>" << fit_cell(fit, "/psi_arcsec", {}, 3)
      << "<td>arcsec</td></tr>\n<tr><th>iterations</th>" << fit_cell(fit, "/iterations", {}, 3)
      << "<td></td></tr>\n<tr><th>down-weighted points</th>"
      << fit_cell(fit, "/downweighted_points", {}, 3)
      << "<td></td></tr>\n<tr><th>orientation observable</th><td colspan=\"3\">"
      << (fit.value("orientation_observable", false) ? "yes" : "no") << "</td><td></td></tr>\n";
  if (fit.contains("degree")) {
    out << "<tr><th>thin-shell degree</th>" << fit_cell(fit, "/degree", {}, 3) << "<td>"
        << esc(fit.value("degree_note", "")) << "</td></tr>\n";
  }
  out << "</table>\n";
}

// Every number the reply's `values` holds (each convention, with its 1σ where the reply gives
// one), three to a row: matrices row by row.
void values_table(std::ostream& out, const json& fit) {
  const json values = fit.value("values", json::object());
  out << "<h2>3. Every value the fit reports, in each convention</h2>\n"
         "<table class=\"values\">"
         "<tr><th>name</th><th>unit</th><th>1</th><th>2</th><th>3</th></tr>\n";
  for (const auto& [name, entry] : values.items()) {
    const bool is_sigma = name.size() > 6 && name.ends_with("_sigma") &&
                          values.contains(name.substr(0, name.size() - 6));
    // The covariance is a matrix of tens of entries, the down-weighted list is in section 2.
    if (is_sigma || name == "covariance" || name == "downweighted" || !entry.is_object()) continue;
    const std::size_t n = entry.value("values", json::array()).size();
    const bool has_sigma = values.contains(name + "_sigma") &&
                           values[name + "_sigma"].value("values", json::array()).size() == n;
    // json_pointer escapes a name with '/' or '~' in it (RFC 6901).
    auto values_of = [](const std::string& key) {
      return (json::json_pointer("/values") / key / "values").to_string() + "/";
    };
    const std::string base = values_of(name);
    const std::string sigma_base = values_of(name + "_sigma");
    for (std::size_t row = 0; row * 3 < n; ++row) {
      out << "<tr><td class=\"name\">" << esc(name)
          << (n > 3 ? " [row " + std::to_string(row + 1) + "]" : "") << "</td><td>"
          << esc(entry.value("unit", "")) << "</td>";
      const std::size_t columns = std::min<std::size_t>(3, n - row * 3);
      for (std::size_t c = 0; c < columns; ++c) {
        const std::string k = std::to_string(row * 3 + c);
        out << fit_cell(fit, base + k, has_sigma ? sigma_base + k : "", n == 1 ? 3 : 1);
      }
      if (n > 1) {
        for (std::size_t c = columns; c < 3; ++c) out << "<td></td>";
      }
      out << "</tr>\n";
    }
  }
  out << "</table>\n";
  if (fit.contains("covariance")) {
    const auto size = fit["covariance"].size();
    out << "<p class=\"note\">The full covariance of the fit (" << size << " × " << size
        << ") is in the reply as JSON (<code>--json</code>, or a <code>--report</code> file ending "
           "in .json).</p>\n";
  }
}

void residual_section(std::ostream& out, const json& fit, const json& sweep,
                      const std::map<long, PointFit>& fits, const Downweighting& down) {
  out << "<h2>2. Residuals</h2>\n";
  const std::string unit = residual_unit(fit);
  if (!fits.empty()) {
    out << residual_chart(fit["residuals"], "Fit residual per point", unit, down.indices);
  } else {
    out << "<p class=\"note\">This method's reply gives no residuals per point, only their RMS "
           "(section 1).</p>\n";
  }
  DirectionMap map;
  map.title = fits.empty()
                  ? "Field directions of the sweep (no residuals per point in this reply)"
                  : "Field directions of the sweep, coloured by the magnitude of the residual";
  map.value_label = "|residual| (" + unit + ")";
  if (!down.indices.empty()) map.ring_label = "down-weighted by the fit (weight < 1)";
  for (const auto& p : sweep.value("points", json::array())) {
    const auto d = direction_of(p);
    if (!d) continue;
    MapPoint m{d->latitude_deg, d->longitude_deg, std::nullopt, false};
    const long index = p.value("index", -1L);
    if (auto it = fits.find(index); it != fits.end()) m.value = magnitude(it->second.residual);
    m.ringed = down.indices.count(index) > 0;
    map.points.push_back(m);
  }
  if (!map.points.empty()) out << direction_map(map);
  out << "<p class=\"note\">Directions are those of each point's target field (latitude = "
         "asin(B<sub>z</sub>/|B|), longitude = atan2(B<sub>y</sub>, B<sub>x</sub>), coil frame). "
      << esc(down.note) << "</p>\n";
}

void measurement_section(std::ostream& out, const CertificateSources& s,
                         const std::string& magnetometer) {
  const json& sweep = s.sweep;
  const json request = sweep.value("request", json::object());
  const json points = sweep.value("points", json::array());
  out << "<h2>4. Measurement</h2>\n<table class=\"identity\">\n"
      << "<tr><th>sweep</th><td>" << esc(text_or(sweep, "sweep_id", "not in the sweep file"))
      << ", " << esc(text_or(sweep, "state", "state unknown")) << ", " << points.size()
      << " points measured of " << esc(text_or(sweep, "total", "?")) << "</td></tr>\n"
      << "<tr><th>started / ended (UTC)</th><td>" << esc(text_or(sweep, "started", "?")) << " / "
      << esc(points.empty() ? "?" : sweep_ended(points)) << " (the last point's end)</td></tr>\n"
      << "<tr><th>magnetometer</th><td>" << esc(magnetometer) << "</td></tr>\n"
      << "<tr><th>shells</th><td>"
      << esc(request.contains("shells_nT") ? list_text(request["shells_nT"], "%g") + " nT"
                                           : "not in the sweep file")
      << "</td></tr>\n<tr><th>directions</th><td>"
      << esc(directions_text(request.value("directions", json(nullptr))))
      << "</td></tr>\n<tr><th>samples averaged per point</th><td>"
      << esc(text_or(request, "samples", "?"))
      << "</td></tr>\n<tr><th>extra settling per point</th><td>"
      << esc(text_or(request, "settle_s", "?"))
      << " s</td></tr>\n<tr><th>zero-field point every</th><td>"
      << esc(text_or(request, "zero_every", "none"))
      << "</td></tr>\n<tr><th>result file (in coild's data_dir)</th><td>"
      << esc(text_or(sweep, "file", "?")) << "</td></tr>\n";
  std::vector<std::pair<double, double>> temperatures;
  for (const auto& p : points) {
    if (p.contains("temperature_C") && p["temperature_C"].is_number()) {
      temperatures.emplace_back(p.value("index", 0.0), p["temperature_C"].get<double>());
    }
  }
  double lowest = 1e300, highest = -1e300, sum = 0;
  for (const auto& [index, t] : temperatures) {
    lowest = std::min(lowest, t);
    highest = std::max(highest, t);
    sum += t;
  }
  if (!temperatures.empty()) {
    out << "<tr><th>sensor temperature</th><td>mean " << number(sum / temperatures.size(), "%.2f")
        << " °C, range " << number(lowest, "%.2f") << " … " << number(highest, "%.2f")
        << " °C over " << temperatures.size() << " points</td></tr>\n";
  } else {
    out << "<tr><th>sensor temperature</th><td>not reported by the magnetometer</td></tr>\n";
  }
  out << "</table>\n";
  // A constant temperature is said by its range; a chart shows how it changed.
  if (lowest < highest) {
    out << line_chart(
        Chart{"Sensor temperature during the sweep",
              "point index",
              {Panel{"temperature (°C)", {Series{"temperature", "#9467bd", temperatures, true}}}},
              true,
              false});
  }
}

void points_table(std::ostream& out, const json& sweep, const std::map<long, PointFit>& fits,
                  const Downweighting& down, const std::string& unit) {
  std::size_t channels = 0;
  bool weighted = false;
  for (const auto& [index, p] : fits) {
    channels = std::max(channels, p.residual.size());
    weighted = weighted || p.weight.has_value();
  }
  out << "<h2>5. Measurement points</h2>\n<table class=\"points\"><tr><th>index</th>"
         "<th>start (UTC)</th><th>end (UTC)</th><th>latitude (°)</th><th>longitude (°)</th>"
         "<th>|B| target (nT)</th><th>T (°C)</th>";
  if (channels == 1) out << "<th>residual (" << unit << ")</th>";
  for (std::size_t c = 0; channels == 3 && c < 3; ++c)
    out << "<th>r<sub>" << kAxes[c] << "</sub> (" << unit << ")</th>";
  if (weighted) out << "<th>weight</th>";
  out << "</tr>\n";
  for (const auto& p : sweep.value("points", json::array())) {
    const long index = p.value("index", -1L);
    const auto d = direction_of(p);
    out << "<tr" << (down.indices.count(index) ? " class=\"down\"" : "") << "><td class=\"num\">"
        << index << "</td><td>" << esc(time_of_day(p.value("t_start", ""))) << "</td><td>"
        << esc(time_of_day(p.value("t_end", ""))) << "</td>";
    if (d) {
      out << "<td class=\"num\">" << number(d->latitude_deg, "%.2f") << "</td><td class=\"num\">"
          << number(d->longitude_deg, "%.2f") << "</td><td class=\"num\">"
          << number(d->magnitude_nT, "%.1f") << "</td>";
    } else {
      out << "<td colspan=\"3\">zero-field point</td>";
    }
    out << "<td class=\"num\">"
        << (p.contains("temperature_C") && p["temperature_C"].is_number()
                ? number(p["temperature_C"].get<double>(), "%.2f")
                : "–")
        << "</td>";
    const auto it = fits.find(index);
    for (std::size_t c = 0; c < channels; ++c) {
      out << "<td class=\"num\">"
          << (it != fits.end() && c < it->second.residual.size()
                  ? number(it->second.residual[c], "%.4f")
                  : "–")
          << "</td>";
    }
    if (weighted) {
      out << "<td class=\"num\">"
          << (it != fits.end() && it->second.weight ? number(*it->second.weight, "%.3f") : "–")
          << "</td>";
    }
    out << "</tr>\n";
  }
  out << "</table>\n";
}

constexpr const char* kStyle = R"(
body { margin: 0; background: #e4e7eb; color: #1b1f24;
       font: 13px/1.4 "DejaVu Sans", "Helvetica", sans-serif; }
.page { max-width: 1060px; margin: 20px auto; background: #fff; padding: 30px 44px 40px;
        border-top: 8px solid #1f3a5f; box-shadow: 0 1px 6px rgba(0, 0, 0, .25); }
.head { display: flex; justify-content: space-between; align-items: flex-end; gap: 24px;
        border-bottom: 2px solid #1f3a5f; padding-bottom: 10px; }
.issuer { font-size: 12px; color: #4a5563; text-transform: uppercase; letter-spacing: .08em; }
h1 { margin: 2px 0 0; font-size: 28px; color: #1f3a5f; letter-spacing: .03em; }
.subtitle { margin: 4px 0 0; font-size: 15px; }
.number { text-align: right; font-size: 12px; color: #4a5563; }
.number b { display: block; font: 600 15px "DejaVu Sans Mono", monospace; color: #1b1f24; }
h2 { margin: 24px 0 8px; padding-bottom: 3px; font-size: 15px; color: #1f3a5f;
     border-bottom: 1px solid #c5cdd8; }
table { width: 100%; border-collapse: collapse; margin: 6px 0 10px; }
th, td { border: 1px solid #c5cdd8; padding: 3px 8px; text-align: left; vertical-align: top; }
th { background: #eef2f7; font-weight: 600; }
td.num { text-align: right; font-family: "DejaVu Sans Mono", monospace; }
td.name { font-family: "DejaVu Sans Mono", monospace; font-size: 12px; }
table.identity th { width: 30%; }
table.points { font-size: 11px; }
table.points tr.down td { background: #fff3d6; }
.note { font-size: 12px; color: #3d4652; margin: 4px 0 10px; }
svg { display: block; width: 100%; height: auto; margin: 6px 0; }
.statement { margin-top: 22px; padding: 10px 14px; background: #f6f8fa;
             border-left: 4px solid #1f3a5f; font-size: 12px; }
.warnings { margin: 14px 0; padding: 6px 14px; background: #fff3d6; border-left: 4px solid #b35c00; }
.warnings h2 { margin-top: 4px; color: #b35c00; border: 0; }
.signatures { display: grid; grid-template-columns: repeat(3, 1fr); gap: 36px; margin-top: 48px; }
.signatures div { border-top: 1px solid #1b1f24; padding-top: 4px; font-size: 12px; }
@media print { body { background: #fff; } .page { margin: 0; max-width: none; box-shadow: none; } }
)";

}  // namespace

std::string residual_chart(const json& residuals, const std::string& title, const std::string& unit,
                           const std::set<long>& downweighted) {
  const char* colors[] = {"#d62728", "#2ca02c", "#1f77b4"};
  const char* names[] = {"r_x", "r_y", "r_z"};
  std::size_t channels = 0;
  for (const auto& r : residuals) {
    if (r.is_array() && r.size() >= 2)
      channels = std::max(channels, std::min<std::size_t>(r.size() - 1, 3));
  }
  Panel panel{"residual (" + unit + ")", {}};
  for (std::size_t c = 0; c < channels; ++c) {
    Series s{channels == 1 ? "|B| residual" : names[c], colors[c], {}, true, false};
    for (const auto& r : residuals) {
      if (r.is_array() && r.size() > c + 1 && r[c + 1].is_number()) {
        s.points.emplace_back(r[0].get<double>(), r[c + 1].get<double>());
      }
    }
    panel.series.push_back(std::move(s));
  }
  if (!downweighted.empty()) {
    // A ring on each channel's residual of a down-weighted point.
    Series rings{"weight < 1", "#000", {}, false, false, true};
    for (const auto& r : residuals) {
      if (!r.is_array() || r.empty() || !downweighted.count(r[0].get<long>())) continue;
      for (std::size_t c = 1; c < r.size(); ++c) {
        if (r[c].is_number()) rings.points.emplace_back(r[0].get<double>(), r[c].get<double>());
      }
    }
    panel.series.push_back(std::move(rings));
  }
  return line_chart(Chart{title, "point index", {panel}, true});
}

bool is_html_report(const std::string& path) {
  return path.ends_with(".html") || path.ends_with(".htm");
}

std::string certificate_html(const CertificateSources& s) {
  const json& fit = s.fit;
  const std::string method = fit.value("method", "?");
  const bool coil = is_coil_fit(fit);
  const std::string magnetometer =
      fit.contains("magnetometer")
          ? fit.value("magnetometer", "")
          : s.sweep.value("request", json::object()).value("magnetometer", "");
  const json& sensor = device(s.status, magnetometer);
  const std::string identity = sensor.contains("identity") && sensor["identity"].is_string()
                                   ? sensor["identity"].get<std::string>()
                                   : "not reported";
  const std::string number_text =
      coil ? fit.value("calibration_id", "?")
           : "sweep " + text_or(s.sweep, "sweep_id", "?") + ", " + method + " fit";
  const auto fits = point_fits(fit);
  const Downweighting down = downweighting(fit, fits);

  std::ostringstream out;
  out << "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
         "<title>Calibration certificate "
      << esc(number_text) << "</title>\n<style>" << kStyle
      << "</style>\n</head>\n<body>\n<div class=\"page\">\n"
      << "<div class=\"head\"><div><div class=\"issuer\">Magnetic coil facility · coild "
      << esc(text_or(s.hello, "version", "?"))
      << "</div>\n<h1>Calibration certificate</h1>\n<p class=\"subtitle\">"
      << (coil ? "Three-axis coil system, calibrated with the " + esc(method) + " method"
               : "Magnetometer " + esc(magnetometer) + ", calibrated with the " + esc(method) +
                     " method")
      << "</p></div>\n<div class=\"number\">certificate<b>" << esc(number_text) << "</b>issued "
      << esc(s.issued) << "</div></div>\n";

  std::string source_list;
  for (const auto& d : s.status.value("devices", json::array())) {
    if (d.value("kind", "") != "current_source") continue;
    source_list += (source_list.empty() ? "" : ", ") + d.value("name", "");
  }
  out << "<table class=\"identity\">\n<tr><th>item calibrated</th><td>";
  if (coil) {
    out << "the facility's three-axis coil"
        << (source_list.empty() ? "" : ", driven by the current sources " + esc(source_list));
  } else {
    out << "magnetometer <b>" << esc(magnetometer) << "</b>, identity “" << esc(identity) << "”";
  }
  out << "</td></tr>\n<tr><th>measured with</th><td>";
  if (coil) {
    out << (method == "coil-scalar" ? "scalar" : "calibrated vector") << " magnetometer <b>"
        << esc(magnetometer) << "</b>, identity “" << esc(identity) << "”";
  } else {
    const json& c = s.coil;
    out << "the facility's coil as modelled in coild at the fit: scales "
        << esc(c.contains("scale_nT_per_A") ? list_text(c["scale_nT_per_A"], "%.6g") : "?")
        << " nT/A, axes γ<sub>1</sub>, ξ<sub>1</sub>, ξ<sub>2</sub> = ";
    if (c.contains("gamma1")) {
      out << number(arcsec(c["gamma1"].get<double>()), "%.3f") << ", "
          << number(arcsec(c["xi1"].get<double>()), "%.3f") << ", "
          << number(arcsec(c["xi2"].get<double>()), "%.3f") << " arcsec";
    } else {
      out << "?";
    }
  }
  out << "</td></tr>\n<tr><th>method</th><td><b>" << esc(method)
      << "</b>: " << esc(method_description(method)) << "</td></tr>\n<tr><th>sweep</th><td>"
      << esc(text_or(s.sweep, "sweep_id", "?")) << ", started "
      << esc(text_or(s.sweep, "started", "?")) << " UTC</td></tr>\n<tr><th>coild</th><td>"
      << esc(text_or(s.hello, "server", "coild")) << " " << esc(text_or(s.hello, "version", "?"))
      << " (API " << esc(text_or(s.hello, "api_version", "?")) << ") at " << esc(s.daemon)
      << "</td></tr>\n"
      << "<tr><th>configuration</th><td>"
      << esc(text_or(s.coil, "config_source", "?")) << ", hash <code>"
      << esc(text_or(s.coil, "config_hash", "?")) << "</code></td></tr>\n";
  if (coil) {
    out << "<tr><th>calibration id</th><td><code>" << esc(fit.value("calibration_id", "?"))
        << "</code>, kept by coild; applied with <code>coilctl coil apply "
        << esc(fit.value("calibration_id", "?")) << "</code></td></tr>\n";
  }
  out << "</table>\n";
  // What the fit itself says its numbers cannot be trusted for (issue 28), before the numbers.
  if (const json w = fit.value("warnings", json::array()); w.is_array() && !w.empty()) {
    out << "<div class=\"warnings\"><h2>Warnings</h2><ul>\n";
    for (const json& item : w) {
      if (item.is_string()) out << "<li>" << esc(item.get<std::string>()) << "</li>\n";
    }
    out << "</ul></div>\n";
  }

  if (coil)
    coil_result(out, fit);
  else
    sensor_result(out, fit);
  residual_section(out, fit, s.sweep, fits, down);
  values_table(out, fit);
  measurement_section(out, s, magnetometer + " (" + identity + ")");
  points_table(out, s.sweep, fits, down, residual_unit(fit));

  out << "<div class=\"statement\">Uncertainties are standard uncertainties (1σ, coverage "
         "factor k = 1) from the fit's covariance, that is the scatter of the residuals propagated "
         "through the model. They do not include the uncertainty of the reference ("
      << (coil ? "the magnetometer's own calibration" : "the facility's coil model")
      << "), of the current read-back, or of the field's homogeneity over the sensor; a full "
         "uncertainty budget adds those.</div>\n<div class=\"signatures\">"
         "<div>Measured by (name, signature, date)</div>"
         "<div>Checked by (name, signature, date)</div>"
         "<div>Approved for issue (name, signature, date)</div></div>\n"
         "</div>\n</body>\n</html>\n";
  return out.str();
}

void write_report(const std::string& path, Client& client, const std::string& daemon,
                  const json& fit, const json& sweep) {
  if (!is_html_report(path)) {
    write_file(path, fit.dump(2) + "\n");
    return;
  }
  std::time_t now = std::time(nullptr);
  char issued[32];
  std::strftime(issued, sizeof issued, "%Y-%m-%dT%H:%M:%SZ", std::gmtime(&now));
  const CertificateSources sources{
      fit,    sweep, client.hello(), client.call("facility.status"), client.call("coil.describe"),
      daemon, issued};
  write_file(path, certificate_html(sources));
}

}  // namespace coil::coilctl
