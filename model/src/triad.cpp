// Skew triads and their orthogonal frames (MATH.md §1).
#include "coil/model/triad.hpp"

#include <Eigen/Geometry>
#include <cmath>
#include <numbers>
#include <string>

#include "checks.hpp"

namespace coil::model {
namespace {

using detail::require_finite;

// Closed-form inverse of an upper-triangular matrix whose (0,0) element is 1: both U and U⁻¹
// have that shape (MATH.md §1 and the U of §2 are this formula applied to each other).
Mat3 inverse_upper(const Mat3& u) {
  const double a = u(0, 1), b = u(0, 2), d = u(1, 1), e = u(1, 2), f = u(2, 2);
  Mat3 inv;
  inv << 1.0, -a / d, (a * e - b * d) / (d * f),  //
      0.0, 1.0 / d, -e / (d * f),                 //
      0.0, 0.0, 1.0 / f;
  return inv;
}

Vec3 unit(const Vec3& v, const char* what) {
  require_finite(v, what);
  const double n = v.norm();
  if (n == 0.0) throw ModelError(std::string(what) + " is the zero vector");
  return v / n;
}

}  // namespace

Mat3 orthogonal_frame(const Vec3& a1, const Vec3& a2) {
  const Vec3 i = unit(a1, "axis a1");
  const Vec3 c = i.cross(unit(a2, "axis a2"));
  if (c.norm() < kMinTriadVolume) {
    throw ModelError("axes a1 and a2 are parallel: no frame can be built from them");
  }
  const Vec3 k = c.normalized();
  Mat3 frame;
  frame << i, k.cross(i), k;
  return frame;
}

Triad Triad::from_axes_elements(double u12, double u13, double u23) {
  require_finite(u12, "axes element u12");
  require_finite(u13, "axes element u13");
  require_finite(u23, "axes element u23");
  const double d2 = 1.0 - u12 * u12;
  const double d3 = 1.0 - u13 * u13 - u23 * u23;
  if (!(d2 > 0.0) || !(d3 > 0.0) || std::sqrt(d2) * std::sqrt(d3) < kMinTriadVolume) {
    throw ModelError("axes elements (" + detail::str(u12) + ", " + detail::str(u13) + ", " +
                     detail::str(u23) +
                     ") describe coplanar or parallel axes (a unit column would need a diagonal "
                     "of zero or an imaginary one)");
  }
  Mat3 u;
  u << 1.0, u12, u13,           //
      0.0, std::sqrt(d2), u23,  //
      0.0, 0.0, std::sqrt(d3);
  return Triad(u, inverse_upper(u));
}

Triad Triad::from_cosines(double n12, double n13, double n23) {
  require_finite(n12, "cosine n12");
  require_finite(n13, "cosine n13");
  require_finite(n23, "cosine n23");
  if (!(std::abs(n12) < 1.0)) {
    throw ModelError("cosine n12 = " + detail::str(n12) + ": axes 1 and 2 are parallel");
  }
  const double s12 = std::sqrt(1.0 - n12 * n12);
  return from_axes_elements(n12, n13, (n23 - n12 * n13) / s12);
}

Triad Triad::from_deviations(double d12_rad, double d13_rad, double d23_rad) {
  for (double d : {d12_rad, d13_rad, d23_rad}) {
    require_finite(d, "deviation");
    if (!(std::abs(d) < std::numbers::pi / 2)) {
      throw ModelError("deviation " + detail::str(d) +
                       " rad from 90° is not below π/2: the axes would be parallel or reversed");
    }
  }
  return from_cosines(std::sin(d12_rad), std::sin(d13_rad), std::sin(d23_rad));
}

Triad Triad::from_skew(const SkewAngles& skew) {
  require_finite(skew.gamma1, "gamma1");
  require_finite(skew.xi1, "xi1");
  require_finite(skew.xi2, "xi2");
  // Unit columns fix the diagonal (MATH.md §1): γ2 = √(1 + γ1²), n12 = −γ1/γ2.
  const double gamma2 = std::hypot(1.0, skew.gamma1);
  const double n12 = -skew.gamma1 / gamma2;
  const double xi3 =
      std::sqrt(1.0 + skew.xi1 * skew.xi1 + skew.xi2 * skew.xi2 + 2.0 * skew.xi1 * skew.xi2 * n12);
  if (1.0 / (gamma2 * xi3) < kMinTriadVolume) {
    throw ModelError("skew terms (" + detail::str(skew.gamma1) + ", " + detail::str(skew.xi1) +
                     ", " + detail::str(skew.xi2) +
                     ") describe nearly coplanar axes (volume 1/(γ2 ξ3) below 1e-9)");
  }
  Mat3 u_inv;
  u_inv << 1.0, skew.gamma1, skew.xi1,  //
      0.0, gamma2, skew.xi2,            //
      0.0, 0.0, xi3;
  return Triad(inverse_upper(u_inv), u_inv);
}

Triad Triad::from_axes_matrix(const Mat3& upper) {
  require_finite(upper, "axes matrix");
  constexpr double kUnitTolerance = 1e-9;
  if (std::abs(upper(1, 0)) > kUnitTolerance || std::abs(upper(2, 0)) > kUnitTolerance ||
      std::abs(upper(2, 1)) > kUnitTolerance) {
    throw ModelError("axes matrix is not upper triangular");
  }
  for (int c = 0; c < 3; ++c) {
    if (!(upper(c, c) > 0.0)) {
      throw ModelError("axes matrix has a diagonal element <= 0 in column " +
                       std::to_string(c + 1) + " (left-handed or degenerate axes)");
    }
    if (std::abs(upper.col(c).norm() - 1.0) > kUnitTolerance) {
      throw ModelError("axes matrix column " + std::to_string(c + 1) +
                       " is not a unit vector (norm " + detail::str(upper.col(c).norm()) + ")");
    }
  }
  return from_axes_elements(upper(0, 1) / upper.col(1).norm(), upper(0, 2) / upper.col(2).norm(),
                            upper(1, 2) / upper.col(2).norm());
}

Triad Triad::from_unit_vectors(const Vec3& a1, const Vec3& a2, const Vec3& a3) {
  const Vec3 u1 = unit(a1, "axis a1");
  const Vec3 u2 = unit(a2, "axis a2");
  const Vec3 u3 = unit(a3, "axis a3");
  if (u1.cross(u2).norm() < kMinTriadVolume) {
    throw ModelError("axes a1 and a2 are parallel");
  }
  const double volume = u1.dot(u2.cross(u3));
  if (std::abs(volume) < kMinTriadVolume) {
    throw ModelError("axes a1, a2, a3 are coplanar (volume " + detail::str(volume) + ")");
  }
  if (volume < 0.0) {
    throw ModelError(
        "axes a1, a2, a3 are left-handed (a3 points to the negative side of a1 x a2); give the "
        "axes right-handed and model a reversed axis as a negative coil scale");
  }
  return from_cosines(u1.dot(u2), u1.dot(u3), u2.dot(u3));
}

Triad Triad::orthogonal() { return Triad(Mat3::Identity(), Mat3::Identity()); }

Vec3 Triad::cosines() const { return {u_(0, 1), u_(0, 2), u_.col(1).dot(u_.col(2))}; }

Vec3 Triad::deviations() const { return cosines().array().asin(); }

}  // namespace coil::model
