// Vector magnetometer models: CDC and CSC responses, cross-talk, magnetic axes and the
// rotation between the coil and magnetic-axes frames (MATH.md §3, paper eqs. 11-29).
#pragma once

#include "coil/model/triad.hpp"
#include "coil/model/types.hpp"

namespace coil::model {

/// A linear sensor response B = matrix · (EU − offset).
struct SensorResponse {
  /// nT per EU; must be invertible for output_for_field.
  Mat3 matrix = Mat3::Identity();
  /// The output at zero field, in EU.
  Vec3 offset = Vec3::Zero();

  /// The field in nT for the outputs `eu` (EU).
  Vec3 field_from_output(const Vec3& eu) const;
  /// The outputs in EU the sensor gives in the field `b_nT`. Throws ModelError if matrix is
  /// singular.
  Vec3 output_for_field(const Vec3& b_nT) const;
};

/// L = (U⁻¹)ᵀ = [[1,0,0],[γ1,γ2,0],[ξ1,ξ2,ξ3]] for the triad with these skew terms
/// (dimensionless, lower triangular).
Mat3 lower_matrix(const SkewAngles& skew);

/// CDC / magnetic-axes form (eqs. 12-13, 28): matrix = L·diag(p), p in nT/EU, offset in EU.
/// Throws ModelError for non-finite input or a zero p_i.
SensorResponse lower_sensor(const Vec3& p, const SkewAngles& skew, const Vec3& offset);

/// CSC form in the coil frame (eq. 17): matrix = U·diag(p), p in nT/EU, offset in EU.
/// Throws ModelError for non-finite input or a zero p_i.
SensorResponse upper_sensor(const Vec3& p, const SkewAngles& skew, const Vec3& offset);

/// The cross-talk factor matrix of eq. 15, I − F, from the factors f_ij (dimensionless,
/// F(i, j) = f_ij for i ≠ j): the detector projections are B·d = (I − F)·diag(p)·(EU − O).
/// Like the paper, first order in f. Throws ModelError unless F is finite with a zero diagonal.
Mat3 cross_talk_matrix(const Mat3& f);

/// A CDC sensor with cross-talk (eq. 16, without dropping products of f and skew):
/// matrix = L·(I − F)·diag(p). The matrix is full; decompose_lower turns it back into a
/// rotation × lower-triangular form. Throws as lower_sensor and cross_talk_matrix.
SensorResponse lower_sensor_with_cross_talk(const Vec3& p, const SkewAngles& skew, const Mat3& f,
                                            const Vec3& offset);

/// The magnetic axes m_i (eqs. 19, 22) of a coil triad as the columns of the returned matrix,
/// in the coil frame: m_i = row i of U⁻¹, the reciprocal basis with m_i·c_j = δ_ij.
/// They are not unit vectors.
Mat3 magnetic_axes(const Triad& coil);

/// V_C = c1·(c2 × c3) = 1/(γ2 ξ3) (eq. 23, dimensionless).
double coil_volume(const Triad& coil);

/// V_M = m1·(m2 × m3) = γ2 ξ3 (eq. 23, dimensionless); V_C·V_M = 1.
double magnetic_volume(const Triad& coil);

/// The triad of the normalised magnetic axes m̂_i = m_i/|m_i|.
Triad magnetic_triad(const Triad& coil);

/// The magnetic-axes frame {i^M, j^M, k^M} (eq. 24): §1's frame built from m̂1, m̂2; columns
/// in the coil frame. k^M is along c3.
Mat3 magnetic_frame(const Triad& coil);

/// The exact rotation R with B^M = R·B^C (eq. 25), R = magnetic_frame(coil)ᵀ. Proper
/// (det +1).
Mat3 coil_to_magnetic_rotation(const Triad& coil);

/// The first-order R of eq. 25 from the coil-frame skew terms:
/// [[1, γ1, ξ1], [−γ1, 1, ξ2], [−ξ1, −ξ2, 1]]. Not orthonormal; its error is O(ε²).
Mat3 coil_to_magnetic_rotation_first_order(const SkewAngles& coil_skew);

/// The same CSC sensor written in the magnetic-axes frame (eq. 28, Table 4): the lower form
/// L_M·diag(p_i/|m_i|) with L_M from the magnetic triad, so that
/// magnetic.matrix = R · upper_sensor(p, coil.skew(), offset).matrix. Throws as upper_sensor.
SensorResponse magnetic_frame_sensor(const Vec3& p, const Triad& coil, const Vec3& offset);

/// Eq. 29: Ψ = √(γ1² + ξ1² + ξ2²) in rad, the orientation error from reading upper-form
/// parameters as lower-form ones (or the reverse); to first order the angle of R.
double psi(const SkewAngles& skew);

/// The rotation matrix for a rotation vector (axis × angle, rad), exact (Eigen::AngleAxisd).
/// Throws ModelError for non-finite input.
Mat3 rotation_from_vector(const Vec3& rotation_rad);

/// The rotation vector (axis × angle, rad, angle in [0, π]) of a rotation matrix. Throws
/// ModelError unless the matrix is orthonormal with det +1 to 1e-9.
Vec3 rotation_vector(const Mat3& rotation);

/// The rotation angle in rad (in [0, π]) of a rotation matrix. Throws as rotation_vector.
double rotation_angle(const Mat3& rotation);

}  // namespace coil::model
