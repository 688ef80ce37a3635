// What the calibration fits share (private): Huber reweighting with its covariance factor
// (calibration.md §1.4, MATH.md §7.3), the robust linear solve, point-count and conditioning
// checks, and numerical covariance propagation. Used by fit.cpp (sensor fits) and coil_fit.cpp
// (coil fits), so that every fit weights, refuses and reports its uncertainties the same way.
#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <functional>
#include <string_view>

#include "coil/model/fit.hpp"

namespace coil::model::detail {

/// Arcseconds per radian, for reports.
inline constexpr double kArcsecPerRad = 648000.0 / 3.14159265358979323846;

/// Huber weights of one set of residuals.
struct HuberWeights {
  /// w_i = min(1, c·σ̂/|r_i|), c = kHuberC, σ̂ = 1.4826·median|r| (all 1 for plain LS).
  Eigen::VectorXd w;
  /// Huber's covariance factor K²·Σψ²/(N − n) / (m/N)², ψ = w·r, m = points with weight 1,
  /// K = 1 + (n/N)(1 − m/N)/(m/N) (Huber 1981, §7.6; as R's MASS::summary.rlm): the σ̂² that
  /// multiplies (JᵀJ)⁻¹. For plain LS, Σr²/(N − n).
  double variance_factor = 0.0;
  /// Points with weight below 1.
  int downweighted = 0;
};

/// 1.4826·median|r|, the residual scale of the Huber weights.
double mad_scale(const Eigen::VectorXd& r);

/// The Huber weights of residuals `r` of a fit with `parameters` unknowns. With `robust` false,
/// or a residual scale at or below `floor_scale` (a noiseless fit), every weight is 1.
HuberWeights huber_weights(const Eigen::VectorXd& r, int parameters, bool robust,
                           double floor_scale);

/// The result of robust_linear_solve.
struct RobustSolution {
  Eigen::VectorXd coef;
  HuberWeights weights;
  /// Reweighting iterations (1 for plain LS or when nothing was down-weighted).
  int iterations = 1;
};

/// y ≈ x·coef by iteratively reweighted least squares from `start` (the plain LS solution):
/// Huber weights until no point is down-weighted or the solution stops changing (1e-13
/// relative), at most options.max_iterations; plain LS when options.robust is false.
RobustSolution robust_linear_solve(const Eigen::MatrixXd& x, const Eigen::VectorXd& y,
                                   Eigen::VectorXd start, const FitOptions& options);

/// Throws FitRefused "<fit> fit: only <have> points, at least <need> needed".
void require_points(std::size_t have, std::size_t need, std::string_view fit);

/// The eigenvalues of a symmetric matrix, ascending.
Eigen::VectorXd symmetric_eigenvalues(const Eigen::MatrixXd& m);

/// cov_f = J·cov·Jᵀ with J = ∂f/∂θ at `theta` by central differences of `step`.
Eigen::MatrixXd propagate_covariance(
    const Eigen::VectorXd& theta, const Eigen::MatrixXd& cov, const Eigen::VectorXd& step,
    const std::function<Eigen::VectorXd(const Eigen::VectorXd&)>& f);

}  // namespace coil::model::detail
