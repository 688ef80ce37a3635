// The IGRF main field: the IAGA table, coefficient interpolation, and the synthesis by
// GeographicLib's Clenshaw sums (MATH.md §8.1).
#include "coil/model/igrf.hpp"

#include <GeographicLib/Geocentric.hpp>
#include <GeographicLib/SphericalHarmonic.hpp>
#include <algorithm>
#include <charconv>
#include <chrono>
#include <cmath>
#include <map>
#include <numbers>
#include <string>
#include <tuple>
#include <utility>

#include "checks.hpp"
#include "igrf14_table.hpp"

namespace coil::model {
namespace {

using detail::require_finite;
using detail::str;

/// The reference radius a of the IGRF (km): the mean Earth radius the IAGA tables assume.
constexpr double kIgrfRadius_km = 6371.2;
/// The secular variation of the last epoch predicts this many years ahead (IAGA convention).
constexpr double kIgrfSvYears = 5.0;
/// A bound far above any published main-field model (IGRF: 13), so a corrupt degree cannot
/// ask for a huge allocation.
constexpr int kIgrfTableMaxDegree = 100;

/// Index of g_nm in GeographicLib's column-major layout for degree `max_n`.
std::size_t cosine_index(int n, int m, int max_n) {
  return static_cast<std::size_t>(m * max_n - m * (m - 1) / 2 + n);
}

/// Index of h_nm (m ≥ 1): the cosine layout without its m = 0 column.
std::size_t sine_index(int n, int m, int max_n) {
  return cosine_index(n, m, max_n) - static_cast<std::size_t>(max_n + 1);
}

std::vector<std::string_view> split_words(std::string_view line) {
  std::vector<std::string_view> words;
  std::size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && (line[i] == ' ' || line[i] == '\t')) ++i;
    const std::size_t start = i;
    while (i < line.size() && line[i] != ' ' && line[i] != '\t') ++i;
    if (i > start) words.push_back(line.substr(start, i - start));
  }
  return words;
}

/// Reads a whole word as a T (int or double); false if it is not one.
template <typename T>
bool read_number(std::string_view word, T& out) {
  const char* end = word.data() + word.size();
  const auto [ptr, ec] = std::from_chars(word.data(), end, out);
  return ec == std::errc() && ptr == end;
}

[[noreturn]] void table_error(int line, const std::string& what) {
  throw ModelError("IGRF table line " + std::to_string(line) + ": " + what);
}

/// One coefficient line's values, keyed by (g|h, n, m).
using CoefficientKey = std::tuple<char, int, int>;

}  // namespace

Igrf::Igrf(std::vector<Epoch> epochs, int max_degree)
    : epochs_(std::move(epochs)), max_degree_(max_degree) {}

Igrf Igrf::parse(std::string_view table) {
  std::vector<double> years;
  std::map<CoefficientKey, std::vector<double>> values;
  int max_n = 0;
  int line_no = 0;
  std::size_t pos = 0;
  while (pos < table.size()) {
    std::size_t eol = table.find('\n', pos);
    if (eol == std::string_view::npos) eol = table.size();
    std::string_view line = table.substr(pos, eol - pos);
    pos = eol + 1;
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    const std::vector<std::string_view> words = split_words(line);
    if (words.empty() || words[0].front() == '#' || words[0] == "c/s") continue;
    const auto fail = [line_no](const std::string& what) { table_error(line_no, what); };

    if (words[0] == "g/h") {
      // "g/h n m 1900.0 … 2025.0 2025-30": the epochs, then the label of the SV column.
      if (!years.empty()) fail("a second 'g/h n m' epoch header");
      if (words.size() < 5 || words[1] != "n" || words[2] != "m") {
        fail("expected 'g/h n m', at least one epoch and the SV column's label");
      }
      for (std::size_t i = 3; i + 1 < words.size(); ++i) {
        double year = 0.0;
        if (!read_number(words[i], year) || !std::isfinite(year)) {
          fail("epoch '" + std::string(words[i]) + "' is not a number");
        }
        if (!years.empty() && !(year > years.back())) {
          fail("epoch " + str(year) + " does not follow " + str(years.back()));
        }
        years.push_back(year);
      }
      continue;
    }

    if (words[0] != "g" && words[0] != "h") {
      fail("expected a 'g' or 'h' coefficient line, got '" + std::string(words[0]) + "'");
    }
    if (years.empty()) fail("coefficient line before the 'g/h n m' epoch header");
    int n = 0;
    int m = 0;
    if (words.size() < 3 || !read_number(words[1], n) || !read_number(words[2], m)) {
      fail("expected '" + std::string(words[0]) + " <degree n> <order m>'");
    }
    const char kind = words[0][0];
    if (n < 1 || n > kIgrfTableMaxDegree || m < 0 || m > n || (kind == 'h' && m == 0)) {
      fail("no coefficient " + std::string(words[0]) + " " + std::to_string(n) + " " +
           std::to_string(m) + " (need 1 ≤ n ≤ " + std::to_string(kIgrfTableMaxDegree) +
           ", 0 ≤ m ≤ n, m ≥ 1 for h)");
    }
    const std::size_t want = years.size() + 1;
    if (words.size() - 3 != want) {
      fail("expected " + std::to_string(want) + " values (" + std::to_string(years.size()) +
           " epochs and the SV), got " + std::to_string(words.size() - 3));
    }
    std::vector<double> row(want);
    for (std::size_t i = 0; i < want; ++i) {
      if (!read_number(words[3 + i], row[i]) || !std::isfinite(row[i])) {
        fail("value '" + std::string(words[3 + i]) + "' is not a number");
      }
    }
    if (!values.emplace(CoefficientKey{kind, n, m}, std::move(row)).second) {
      fail("a second " + std::string(words[0]) + " " + std::to_string(n) + " " + std::to_string(m) +
           " line");
    }
    max_n = std::max(max_n, n);
  }
  if (years.empty()) throw ModelError("IGRF table has no 'g/h n m' epoch header");
  if (values.empty()) throw ModelError("IGRF table has no coefficient lines");

  const std::size_t cosines = static_cast<std::size_t>((max_n + 1) * (max_n + 2) / 2);
  const std::size_t sines = static_cast<std::size_t>(max_n * (max_n + 1) / 2);
  std::vector<Epoch> epochs(years.size());
  for (std::size_t k = 0; k < years.size(); ++k) {
    epochs[k] = Epoch{years[k], std::vector<double>(cosines, 0.0), std::vector<double>(sines, 0.0),
                      std::vector<double>(cosines, 0.0), std::vector<double>(sines, 0.0)};
  }
  const std::size_t last = years.size() - 1;
  for (int n = 1; n <= max_n; ++n) {
    for (int m = 0; m <= n; ++m) {
      for (const char kind : {'g', 'h'}) {
        if (kind == 'h' && m == 0) continue;
        const auto found = values.find(CoefficientKey{kind, n, m});
        if (found == values.end()) {
          throw ModelError(std::string("IGRF table has no '") + kind + " " + std::to_string(n) +
                           " " + std::to_string(m) + "' line; degree " + std::to_string(max_n) +
                           " needs every g_nm and h_nm up to it");
        }
        const std::vector<double>& row = found->second;
        const std::size_t at = kind == 'g' ? cosine_index(n, m, max_n) : sine_index(n, m, max_n);
        for (std::size_t k = 0; k < years.size(); ++k) {
          Epoch& e = epochs[k];
          // The rate to the next epoch; after the last, the table's SV column (nT/yr).
          const double rate =
              k < last ? (row[k + 1] - row[k]) / (years[k + 1] - years[k]) : row[last + 1];
          (kind == 'g' ? e.g : e.h)[at] = row[k];
          (kind == 'g' ? e.g_rate : e.h_rate)[at] = rate;
        }
      }
    }
  }
  return Igrf(std::move(epochs), max_n);
}

const Igrf& Igrf::igrf14() {
  static const Igrf model = parse(detail::igrf14_table());
  return model;
}

double Igrf::first_year() const { return epochs_.front().year; }

double Igrf::last_year() const { return epochs_.back().year + kIgrfSvYears; }

int Igrf::max_degree() const { return max_degree_; }

const Igrf::Epoch& Igrf::epoch_for(double decimal_year) const {
  require_finite(decimal_year, "IGRF decimal year");
  if (decimal_year < first_year() || decimal_year > last_year()) {
    throw ModelError("IGRF: year " + str(decimal_year) + " is outside the model's span [" +
                     str(first_year()) + ", " + str(last_year()) + "]");
  }
  // The last epoch whose year is ≤ decimal_year (the first at first_year()).
  const auto next = std::upper_bound(epochs_.begin(), epochs_.end(), decimal_year,
                                     [](double year, const Epoch& e) { return year < e.year; });
  return *std::prev(next);
}

Vec3 Igrf::field_ecef(double decimal_year, const Vec3& position_ecef_km) const {
  require_finite(position_ecef_km, "IGRF position (ECEF, km)");
  if (position_ecef_km.isZero(0.0)) throw ModelError("IGRF position is the Earth's centre");
  const Epoch& e = epoch_for(decimal_year);
  const double dt = decimal_year - e.year;
  std::vector<double> g(e.g.size());
  std::vector<double> h(e.h.size());
  for (std::size_t i = 0; i < g.size(); ++i) g[i] = e.g[i] + dt * e.g_rate[i];
  for (std::size_t i = 0; i < h.size(); ++i) h[i] = e.h[i] + dt * e.h_rate[i];
  // GeographicLib sums S = Σ (a/r)^(n+1) Σ (C cos mλ + S sin mλ) P_nm with C = g, S = h, so
  // V = a·S and B = −a ∇S, the scaling GeographicLib's own MagneticModel applies.
  const GeographicLib::SphericalHarmonic sum(g, h, max_degree_, kIgrfRadius_km,
                                             GeographicLib::SphericalHarmonic::SCHMIDT);
  double gx = 0.0;
  double gy = 0.0;
  double gz = 0.0;
  sum(position_ecef_km.x(), position_ecef_km.y(), position_ecef_km.z(), gx, gy, gz);
  return -kIgrfRadius_km * Vec3(gx, gy, gz);
}

Vec3 Igrf::field_spherical(double decimal_year, double r_km, double colatitude_rad,
                           double longitude_rad) const {
  require_finite(r_km, "IGRF radius (km)");
  require_finite(colatitude_rad, "IGRF colatitude (rad)");
  require_finite(longitude_rad, "IGRF longitude (rad)");
  if (!(r_km > 0.0)) throw ModelError("IGRF radius must be > 0 km, got " + str(r_km));
  if (colatitude_rad < 0.0 || colatitude_rad > std::numbers::pi) {
    throw ModelError("IGRF colatitude must be in [0, π] rad, got " + str(colatitude_rad));
  }
  const double st = std::sin(colatitude_rad);
  const double ct = std::cos(colatitude_rad);
  const double sp = std::sin(longitude_rad);
  const double cp = std::cos(longitude_rad);
  const Vec3 r_hat(st * cp, st * sp, ct);
  const Vec3 theta_hat(ct * cp, ct * sp, -st);
  const Vec3 phi_hat(-sp, cp, 0.0);
  const Vec3 b = field_ecef(decimal_year, r_km * r_hat);
  return {b.dot(r_hat), b.dot(theta_hat), b.dot(phi_hat)};
}

Vec3 Igrf::field_geodetic(double decimal_year, double latitude_deg, double longitude_deg,
                          double height_km) const {
  require_finite(latitude_deg, "IGRF latitude (deg)");
  require_finite(longitude_deg, "IGRF longitude (deg)");
  require_finite(height_km, "IGRF height (km)");
  if (std::abs(latitude_deg) > 90.0) {
    throw ModelError("IGRF latitude must be in [-90, 90] deg, got " + str(latitude_deg));
  }
  // GeographicLib's WGS84 works in metres. M's columns are the local east, north and up unit
  // vectors in ECEF (row-major), so Mᵀ takes ECEF components to east, north, up.
  double x_m = 0.0;
  double y_m = 0.0;
  double z_m = 0.0;
  std::vector<double> m(9);  // M, 3×3 row-major
  GeographicLib::Geocentric::WGS84().Forward(latitude_deg, longitude_deg, height_km * 1e3, x_m, y_m,
                                             z_m, m);
  const Vec3 b = field_ecef(decimal_year, Vec3(x_m, y_m, z_m) / 1e3);
  const Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> enu_to_ecef(m.data());
  const Vec3 enu = enu_to_ecef.transpose() * b;
  return {enu.y(), enu.x(), -enu.z()};
}

double decimal_year(double unix_time_s) {
  require_finite(unix_time_s, "UTC time (s since 1970)");
  // 0001-01-01T00:00:00Z and 10000-01-01T00:00:00Z.
  constexpr double kFirst_s = -62135596800.0;
  constexpr double kEnd_s = 253402300800.0;
  if (unix_time_s < kFirst_s || unix_time_s >= kEnd_s) {
    throw ModelError("UTC time " + str(unix_time_s) + " s is outside the years 1..9999");
  }
  constexpr double kDay_s = 86400.0;
  double days = std::floor(unix_time_s / kDay_s);
  double second_of_day = unix_time_s - days * kDay_s;
  // The quotient may round across a day boundary; put the remainder back in [0, 1 day).
  if (second_of_day < 0.0) {
    days -= 1.0;
    second_of_day += kDay_s;
  } else if (second_of_day >= kDay_s) {
    days += 1.0;
    second_of_day -= kDay_s;
  }
  using namespace std::chrono;
  const sys_days day{std::chrono::days{static_cast<long long>(days)}};
  const year_month_day date{day};
  const sys_days new_year{date.year() / January / 1};
  const double day_of_year = static_cast<double>((day - new_year).count());
  const double days_in_year = date.year().is_leap() ? 366.0 : 365.0;
  return static_cast<int>(date.year()) + (day_of_year + second_of_day / kDay_s) / days_in_year;
}

}  // namespace coil::model
