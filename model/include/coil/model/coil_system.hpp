// The three-axis coil system: field ↔ currents (MATH.md §2, paper eqs. 1-8).
#pragma once

#include "coil/model/triad.hpp"
#include "coil/model/types.hpp"

namespace coil::model {

/// A current source channel's own error: delivered_A = gain · commanded_A + offset_A.
struct SourceCalibration {
  /// Delivered per commanded current (dimensionless); must be finite and non-zero.
  double gain = 1.0;
  /// Delivered current at zero command, in A.
  double offset_A = 0.0;
};

/// The command (A) that makes the source deliver `delivered_A`. Throws ModelError for a zero
/// or non-finite gain, a non-finite offset or a non-finite current.
double commanded_for_delivered(const SourceCalibration& cal, double delivered_A);

/// The current (A) the source delivers when commanded `commanded_A`. Throws ModelError for a
/// zero or non-finite gain, a non-finite offset or a non-finite current.
double delivered_for_commanded(const SourceCalibration& cal, double commanded_A);

/// Skew coil axes c_i with per-axis scale s_i and a background field, in the coil frame
/// {i^C, j^C, k^C} built from the coil axes (eq. 3). Immutable value type; all members are
/// safe to call concurrently.
class CoilSystem {
 public:
  /// `scale_nT_per_A`: field per current along each coil axis; a negative value is a coil wired
  /// with reversed polarity. `background_nT`: the field with all currents at zero, in the coil
  /// frame. Throws ModelError for a zero or non-finite scale or a non-finite background.
  CoilSystem(Triad triad, Vec3 scale_nT_per_A, Vec3 background_nT = Vec3::Zero());

  /// Eq. 7: the currents in A that make `target_nT` (coil frame) at the centre,
  /// I_i = (U⁻¹ (B − B_bg))_i / s_i, by back substitution on the upper-triangular U.
  /// Throws ModelError for a non-finite target.
  Vec3 currents_for(const Vec3& target_nT) const;

  /// Eq. 8: the field in nT (coil frame) the currents `currents_A` make,
  /// B = U (s ∘ I) + B_bg. Throws ModelError for non-finite currents.
  Vec3 field_from(const Vec3& currents_A) const;

  /// The field per current, U·diag(s), in nT/A (eq. 2): B − B_bg = field_per_current() · I.
  Mat3 field_per_current() const;

  /// The coil axes.
  const Triad& triad() const { return triad_; }
  /// The scale s_i in nT/A along each coil axis (sign = polarity).
  const Vec3& scale_nT_per_A() const { return scale_nT_per_A_; }
  /// The background field in nT, coil frame.
  const Vec3& background_nT() const { return background_nT_; }

  /// The same coils with another background field (nT, coil frame), e.g. after re-measuring
  /// the ambient field. Throws ModelError for a non-finite background.
  CoilSystem with_background(const Vec3& background_nT) const;

 private:
  Triad triad_;
  Vec3 scale_nT_per_A_;
  Vec3 background_nT_;
};

}  // namespace coil::model
