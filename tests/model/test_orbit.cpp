// Tests of the Kepler propagation, GMST and the orbit frames.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <numbers>

#include "coil/model/igrf.hpp"
#include "coil/model/orbit.hpp"
#include "coil/model/profile.hpp"
#include "model_test_util.hpp"

namespace coil::model {
namespace {

using ::testing::HasSubstr;
using testing::kDeg;
using testing::kInf;
using testing::kNaN;
using testing::mat_near;
using testing::model_error_message;
using testing::vec_near;

constexpr double kOrbitJ2000_s = 946728000.0;  // 2000-01-01T12:00:00Z

KeplerElements inclined_orbit(double e) {
  return {7000.0, e, 51.6 * kDeg, 30.0 * kDeg, 40.0 * kDeg, 10.0 * kDeg};
}

TEST(OrbitTest, PeriodOfAGeostationaryOrbitIsASiderealDay) {
  EXPECT_NEAR(orbital_period_s(42164.17), 86164.09, 0.05);
  EXPECT_THROW(orbital_period_s(0.0), ModelError);
  EXPECT_THROW(orbital_period_s(kNaN), ModelError);
}

TEST(OrbitTest, PropagationReturnsToItsStartAfterThePeriod) {
  for (double e : {0.0, 0.3}) {
    SCOPED_TRACE(e);
    const KeplerElements el = inclined_orbit(e);
    const OrbitState start = propagate(el, 0.0, false);
    const double period = orbital_period_s(el.a_km);
    // The return time: Newton on f(t) = (r(t) − r0)·v0 from a thousandth of a period early.
    double t = 0.999 * period;
    for (int i = 0; i < 20; ++i) {
      const OrbitState s = propagate(el, t, false);
      t -= (s.position_km - start.position_km).dot(start.velocity_km_s) /
           s.velocity_km_s.dot(start.velocity_km_s);
    }
    EXPECT_NEAR(t / period, 1.0, 1e-9);
    EXPECT_TRUE(vec_near(propagate(el, t, false).position_km, start.position_km,
                         1e-9 * start.position_km.norm()));
  }
}

TEST(OrbitTest, TwoBodyConservesEnergyAndAngularMomentum) {
  const KeplerElements el = inclined_orbit(0.3);
  const OrbitState s0 = propagate(el, 0.0, false);
  const Vec3 h0 = s0.position_km.cross(s0.velocity_km_s);
  // Vis-viva: v²/2 − μ/r = −μ/(2a).
  const double energy = -kEarthMu_km3_s2 / (2.0 * el.a_km);
  const double period = orbital_period_s(el.a_km);
  for (int i = 0; i <= 100; ++i) {
    const OrbitState s = propagate(el, period * i / 100.0, false);
    const double e = 0.5 * s.velocity_km_s.squaredNorm() - kEarthMu_km3_s2 / s.position_km.norm();
    EXPECT_NEAR(e / energy, 1.0, 1e-12) << i;
    EXPECT_TRUE(vec_near(s.position_km.cross(s.velocity_km_s), h0, 1e-12 * h0.norm())) << i;
  }
  // |h| = √(μ a (1 − e²)).
  EXPECT_NEAR(h0.norm(), std::sqrt(kEarthMu_km3_s2 * el.a_km * (1.0 - 0.09)), 1e-9 * h0.norm());
}

TEST(OrbitTest, SolvesKeplersEquation) {
  for (double e : {0.0, 0.1, 0.7, 0.95}) {
    for (double m :
         {0.0, 1e-9, 0.01, 0.5, 1.0, 2.0, 3.0, std::numbers::pi, -0.01, -3.1, 7.0, -20.0, 100.0}) {
      const double ecc = eccentric_anomaly(m, e);
      EXPECT_NEAR(ecc - e * std::sin(ecc), m, 4e-15 * std::max(1.0, std::abs(m)))
          << "e " << e << ", M " << m;
      EXPECT_LE(std::abs(ecc - m), e + 1e-15);
    }
  }
  EXPECT_EQ(eccentric_anomaly(0.75, 0.0), 0.75);
  EXPECT_THROW(eccentric_anomaly(1.0, 1.0), ModelError);
  EXPECT_THROW(eccentric_anomaly(1.0, -0.1), ModelError);
  EXPECT_THROW(eccentric_anomaly(kNaN, 0.1), ModelError);
}

TEST(OrbitTest, PerigeeAndApogeeDistances) {
  KeplerElements el = inclined_orbit(0.2);
  el.mean_anomaly_rad = 0.0;
  EXPECT_NEAR(propagate(el, 0.0, false).position_km.norm(), 7000.0 * 0.8, 1e-9);
  el.mean_anomaly_rad = std::numbers::pi;
  EXPECT_NEAR(propagate(el, 0.0, false).position_km.norm(), 7000.0 * 1.2, 1e-9);
}

// The right ascension of the ascending node of an orbit state.
double state_raan(const OrbitState& s) {
  const Vec3 node = Vec3::UnitZ().cross(s.position_km.cross(s.velocity_km_s));
  return std::atan2(node.y(), node.x());
}

TEST(OrbitTest, J2RaanDriftOfASunSynchronousOrbit) {
  // 700 km, sun-synchronous at i ≈ 98.19°: the node turns with the mean sun, 360°/365.2422 d.
  const KeplerElements el{kEarthEquatorialRadius_km + 700.0, 0.001, 98.19 * kDeg, 0.0, 0.0, 0.0};
  const double day_s = 86400.0;
  const double n = std::sqrt(kEarthMu_km3_s2 / std::pow(el.a_km, 3));
  const double p = el.a_km * (1.0 - el.e * el.e);
  const double textbook_rad_s = -1.5 * n * kEarthJ2 * std::pow(kEarthEquatorialRadius_km / p, 2) *
                                std::cos(el.inclination_rad);
  EXPECT_NEAR(textbook_rad_s * day_s / kDeg, 0.9856, 0.002);
  const double drift =
      std::remainder(state_raan(propagate(el, day_s, true)) - state_raan(propagate(el, 0.0, true)),
                     2.0 * std::numbers::pi);
  EXPECT_NEAR(drift / (textbook_rad_s * day_s), 1.0, 1e-9);
  // Without J2 the node stays put.
  EXPECT_NEAR(state_raan(propagate(el, day_s, false)), 0.0, 1e-12);
}

TEST(OrbitTest, J2CorrectsTheMeanMotion) {
  const KeplerElements el{7000.0, 0.0, 0.0, 0.0, 0.0, 0.0};
  // Equatorial circular orbit, where the satellite's longitude is Ω + ω + M:
  // dM/dt = n (1 + (3/4) q · 2), dω/dt = (3/4) n q · 4, dΩ/dt = −(3/2) n q; q = J2 (R/a)².
  const double n = std::sqrt(kEarthMu_km3_s2 / std::pow(el.a_km, 3));
  const double q = kEarthJ2 * std::pow(kEarthEquatorialRadius_km / el.a_km, 2);
  const double rate = n * (1.0 + 1.5 * q) + 3.0 * n * q - 1.5 * n * q;
  const double t = 1000.0;
  const Vec3 r = propagate(el, t, true).position_km;
  EXPECT_NEAR(std::remainder(std::atan2(r.y(), r.x()) - rate * t, 2.0 * std::numbers::pi), 0.0,
              1e-12);
}

TEST(OrbitTest, RefusesOrbitsItCannotPropagate) {
  KeplerElements el = inclined_orbit(0.1);
  el.a_km = kEarthEquatorialRadius_km;
  EXPECT_THAT(model_error_message([&] { propagate(el, 0.0, false); }),
              HasSubstr("must exceed the Earth's radius 6378.137 km, got 6378.137 km"));
  el = inclined_orbit(1.0);
  EXPECT_THAT(model_error_message([&] { propagate(el, 0.0, false); }),
              HasSubstr("eccentricity must be in [0, 1)"));
  EXPECT_THROW(propagate(inclined_orbit(-0.01), 0.0, false), ModelError);
  EXPECT_THROW(propagate(inclined_orbit(0.1), kInf, true), ModelError);
  el = inclined_orbit(0.1);
  el.raan_rad = kNaN;
  EXPECT_THROW(propagate(el, 0.0, false), ModelError);
}

TEST(OrbitTest, GmstAtPublishedInstants) {
  // J2000.0 (UT1): 280.46061837° (IAU 1982). Vallado, Example 3-5: 1992-08-20T12:14:00 UT1,
  // 152.578787810°, which his rounded T leaves 4e-8° off the formula evaluated exactly (in
  // rational arithmetic): 152.5787878516575°.
  EXPECT_NEAR(gmst_rad(kOrbitJ2000_s) / kDeg, 280.46061837, 1e-8);
  EXPECT_NEAR(gmst_rad(714312840.0) / kDeg, 152.578787810, 1e-7);
  EXPECT_NEAR(gmst_rad(714312840.0) / kDeg, 152.5787878516575, 1e-9);
  // One solar day later the Earth has turned 360.98564736629°.
  EXPECT_NEAR(std::remainder(gmst_rad(kOrbitJ2000_s + 86400.0) - gmst_rad(kOrbitJ2000_s) -
                                 0.98564736629 * kDeg,
                             2.0 * std::numbers::pi),
              0.0, 1e-11);
  for (double t : {-1e9, 0.0, 1.9e9}) {
    EXPECT_GE(gmst_rad(t), 0.0);
    EXPECT_LT(gmst_rad(t), 2.0 * std::numbers::pi);
  }
  EXPECT_THROW(gmst_rad(kNaN), ModelError);
}

TEST(FrameTest, EciToEcefTurnsByGmst) {
  const double t = 1742515200.0;
  const Mat3 m = eci_to_ecef(t);
  EXPECT_TRUE(
      mat_near(m, Eigen::AngleAxisd(-gmst_rad(t), Vec3::UnitZ()).toRotationMatrix(), 1e-15));
  // The ECI x axis (equinox) is at the Greenwich hour angle GMST west of Greenwich.
  const Vec3 x = m * Vec3::UnitX();
  EXPECT_NEAR(std::atan2(x.y(), x.x()), std::remainder(-gmst_rad(t), 2.0 * std::numbers::pi),
              1e-15);
}

TEST(FrameTest, NedFromSphericalUnitVectors) {
  for (const auto& [lat, lon] :
       {std::pair{0.0, 0.0}, {45.0, 30.0}, {-60.0, -120.0}, {89.0, 170.0}, {-10.0, 200.0}}) {
    SCOPED_TRACE(::testing::PrintToString(std::pair{lat, lon}));
    const double la = lat * kDeg;
    const double lo = lon * kDeg;
    const Vec3 up(std::cos(la) * std::cos(lo), std::cos(la) * std::sin(lo), std::sin(la));
    const Vec3 north(-std::sin(la) * std::cos(lo), -std::sin(la) * std::sin(lo), std::cos(la));
    const Vec3 east(-std::sin(lo), std::cos(lo), 0.0);
    Mat3 expected;
    expected << north.transpose(), east.transpose(), -up.transpose();
    EXPECT_TRUE(mat_near(ecef_to_ned(6871.0 * up), expected, 1e-15));
  }
  // On the axis the frame is that of longitude 0.
  Mat3 pole;
  pole << -1, 0, 0, 0, 1, 0, 0, 0, -1;
  EXPECT_TRUE(mat_near(ecef_to_ned(Vec3(0.0, 0.0, 7000.0)), pole, 0.0));
  EXPECT_THROW(ecef_to_ned(Vec3::Zero()), ModelError);
  EXPECT_THROW(ecef_to_ned(Vec3(kNaN, 1.0, 1.0)), ModelError);
}

TEST(FrameTest, NedFieldIsTheSphericalComponents) {
  // N = −B_θ, E = B_φ, D = −B_r.
  const Igrf& igrf = Igrf::igrf14();
  const double r = 6878.0;
  const double theta = 0.4;
  const double phi = 2.9;
  const Vec3 pos =
      r * Vec3(std::sin(theta) * std::cos(phi), std::sin(theta) * std::sin(phi), std::cos(theta));
  const Vec3 sph = igrf.field_spherical(2024.2, r, theta, phi);
  EXPECT_TRUE(vec_near(ecef_to_ned(pos) * igrf.field_ecef(2024.2, pos),
                       Vec3(-sph.y(), sph.z(), -sph.x()), 1e-8));
}

TEST(FrameTest, LvlhAxes) {
  for (double e : {0.0, 0.4}) {
    const KeplerElements el = inclined_orbit(e);
    for (double t : {0.0, 1234.5, 4000.0}) {
      const OrbitState s = propagate(el, t, false);
      const Mat3 m = eci_to_lvlh(s);
      EXPECT_TRUE(mat_near(m * m.transpose(), Mat3::Identity(), 1e-15));
      EXPECT_NEAR(m.determinant(), 1.0, 1e-15);
      EXPECT_NEAR(m.row(2).dot(s.position_km), -s.position_km.norm(), 1e-9);
      const Vec3 h = s.position_km.cross(s.velocity_km_s);
      EXPECT_NEAR(m.row(1).dot(h), -h.norm(), 1e-9 * h.norm());
      EXPECT_GT(m.row(0).dot(s.velocity_km_s), 0.0);
      // On the circular orbit x is the velocity's direction.
      if (e == 0.0) {
        EXPECT_TRUE(vec_near(m.row(0).transpose(), s.velocity_km_s.normalized(), 1e-14));
      }
    }
  }
  EXPECT_THROW(eci_to_lvlh({Vec3(7000, 0, 0), Vec3(3, 0, 0)}), ModelError);
  EXPECT_THROW(eci_to_lvlh({Vec3::Zero(), Vec3(0, 7, 0)}), ModelError);
  EXPECT_THROW(eci_to_lvlh({Vec3(7000, 0, 0), Vec3(0, kNaN, 0)}), ModelError);
}

}  // namespace
TEST(OrbitTest, GeodeticNedGivesWhatAGeodeticCalculatorGives) {
  // 45° N, 10° E, 700 km above the WGS84 ellipsoid, in ECEF by the ellipsoid's own formulas.
  const double a = 6378.137, f = 1.0 / 298.257223563, e2 = f * (2.0 - f);
  const double lat = 45.0 * std::numbers::pi / 180.0, lon = 10.0 * std::numbers::pi / 180.0;
  const double h = 700.0;
  const double n = a / std::sqrt(1.0 - e2 * std::sin(lat) * std::sin(lat));
  const Vec3 r((n + h) * std::cos(lat) * std::cos(lon), (n + h) * std::cos(lat) * std::sin(lon),
               (n * (1.0 - e2) + h) * std::sin(lat));
  const Igrf& igrf = Igrf::igrf14();
  const Vec3 b_ecef = igrf.field_ecef(2026.5, r);
  const Vec3 geodetic = ecef_to_ned_geodetic(r) * b_ecef;
  const Vec3 expected = igrf.field_geodetic(2026.5, 45.0, 10.0, 700.0);
  EXPECT_LT((geodetic - expected).cwiseAbs().maxCoeff(), 1e-6) << geodetic.transpose();
  // The geocentric NED is turned about east by geodetic − geocentric latitude.
  const Vec3 geocentric = ecef_to_ned(r) * b_ecef;
  const double angle = std::acos(geodetic.normalized().dot(geocentric.normalized()));
  const double lat_c = std::atan2(r.z(), std::hypot(r.x(), r.y()));
  EXPECT_NEAR(angle, lat - lat_c, 1e-3 * (lat - lat_c));
  EXPECT_NEAR(geodetic[1], geocentric[1], 1e-9);  // east is east in both
  EXPECT_GT((geodetic - geocentric).norm(), 50.0);
  EXPECT_EQ(parse_field_frame("ned-geodetic"), FieldFrame::ned_geodetic);
  EXPECT_EQ(to_string(FieldFrame::ned_geodetic), "ned-geodetic");
}

}  // namespace coil::model
