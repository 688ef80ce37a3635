// Calibration of the coil system itself (issue 13, MATH.md §7.8): the coil-scalar fit of the
// coil scales, axes and background from a scalar magnetometer's |B|, and the coil-vector fit of
// the full coil matrix from a calibrated vector reference magnetometer.
//
// Error handling as in fit.hpp: points that cannot determine the parameters (too few, a design
// whose conditioning is below the documented threshold, no convergence) throw FitRefused with
// the reason; input the model cannot represent (non-finite numbers, a non-positive magnitude)
// throws ModelError. Pure functions, safe to call concurrently.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstddef>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "coil/model/coil_system.hpp"
#include "coil/model/conventions.hpp"
#include "coil/model/fit.hpp"
#include "coil/model/triad.hpp"
#include "coil/model/types.hpp"

namespace coil::model {

/// The coil fits, by the names calibration.fit uses.
enum class CoilFitMethod { coil_scalar, coil_vector };

/// "coil-scalar" or "coil-vector".
std::string_view to_string(CoilFitMethod method);

/// The coil fit named `name` ("coil-scalar", "coil-vector"); nullopt for anything else.
std::optional<CoilFitMethod> parse_coil_fit_method(std::string_view name);

/// One point of the coil-scalar fit.
struct CoilScalarPoint {
  /// The currents in the three coils, A, as delivered (read back, or the command through the
  /// source calibration).
  Vec3 currents_A = Vec3::Zero();
  /// The scalar magnetometer's |B| at the coil centre, nT; must be positive.
  double magnitude_nT = 0.0;
  /// When it was measured, s on any common origin (the daemon: the midpoint of its averaging
  /// window, since the sweep started): the time of the drift model.
  double t_s = 0.0;
  /// 1σ of magnitude_nT from the point's own scatter (the standard error of its mean), nT;
  /// 0 when unknown. With every point's known, the fit tests its residual against their pooled
  /// RMS (χ², MATH.md §7.10).
  double sigma_nT = 0.0;
};

/// One point of the coil-vector fit.
struct CoilVectorPoint {
  /// The currents in the three coils, A, as for CoilScalarPoint.
  Vec3 currents_A = Vec3::Zero();
  /// The calibrated vector reference magnetometer's B, nT, in its own orthogonal frame (the
  /// facility frame).
  Vec3 field_nT = Vec3::Zero();
  /// When it was measured, s, as CoilScalarPoint::t_s.
  double t_s = 0.0;
  /// 1σ of each component of field_nT from the point's own scatter, nT; zero when unknown
  /// (then no χ² test), as CoilScalarPoint::sigma_nT.
  Vec3 sigma_nT = Vec3::Zero();
};

/// The highest order of the background drift polynomial the coil fits take.
inline constexpr int kMaxCoilDriftOrder = 3;

/// The coil fits' χ² test (MATH.md §7.10): a residual whose χ² against the points' own noise
/// has a probability below this of being reached by that noise alone gets a warning.
inline constexpr double kMinChiSquareProbability = 1e-3;

/// A fitted parameter whose 1σ is more than this many times its sphere floor (MATH.md §7.8,
/// §7.10) gets a warning naming it and its expected error.
inline constexpr double kMaxFloorRatio = 3.0;

/// The background drift of a coil fit (MATH.md §7.10): the background at time t is
/// B_bg + Σ_{k=1..order} c_k (t − t_ref)^k, t_ref the middle of the points' time span.
struct CoilDrift {
  /// Polynomial order; 0: a constant background (no drift model).
  int order = 0;
  /// t_ref, s, on the points' time origin: the fitted background is the one at this time.
  double reference_t_s = 0.0;
  /// c_1 … c_order, nT/s^k, in the fit's frame (coil-scalar: coil frame; coil-vector:
  /// reference frame).
  std::vector<Vec3> coefficients;
  /// 1σ of each c_k, nT/s^k.
  std::vector<Vec3> coefficients_sigma;

  /// The drift at t_s: Σ c_k (t_s − t_ref)^k, nT (zero for order 0).
  Vec3 at(double t_s) const;
};

/// The χ² test of a fit's residual against its points' own noise (MATH.md §7.10).
struct ChiSquareTest {
  /// Σ (r_i/σ_i)² over every point (and component).
  double chi_square = 0.0;
  /// Degrees of freedom: residuals minus parameters.
  int dof = 0;
  /// P(χ² ≥ chi_square) for dof degrees of freedom: below kMinChiSquareProbability the
  /// residual is not the points' noise.
  double probability = 1.0;
};

/// The smallest reciprocal condition number (smallest/largest singular value) of the
/// coil-scalar fit's normalised Jacobian (MATH.md §7.8) the fit accepts. Measured with the
/// background of config/sim.json (|B_bg| ≈ 47 600 nT) and total fields of 50 000 nT: a full
/// sphere of total-field directions gives 0.22, a hemisphere 0.03–0.08, a 60° cap 0.003–0.013,
/// a 45° cap 0.001–0.004, a 30° cap 2–6e-4 and a 5° cap 1e-7 (depending on the cap's axis);
/// currents in a plane or along one axis, or total fields in a plane, give 0. At the threshold
/// the weakest parameter combination is known about 200 times worse than from a sphere.
inline constexpr double kMinCoilScalarConditioning = 1e-3;

/// The smallest ratio of the smallest to the largest singular value of the centred currents
/// (I − Ī) the coil-vector fit accepts: 1 for a sphere of currents, 0 for currents in a plane
/// or along one axis. Below it a column of the coil matrix is not determined.
inline constexpr double kMinCurrentSpread = 0.01;

/// Coil axes with their 1σ, in every convention the sensor fits report.
struct CoilAxes {
  /// γ1, ξ1, ξ2 of U⁻¹ (the merayo2000 parameters; dimensionless, ≈ rad). U = triad().axes()
  /// is the A of B = B_bg + A·diag(s)·I (eq. 8).
  SkewAngles skew;
  /// 1σ of (γ1, ξ1, ξ2), dimensionless.
  Vec3 skew_sigma = Vec3::Zero();
  /// Inter-axis deviations from 90° (d12, d13, d23), rad (the config's "deviations" form).
  Vec3 deviations_rad = Vec3::Zero();
  /// 1σ of the deviations, rad.
  Vec3 deviations_sigma_rad = Vec3::Zero();
  /// The triad in every Table 3 convention (as LinearCalibration::conventions).
  std::array<ConventionValues, 6> conventions;
  /// 1σ of each convention's parameters, same order and units (rad for angular ones). For
  /// luehr1999b, gamma's 1σ is meaningless when delta ≈ 0 (gamma is then undefined).
  std::array<Vec3, 6> convention_sigma;

  /// The triad of skew.
  Triad triad() const { return Triad::from_skew(skew); }
};

/// The order of the coil-scalar fit's parameters (its covariance's rows and columns):
/// s1, s2, s3 (nT/A), gamma1, xi1, xi2 (1), background x, y, z (nT, coil frame).
inline constexpr std::array<std::string_view, 9> kCoilScalarParameters{
    "s1", "s2", "s3", "gamma1", "xi1", "xi2", "background_x", "background_y", "background_z"};

/// The result of the coil-scalar fit.
struct CoilScalarFit {
  /// Points used.
  int points = 0;
  /// Fitted s_i, nT/A; the sign (polarity) is the configured coil's.
  Vec3 scale_nT_per_A = Vec3::Ones();
  /// 1σ of s, nT/A.
  Vec3 scale_sigma_nT_per_A = Vec3::Zero();
  /// Fitted coil axes, coil frame (eq. 3).
  CoilAxes axes;
  /// Fitted background field, nT, coil frame.
  Vec3 background_nT = Vec3::Zero();
  /// 1σ of the background, nT.
  Vec3 background_sigma_nT = Vec3::Zero();
  /// Covariance of the parameters in kCoilScalarParameters order; units their products.
  /// σ̂²·(JᵀJ)⁻¹ with Huber's factor when robust (MATH.md §7.3).
  Eigen::Matrix<double, 9, 9> covariance = Eigen::Matrix<double, 9, 9>::Zero();
  /// RMS of the residuals F_i − |B_i| (unweighted), nT.
  double residual_rms_nT = 0.0;
  /// The noise scale behind the covariance, √(Huber variance factor), nT.
  double sigma_nT = 0.0;
  /// F_i − |B_i| per point at the solution, nT.
  std::vector<double> residuals_nT;
  /// The final Huber weight of each point (1 = full weight; all 1 for plain LS).
  std::vector<double> weights;
  /// Indices of the points whose final weight is below 1, ascending.
  std::vector<std::size_t> downweighted;
  /// Gauss–Newton iterations.
  int iterations = 0;
  /// max_j |step_j|/σ_j of the last iteration (converged: below 1e-4, or the step was below
  /// 1e-12 relative).
  double last_step_sigma = 0.0;
  /// Reciprocal condition number of the normalised Jacobian at the solution (MATH.md §7.8).
  double conditioning = 0.0;
  /// The background drift fitted with the coil (coil frame); background_nT is the background
  /// at drift.reference_t_s.
  CoilDrift drift;
  /// The χ² test, when every point has its sigma_nT.
  std::optional<ChiSquareTest> chi_square;
  /// What the numbers cannot be trusted for: a residual inconsistent with the noise, a
  /// parameter more than kMaxFloorRatio times its sphere floor (MATH.md §7.10). Empty when
  /// the fit is sound.
  std::vector<std::string> warnings;

  /// The fitted coil system (eqs. 7, 8), coil frame, with the background of
  /// drift.reference_t_s.
  CoilSystem system() const;
};

/// Coil-scalar fit (MATH.md §7.8): the nine parameters s, (γ1, ξ1, ξ2), B_bg of
/// F_i = |B_bg + U(γ1, ξ1, ξ2)·diag(s)·I_i| by Gauss–Newton with Huber weights (as fit_scalar:
/// c = kHuberC, σ̂ = 1.4826·median|r|, options.robust), started from `configured` (whose
/// triad gives the convention: U is the exact U of MATH.md §2 in the coil frame), stopping when
/// every step is below 1e-4 of its 1σ (or 1e-12 relative). Throws FitRefused for fewer than 10
/// points, a normalised Jacobian with conditioning below kMinCoilScalarConditioning (the
/// message names the parameters it cannot separate), a diverging fit, or no convergence within
/// options.max_iterations; ModelError for non-finite input or a magnitude ≤ 0.
/// `drift_order` > 0 adds the background drift polynomial of MATH.md §7.10 (3·order more
/// parameters, in the points' t_s); FitRefused when the points span no time, ModelError for an
/// order outside 0..kMaxCoilDriftOrder. The zero-field points of a sweep belong in `points`:
/// they follow the same model. Warnings as CoilScalarFit::warnings.
CoilScalarFit fit_coil_scalar(std::span<const CoilScalarPoint> points, const CoilSystem& configured,
                              const FitOptions& options = {}, int drift_order = 0);

/// The coil matrix of a coil-vector fit factored as M = R·U·diag(s) (MATH.md §7.8).
struct CoilVectorDecomposition {
  /// s_i, nT/A, with the polarity the fit was given (or sign(M_ii)).
  Vec3 scale_nT_per_A = Vec3::Ones();
  /// 1σ of s, nT/A.
  Vec3 scale_sigma_nT_per_A = Vec3::Zero();
  /// The coil axes in their own frame (eq. 3).
  CoilAxes axes;
  /// R: B_reference = R·B_coil, proper rotation.
  Mat3 coil_to_reference = Mat3::Identity();
  /// R as a rotation vector (axis × angle), rad, and its 1σ about the reference axes.
  Vec3 rotation_rad = Vec3::Zero();
  /// 1σ of the rotation, rad.
  Vec3 rotation_sigma_rad = Vec3::Zero();
  /// The background in the coil frame, Rᵀ·B_bg, nT.
  Vec3 background_nT = Vec3::Zero();
  /// 1σ of that background, nT.
  Vec3 background_sigma_nT = Vec3::Zero();

  /// The coil system (eqs. 7, 8) in the coil frame.
  CoilSystem system() const;
};

/// The result of the coil-vector fit.
struct CoilVectorFit {
  /// Points used.
  int points = 0;
  /// M, nT/A: B = B_bg + M·I, reference frame.
  Mat3 field_per_current = Mat3::Identity();
  /// 1σ of each element of M, nT/A.
  Mat3 field_per_current_sigma = Mat3::Zero();
  /// B_bg, nT, reference frame.
  Vec3 background_nT = Vec3::Zero();
  /// 1σ of B_bg, nT.
  Vec3 background_sigma_nT = Vec3::Zero();
  /// Covariance of (M row-major, B_bg): M11 M12 M13 M21 … M33 (nT/A), Bx By Bz (nT).
  /// Components are fitted independently, so it is block-diagonal per row of M.
  Eigen::Matrix<double, 12, 12> covariance = Eigen::Matrix<double, 12, 12>::Zero();
  /// Per-component RMS of B_i − (B_bg + M·I_i), nT.
  Vec3 residual_rms_nT = Vec3::Zero();
  /// B_i − (B_bg + M·I_i) per point, nT.
  std::vector<Vec3> residuals_nT;
  /// Final Huber weight of each point, per component.
  std::vector<Vec3> weights;
  /// Indices of the points with a weight below 1 in any component, ascending.
  std::vector<std::size_t> downweighted;
  /// Reweighting iterations (the most of the three components; 1 for plain LS).
  int iterations = 1;
  /// The smallest/largest singular value of the centred currents (see kMinCurrentSpread).
  double current_spread = 0.0;
  /// M = R·U·diag(s), when M·diag(polarity) is a right-handed, non-singular matrix.
  std::optional<CoilVectorDecomposition> decomposition;
  /// Why decomposition is empty ("" when it is set).
  std::string decomposition_note;
  /// The background drift fitted with M (reference frame); background_nT is the background at
  /// drift.reference_t_s.
  CoilDrift drift;
  /// The χ² test, when every point has its sigma_nT.
  std::optional<ChiSquareTest> chi_square;
  /// As CoilScalarFit::warnings (the floors: MATH.md §7.10).
  std::vector<std::string> warnings;
};

/// Coil-vector fit (MATH.md §7.8): B_i = B_bg + M·I_i, 12 parameters by linear least squares
/// (column-pivoting QR on the centred currents, Huber-reweighted per component when
/// options.robust, as fit_vector), with the covariance, then M = R·U·diag(s). `polarity`: the
/// sign of each s (e.g. the configured coil's scales; only the signs are used); without it the
/// signs of M's diagonal. Throws FitRefused for fewer than 13 points or a current spread below
/// kMinCurrentSpread; ModelError for non-finite input. `drift_order` as fit_coil_scalar's
/// (the drift columns join each component's design).
CoilVectorFit fit_coil_vector(std::span<const CoilVectorPoint> points,
                              const FitOptions& options = {},
                              const std::optional<Vec3>& polarity = std::nullopt,
                              int drift_order = 0);

/// The coil-scalar result as named values for JSON (angles in arcsec, as report_values of a
/// FitReport): scale, axes in every convention, background, their 1σ, the covariance
/// (row-major, kCoilScalarParameters order, in the fit's own units), RMS, weights' summary.
std::vector<ReportValue> report_values(const CoilScalarFit& fit);

/// The coil-vector result as named values for JSON (angles in arcsec).
std::vector<ReportValue> report_values(const CoilVectorFit& fit);

}  // namespace coil::model
