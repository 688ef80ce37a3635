// Kepler propagation with the secular J2 drift, GMST and the orbit frames (MATH.md §8.2–8.3).
#include "coil/model/orbit.hpp"

#include <Eigen/Geometry>
#include <GeographicLib/Geocentric.hpp>
#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <vector>

#include "checks.hpp"

namespace coil::model {
namespace {

using detail::require_finite;
using detail::str;

void require_eccentricity(double e) {
  require_finite(e, "orbit eccentricity");
  if (!(e >= 0.0 && e < 1.0)) {
    throw ModelError("orbit eccentricity must be in [0, 1) (an ellipse), got " + str(e));
  }
}

/// 2000-01-01T12:00:00 UTC (J2000.0) in Unix seconds.
constexpr double kJ2000_unix_s = 946728000.0;

}  // namespace

double orbital_period_s(double a_km) {
  require_finite(a_km, "orbit semi-major axis (km)");
  if (!(a_km > 0.0)) throw ModelError("orbit semi-major axis must be > 0 km, got " + str(a_km));
  return 2.0 * std::numbers::pi * std::sqrt(a_km * a_km * a_km / kEarthMu_km3_s2);
}

double eccentric_anomaly(double mean_anomaly_rad, double e) {
  require_finite(mean_anomaly_rad, "mean anomaly (rad)");
  require_eccentricity(e);
  // Solve in the turn M ∈ [−π, π], where Danby's start makes Newton converge for every e < 1,
  // then add the whole turns back.
  const double m = std::remainder(mean_anomaly_rad, 2.0 * std::numbers::pi);
  double ecc = m + 0.85 * e * (std::sin(m) < 0.0 ? -1.0 : 1.0);
  constexpr double kEps = std::numeric_limits<double>::epsilon();
  // Newton converges quadratically; 50 steps are far more than any e < 1 needs from this start.
  for (int iter = 0; iter < 50; ++iter) {
    const double step = (ecc - e * std::sin(ecc) - m) / (1.0 - e * std::cos(ecc));
    ecc -= step;
    if (std::abs(step) <= 4.0 * kEps * std::max(1.0, std::abs(ecc))) break;
  }
  return ecc + (mean_anomaly_rad - m);
}

OrbitState propagate(const KeplerElements& at_epoch, double dt_s, bool j2) {
  const KeplerElements& k = at_epoch;
  require_finite(k.a_km, "orbit semi-major axis (km)");
  require_finite(k.inclination_rad, "orbit inclination (rad)");
  require_finite(k.raan_rad, "orbit RAAN (rad)");
  require_finite(k.arg_perigee_rad, "orbit argument of perigee (rad)");
  require_finite(k.mean_anomaly_rad, "orbit mean anomaly (rad)");
  require_finite(dt_s, "orbit propagation time (s)");
  require_eccentricity(k.e);
  if (!(k.a_km > kEarthEquatorialRadius_km)) {
    throw ModelError("orbit semi-major axis must exceed the Earth's radius " +
                     str(kEarthEquatorialRadius_km) + " km, got " + str(k.a_km) + " km");
  }
  const double n = std::sqrt(kEarthMu_km3_s2 / (k.a_km * k.a_km * k.a_km));
  const double b = std::sqrt(1.0 - k.e * k.e);
  double raan = k.raan_rad;
  double arg_perigee = k.arg_perigee_rad;
  double mean_motion = n;
  if (j2) {
    const double p = k.a_km * b * b;
    const double j2_r2 =
        kEarthJ2 * (kEarthEquatorialRadius_km / p) * (kEarthEquatorialRadius_km / p);
    const double c = std::cos(k.inclination_rad);
    raan += -1.5 * n * j2_r2 * c * dt_s;
    arg_perigee += 0.75 * n * j2_r2 * (5.0 * c * c - 1.0) * dt_s;
    mean_motion = n * (1.0 + 0.75 * j2_r2 * b * (3.0 * c * c - 1.0));
  }
  const double ecc = eccentric_anomaly(k.mean_anomaly_rad + mean_motion * dt_s, k.e);
  const double ce = std::cos(ecc);
  const double se = std::sin(ecc);
  // Perifocal frame: x to perigee, z along the angular momentum.
  const Vec3 r_pf(k.a_km * (ce - k.e), k.a_km * b * se, 0.0);
  const double speed_scale = n * k.a_km / (1.0 - k.e * ce);
  const Vec3 v_pf(-speed_scale * se, speed_scale * b * ce, 0.0);
  // Perifocal → ECI: R_z(Ω) R_x(i) R_z(ω).
  const Mat3 to_eci = (Eigen::AngleAxisd(raan, Vec3::UnitZ()) *
                       Eigen::AngleAxisd(k.inclination_rad, Vec3::UnitX()) *
                       Eigen::AngleAxisd(arg_perigee, Vec3::UnitZ()))
                          .toRotationMatrix();
  return {to_eci * r_pf, to_eci * v_pf};
}

double gmst_rad(double unix_time_s) {
  require_finite(unix_time_s, "UTC time (s since 1970)");
  // IAU 1982 (Aoki et al. 1982), in seconds of sidereal time, T in Julian centuries of UT1
  // from J2000.0.
  const double t = (unix_time_s - kJ2000_unix_s) / (86400.0 * 36525.0);
  const double gmst_s = 67310.54841 + (876600.0 * 3600.0 + 8640184.812866) * t + 0.093104 * t * t -
                        6.2e-6 * t * t * t;
  double angle = std::fmod(gmst_s, 86400.0) * (2.0 * std::numbers::pi / 86400.0);
  if (angle < 0.0) angle += 2.0 * std::numbers::pi;
  return angle;
}

Mat3 eci_to_ecef(double unix_time_s) {
  const double theta = gmst_rad(unix_time_s);
  const double c = std::cos(theta);
  const double s = std::sin(theta);
  Mat3 m;
  m << c, s, 0.0,  //
      -s, c, 0.0,  //
      0.0, 0.0, 1.0;
  return m;
}

Mat3 eci_to_lvlh(const OrbitState& state) {
  require_finite(state.position_km, "orbit position (km)");
  require_finite(state.velocity_km_s, "orbit velocity (km/s)");
  const double r = state.position_km.norm();
  if (!(r > 0.0)) throw ModelError("LVLH frame: the position is the Earth's centre");
  const Vec3 h = state.position_km.cross(state.velocity_km_s);
  if (!(h.norm() > 1e-12 * r * state.velocity_km_s.norm())) {
    throw ModelError("LVLH frame: the velocity is parallel to the position (no orbit plane)");
  }
  const Vec3 z = -state.position_km / r;
  const Vec3 y = -h.normalized();
  Mat3 m;
  m.row(0) = y.cross(z);
  m.row(1) = y;
  m.row(2) = z;
  return m;
}

Mat3 ecef_to_ned_geodetic(const Vec3& position_ecef_km) {
  require_finite(position_ecef_km, "geodetic NED frame position (ECEF, km)");
  if (!(position_ecef_km.norm() > 0.0))
    throw ModelError("geodetic NED frame: the position is the Earth's centre");
  const Vec3 m_pos = position_ecef_km * 1000.0;
  double lat = 0.0, lon = 0.0, h = 0.0;
  std::vector<double> m(9);  // the 3×3 rotation, row-major
  GeographicLib::Geocentric::WGS84().Reverse(m_pos.x(), m_pos.y(), m_pos.z(), lat, lon, h, m);
  // m (row-major) takes local east, north, up into ECEF: its columns are those unit vectors.
  Mat3 out;
  for (int j = 0; j < 3; ++j) {
    out(0, j) = m[static_cast<std::size_t>(3 * j + 1)];   // north
    out(1, j) = m[static_cast<std::size_t>(3 * j + 0)];   // east
    out(2, j) = -m[static_cast<std::size_t>(3 * j + 2)];  // down
  }
  return out;
}

Mat3 ecef_to_ned(const Vec3& position_ecef_km) {
  require_finite(position_ecef_km, "NED frame position (ECEF, km)");
  const double r = position_ecef_km.norm();
  if (!(r > 0.0)) throw ModelError("NED frame: the position is the Earth's centre");
  const double rho = std::hypot(position_ecef_km.x(), position_ecef_km.y());
  const double st = rho / r;
  const double ct = position_ecef_km.z() / r;
  const double cp = rho > 0.0 ? position_ecef_km.x() / rho : 1.0;
  const double sp = rho > 0.0 ? position_ecef_km.y() / rho : 0.0;
  Mat3 m;
  m << -ct * cp, -ct * sp, st,  //
      -sp, cp, 0.0,             //
      -st * cp, -st * sp, -ct;
  return m;
}

}  // namespace coil::model
