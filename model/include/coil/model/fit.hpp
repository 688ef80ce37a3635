// Magnetometer calibration fits (calibration.md §1, §3, §6; MATH.md §3, §5): the vector fit
// against the facility's known field, the thin-shell spherical-harmonic fit, the scalar
// (Merayo 2000 / Olsen 2003) fit, and one report the daemon's calibration.fit turns into JSON.
//
// Error handling: geometry or data that cannot determine the parameters (a planar or tiny-cap
// sweep, too few points, a rank-deficient design, a fit that does not converge) throws
// FitRefused with the reason; input the model cannot represent at all (non-finite numbers, an
// unknown degree) throws ModelError as everywhere else in coil_model. A fit never returns
// numbers it could not determine.
#pragma once

#include <Eigen/Core>
#include <array>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "coil/model/conventions.hpp"
#include "coil/model/decompose.hpp"
#include "coil/model/types.hpp"

namespace coil::model {

/// Thrown when the points cannot determine the fitted parameters; what() gives the reason
/// (e.g. "directions span a plane", "only 8 points, at least 13 needed").
class FitRefused : public ModelError {
 public:
  explicit FitRefused(const std::string& what) : ModelError(what) {}
};

/// One calibration point: the field applied (facility frame) and the sensor's outputs.
struct FitPoint {
  /// The applied field in nT, facility (coil) frame, e.g. from eq. 8 with read-back currents.
  Vec3 field_nT = Vec3::Zero();
  /// The sensor's outputs in EU (nT-equivalent for a calibrated sensor).
  Vec3 output_EU = Vec3::Zero();
};

/// The smallest ratio of the smallest to the largest singular value of the normalised design
/// [1, b̂] (dimensionless) a fit accepts: about 0.58 for a full sphere, 0.03 for a 30° cap,
/// 0.001 for a 5° cap, 0 for a plane. Below it offsets and scales are not separable.
inline constexpr double kMinDirectionSpread = 0.01;

/// Huber tuning constant of the robust fits (calibration.md §1.4), in units of the residual
/// scale.
inline constexpr double kHuberC = 1.5;

/// The highest spherical-harmonic degree of the thin-shell fit.
inline constexpr int kMaxThinShellDegree = 4;

/// The largest condition number σ_max/σ_min of a shell's spherical-harmonic design (degree-1
/// columns scaled by |B|/F) the thin-shell fit accepts. 4π-normalised harmonics make a good
/// design's XᵀX/N close to I: Fibonacci sets of N ≥ (L+1)² + 1 points give 1.0–2.5, the
/// Gauss–Legendre grid of degree L fitted to degree ≤ L 1.0–1.8, a hemisphere 3.7 / 16 / 77 /
/// 390 at degree 1 / 2 / 3 / 4, a 120° cap 21 at degree 4; a Gauss–Legendre grid of degree 3
/// fitted to degree 4 is singular (its 7 longitudes alias m = ±4 into m = ∓3). Above it the
/// higher-degree coefficients are noise amplified by more than 100 (or aliases of lower ones).
inline constexpr double kMaxHarmonicCondition = 100.0;

/// Settings shared by the fits.
struct FitOptions {
  /// Huber-reweighted least squares (c = kHuberC, scale 1.4826·MAD); false for plain
  /// least squares. The vector and thin-shell fits weight each channel separately.
  bool robust = true;
  /// Iteration cap of the scalar Gauss–Newton and of the robust reweighting.
  int max_iterations = 50;
};

/// Which fit produced a report.
enum class FitMethod { vector, thin_shell, scalar };

/// The name calibration.fit uses: "vector", "thin-shell" or "scalar".
std::string_view to_string(FitMethod method);

/// The parameters in the Ørsted/DTU convention of calibration.md §1.1 (E = S P B + O):
/// s_i = 1/p_i (EU/nT) and the angles u1, u2, u3 (rad) of the olsen1999 convention.
struct OlsenParameters {
  /// Scale factors s (EU/nT).
  Vec3 s = Vec3::Ones();
  /// 1σ of s (EU/nT).
  Vec3 s_sigma = Vec3::Zero();
  /// Non-orthogonality angles u1, u2, u3 (rad).
  Vec3 u = Vec3::Zero();
  /// 1σ of u (rad).
  Vec3 u_sigma = Vec3::Zero();
};

/// A linear calibration B = response·(EU − offset), with its factorisations, conventions and
/// 1σ uncertainties (from σ̂²(JᵀJ)⁻¹, Huber-corrected when robust, propagated numerically
/// through the decomposition).
struct LinearCalibration {
  /// Offsets O in EU.
  Vec3 offset_EU = Vec3::Zero();
  /// 1σ of the offsets, EU.
  Vec3 offset_sigma_EU = Vec3::Zero();
  /// M with EU = O + M·B, in EU/nT (for the scalar fit, the triangular form's M).
  Mat3 output_per_field = Mat3::Identity();
  /// A = M⁻¹, in nT/EU.
  Mat3 response = Mat3::Identity();
  /// response = rotation · L·diag(p): magnetic-axes (lower) representation.
  TriangularDecomposition lower;
  /// 1σ of lower.p, nT/EU.
  Vec3 p_sigma = Vec3::Zero();
  /// 1σ of lower.skew (γ1, ξ1, ξ2), dimensionless (≈ rad).
  Vec3 skew_sigma = Vec3::Zero();
  /// response = rotation · U·diag(p): upper representation.
  TriangularDecomposition upper;
  /// Ψ of eq. 29 from the lower skew terms, rad.
  double psi_rad = 0.0;
  /// The rotation vector (rad) of lower.rotationᵀ, which takes facility-frame vectors into the
  /// sensor (lower-form) frame.
  Vec3 facility_to_sensor_rad = Vec3::Zero();
  /// 1σ of that rotation about the facility x, y, z axes, rad (zero when not observable).
  Vec3 rotation_sigma_rad = Vec3::Zero();
  /// False for the scalar fit: |B| alone does not fix the orientation (rotation = identity).
  bool orientation_observable = true;
  /// The sensor triad (lower.triad()) in every Table 3 convention.
  std::array<ConventionValues, 6> conventions;
  /// The same calibration in the §1.1 convention.
  OlsenParameters olsen;
};

/// The fit of one shell of the thin-shell method.
struct ShellFit {
  /// Mean field magnitude of the shell, nT.
  double magnitude_nT = 0.0;
  /// Points on the shell.
  int points = 0;
  /// rms_by_degree[n][k]: the RMS over the sphere of channel k's degree-n part, EU
  /// (4π-normalised harmonics: √Σ_m a_nm²).
  std::vector<Vec3> rms_by_degree;
  /// Per-channel RMS of the residual after degree L, EU.
  Vec3 residual_rms_EU = Vec3::Zero();
  /// Condition number of the shell's design at degree L (see kMaxHarmonicCondition).
  double condition_number = 0.0;
};

/// What the thin-shell fit finds beyond the linear calibration.
struct ThinShellResult {
  /// The harmonic degree L of the per-shell fits.
  int degree = 0;
  /// The degree asked for; nullopt: the highest (≤ kMaxThinShellDegree) the directions support.
  std::optional<int> requested_degree;
  /// Why degree is below kMaxThinShellDegree when none was asked for ("" otherwise), e.g.
  /// "fitted to degree 3, not 4: shell 1 (28 points at 50000 nT): the spherical-harmonic design
  /// to degree 4 has condition number … > 100 …".
  std::string degree_note;
  /// One entry per shell, by increasing magnitude.
  std::vector<ShellFit> shells;
  /// True with two or more shells: offsets separated from even- and scales from odd-degree
  /// non-linearity.
  bool separated = false;
  /// q_k of a_k00(F) = O_k + q_k F², EU/nT² (zero unless separated).
  Vec3 even_nonlinearity = Vec3::Zero();
  /// c_km of F·M_km + c_km F³ (degree 1), EU/nT³ (zero unless separated).
  Mat3 odd_nonlinearity = Mat3::Zero();
  /// Q_k of E_k ⊃ Bᵀ Q_k B, symmetric, EU/nT²: q_k·I plus the traceless part from the degree-2
  /// coefficients, a_k2m(F) = F²·(…) by least squares over the shells (MATH.md §7.5). Zero
  /// unless separated and degree ≥ 2.
  std::array<Mat3, 3> quadratic_nonlinearity{Mat3::Zero(), Mat3::Zero(), Mat3::Zero()};
  /// 1σ of each element of quadratic_nonlinearity, EU/nT², from the shells' coefficient
  /// covariance (σ̂²(XᵀX)⁻¹ with Huber's factor, MATH.md §7.5). Zero where Q is.
  std::array<Mat3, 3> quadratic_nonlinearity_sigma{Mat3::Zero(), Mat3::Zero(), Mat3::Zero()};
};

/// The result of calibration.fit, whatever the method.
struct FitReport {
  /// The fit that produced it.
  FitMethod method = FitMethod::vector;
  /// Points used.
  int points = 0;
  /// The linear calibration (degree-0/1 part for the thin-shell method).
  LinearCalibration linear;
  /// Per-channel residual RMS of EU − (O + M·B), EU (vector, thin-shell); zero for scalar.
  Vec3 residual_rms_EU = Vec3::Zero();
  /// RMS of |B̂| − F, nT (scalar); for the others, of |response·(EU − O)| − |B|.
  double scalar_residual_rms_nT = 0.0;
  /// Gauss–Newton (scalar) or reweighting (vector, thin-shell: the most of any channel and
  /// shell) iterations; 1 for plain LS.
  int iterations = 1;
  /// Points whose robust weight ended below 1, in at least one channel for the vector and
  /// thin-shell fits (0 for plain LS). Each channel has its own weights, so for Gaussian noise
  /// about 1 − 0.866³ ≈ 35 % of the points (MATH.md §7.3).
  int downweighted_points = 0;
  /// Their indices into the points given to the fit, ascending.
  std::vector<std::size_t> downweighted;
  /// The fraction of the fit's residuals whose robust weight ended below 1: of the N magnitude
  /// residuals (scalar) or of the 3N channel residuals (vector, thin-shell). About 0.134 for
  /// Gaussian noise, P(|r| > 1.5σ) (MATH.md §7.3); 0 for plain LS.
  double downweighted_fraction = 0.0;
  /// Thin-shell details, for method thin_shell only.
  std::optional<ThinShellResult> thin_shell;
  /// The full covariance of the fitted parameters, rows and columns in covariance_parameters
  /// order: scalar O1..3 (EU), s1..3 (EU/nT), u1..3 (rad) of calibration.md §1.1; vector and
  /// thin-shell O_k (EU), M_k1..3 (EU/nT) per channel k (block-diagonal: channels are fitted
  /// independently). σ̂²(JᵀJ)⁻¹, with Huber's factor when robust (MATH.md §7.3).
  Eigen::MatrixXd covariance;
  /// The names of covariance's rows: "O1", "s1", "u1" (scalar) or "O1", "M11", "M12", ….
  std::vector<std::string> covariance_parameters;
};

/// Vector fit: EU = O + M·B, 12 parameters by (robust) linear least squares with a
/// column-pivoting QR, then the decompositions. Throws FitRefused for fewer than 13 points,
/// a direction spread below kMinDirectionSpread, a zero field, or a response that is singular
/// or left-handed; ModelError for non-finite input.
FitReport fit_vector(std::span<const FitPoint> points, const FitOptions& options = {});

/// Scalar calibration (calibration.md §1): the 9 parameters O, s, u from |B| = F alone,
/// Gauss–Newton from identity (s = 1, O = 0, u = 0) with an analytic Jacobian and Huber
/// weights; stops when every step is below 1e-4 of its 1σ (or 1e-12 relative). The orientation
/// is not observable. Throws FitRefused for fewer than 10 points, outputs whose directions
/// have a spread below kMinDirectionSpread, no convergence within options.max_iterations or a
/// singular normal matrix; ModelError for non-finite or non-positive magnitudes.
FitReport fit_scalar(std::span<const Vec3> outputs_EU, std::span<const double> magnitudes_nT,
                     const FitOptions& options = {});

/// Scalar calibration of FitPoints, with F_i = |field_nT| (the facility's magnitude as the
/// reference; the directions are not used).
FitReport fit_scalar(std::span<const FitPoint> points, const FitOptions& options = {});

/// Thin-shell fit (calibration.md §3): points are grouped into shells by |B| (relative
/// tolerance 1e-3); each channel on each shell is expanded in 4π-normalised real spherical
/// harmonics of b̂ to degree L (1–4; the degree-1 terms scaled by |B_i|/F so small
/// magnitude errors stay linear), by Huber-reweighted least squares per shell and channel
/// (options.robust, as fit_vector). One shell: O = a00, M = √3·a1m/F. Two or more:
/// a00(F) = O + qF², √3·a1m(F) = F·M + cF³ by least squares over the shells.
/// L is `degree` when given; without it, the highest degree ≤ kMaxThinShellDegree at which
/// every shell has (L+1)² + 1 points and a design condition number ≤ kMaxHarmonicCondition,
/// with the reason in thin_shell->degree_note when that is below 4. Throws ModelError for a
/// degree outside 1–4; FitRefused for a given degree a shell cannot support (too few points,
/// or a condition number above kMaxHarmonicCondition; the message names the degree the
/// directions do support), when no degree fits, for a direction spread below
/// kMinDirectionSpread, or two shells with the same magnitude only.
FitReport fit_thin_shell(std::span<const FitPoint> points, std::optional<int> degree,
                         const FitOptions& options = {});

/// Runs the fit named by `method` (degree is used by thin_shell only; nullopt: the highest the
/// directions support, see fit_thin_shell).
FitReport fit(FitMethod method, std::span<const FitPoint> points,
              std::optional<int> degree = std::nullopt, const FitOptions& options = {});

/// One named group of numbers of a report, for the daemon to write as JSON.
struct ReportValue {
  /// Dotted name, e.g. "lower.p", "conventions.olsen1999", "thin_shell.shell1.rms_by_degree".
  std::string name;
  /// The numbers (a vector's components; a matrix row-major).
  std::vector<double> values;
  /// Their unit, e.g. "nT/EU", "EU", "arcsec", "1".
  std::string unit;
};

/// Per point, EU − (O + M·B) under the report's linear calibration, EU.
std::vector<Vec3> vector_residuals(const FitReport& report, std::span<const FitPoint> points);
/// Per point, |response·(EU − O)| − |B| under the report's linear calibration, nT.
std::vector<double> scalar_residuals(const FitReport& report, std::span<const FitPoint> points);

/// The report as named values, angles in arcsec, in a fixed order.
std::vector<ReportValue> report_values(const FitReport& report);

}  // namespace coil::model
