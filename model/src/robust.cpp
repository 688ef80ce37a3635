// Huber reweighting, the robust linear solve and covariance propagation shared by the fits
// (calibration.md §1.4, MATH.md §7.3).
#include "robust.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

namespace coil::model::detail {
namespace {

constexpr double kMadToSigma = 1.4826;

}  // namespace

double mad_scale(const Eigen::VectorXd& r) {
  std::vector<double> a(static_cast<std::size_t>(r.size()));
  for (Eigen::Index i = 0; i < r.size(); ++i) a[static_cast<std::size_t>(i)] = std::abs(r[i]);
  const auto mid = a.begin() + static_cast<std::ptrdiff_t>(a.size() / 2);
  std::nth_element(a.begin(), mid, a.end());
  return kMadToSigma * *mid;
}

HuberWeights huber_weights(const Eigen::VectorXd& r, int parameters, bool robust,
                           double floor_scale) {
  const auto n = r.size();
  HuberWeights out;
  out.w = Eigen::VectorXd::Ones(n);
  const double scale = robust ? mad_scale(r) : 0.0;
  double sum_psi2 = 0.0;
  Eigen::Index unclipped = n;
  if (robust && scale > floor_scale) {
    const double limit = kHuberC * scale;
    for (Eigen::Index i = 0; i < n; ++i) {
      if (std::abs(r[i]) > limit) {
        out.w[i] = limit / std::abs(r[i]);
        --unclipped;
      }
    }
  }
  for (Eigen::Index i = 0; i < n; ++i) sum_psi2 += (out.w[i] * r[i]) * (out.w[i] * r[i]);
  // Huber (1981, §7.6; R's MASS::summary.rlm does the same): K²·Σψ²/(N − p) / (m/N)², with ψ' = 1
  // on the m unclipped points and 0 on the others, so K = 1 + (p/N)·var(ψ')/mean(ψ')² = 1 +
  // (p/N)·(1 − m/N)/(m/N). Without K the 1σ of a 9-parameter fit to 100 points came out 1.3 % low
  // (MATH.md §7.3).
  const double frac = static_cast<double>(unclipped) / static_cast<double>(n);
  const double k =
      1.0 + static_cast<double>(parameters) / static_cast<double>(n) * (1.0 - frac) / frac;
  out.variance_factor = k * k * sum_psi2 / static_cast<double>(n - parameters) / (frac * frac);
  out.downweighted = static_cast<int>(n - unclipped);
  return out;
}

RobustSolution robust_linear_solve(const Eigen::MatrixXd& x, const Eigen::VectorXd& y,
                                   Eigen::VectorXd start, const FitOptions& options) {
  const auto p = static_cast<int>(x.cols());
  RobustSolution out;
  out.coef = std::move(start);
  out.weights = huber_weights(y - x * out.coef, p, false, 0.0);
  if (!options.robust) return out;
  const double floor_scale = 1e-12 * std::max(1.0, y.cwiseAbs().maxCoeff());
  for (int it = 1; it <= options.max_iterations; ++it) {
    const HuberWeights w = huber_weights(y - x * out.coef, p, true, floor_scale);
    if (w.downweighted == 0) break;
    // Weighted normal equations: the fits' designs are well conditioned (the thin-shell fit's
    // condition number is at most kMaxHarmonicCondition), and a QR of the weighted design per
    // iteration made a 1000-point thin-shell fit ten times slower than its plain solve.
    const Eigen::MatrixXd xw = w.w.asDiagonal() * x;
    const Eigen::VectorXd next = (x.transpose() * xw).ldlt().solve(xw.transpose() * y);
    const double change = (next - out.coef).cwiseAbs().maxCoeff();
    out.coef = next;
    out.iterations = std::max(out.iterations, it + 1);
    if (change <= 1e-13 * std::max(1.0, out.coef.cwiseAbs().maxCoeff())) break;
  }
  out.weights = huber_weights(y - x * out.coef, p, true, floor_scale);
  return out;
}

void require_points(std::size_t have, std::size_t need, std::string_view fit) {
  if (have < need) {
    throw FitRefused(std::string(fit) + " fit: only " + std::to_string(have) +
                     " points, at least " + std::to_string(need) + " needed");
  }
}

Eigen::VectorXd symmetric_eigenvalues(const Eigen::MatrixXd& m) {
  return Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd>(m, Eigen::EigenvaluesOnly).eigenvalues();
}

Eigen::MatrixXd propagate_covariance(
    const Eigen::VectorXd& theta, const Eigen::MatrixXd& cov, const Eigen::VectorXd& step,
    const std::function<Eigen::VectorXd(const Eigen::VectorXd&)>& f) {
  Eigen::MatrixXd jac;
  for (Eigen::Index j = 0; j < theta.size(); ++j) {
    Eigen::VectorXd plus = theta;
    Eigen::VectorXd minus = theta;
    plus[j] += step[j];
    minus[j] -= step[j];
    const Eigen::VectorXd d = (f(plus) - f(minus)) / (2.0 * step[j]);
    if (j == 0) jac.resize(d.size(), theta.size());
    jac.col(j) = d;
  }
  return jac * cov * jac.transpose();
}

}  // namespace coil::model::detail
