// Rotation × triangular factorisations of a 3×3 response (MATH.md §3 and §5).
#include "coil/model/decompose.hpp"

#include <Eigen/LU>
#include <Eigen/QR>
#include <cmath>
#include <string>

#include "checks.hpp"

namespace coil::model {
namespace {

void check_response(const Mat3& m) {
  detail::require_finite(m, "response matrix");
  const double scale = m.col(0).norm() * m.col(1).norm() * m.col(2).norm();
  const double det = m.determinant();
  constexpr double kMinRelativeDet = 1e-12;
  if (!(scale > 0.0) || std::abs(det) < kMinRelativeDet * scale) {
    throw ModelError("response matrix is singular (det " + detail::str(det) +
                     "): it cannot be factored into calibration parameters");
  }
  if (det < 0.0) {
    throw ModelError(
        "response matrix has det < 0 (left-handed): it is not a rotation times a triangular "
        "matrix with positive scale factors; a channel has reversed polarity, negate its column "
        "and its scale factor first");
  }
}

struct QrPositive {
  Mat3 q;
  Mat3 r;
};

// QR with the signs fixed so that diag(r) > 0; then det q = sign det m.
QrPositive qr_positive(const Mat3& m) {
  const Eigen::HouseholderQR<Mat3> qr(m);
  Mat3 q = qr.householderQ();
  Mat3 r = qr.matrixQR().triangularView<Eigen::Upper>();
  for (int i = 0; i < 3; ++i) {
    if (r(i, i) < 0.0) {
      r.row(i) *= -1.0;
      q.col(i) *= -1.0;
    }
  }
  return {q, r};
}

TriangularDecomposition finish(const Mat3& rotation, const Mat3& triangular, const Vec3& p,
                               const Triad& triad) {
  return {rotation, triangular, p, triad.skew(), triad.gamma2(), triad.xi3()};
}

}  // namespace

TriangularDecomposition decompose_upper(const Mat3& response) {
  check_response(response);
  const QrPositive f = qr_positive(response);
  // T = U·diag(p) with unit columns in U: p_i is the norm of column i.
  const Vec3 p = f.r.colwise().norm().transpose();
  const Triad triad = Triad::from_axes_matrix(f.r * p.cwiseInverse().asDiagonal());
  return finish(f.q, f.r, p, triad);
}

TriangularDecomposition decompose_lower(const Mat3& response) {
  check_response(response);
  // A QL factorisation from QR with the column order reversed: M J = Q' R' gives
  // M = (Q' J)(J R' J), and J R' J is lower triangular.
  Mat3 j = Mat3::Zero();
  j(0, 2) = j(1, 1) = j(2, 0) = 1.0;
  const QrPositive f = qr_positive(response * j);
  const Mat3 rotation = f.q * j;
  const Mat3 lower = j * f.r * j;
  // T = L·diag(p) with L = [[1,0,0],[γ1,γ2,0],[ξ1,ξ2,ξ3]]: read p and the skew terms off T
  // row by row (γ2 and ξ3 follow from γ1, ξ1, ξ2, MATH.md §1); no inverse is needed.
  Vec3 p;
  p[0] = lower(0, 0);
  const double gamma1 = lower(1, 0) / p[0];
  p[1] = lower(1, 1) / std::hypot(1.0, gamma1);
  const Triad triad = Triad::from_skew({gamma1, lower(2, 0) / p[0], lower(2, 1) / p[1]});
  p[2] = lower(2, 2) / triad.xi3();
  return finish(rotation, lower, p, triad);
}

}  // namespace coil::model
