// Kepler orbits, Earth rotation and the frames a field along an orbit is expressed in
// (MATH.md §8.2–8.3).
#pragma once

#include "coil/model/types.hpp"

namespace coil::model {

/// The Earth's gravitational parameter GM (km³/s²): the WGS84 value, as
/// GeographicLib::Constants::WGS84_GM() (3.986004418e14 m³/s²).
inline constexpr double kEarthMu_km3_s2 = 398600.4418;
/// The WGS84 equatorial radius R_E (km).
inline constexpr double kEarthEquatorialRadius_km = 6378.137;
/// The Earth's J2 (dimensionless): the EGM96 / JGM-3 value, with R_E as its reference radius.
inline constexpr double kEarthJ2 = 1.08262668e-3;

/// Osculating Kepler elements at the epoch; angles in rad.
struct KeplerElements {
  /// Semi-major axis (km), > R_E.
  double a_km;
  /// Eccentricity, in [0, 1).
  double e;
  double inclination_rad;
  /// Right ascension of the ascending node.
  double raan_rad;
  double arg_perigee_rad;
  double mean_anomaly_rad;
};

/// A position and velocity in ECI: equatorial, of date (z = the Earth's rotation axis, x = the
/// equinox of date; precession and nutation are not modelled).
struct OrbitState {
  Vec3 position_km;
  Vec3 velocity_km_s;
};

/// The two-body period 2π√(a³/μ) in s. Throws ModelError for a ≤ 0 or non-finite a.
double orbital_period_s(double a_km);

/// The eccentric anomaly E (rad) solving Kepler's equation M = E − e sin E, by Newton's method
/// from Danby's start E₀ = M + 0.85 e sign(sin M), converged to machine precision for
/// 0 ≤ e < 1. E is in the same turn as M (E − M ∈ [−e, e]). Throws ModelError for e outside
/// [0, 1) or non-finite input.
double eccentric_anomaly(double mean_anomaly_rad, double e);

/// Two-body Kepler propagation dt_s after the epoch. With `j2`, the secular J2 drift of the
/// RAAN, argument of perigee and mean anomaly (p = a(1 − e²), n = √(μ/a³)):
///   dΩ/dt = −(3/2) n J2 (R_E/p)² cos i,  dω/dt = (3/4) n J2 (R_E/p)² (5 cos² i − 1),
///   dM/dt = n [1 + (3/4) J2 (R_E/p)² √(1 − e²) (3 cos² i − 1)];
/// the velocity is then the two-body velocity on the drifted ellipse (the drift's own share,
/// of order J2·|v|, is left out). Throws ModelError for a ≤ R_E, e outside [0, 1) or non-finite
/// input; a perigee below the surface is not refused.
OrbitState propagate(const KeplerElements& at_epoch, double dt_s, bool j2);

/// Greenwich mean sidereal angle (IAU 1982 GMST, rad, in [0, 2π)) at a UTC instant (s since
/// 1970-01-01T00:00:00Z), taking UT1 = UTC (|UT1 − UTC| < 0.9 s, < 4e-3° of Earth rotation).
/// Throws ModelError for a non-finite time.
double gmst_rad(double unix_time_s);

/// Rotation ECI → ECEF about z by GMST: v_ecef = eci_to_ecef(t) · v_eci (polar motion and the
/// equation of the equinoxes neglected). Throws ModelError for a non-finite time.
Mat3 eci_to_ecef(double unix_time_s);

/// Rows are the LVLH axes in ECI: x completes the triad, x = y × z (≈ along-track, exactly so
/// on a circular orbit), y = −orbit normal (−h/|h|, h = r × v), z = nadir (−r/|r|) (CCSDS
/// convention). v_lvlh = eci_to_lvlh(s) · v_eci. Throws ModelError for a zero or non-finite
/// position, or a velocity parallel to it (no orbit plane).
Mat3 eci_to_lvlh(const OrbitState& state);

/// Rows are geocentric north, east, down in ECEF at an ECEF position: −θ̂, φ̂, −r̂, the
/// spherical unit vectors at its colatitude θ and longitude φ (φ = 0 on the z axis).
/// v_ned = ecef_to_ned(r) · v_ecef. Throws ModelError for a zero or non-finite position.
Mat3 ecef_to_ned(const Vec3& position_ecef_km);

/// The rotation from ECEF into geodetic (WGS84) north, east, down at an ECEF position (km):
/// north and down along the ellipsoid's normal through the point, as geodetic calculators and
/// published IGRF values give them (GeographicLib's Geocentric::WGS84 local frame). It differs
/// from ecef_to_ned by the angle between the geodetic and geocentric latitudes (0.19° at 45°
/// on the ground). Throws ModelError for a non-finite position or the Earth's centre.
Mat3 ecef_to_ned_geodetic(const Vec3& position_ecef_km);

}  // namespace coil::model
