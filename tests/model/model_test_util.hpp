// Shared helpers for the coil_model tests: random skew triads and matrix comparisons.
#pragma once

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <limits>
#include <numbers>
#include <random>
#include <sstream>
#include <string>

#include "coil/model/triad.hpp"
#include "coil/model/types.hpp"

namespace coil::model::testing {

inline constexpr double kArcsecPerRad = 648000.0 / std::numbers::pi;
inline constexpr double kDeg = std::numbers::pi / 180.0;
inline constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
inline constexpr double kInf = std::numeric_limits<double>::infinity();

/// The sensor of the paper's Table 1 (eq. 2): scale factors, skew (rad) and offsets (nT).
inline const Vec3 kTable1P(0.99865057, 1.00278896, 1.00441988);
inline constexpr SkewAngles kTable1Skew{-0.00145114, 0.00047535, 0.00041433};
inline const Vec3 kTable1Offset(-14.858, 1.287, -31.138);

/// A uniformly random rotation (from a random unit quaternion).
inline Mat3 random_rotation(std::mt19937_64& rng) {
  std::normal_distribution<double> n(0.0, 1.0);
  Eigen::Quaterniond q(n(rng), n(rng), n(rng), n(rng));
  return q.normalized().toRotationMatrix();
}

/// A random vector with each component uniform in [−max, max].
inline Vec3 random_vec(std::mt19937_64& rng, double max) {
  std::uniform_real_distribution<double> u(-max, max);
  return {u(rng), u(rng), u(rng)};
}

/// Three unit axes as columns, each tilted from x, y, z by a random small rotation (each
/// rotation-vector component up to max_skew_rad), then all rotated into a random frame.
inline Mat3 random_axes(std::mt19937_64& rng, double max_skew_rad) {
  const Mat3 frame = random_rotation(rng);
  Mat3 axes;
  for (int i = 0; i < 3; ++i) {
    const Vec3 v = random_vec(rng, max_skew_rad);
    axes.col(i) = frame * (Eigen::AngleAxisd(v.norm(), v.normalized()) * Vec3::Unit(i));
  }
  return axes;
}

/// a and b agree element-wise to tol (absolute); the failure message prints both.
inline ::testing::AssertionResult mat_near(const Mat3& a, const Mat3& b, double tol) {
  const double err = (a - b).cwiseAbs().maxCoeff();
  if (err <= tol) return ::testing::AssertionSuccess();
  std::ostringstream os;
  os.precision(17);
  os << "max |a - b| = " << err << " > " << tol << "\na =\n" << a << "\nb =\n" << b;
  return ::testing::AssertionFailure() << os.str();
}

/// a and b agree element-wise to tol (absolute); the failure message prints both.
inline ::testing::AssertionResult vec_near(const Vec3& a, const Vec3& b, double tol) {
  const double err = (a - b).cwiseAbs().maxCoeff();
  if (err <= tol) return ::testing::AssertionSuccess();
  std::ostringstream os;
  os.precision(17);
  os << "max |a - b| = " << err << " > " << tol << "\na = " << a.transpose()
     << "\nb = " << b.transpose();
  return ::testing::AssertionFailure() << os.str();
}

/// The message of the ModelError f() throws; a test failure (and "") if it throws none.
template <typename F>
std::string model_error_message(F&& f) {
  try {
    f();
  } catch (const ModelError& e) {
    return e.what();
  }
  ADD_FAILURE() << "no ModelError thrown";
  return "";
}

/// True if m is upper triangular (entries below the diagonal are exactly zero or below tol).
inline bool is_upper(const Mat3& m, double tol = 0.0) {
  return std::abs(m(1, 0)) <= tol && std::abs(m(2, 0)) <= tol && std::abs(m(2, 1)) <= tol;
}

/// True if m is lower triangular to tol.
inline bool is_lower(const Mat3& m, double tol = 0.0) { return is_upper(m.transpose(), tol); }

}  // namespace coil::model::testing
