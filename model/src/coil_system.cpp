// Field ↔ currents for a skew three-axis coil system (MATH.md §2, eqs. 1-8).
#include "coil/model/coil_system.hpp"

#include <string>
#include <utility>

#include "checks.hpp"

namespace coil::model {
namespace {

using detail::require_finite;

void check_source(const SourceCalibration& cal, double amps) {
  require_finite(cal.gain, "source gain");
  require_finite(cal.offset_A, "source offset");
  require_finite(amps, "current");
  if (cal.gain == 0.0) throw ModelError("source gain is zero: no command reaches any current");
}

}  // namespace

double commanded_for_delivered(const SourceCalibration& cal, double delivered_A) {
  check_source(cal, delivered_A);
  return (delivered_A - cal.offset_A) / cal.gain;
}

double delivered_for_commanded(const SourceCalibration& cal, double commanded_A) {
  check_source(cal, commanded_A);
  return cal.gain * commanded_A + cal.offset_A;
}

CoilSystem::CoilSystem(Triad triad, Vec3 scale_nT_per_A, Vec3 background_nT)
    : triad_(std::move(triad)),
      scale_nT_per_A_(std::move(scale_nT_per_A)),
      background_nT_(std::move(background_nT)) {
  require_finite(scale_nT_per_A_, "coil scale (nT/A)");
  require_finite(background_nT_, "background field (nT)");
  for (int i = 0; i < 3; ++i) {
    if (scale_nT_per_A_[i] == 0.0) {
      throw ModelError("coil scale of axis " + std::to_string(i + 1) +
                       " is zero: that coil makes no field, so no current can be solved for");
    }
  }
}

Vec3 CoilSystem::currents_for(const Vec3& target_nT) const {
  require_finite(target_nT, "target field (nT)");
  // s ∘ I solves U (s ∘ I) = B − B_bg. U is upper triangular with U(0,0) = 1, so back
  // substitution is exact and needs no general inverse; written out because Eigen's generic
  // triangular solver is several times slower at this size.
  const Mat3& u = triad_.axes();
  const Vec3 b = target_nT - background_nT_;
  const double x3 = b[2] / u(2, 2);
  const double x2 = (b[1] - u(1, 2) * x3) / u(1, 1);
  const double x1 = b[0] - u(0, 1) * x2 - u(0, 2) * x3;
  return Vec3(x1, x2, x3).cwiseQuotient(scale_nT_per_A_);
}

Vec3 CoilSystem::field_from(const Vec3& currents_A) const {
  require_finite(currents_A, "currents (A)");
  // A plain fixed-size product: the zeros below U's diagonal cost less than a triangular view.
  return triad_.axes() * scale_nT_per_A_.cwiseProduct(currents_A) + background_nT_;
}

Mat3 CoilSystem::field_per_current() const { return triad_.axes() * scale_nT_per_A_.asDiagonal(); }

CoilSystem CoilSystem::with_background(const Vec3& background_nT) const {
  return CoilSystem(triad_, scale_nT_per_A_, background_nT);
}

}  // namespace coil::model
