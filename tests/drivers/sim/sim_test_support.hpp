// Shared helpers of the simulated-facility tests: settings and independent reference physics.
#pragma once

#include <cmath>
#include <memory>

#include <Eigen/Geometry>
#include <Eigen/LU>

#include "coil/drivers/sim/facility.hpp"
#include "coil/drivers/sim/settings.hpp"
#include "coil/model/coil_system.hpp"
#include "coil/model/triad.hpp"

namespace coil::drivers::sim::test {

inline constexpr double kArcsec = M_PI / (180.0 * 3600.0);

/// A skewed true coil (≈ 300 arcsec between axes), one axis wired backwards, and a background.
inline SimulationSettings skewed_settings() {
  SimulationSettings s;
  s.seed = 7;
  s.coil = SimCoilTruth{Vec3(51234.5, 49876.25, -50500.125), -0.00145114, 0.00047535, 0.00041433};
  s.background_nT = Vec3(12000.0, -3000.5, 44000.25);
  s.sources.range_A = 5.0;
  return s;
}

/// A calibration coil that differs from the truth (what coild believes).
inline model::CoilSystem calibrated_coil() {
  return model::CoilSystem(model::Triad::orthogonal(), Vec3(50000.0, 50000.0, -50000.0));
}

inline std::unique_ptr<SimulatedFacility> make_facility(const SimulationSettings& s,
                                                        std::shared_ptr<Clock> clock) {
  return std::make_unique<SimulatedFacility>(
      s, SimulatedFacility::true_coil(s, calibrated_coil()), std::move(clock));
}

/// The coil axes c_i as the columns of U (MATH.md §2, eq. 8), written out from γ1, ξ1, ξ2 by
/// hand rather than through coil::model.
inline Mat3 reference_axes(double g1, double x1, double x2) {
  const double g2 = std::sqrt(1.0 + g1 * g1);
  const double n12 = -g1 / g2;
  const double x3 = std::sqrt(1.0 + x1 * x1 + x2 * x2 + 2.0 * x1 * x2 * n12);
  Mat3 u;
  u << 1.0, -g1 / g2, (g1 * x2 - g2 * x1) / (g2 * x3),  //
      0.0, 1.0 / g2, -x2 / (g2 * x3),                   //
      0.0, 0.0, 1.0 / x3;
  return u;
}

/// L = (U⁻¹)ᵀ written out by hand (MATH.md §3).
inline Mat3 reference_lower(double g1, double x1, double x2) {
  const double g2 = std::sqrt(1.0 + g1 * g1);
  const double n12 = -g1 / g2;
  const double x3 = std::sqrt(1.0 + x1 * x1 + x2 * x2 + 2.0 * x1 * x2 * n12);
  Mat3 l;
  l << 1.0, 0.0, 0.0,  //
      g1, g2, 0.0,     //
      x1, x2, x3;
  return l;
}

/// Rodrigues' formula for a rotation vector in rad.
inline Mat3 reference_rotation(const Vec3& v) {
  const double angle = v.norm();
  if (angle == 0.0) return Mat3::Identity();
  const Vec3 k = v / angle;
  Mat3 kx;
  kx << 0.0, -k.z(), k.y(),  //
      k.z(), 0.0, -k.x(),    //
      -k.y(), k.x(), 0.0;
  return Mat3::Identity() + std::sin(angle) * kx + (1.0 - std::cos(angle)) * kx * kx;
}

/// EU for a response B_sensor = m·(EU − O), by a general LU solve.
inline Vec3 reference_output(const Mat3& m, const Vec3& offset, const Vec3& b_sensor) {
  return offset + m.partialPivLu().solve(b_sensor);
}

}  // namespace coil::drivers::sim::test
