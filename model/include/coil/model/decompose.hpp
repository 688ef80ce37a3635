// Factorisation of a fitted 3×3 response into rotation × triangular calibration parameters
// (MATH.md §3 and §5: the step from a fitted matrix to p, γ, ξ and an orientation).
#pragma once

#include "coil/model/triad.hpp"
#include "coil/model/types.hpp"

namespace coil::model {

/// response = rotation · triangular, with triangular = L·diag(p) (decompose_lower) or
/// U·diag(p) (decompose_upper), L and U built from skew (MATH.md §1, §3).
struct TriangularDecomposition {
  /// Proper rotation (orthonormal, det +1). For a sensor with B_outer = response·(EU − O),
  /// B_sensor = rotationᵀ · B_outer is the field in the triangular form's own frame.
  Mat3 rotation = Mat3::Identity();
  /// L·diag(p) or U·diag(p), in the unit of the response.
  Mat3 triangular = Mat3::Identity();
  /// Positive scale factors, in the unit of the response (e.g. nT/EU).
  Vec3 p = Vec3::Ones();
  /// γ1, ξ1, ξ2 of the triangular factor.
  SkewAngles skew;
  /// γ2 = √(1 + γ1²).
  double gamma2 = 1.0;
  /// ξ3 of the triangular factor.
  double xi3 = 1.0;

  /// The triad whose U⁻¹ (lower: L = (U⁻¹)ᵀ) or U (upper) the triangular factor holds.
  Triad triad() const { return Triad::from_skew(skew); }
};

/// Factors an invertible response as rotation × L·diag(p) with p > 0 (CDC / magnetic-axes
/// form; eq. 16's full matrix becomes a rotated lower-triangular one). A response with
/// det < 0 cannot be a rotation times a positive triangular matrix: that means a reversed
/// channel, and it is rejected (negate that channel's column first). Throws ModelError for
/// non-finite, singular (relative det < 1e-12) or left-handed input.
TriangularDecomposition decompose_lower(const Mat3& response);

/// Factors an invertible response as rotation × U·diag(p) with p > 0 (CSC form in the coil
/// frame). Throws ModelError exactly as decompose_lower.
TriangularDecomposition decompose_upper(const Mat3& response);

}  // namespace coil::model
