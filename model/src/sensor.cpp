// Vector magnetometer models, magnetic axes and frame rotations (MATH.md §3).
#include "coil/model/sensor.hpp"

#include <Eigen/Geometry>
#include <Eigen/LU>
#include <cmath>
#include <string>

#include "checks.hpp"

namespace coil::model {
namespace {

using detail::require_finite;

void check_sensor_input(const Vec3& p, const Vec3& offset) {
  require_finite(p, "sensor scale p (nT/EU)");
  require_finite(offset, "sensor offset (EU)");
  for (int i = 0; i < 3; ++i) {
    if (p[i] == 0.0) {
      throw ModelError("sensor scale p of channel " + std::to_string(i + 1) +
                       " is zero: the channel would not respond to any field");
    }
  }
}

void check_rotation(const Mat3& r) {
  require_finite(r, "rotation matrix");
  constexpr double kTolerance = 1e-9;
  if (!(r.transpose() * r).isApprox(Mat3::Identity(), kTolerance) ||
      std::abs(r.determinant() - 1.0) > kTolerance) {
    throw ModelError("matrix is not a proper rotation (orthonormal with det +1 to 1e-9)");
  }
}

}  // namespace

Vec3 SensorResponse::field_from_output(const Vec3& eu) const { return matrix * (eu - offset); }

Vec3 SensorResponse::output_for_field(const Vec3& b_nT) const {
  const Eigen::FullPivLU<Mat3> lu(matrix);
  if (!lu.isInvertible()) {
    throw ModelError("sensor response matrix is singular: no output gives every field");
  }
  return lu.solve(b_nT) + offset;
}

Mat3 lower_matrix(const SkewAngles& skew) { return Triad::from_skew(skew).u_inverse().transpose(); }

SensorResponse lower_sensor(const Vec3& p, const SkewAngles& skew, const Vec3& offset) {
  check_sensor_input(p, offset);
  return {lower_matrix(skew) * p.asDiagonal(), offset};
}

SensorResponse upper_sensor(const Vec3& p, const SkewAngles& skew, const Vec3& offset) {
  check_sensor_input(p, offset);
  return {Triad::from_skew(skew).axes() * p.asDiagonal(), offset};
}

Mat3 cross_talk_matrix(const Mat3& f) {
  require_finite(f, "cross-talk factors");
  if (f.diagonal() != Vec3::Zero()) {
    throw ModelError(
        "cross-talk factors f_ii must be zero: a channel does not cross-talk to itself");
  }
  return Mat3::Identity() - f;
}

SensorResponse lower_sensor_with_cross_talk(const Vec3& p, const SkewAngles& skew, const Mat3& f,
                                            const Vec3& offset) {
  check_sensor_input(p, offset);
  return {lower_matrix(skew) * cross_talk_matrix(f) * p.asDiagonal(), offset};
}

Mat3 magnetic_axes(const Triad& coil) { return coil.u_inverse().transpose(); }

double coil_volume(const Triad& coil) { return coil.volume(); }

double magnetic_volume(const Triad& coil) { return coil.gamma2() * coil.xi3(); }

Triad magnetic_triad(const Triad& coil) {
  const Mat3 m = magnetic_axes(coil);
  return Triad::from_unit_vectors(m.col(0), m.col(1), m.col(2));
}

Mat3 magnetic_frame(const Triad& coil) {
  const Mat3 m = magnetic_axes(coil);
  return orthogonal_frame(m.col(0), m.col(1));
}

Mat3 coil_to_magnetic_rotation(const Triad& coil) { return magnetic_frame(coil).transpose(); }

Mat3 coil_to_magnetic_rotation_first_order(const SkewAngles& s) {
  Mat3 r;
  r << 1.0, s.gamma1, s.xi1,  //
      -s.gamma1, 1.0, s.xi2,  //
      -s.xi1, -s.xi2, 1.0;
  return r;
}

SensorResponse magnetic_frame_sensor(const Vec3& p, const Triad& coil, const Vec3& offset) {
  check_sensor_input(p, offset);
  // p_i (EU_i − O_i) = B·m_i = |m_i| B·m̂_i, so the normalised axes see p_i/|m_i|.
  const Vec3 norms = magnetic_axes(coil).colwise().norm().transpose();
  return lower_sensor(p.cwiseQuotient(norms), magnetic_triad(coil).skew(), offset);
}

double psi(const SkewAngles& s) {
  return std::sqrt(s.gamma1 * s.gamma1 + s.xi1 * s.xi1 + s.xi2 * s.xi2);
}

Mat3 rotation_from_vector(const Vec3& rotation_rad) {
  require_finite(rotation_rad, "rotation vector (rad)");
  const double angle = rotation_rad.norm();
  if (angle == 0.0) return Mat3::Identity();
  return Eigen::AngleAxisd(angle, rotation_rad / angle).toRotationMatrix();
}

Vec3 rotation_vector(const Mat3& rotation) {
  check_rotation(rotation);
  const Eigen::AngleAxisd aa(rotation);
  return aa.angle() * aa.axis();
}

double rotation_angle(const Mat3& rotation) {
  check_rotation(rotation);
  return Eigen::AngleAxisd(rotation).angle();
}

}  // namespace coil::model
