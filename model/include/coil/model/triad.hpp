// A skew triad of unit axes and its orthogonal frame (MATH.md §1, paper §2.2, eqs. 3-4).
#pragma once

#include "coil/model/types.hpp"

namespace coil::model {

/// The three free skew terms of U⁻¹ (MATH.md §1): γ1, ξ1, ξ2. They are matrix elements
/// (dimensionless), equal to small angles in rad to first order.
struct SkewAngles {
  double gamma1 = 0.0;
  double xi1 = 0.0;
  double xi2 = 0.0;
};

/// The smallest volume det[a1 a2 a3] (and |â1 × â2|) a triad may have; below it the axes
/// are treated as coplanar (or parallel) and rejected.
inline constexpr double kMinTriadVolume = 1e-9;

/// The orthogonal frame {i, j, k} of eq. 3 built from two axes given in any frame:
/// i = a1, k = (a1 × a2)/|a1 × a2|, j = k × i. Returns the matrix whose columns are i, j, k
/// in the input frame, so Fᵀ·v expresses v in {i, j, k}. Throws ModelError if a1 or a2 is
/// zero or non-finite, or if they are parallel.
Mat3 orthogonal_frame(const Vec3& a1, const Vec3& a2);

/// Three non-coplanar, right-handed unit axes (coil c, detector d, or normalised magnetic m̂),
/// held in their own frame {i, j, k} (eq. 3): the axes matrix A = U is upper triangular with
/// unit columns and a positive diagonal. Immutable value type.
class Triad {
 public:
  /// The axes a1, a2, a3 in any frame; each is normalised first (its length is ignored).
  /// Throws ModelError for zero or non-finite vectors, parallel or coplanar axes, or a
  /// left-handed set (a3 on the negative side of a1 × a2: model a reversed axis as a negative
  /// coil scale instead).
  static Triad from_unit_vectors(const Vec3& a1, const Vec3& a2, const Vec3& a3);

  /// From the inter-axis cosines n_ij = a_i·a_j (dimensionless). Throws ModelError unless
  /// they are finite and describe non-coplanar axes (Gram determinant > 0).
  static Triad from_cosines(double n12, double n13, double n23);

  /// From the inter-axis deviations d_ij = 90° − ∠(a_i, a_j) in rad (positive when the axes
  /// lean together), n_ij = sin d_ij. Throws ModelError as from_cosines, or if |d_ij| ≥ π/2.
  static Triad from_deviations(double d12_rad, double d13_rad, double d23_rad);

  /// From the free skew terms γ1, ξ1, ξ2 of U⁻¹; γ2 and ξ3 follow from unit columns (eq. 4).
  /// Throws ModelError for non-finite input or a volume 1/(γ2 ξ3) below kMinTriadVolume.
  static Triad from_skew(const SkewAngles& skew);

  /// From the three off-diagonal elements of U (Table 3's n12, n13, n23): u12 = U(0,1) = a1·a2,
  /// u13 = U(0,2) = a1·a3, u23 = U(1,2) (not the cosine a2·a3). The diagonal follows from unit
  /// columns. Throws ModelError for non-finite input or degenerate axes.
  static Triad from_axes_elements(double u12, double u13, double u23);

  /// From an upper-triangular matrix whose columns are the unit axes (as axes() returns).
  /// Entries below the diagonal must be zero, columns unit to 1e-9 and the diagonal
  /// positive; the columns are renormalised exactly. Throws ModelError otherwise.
  static Triad from_axes_matrix(const Mat3& upper);

  /// The orthogonal triad: U = U⁻¹ = I.
  static Triad orthogonal();

  /// A = U: the axes as columns in {i, j, k}; upper triangular, unit columns (dimensionless).
  const Mat3& axes() const { return u_; }
  /// U⁻¹ = [[1, γ1, ξ1], [0, γ2, ξ2], [0, 0, ξ3]] (eq. 7); its rows are the magnetic axes.
  const Mat3& u_inverse() const { return u_inv_; }

  /// γ1 of U⁻¹ (dimensionless).
  double gamma1() const { return u_inv_(0, 1); }
  /// γ2 = √(1 + γ1²) (dimensionless).
  double gamma2() const { return u_inv_(1, 1); }
  /// ξ1 of U⁻¹ (dimensionless).
  double xi1() const { return u_inv_(0, 2); }
  /// ξ2 of U⁻¹ (dimensionless).
  double xi2() const { return u_inv_(1, 2); }
  /// ξ3 = √(1 + ξ1² + ξ2² + 2 ξ1 ξ2 n12) (dimensionless).
  double xi3() const { return u_inv_(2, 2); }
  /// The free skew terms (γ1, ξ1, ξ2).
  SkewAngles skew() const { return {gamma1(), xi1(), xi2()}; }

  /// The inter-axis cosines (n12, n13, n23), n_ij = a_i·a_j (dimensionless).
  Vec3 cosines() const;
  /// The inter-axis deviations from 90° (d12, d13, d23) in rad, d_ij = asin n_ij.
  Vec3 deviations() const;
  /// The volume V = det[a1 a2 a3] = 1/(γ2 ξ3) of the parallelepiped of the axes (eq. 23).
  double volume() const { return u_(0, 0) * u_(1, 1) * u_(2, 2); }

 private:
  Triad(const Mat3& u, const Mat3& u_inv) : u_(u), u_inv_(u_inv) {}

  Mat3 u_;
  Mat3 u_inv_;
};

}  // namespace coil::model
