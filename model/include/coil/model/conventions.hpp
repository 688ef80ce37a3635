// The published parametrizations of a skew triad (MATH.md §4, paper §6, Table 3), and the
// input forms a triad can be given in (config files, coilctl convert).
#pragma once

#include <array>
#include <optional>
#include <span>
#include <string_view>

#include "coil/model/triad.hpp"
#include "coil/model/types.hpp"

namespace coil::model {

/// The six parametrizations of Table 3. Each writes the upper-triangular axes matrix N
/// (columns = axes in the orthogonal frame) from three parameters.
enum class Convention {
  merayo2000,    ///< γ1, ξ1, ξ2: the U⁻¹ elements themselves (dimensionless, not angles)
  goedderz1999,  ///< g12, g13, g23: n_ij = −sin g_ij, unit diagonal (first order only)
  luehr1999a,    ///< v12, v13, v23
  luehr1999b,    ///< alpha, delta, gamma (= Sabaka 1997 type II)
  olsen1999,     ///< u1, u2, u3 (= Risbo & Olsen 1997)
  langel1994,    ///< g1, g2, g3 (= Sabaka 1997 type I; first order only)
};

/// Static description of one convention.
struct ConventionInfo {
  /// The convention described.
  Convention convention;
  /// Stable name used in configs and JSON, e.g. "olsen1999".
  std::string_view name;
  /// Parameter names in order, e.g. {"u1", "u2", "u3"}.
  std::array<std::string_view, 3> parameters;
  /// True if the parameters are angles (rad inside the model); false for merayo2000.
  bool angular;
  /// True if N has exactly unit columns; false for goedderz1999 and langel1994.
  bool exact;
  /// The publication(s), for humans.
  std::string_view reference;
};

/// All six conventions, in Table 3's order.
std::span<const ConventionInfo> conventions();

/// The description of one convention.
const ConventionInfo& info(Convention convention);

/// The convention named `name` ("merayo2000", ...); nullopt for anything else.
std::optional<Convention> parse_convention(std::string_view name);

/// The matrix N exactly as the convention writes it (Table 3), from its parameters (rad for
/// angular conventions). For goedderz1999 and langel1994 its columns are unit only to first
/// order. Throws ModelError for non-finite parameters or a square root of a negative number.
Mat3 convention_matrix(Convention convention, const Vec3& parameters);

/// max_i | |column_i(N)| − 1 | of convention_matrix (dimensionless): 0 to rounding for the
/// exact conventions, the error of the published first-order matrix otherwise.
double column_norm_error(Convention convention, const Vec3& parameters);

/// The triad the parameters describe. For the exact conventions this is N itself. For
/// goedderz1999 and langel1994 the off-diagonal (skew) terms of N are kept and the diagonal is
/// recomputed so the columns are unit; column_norm_error says how far N's own diagonal was
/// off. Throws ModelError for non-finite parameters or degenerate axes.
Triad triad_from_convention(Convention convention, const Vec3& parameters);

/// The parameters of `triad` in a convention (rad for angular ones); the inverse of
/// triad_from_convention. Canonical ranges: luehr1999b has delta ≥ 0 and gamma in (−π, π]
/// (gamma = 0 when delta = 0, where it is undefined). Throws ModelError if the triad is
/// outside the convention's domain (a diagonal of N that would have to be negative).
Vec3 convention_parameters(Convention convention, const Triad& triad);

/// One convention's view of a triad.
struct ConventionValues {
  /// The convention these values are in.
  Convention convention;
  /// Parameters, rad for angular conventions.
  Vec3 parameters;
  /// N from those parameters, as the convention writes it.
  Mat3 matrix;
  /// column_norm_error of that N.
  double column_norm_error;
};

/// The triad in every convention, in Table 3's order (for coil.describe, coilctl convert).
/// Throws ModelError if the triad is outside a convention's domain.
std::array<ConventionValues, 6> all_conventions(const Triad& triad);

/// Input forms with three numbers: every convention name, plus "deviations" (d12, d13, d23).
/// (The nine-number form "unit_vectors" is Triad::from_unit_vectors.)
/// Returns the parameter names of `form`, or nullopt for an unknown one.
std::optional<std::array<std::string_view, 3>> form_parameters(std::string_view form);

/// The triad for an input form name + three values in `unit`. The unit applies to angular
/// forms; merayo2000 values are dimensionless and must be given with AngleUnit::rad.
/// Throws ModelError naming the known forms for an unknown name, and as the constructors for
/// bad values.
Triad triad_from_form(std::string_view form, const Vec3& values, AngleUnit unit);

}  // namespace coil::model
