// The International Geomagnetic Reference Field: the Earth's main field from the IAGA table of
// Gauss coefficients (MATH.md §8.1).
#pragma once

#include <string_view>
#include <vector>

#include "coil/model/types.hpp"

namespace coil::model {

/// A main-field model of the IAGA table form: Gauss coefficients per 5-year epoch plus the
/// secular variation after the last. The potential is V = a Σ_n (a/r)^(n+1) Σ_m (g_nm cos mφ +
/// h_nm sin mφ) P_nm(cos θ), Schmidt semi-normalised P_nm without the Condon–Shortley phase,
/// a = 6371.2 km, and B = −∇V. Between epochs the coefficients are interpolated linearly; after
/// the last, extrapolated with the secular variation. Immutable value type; all members are
/// safe to call concurrently.
class Igrf {
 public:
  /// Parses the IAGA coefficient table text (igrf14coeffs.txt format: '#' comments, the
  /// "c/s deg ord" and "g/h n m <epochs> <SV label>" header lines, then one "g|h n m <value per
  /// epoch> <SV>" line per coefficient, every g_nm and h_nm up to the highest degree exactly
  /// once). Throws ModelError naming the line on malformed input.
  static Igrf parse(std::string_view table);

  /// IGRF-14 (IAGA Working Group V-MOD, CC BY 4.0; model/data/README.md), from the table
  /// embedded at build time (parsed once, thread-safe static).
  static const Igrf& igrf14();

  /// The first epoch, as a decimal year (1900.0 for IGRF-14).
  double first_year() const;
  /// The last epoch plus the 5 years its secular variation covers (2030.0 for IGRF-14).
  double last_year() const;
  /// The highest degree n in the table (13 for IGRF-14; the epochs before 2000 are given to
  /// degree 10 and their higher coefficients are zero).
  int max_degree() const;

  /// Geocentric spherical components (B_r, B_θ, B_φ) in nT at radius r_km, colatitude
  /// θ ∈ [0, π] and east longitude φ (rad), at a decimal year. B_θ points south, B_φ east.
  /// Throws ModelError outside [first_year, last_year], for r_km ≤ 0 or non-finite input.
  Vec3 field_spherical(double decimal_year, double r_km, double colatitude_rad,
                       double longitude_rad) const;

  /// Field in ECEF cartesian components (nT) at an ECEF position in km. Throws ModelError
  /// outside [first_year, last_year], at the origin or for non-finite input.
  Vec3 field_ecef(double decimal_year, const Vec3& position_ecef_km) const;

  /// X north, Y east, Z down in the geodetic (WGS84) local frame, nT, at geodetic latitude
  /// ∈ [−90, 90] and longitude (deg) and height above the ellipsoid (km): the components the
  /// published IGRF test values and calculators give. Throws ModelError as field_ecef does and
  /// for a latitude outside [−90, 90].
  Vec3 field_geodetic(double decimal_year, double latitude_deg, double longitude_deg,
                      double height_km) const;

 private:
  /// The coefficients at one epoch and their rate of change (nT/yr) up to the next one (the
  /// secular variation after the last), in GeographicLib's column-major layouts: g_nm at
  /// m·N − m(m−1)/2 + n (from g_00 = 0), h_nm at the same index less N + 1 (from h_11).
  struct Epoch {
    double year;
    std::vector<double> g, h, g_rate, h_rate;
  };

  Igrf(std::vector<Epoch> epochs, int max_degree);

  /// The epoch whose interval holds `decimal_year`; ModelError outside the model's span.
  const Epoch& epoch_for(double decimal_year) const;

  std::vector<Epoch> epochs_;
  int max_degree_;
};

/// Decimal year of a UTC instant (seconds since 1970-01-01T00:00:00Z, leap seconds not
/// counted, as in Unix time): year + (day of year − 1 + fraction of day) / days in year, the
/// IGRF convention. Throws ModelError for a non-finite time or one outside the years 1..9999.
double decimal_year(double unix_time_s);

}  // namespace coil::model
