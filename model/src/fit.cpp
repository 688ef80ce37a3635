// The calibration fits: vector, scalar and thin-shell (calibration.md §1, §3, §6).
#include "coil/model/fit.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <Eigen/QR>
#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <numeric>

#include "checks.hpp"
#include "coil/model/sensor.hpp"
#include "robust.hpp"
#include "coil/model/spherical_harmonics.hpp"

namespace coil::model {
namespace {

using Eigen::MatrixXd;
using Eigen::VectorXd;
using Mat4 = Eigen::Matrix4d;
using Vec4 = Eigen::Vector4d;
using Mat9 = Eigen::Matrix<double, 9, 9>;
using Vec9 = Eigen::Matrix<double, 9, 1>;

// The decompositions run on dynamic-size matrices: every fixed size instantiates its own copy of
// Eigen's solver templates (4×4 and 9×9 eigen solvers, LU and LDLT took most of this file's
// build time), and at these sizes a heap-allocated matrix costs nothing measurable
// (detail::symmetric_eigenvalues is one such).
using detail::HuberWeights;
using detail::huber_weights;
using detail::kArcsecPerRad;
using detail::require_points;
using detail::symmetric_eigenvalues;

std::string count_str(std::size_t n) { return std::to_string(n); }

// Smallest / largest singular value of the design [1, b̂] scaled by 1/√N: how well the
// directions separate offsets (the constant column) from the three linear terms.
double direction_spread(const std::vector<Vec3>& unit) {
  Mat4 gram = Mat4::Zero();
  for (const Vec3& u : unit) {
    const Vec4 row(1.0, u.x(), u.y(), u.z());
    gram.noalias() += row * row.transpose();
  }
  const VectorXd ev = symmetric_eigenvalues(gram / static_cast<double>(unit.size())).cwiseMax(0.0);
  return std::sqrt(ev.minCoeff() / ev.maxCoeff());
}

void require_spread(const std::vector<Vec3>& unit, std::string_view what) {
  const double spread = direction_spread(unit);
  if (spread < kMinDirectionSpread) {
    throw FitRefused(std::string(what) + " do not span the sphere (spread " +
                     detail::str(spread) + " < " + detail::str(kMinDirectionSpread) +
                     "): a planar or small-cap sweep cannot separate offsets, scales and angles");
  }
}

// The down-weighting summary of a report: the points whose smallest weight (over the channels)
// is below 1, and the fraction of the `residuals` residuals with a weight below 1.
void set_downweighted(FitReport& report, const VectorXd& min_weight, int downweighted_residuals,
                      Eigen::Index residuals) {
  report.downweighted.clear();
  for (Eigen::Index i = 0; i < min_weight.size(); ++i) {
    if (min_weight[i] < 1.0) report.downweighted.push_back(static_cast<std::size_t>(i));
  }
  report.downweighted_points = static_cast<int>(report.downweighted.size());
  report.downweighted_fraction =
      static_cast<double>(downweighted_residuals) / static_cast<double>(residuals);
}

// θ → (offset, M) for the covariance propagation.
using LinearModel = std::function<void(const VectorXd& theta, Vec3& offset, Mat3& m)>;

constexpr int kDerived = 15;  // O(3), p(3), skew(3), rotation(3), olsen u(3)

Eigen::Matrix<double, kDerived, 1> derived(const Vec3& offset, const Mat3& m, const Mat3& r0) {
  const TriangularDecomposition lo = decompose_lower(m.inverse());
  Eigen::Matrix<double, kDerived, 1> d;
  d.segment<3>(0) = offset;
  d.segment<3>(3) = lo.p;
  d.segment<3>(6) = Vec3(lo.skew.gamma1, lo.skew.xi1, lo.skew.xi2);
  d.segment<3>(9) = rotation_vector(lo.rotation * r0.transpose());
  d.segment<3>(12) = convention_parameters(Convention::olsen1999, lo.triad());
  return d;
}

LinearCalibration make_linear(const VectorXd& theta, const MatrixXd& cov, const VectorXd& step,
                              const LinearModel& model, bool orientation_observable) {
  LinearCalibration out;
  model(theta, out.offset_EU, out.output_per_field);
  detail::require_finite(out.output_per_field, "fitted response");
  const double det = out.output_per_field.determinant();
  const double scale = out.output_per_field.colwise().norm().prod();
  if (!(std::abs(det) > 1e-12 * scale)) {
    throw FitRefused("fitted response is singular: the data do not determine all three axes");
  }
  if (det < 0.0) {
    throw FitRefused(
        "fitted response is left-handed (det < 0): a channel has reversed polarity; negate that "
        "channel's output and fit again");
  }
  out.response = out.output_per_field.inverse();
  out.lower = decompose_lower(out.response);
  out.upper = decompose_upper(out.response);
  out.psi_rad = psi(out.lower.skew);
  out.facility_to_sensor_rad = rotation_vector(out.lower.rotation.transpose());
  out.orientation_observable = orientation_observable;
  out.conventions = all_conventions(out.lower.triad());

  const Mat3 r0 = out.lower.rotation;
  const auto n = theta.size();
  MatrixXd jac(kDerived, n);
  for (Eigen::Index j = 0; j < n; ++j) {
    VectorXd plus = theta;
    VectorXd minus = theta;
    plus[j] += step[j];
    minus[j] -= step[j];
    Vec3 o;
    Mat3 m;
    model(plus, o, m);
    const auto dp = derived(o, m, r0);
    model(minus, o, m);
    const auto dm = derived(o, m, r0);
    jac.col(j) = (dp - dm) / (2.0 * step[j]);
  }
  const VectorXd sigma = (jac * cov * jac.transpose()).diagonal().cwiseMax(0.0).cwiseSqrt();
  out.offset_sigma_EU = sigma.segment<3>(0);
  out.p_sigma = sigma.segment<3>(3);
  out.skew_sigma = sigma.segment<3>(6);
  out.rotation_sigma_rad = orientation_observable ? Vec3(sigma.segment<3>(9)) : Vec3::Zero();
  out.olsen.s = out.lower.p.cwiseInverse();
  out.olsen.s_sigma = out.p_sigma.cwiseQuotient(out.lower.p.cwiseAbs2());
  out.olsen.u = convention_parameters(Convention::olsen1999, out.lower.triad());
  out.olsen.u_sigma = sigma.segment<3>(12);
  return out;
}

// θ laid out per channel k as [O_k, M_k0, M_k1, M_k2].
void offset_matrix_model(const VectorXd& theta, Vec3& offset, Mat3& m) {
  for (int k = 0; k < 3; ++k) {
    offset[k] = theta[4 * k];
    m.row(k) = theta.segment<3>(4 * k + 1).transpose();
  }
}

// The names of offset_matrix_model's θ: O1, M11, M12, M13, O2, M21, …
std::vector<std::string> offset_matrix_parameters() {
  std::vector<std::string> names;
  for (int k = 1; k <= 3; ++k) {
    names.push_back("O" + std::to_string(k));
    for (int j = 1; j <= 3; ++j) names.push_back("M" + std::to_string(k) + std::to_string(j));
  }
  return names;
}

VectorXd offset_matrix_steps(const VectorXd& theta) {
  double mmax = 0.0;
  for (int k = 0; k < 3; ++k) mmax = std::max(mmax, theta.segment<3>(4 * k + 1).cwiseAbs().maxCoeff());
  VectorXd step(12);
  for (int k = 0; k < 3; ++k) {
    step[4 * k] = 1e-6 * std::max(1.0, std::abs(theta[4 * k]));
    step.segment<3>(4 * k + 1).setConstant(1e-6 * mmax);
  }
  return step;
}

void check_points(std::span<const FitPoint> points) {
  for (const FitPoint& p : points) {
    detail::require_finite(p.field_nT, "calibration point field");
    detail::require_finite(p.output_EU, "calibration point output");
  }
}

std::vector<Vec3> field_directions(std::span<const FitPoint> points, std::string_view fit) {
  std::vector<Vec3> unit;
  unit.reserve(points.size());
  for (const FitPoint& p : points) {
    const double f = p.field_nT.norm();
    if (!(f > 0.0)) {
      throw FitRefused(std::string(fit) + " fit: a point has zero field (its direction is undefined)");
    }
    unit.push_back(p.field_nT / f);
  }
  return unit;
}

double scalar_misfit(std::span<const FitPoint> points, const LinearCalibration& lin) {
  double sum = 0.0;
  for (const FitPoint& p : points) {
    const double d = (lin.response * (p.output_EU - lin.offset_EU)).norm() - p.field_nT.norm();
    sum += d * d;
  }
  return std::sqrt(sum / static_cast<double>(points.size()));
}

// The spherical-harmonic design of one shell (mean magnitude f) to `degree`, the degree-1
// columns scaled by |B_i|/f so that a magnitude slightly off the shell stays linear in B.
MatrixXd harmonic_design(std::span<const FitPoint> points, const std::vector<std::size_t>& idx,
                         double f, int degree) {
  const int cols = harmonic_count(degree);
  MatrixXd x(static_cast<Eigen::Index>(idx.size()), cols);
  std::vector<double> row(static_cast<std::size_t>(cols));
  for (std::size_t i = 0; i < idx.size(); ++i) {
    const auto r = static_cast<Eigen::Index>(i);
    const Vec3& b = points[idx[i]].field_nT;
    real_spherical_harmonics(b, degree, row);
    for (int c = 0; c < cols; ++c) x(r, c) = row[static_cast<std::size_t>(c)];
    x.block(r, 1, 1, 3) *= b.norm() / f;
  }
  return x;
}

// The 2-norm condition number σ_max/σ_min of a design (∞ if singular), from the eigenvalues of
// XᵀX: exact enough to compare with kMaxHarmonicCondition.
double condition_number(const MatrixXd& x) {
  const VectorXd ev = symmetric_eigenvalues(x.transpose() * x);
  return ev[0] > 0.0 ? std::sqrt(ev[ev.size() - 1] / ev[0])
                     : std::numeric_limits<double>::infinity();
}

// The traceless symmetric Q̃ with b̂ᵀQ̃b̂ = Σ_m t_m Y_2m(b̂), t = (t_−2, …, t_2) (4π-normalised,
// no Condon–Shortley phase): Y_20 = √5 (3z² − 1)/2, Y_2±1 = √15 xz | yz, Y_22 = √15 (x² − y²)/2,
// Y_2−2 = √15 xy, so t_0 = Q̃zz/√5, t_2 = (Q̃xx − Q̃yy)/√15, t_−2 = 2Q̃xy/√15, t_1 = 2Q̃xz/√15,
// t_−1 = 2Q̃yz/√15 (MATH.md §7.5).
Mat3 traceless_quadratic(const Eigen::Matrix<double, 5, 1>& t) {
  const double r5 = std::sqrt(5.0);
  const double r15 = std::sqrt(15.0);
  const double zz = r5 * t[2];
  const double xx_minus_yy = r15 * t[4];
  Mat3 q;
  q(0, 0) = (xx_minus_yy - zz) / 2.0;
  q(1, 1) = (-xx_minus_yy - zz) / 2.0;
  q(2, 2) = zz;
  q(0, 1) = q(1, 0) = r15 * t[0] / 2.0;
  q(0, 2) = q(2, 0) = r15 * t[3] / 2.0;
  q(1, 2) = q(2, 1) = r15 * t[1] / 2.0;
  return q;
}

// Olsen 1999 / §1.1 P(u): rows are the sensor axes in the sensor's orthogonal frame.
Mat3 olsen_p(const Vec3& u) {
  const double w2 = 1.0 - std::sin(u[1]) * std::sin(u[1]) - std::sin(u[2]) * std::sin(u[2]);
  if (!(w2 > 0.0)) throw FitRefused("scalar fit diverged: the axis angles left their domain");
  Mat3 p;
  p << 1.0, 0.0, 0.0, -std::sin(u[0]), std::cos(u[0]), 0.0, std::sin(u[1]), std::sin(u[2]),
      std::sqrt(w2);
  return p;
}

// dP/du_j, analytic.
std::array<Mat3, 3> olsen_p_derivatives(const Vec3& u) {
  const double w = olsen_p(u)(2, 2);
  std::array<Mat3, 3> d;
  for (Mat3& m : d) m.setZero();
  d[0](1, 0) = -std::cos(u[0]);
  d[0](1, 1) = -std::sin(u[0]);
  d[1](2, 0) = std::cos(u[1]);
  d[1](2, 2) = -std::sin(u[1]) * std::cos(u[1]) / w;
  d[2](2, 1) = std::cos(u[2]);
  d[2](2, 2) = -std::sin(u[2]) * std::cos(u[2]) / w;
  return d;
}

// θ = [O(3), s(3), u(3)] → B = P⁻¹ S⁻¹ (E − O), i.e. M = S P.
void scalar_model(const VectorXd& theta, Vec3& offset, Mat3& m) {
  offset = theta.segment<3>(0);
  m = Vec3(theta.segment<3>(3)).asDiagonal() * olsen_p(theta.segment<3>(6));
}

}  // namespace

std::string_view to_string(FitMethod method) {
  switch (method) {
    case FitMethod::vector:
      return "vector";
    case FitMethod::thin_shell:
      return "thin-shell";
    case FitMethod::scalar:
      return "scalar";
  }
  return "unknown";
}

FitReport fit_vector(std::span<const FitPoint> points, const FitOptions& options) {
  check_points(points);
  require_points(points.size(), 13, "vector");
  const std::vector<Vec3> unit = field_directions(points, "vector");
  require_spread(unit, "vector fit: the field directions");

  const auto n = static_cast<Eigen::Index>(points.size());
  double f_mean = 0.0;
  for (const FitPoint& p : points) f_mean += p.field_nT.norm();
  f_mean /= static_cast<double>(n);
  // The B columns are scaled by 1/F̄ so the design is well conditioned.
  MatrixXd x(n, 4);
  MatrixXd y(n, 3);
  for (Eigen::Index i = 0; i < n; ++i) {
    const FitPoint& p = points[static_cast<std::size_t>(i)];
    x(i, 0) = 1.0;
    x.block<1, 3>(i, 1) = p.field_nT.transpose() / f_mean;
    y.row(i) = p.output_EU.transpose();
  }
  Eigen::ColPivHouseholderQR<MatrixXd> qr(x);
  if (qr.rank() < 4) throw FitRefused("vector fit: the design matrix is rank deficient");
  MatrixXd coef = qr.solve(y);
  const Mat4 xtx_inv = (x.transpose() * x).inverse();

  FitReport report;
  report.method = FitMethod::vector;
  report.points = static_cast<int>(n);
  VectorXd theta(12);
  MatrixXd cov = MatrixXd::Zero(12, 12);
  const Vec4 unscale(1.0, 1.0 / f_mean, 1.0 / f_mean, 1.0 / f_mean);
  int iterations = 1;
  VectorXd min_weight = VectorXd::Ones(n);
  int downweighted_residuals = 0;
  for (int k = 0; k < 3; ++k) {
    const detail::RobustSolution sol = detail::robust_linear_solve(x, y.col(k), coef.col(k), options);
    const Vec4 c = sol.coef;
    const HuberWeights& w = sol.weights;
    iterations = std::max(iterations, sol.iterations);
    min_weight = min_weight.cwiseMin(w.w);
    downweighted_residuals += w.downweighted;
    const VectorXd r = y.col(k) - x * c;
    report.residual_rms_EU[k] = std::sqrt(r.squaredNorm() / static_cast<double>(n));
    theta.segment<4>(4 * k) = c.cwiseProduct(unscale);
    cov.block<4, 4>(4 * k, 4 * k) =
        w.variance_factor * unscale.asDiagonal() * xtx_inv * unscale.asDiagonal();
  }
  report.iterations = iterations;
  set_downweighted(report, min_weight, downweighted_residuals, 3 * n);
  report.linear = make_linear(theta, cov, offset_matrix_steps(theta), offset_matrix_model, true);
  report.covariance = cov;
  report.covariance_parameters = offset_matrix_parameters();
  report.scalar_residual_rms_nT = scalar_misfit(points, report.linear);
  return report;
}

// How many Gauss–Newton iterations of the scalar fit recompute the Huber weights.
constexpr int kReweightIterations = 10;

FitReport fit_scalar(std::span<const Vec3> outputs_EU, std::span<const double> magnitudes_nT,
                     const FitOptions& options) {
  if (outputs_EU.size() != magnitudes_nT.size()) {
    throw ModelError("scalar fit: " + count_str(outputs_EU.size()) + " outputs but " +
                     count_str(magnitudes_nT.size()) + " magnitudes");
  }
  for (const Vec3& e : outputs_EU) detail::require_finite(e, "scalar fit output");
  for (const double f : magnitudes_nT) {
    detail::require_finite(f, "scalar fit magnitude");
    if (!(f > 0.0)) throw ModelError("scalar fit: a field magnitude is not positive");
  }
  require_points(outputs_EU.size(), 10, "scalar");
  std::vector<Vec3> unit;
  unit.reserve(outputs_EU.size());
  for (const Vec3& e : outputs_EU) {
    if (!(e.norm() > 0.0)) throw FitRefused("scalar fit: an output is zero");
    unit.push_back(e.normalized());
  }
  require_spread(unit, "scalar fit: the output directions");

  const auto n = static_cast<Eigen::Index>(outputs_EU.size());
  const double f_mean =
      std::accumulate(magnitudes_nT.begin(), magnitudes_nT.end(), 0.0) / static_cast<double>(n);
  Vec9 theta;
  theta << 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0;
  // Column scales so the normal matrix is O(1): scales and angles per F̄.
  Vec9 col_scale;
  col_scale << Vec3::Ones(), Vec3::Constant(1.0 / f_mean), Vec3::Constant(1.0 / f_mean);
  Vec9 tiny;
  tiny << Vec3::Constant(1e-12 * f_mean), Vec3::Constant(1e-12), Vec3::Constant(1e-12);

  MatrixXd jac(n, 9);
  VectorXd r(n);
  HuberWeights w;
  Mat9 cov_unit = Mat9::Zero();
  bool converged = false;
  int iterations = 0;
  const double floor_scale = 1e-12 * f_mean;
  while (!converged) {
    if (iterations >= options.max_iterations) {
      throw FitRefused("scalar fit did not converge in " + std::to_string(options.max_iterations) +
                       " Gauss-Newton iterations");
    }
    const Vec3 o = theta.segment<3>(0);
    const Vec3 s_inv = theta.segment<3>(3).cwiseInverse();
    const Vec3 u = theta.segment<3>(6);
    const Mat3 p_inv = olsen_p(u).inverse();
    const Mat3 a = p_inv * s_inv.asDiagonal();
    const auto dp = olsen_p_derivatives(u);
    std::array<Mat3, 3> da;
    for (int j = 0; j < 3; ++j) da[j] = -p_inv * dp[j] * p_inv * s_inv.asDiagonal();
    for (Eigen::Index i = 0; i < n; ++i) {
      const Vec3 d = outputs_EU[static_cast<std::size_t>(i)] - o;
      const Vec3 b = a * d;
      const double f = b.norm();
      const Vec3 g = b / f;  // ∂|B|/∂B
      const Vec3 ga = (g.transpose() * a).transpose();
      r[i] = magnitudes_nT[static_cast<std::size_t>(i)] - f;
      for (int j = 0; j < 3; ++j) {
        jac(i, j) = -ga[j];
        jac(i, 3 + j) = -ga[j] * d[j] * s_inv[j];
        jac(i, 6 + j) = g.dot(da[j] * d);
      }
    }
    // Reweighted for the first kReweightIterations; then the weights stay, so that a point on
    // the Huber threshold cannot flip at every step and keep the fit from converging (0.35 %
    // of the seeds at 26 points did). With fixed weights Gauss–Newton converges at once.
    if (iterations < kReweightIterations) w = huber_weights(r, 9, options.robust, floor_scale);
    const MatrixXd js = jac * col_scale.asDiagonal();
    const Mat9 h_w = js.transpose() * w.w.asDiagonal() * js;
    const Vec9 g_w = js.transpose() * w.w.cwiseProduct(r);
    const Mat9 h = js.transpose() * js;
    const VectorXd ev = symmetric_eigenvalues(h / static_cast<double>(n));
    if (!(ev.minCoeff() > 1e-12 * ev.maxCoeff())) {
      throw FitRefused("scalar fit: the normal matrix is singular; the points do not determine "
                       "all nine parameters");
    }
    const Vec9 step = col_scale.cwiseProduct(VectorXd(MatrixXd(h_w).ldlt().solve(VectorXd(g_w))));
    cov_unit = col_scale.asDiagonal() * MatrixXd(MatrixXd(h).inverse()) * col_scale.asDiagonal();
    theta += step;
    ++iterations;
    const Vec9 sigma = (w.variance_factor * cov_unit.diagonal()).cwiseSqrt();
    converged = true;
    for (int j = 0; j < 9; ++j) {
      if (std::abs(step[j]) > std::max(1e-4 * sigma[j], tiny[j])) converged = false;
    }
  }

  FitReport report;
  report.method = FitMethod::scalar;
  report.points = static_cast<int>(n);
  report.iterations = iterations;
  set_downweighted(report, w.w, w.downweighted, n);
  VectorXd step(9);
  step << Vec3::Constant(1e-6 * f_mean), Vec3::Constant(1e-7), Vec3::Constant(1e-7);
  const MatrixXd cov = w.variance_factor * cov_unit;
  report.linear = make_linear(theta, cov, step, scalar_model, false);
  report.covariance = cov;
  report.covariance_parameters = {"O1", "O2", "O3", "s1", "s2", "s3", "u1", "u2", "u3"};
  double sum = 0.0;
  for (Eigen::Index i = 0; i < n; ++i) {
    const std::size_t si = static_cast<std::size_t>(i);
    const double d =
        (report.linear.response * (outputs_EU[si] - report.linear.offset_EU)).norm() -
        magnitudes_nT[si];
    sum += d * d;
  }
  report.scalar_residual_rms_nT = std::sqrt(sum / static_cast<double>(n));
  return report;
}

FitReport fit_scalar(std::span<const FitPoint> points, const FitOptions& options) {
  check_points(points);
  std::vector<Vec3> outputs;
  std::vector<double> magnitudes;
  outputs.reserve(points.size());
  magnitudes.reserve(points.size());
  for (const FitPoint& p : points) {
    outputs.push_back(p.output_EU);
    magnitudes.push_back(p.field_nT.norm());
  }
  return fit_scalar(outputs, magnitudes, options);
}

FitReport fit_thin_shell(std::span<const FitPoint> points, std::optional<int> degree,
                         const FitOptions& options) {
  if (degree && (*degree < 1 || *degree > kMaxThinShellDegree)) {
    throw ModelError("thin-shell fit: degree must be 1.." + std::to_string(kMaxThinShellDegree) +
                     ", got " + std::to_string(*degree));
  }
  check_points(points);
  const std::vector<Vec3> unit = field_directions(points, "thin-shell");

  std::vector<std::size_t> order(points.size());
  std::iota(order.begin(), order.end(), std::size_t{0});
  std::stable_sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) {
    return points[a].field_nT.norm() < points[b].field_nT.norm();
  });
  std::vector<std::vector<std::size_t>> shells;
  for (const std::size_t i : order) {
    const double f = points[i].field_nT.norm();
    if (shells.empty() || f > points[shells.back().front()].field_nT.norm() * (1.0 + 1e-3)) {
      shells.emplace_back();
    }
    shells.back().push_back(i);
  }
  if (shells.empty()) {
    require_points(0, static_cast<std::size_t>(harmonic_count(degree.value_or(1))) + 1,
                   "thin-shell");
  }

  const std::size_t ns = shells.size();
  std::vector<double> f_shell(ns);
  // Each shell's design to the highest degree tried; degree L is its first (L + 1)² columns.
  std::vector<MatrixXd> designs(ns);
  const int top = degree.value_or(kMaxThinShellDegree);
  for (std::size_t s = 0; s < ns; ++s) {
    const std::vector<std::size_t>& idx = shells[s];
    std::vector<Vec3> shell_unit;
    double f = 0.0;
    for (const std::size_t i : idx) {
      shell_unit.push_back(unit[i]);
      f += points[i].field_nT.norm();
    }
    f_shell[s] = f / static_cast<double>(idx.size());
    require_spread(shell_unit, "thin-shell fit, shell " + std::to_string(s + 1) + ": the field directions");
    designs[s] = harmonic_design(points, idx, f_shell[s], top);
  }
  // Why degree L cannot be fitted ("" if it can): too few points on a shell, or a design whose
  // condition number exceeds kMaxHarmonicCondition (directions that alias degree L into lower
  // degrees, e.g. a Gauss–Legendre grid of lower degree).
  auto degree_problem = [&](int l) -> std::string {
    const int cols = harmonic_count(l);
    for (std::size_t s = 0; s < ns; ++s) {
      const std::string shell = "shell " + std::to_string(s + 1) + " (" +
                                std::to_string(shells[s].size()) + " points at " +
                                detail::str(f_shell[s]) + " nT)";
      if (shells[s].size() < static_cast<std::size_t>(cols) + 1) {
        return shell + " has fewer than the " + std::to_string(cols + 1) + " points degree " +
               std::to_string(l) + " needs";
      }
      const double cond = condition_number(designs[s].leftCols(cols));
      if (!(cond <= kMaxHarmonicCondition)) {
        return shell + ": the spherical-harmonic design to degree " + std::to_string(l) +
               " has condition number " + detail::str(cond) + " > " +
               detail::str(kMaxHarmonicCondition) +
               " (its directions cannot separate degree " + std::to_string(l) +
               " from the lower degrees)";
      }
    }
    return "";
  };
  auto supported_below = [&](int l) {
    for (int k = l - 1; k >= 1; --k) {
      if (degree_problem(k).empty()) return k;
    }
    return 0;
  };
  ThinShellResult ts;
  ts.requested_degree = degree;
  if (degree) {
    ts.degree = *degree;
    if (const std::string why = degree_problem(*degree); !why.empty()) {
      const int below = supported_below(*degree);
      throw FitRefused("thin-shell fit to degree " + std::to_string(*degree) + ": " + why +
                       (below > 0 ? "; these directions support degree " + std::to_string(below) +
                                        " (ask for it, or leave the degree out)"
                                  : "; these directions support no degree"));
    }
  } else {
    ts.degree = kMaxThinShellDegree;
    std::string why = degree_problem(ts.degree);
    if (!why.empty()) {
      ts.degree = supported_below(kMaxThinShellDegree);
      if (ts.degree == 0) throw FitRefused("thin-shell fit: " + why + "; and no lower degree fits either");
      ts.degree_note = "fitted to degree " + std::to_string(ts.degree) + ", not " +
                       std::to_string(kMaxThinShellDegree) + ": " + why;
    }
  }
  const int cols = harmonic_count(ts.degree);

  FitReport report;
  report.method = FitMethod::thin_shell;
  report.points = static_cast<int>(points.size());
  // g[s][k] = (a00, √3 a_1x, √3 a_1y, √3 a_1z) of channel k on shell s, and its covariance.
  std::vector<std::array<Vec4, 3>> g(ns);
  std::vector<std::array<Mat4, 3>> g_cov(ns);
  // a2[s].col(k): channel k's degree-2 coefficients (m = −2..2) on shell s (degree ≥ 2).
  std::vector<Eigen::Matrix<double, 5, 3>> a2(ns, Eigen::Matrix<double, 5, 3>::Zero());
  // Per shell and channel: the covariance of (a_00, a_2,−2 … a_2,2), for Q's 1σ.
  std::vector<std::array<Eigen::Matrix<double, 6, 6>, 3>> q_cov(ns);
  Vec3 sum_r2 = Vec3::Zero();
  VectorXd min_weight = VectorXd::Ones(static_cast<Eigen::Index>(points.size()));
  int downweighted_residuals = 0;
  int iterations = 1;
  const double sqrt3 = std::sqrt(3.0);
  for (std::size_t s = 0; s < ns; ++s) {
    const std::vector<std::size_t>& idx = shells[s];
    const std::string name = "thin-shell fit, shell " + std::to_string(s + 1);
    const double f = f_shell[s];
    const auto m = static_cast<Eigen::Index>(idx.size());
    const MatrixXd x = designs[s].leftCols(cols);
    MatrixXd y(m, 3);
    for (Eigen::Index i = 0; i < m; ++i) y.row(i) = points[idx[static_cast<std::size_t>(i)]].output_EU.transpose();
    Eigen::ColPivHouseholderQR<MatrixXd> qr(x);
    qr.setThreshold(1e-10);
    if (qr.rank() < cols) {
      throw FitRefused(name + ": the spherical-harmonic design to degree " +
                       std::to_string(ts.degree) + " is rank deficient (rank " +
                       std::to_string(qr.rank()) + " of " + std::to_string(cols) + ")");
    }
    // Huber-reweighted per channel from the plain LS solution, as fit_vector (MATH.md §7.3).
    const MatrixXd start = qr.solve(y);
    MatrixXd coef(cols, 3);
    Vec3 var;
    for (int k = 0; k < 3; ++k) {
      const detail::RobustSolution sol =
          detail::robust_linear_solve(x, y.col(k), start.col(k), options);
      coef.col(k) = sol.coef;
      var[k] = sol.weights.variance_factor;
      iterations = std::max(iterations, sol.iterations);
      downweighted_residuals += sol.weights.downweighted;
      for (Eigen::Index i = 0; i < m; ++i) {
        const auto pi = static_cast<Eigen::Index>(idx[static_cast<std::size_t>(i)]);
        min_weight[pi] = std::min(min_weight[pi], sol.weights.w[i]);
      }
    }
    if (ts.degree >= 2) a2[s] = coef.middleRows(harmonic_index(2, -2), 5);
    const MatrixXd resid = y - x * coef;
    const MatrixXd xtx_inv = (x.transpose() * x).inverse();
    ShellFit sf;
    sf.magnitude_nT = f;
    sf.points = static_cast<int>(m);
    sf.condition_number = condition_number(x);
    for (int nd = 0; nd <= ts.degree; ++nd) {
      sf.rms_by_degree.push_back(
          coef.middleRows(nd * nd, 2 * nd + 1).colwise().norm().transpose());
    }
    sf.residual_rms_EU =
        (resid.colwise().squaredNorm() / static_cast<double>(m)).cwiseSqrt().transpose();
    sum_r2 += resid.colwise().squaredNorm().transpose();
    // Harmonic order within degree 1 is (m = −1, 0, 1) = (y, z, x); reorder to (x, y, z).
    Eigen::Matrix<double, 4, Eigen::Dynamic> pick = Eigen::Matrix<double, 4, Eigen::Dynamic>::Zero(4, cols);
    pick(0, 0) = 1.0;
    pick(1, harmonic_index(1, 1)) = sqrt3;
    pick(2, harmonic_index(1, -1)) = sqrt3;
    pick(3, harmonic_index(1, 0)) = sqrt3;
    const Mat4 base_cov = pick * xtx_inv * pick.transpose();
    for (int k = 0; k < 3; ++k) {
      g[s][k] = pick * coef.col(k);
      g_cov[s][k] = var[k] * base_cov;
    }
    if (ts.degree >= 2) {
      std::array<Eigen::Index, 6> rows{0};
      for (int m = 0; m < 5; ++m) rows[static_cast<std::size_t>(m + 1)] = harmonic_index(2, -2) + m;
      Eigen::Matrix<double, 6, 6> sub;
      for (int i = 0; i < 6; ++i)
        for (int j = 0; j < 6; ++j) sub(i, j) = xtx_inv(rows[i], rows[j]);
      for (int k = 0; k < 3; ++k) q_cov[s][k] = var[k] * sub;
    }
    ts.shells.push_back(std::move(sf));
  }

  // Linear maps from the shells' coefficients to O (and q), M (and c).
  std::vector<double> alpha(ns, 1.0);
  std::vector<double> beta(ns, 1.0 / f_shell[0]);
  std::vector<double> alpha_q(ns, 0.0);
  std::vector<double> beta_c(ns, 0.0);
  if (ns >= 2) {
    const double fmax = f_shell[ns - 1];
    MatrixXd d0(static_cast<Eigen::Index>(ns), 2);
    MatrixXd d1(static_cast<Eigen::Index>(ns), 2);
    for (std::size_t s = 0; s < ns; ++s) {
      const double t = f_shell[s] / fmax;
      d0.row(static_cast<Eigen::Index>(s)) << 1.0, t * t;
      d1.row(static_cast<Eigen::Index>(s)) << t, t * t * t;
    }
    const MatrixXd p0 = d0.colPivHouseholderQr().solve(MatrixXd::Identity(static_cast<Eigen::Index>(ns), static_cast<Eigen::Index>(ns)));
    const MatrixXd p1 = d1.colPivHouseholderQr().solve(MatrixXd::Identity(static_cast<Eigen::Index>(ns), static_cast<Eigen::Index>(ns)));
    for (std::size_t s = 0; s < ns; ++s) {
      const auto si = static_cast<Eigen::Index>(s);
      alpha[s] = p0(0, si);
      alpha_q[s] = p0(1, si) / (fmax * fmax);
      beta[s] = p1(0, si) / fmax;
      beta_c[s] = p1(1, si) / (fmax * fmax * fmax);
    }
    ts.separated = true;
  }
  VectorXd theta = VectorXd::Zero(12);
  MatrixXd cov = MatrixXd::Zero(12, 12);
  for (std::size_t s = 0; s < ns; ++s) {
    const Vec4 c(alpha[s], beta[s], beta[s], beta[s]);
    for (int k = 0; k < 3; ++k) {
      theta.segment<4>(4 * k) += c.cwiseProduct(g[s][k]);
      cov.block<4, 4>(4 * k, 4 * k) += c.asDiagonal() * g_cov[s][k] * c.asDiagonal();
      ts.even_nonlinearity[k] += alpha_q[s] * g[s][k][0];
      ts.odd_nonlinearity.row(k) += beta_c[s] * g[s][k].segment<3>(1).transpose();
    }
  }
  if (ts.separated && ts.degree >= 2) {
    // a_k2m(F) = F²·t_km by least squares over the shells, then Q_k = q_k·I + Q̃_k(t_k).
    Eigen::Matrix<double, 5, 3> num = Eigen::Matrix<double, 5, 3>::Zero();
    double den = 0.0;
    for (std::size_t s = 0; s < ns; ++s) {
      const double f2 = f_shell[s] * f_shell[s];
      num += f2 * a2[s];
      den += f2 * f2;
    }
    for (int k = 0; k < 3; ++k) {
      ts.quadratic_nonlinearity[static_cast<std::size_t>(k)] =
          ts.even_nonlinearity[k] * Mat3::Identity() + traceless_quadratic(num.col(k) / den);
      // Q_k is linear in v = (q_k, t_k) = Σ_s diag(α_q,s, F_s²/Σ F⁴ …)·(a_00, a_2m)_s.
      Eigen::Matrix<double, 6, 6> v_cov = Eigen::Matrix<double, 6, 6>::Zero();
      for (std::size_t s = 0; s < ns; ++s) {
        Eigen::Matrix<double, 6, 1> d;
        d << alpha_q[s], Eigen::Matrix<double, 5, 1>::Constant(f_shell[s] * f_shell[s] / den);
        v_cov += d.asDiagonal() * q_cov[s][k] * d.asDiagonal();
      }
      std::array<Mat3, 6> basis;
      basis[0] = Mat3::Identity();
      for (int m = 0; m < 5; ++m)
        basis[static_cast<std::size_t>(m + 1)] =
            traceless_quadratic(Eigen::Matrix<double, 5, 1>::Unit(m));
      Mat3& sigma = ts.quadratic_nonlinearity_sigma[static_cast<std::size_t>(k)];
      for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) {
          Eigen::Matrix<double, 6, 1> l;
          for (int c = 0; c < 6; ++c) l[c] = basis[static_cast<std::size_t>(c)](i, j);
          sigma(i, j) = std::sqrt(std::max(0.0, l.dot(v_cov * l)));
        }
      }
    }
  }
  report.iterations = iterations;
  set_downweighted(report, min_weight, downweighted_residuals,
                   3 * static_cast<Eigen::Index>(points.size()));
  report.residual_rms_EU = (sum_r2 / static_cast<double>(points.size())).cwiseSqrt();
  report.linear = make_linear(theta, cov, offset_matrix_steps(theta), offset_matrix_model, true);
  report.covariance = cov;
  report.covariance_parameters = offset_matrix_parameters();
  report.scalar_residual_rms_nT = scalar_misfit(points, report.linear);
  report.thin_shell = std::move(ts);
  return report;
}

FitReport fit(FitMethod method, std::span<const FitPoint> points, std::optional<int> degree,
              const FitOptions& options) {
  switch (method) {
    case FitMethod::vector:
      return fit_vector(points, options);
    case FitMethod::thin_shell:
      return fit_thin_shell(points, degree, options);
    case FitMethod::scalar:
      return fit_scalar(points, options);
  }
  throw ModelError("unknown fit method");
}

std::vector<ReportValue> report_values(const FitReport& report) {
  std::vector<ReportValue> out;
  auto vec = [&out](std::string name, const Vec3& v, double factor, std::string unit) {
    out.push_back({std::move(name), {v[0] * factor, v[1] * factor, v[2] * factor}, std::move(unit)});
  };
  auto mat = [&out](std::string name, const Mat3& m, std::string unit) {
    std::vector<double> values;
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) values.push_back(m(i, j));
    }
    out.push_back({std::move(name), std::move(values), std::move(unit)});
  };
  auto scalar = [&out](std::string name, double v, std::string unit) {
    out.push_back({std::move(name), {v}, std::move(unit)});
  };
  const LinearCalibration& l = report.linear;
  scalar("points", report.points, "1");
  scalar("iterations", report.iterations, "1");
  scalar("downweighted_points", report.downweighted_points, "1");
  scalar("downweighted_fraction", report.downweighted_fraction, "1");
  out.push_back({"downweighted",
                 std::vector<double>(report.downweighted.begin(), report.downweighted.end()), "1"});
  vec("residual_rms", report.residual_rms_EU, 1.0, "EU");
  scalar("scalar_residual_rms", report.scalar_residual_rms_nT, "nT");
  vec("offset", l.offset_EU, 1.0, "EU");
  vec("offset_sigma", l.offset_sigma_EU, 1.0, "EU");
  mat("output_per_field", l.output_per_field, "EU/nT");
  mat("response", l.response, "nT/EU");
  vec("lower.p", l.lower.p, 1.0, "nT/EU");
  vec("lower.p_sigma", l.p_sigma, 1.0, "nT/EU");
  vec("lower.gamma1_xi1_xi2", Vec3(l.lower.skew.gamma1, l.lower.skew.xi1, l.lower.skew.xi2), 1.0, "1");
  vec("lower.gamma1_xi1_xi2_sigma", l.skew_sigma, 1.0, "1");
  scalar("lower.gamma2", l.lower.gamma2, "1");
  scalar("lower.xi3", l.lower.xi3, "1");
  vec("upper.p", l.upper.p, 1.0, "nT/EU");
  vec("upper.gamma1_xi1_xi2", Vec3(l.upper.skew.gamma1, l.upper.skew.xi1, l.upper.skew.xi2), 1.0, "1");
  scalar("upper.gamma2", l.upper.gamma2, "1");
  scalar("upper.xi3", l.upper.xi3, "1");
  scalar("psi", l.psi_rad * kArcsecPerRad, "arcsec");
  scalar("orientation_observable", l.orientation_observable ? 1.0 : 0.0, "1");
  if (l.orientation_observable) {
    vec("facility_to_sensor_rotation", l.facility_to_sensor_rad, kArcsecPerRad, "arcsec");
    vec("facility_to_sensor_rotation_sigma", l.rotation_sigma_rad, kArcsecPerRad, "arcsec");
  }
  vec("olsen.s", l.olsen.s, 1.0, "EU/nT");
  vec("olsen.s_sigma", l.olsen.s_sigma, 1.0, "EU/nT");
  vec("olsen.u", l.olsen.u, kArcsecPerRad, "arcsec");
  vec("olsen.u_sigma", l.olsen.u_sigma, kArcsecPerRad, "arcsec");
  if (report.covariance.size() > 0) {
    std::vector<double> values(report.covariance.data(),
                               report.covariance.data() + report.covariance.size());
    // Symmetric, so the column-major storage is also row-major.
    out.push_back({"covariance", std::move(values),
                   report.method == FitMethod::scalar
                       ? "O1 O2 O3: EU, s1 s2 s3: EU/nT, u1 u2 u3: rad"
                       : "per channel k: O_k: EU, M_k1 M_k2 M_k3: EU/nT"});
  }
  for (const ConventionValues& c : l.conventions) {
    const ConventionInfo& ci = info(c.convention);
    vec("conventions." + std::string(ci.name), c.parameters, ci.angular ? kArcsecPerRad : 1.0,
        ci.angular ? "arcsec" : "1");
  }
  if (report.thin_shell) {
    const ThinShellResult& ts = *report.thin_shell;
    scalar("thin_shell.degree", ts.degree, "1");
    scalar("thin_shell.requested_degree", ts.requested_degree.value_or(0), "1");
    scalar("thin_shell.separated", ts.separated ? 1.0 : 0.0, "1");
    vec("thin_shell.even_nonlinearity", ts.even_nonlinearity, 1.0, "EU/nT^2");
    mat("thin_shell.odd_nonlinearity", ts.odd_nonlinearity, "EU/nT^3");
    for (std::size_t k = 0; k < 3; ++k) {
      mat("thin_shell.quadratic_nonlinearity" + std::to_string(k + 1) + "_sigma",
          ts.quadratic_nonlinearity_sigma[k], "EU/nT^2");
      mat("thin_shell.quadratic_nonlinearity" + std::to_string(k + 1), ts.quadratic_nonlinearity[k],
          "EU/nT^2");
    }
    for (std::size_t s = 0; s < ts.shells.size(); ++s) {
      const ShellFit& sf = ts.shells[s];
      const std::string prefix = "thin_shell.shell" + std::to_string(s + 1) + ".";
      scalar(prefix + "magnitude", sf.magnitude_nT, "nT");
      scalar(prefix + "points", sf.points, "1");
      scalar(prefix + "condition_number", sf.condition_number, "1");
      vec(prefix + "residual_rms", sf.residual_rms_EU, 1.0, "EU");
      for (std::size_t nd = 0; nd < sf.rms_by_degree.size(); ++nd) {
        vec(prefix + "rms_degree" + std::to_string(nd), sf.rms_by_degree[nd], 1.0, "EU");
      }
    }
  }
  return out;
}

std::vector<Vec3> vector_residuals(const FitReport& report, std::span<const FitPoint> points) {
  const auto& lin = report.linear;
  std::vector<Vec3> r;
  r.reserve(points.size());
  for (const auto& p : points) r.push_back(p.output_EU - (lin.offset_EU + lin.output_per_field * p.field_nT));
  return r;
}

std::vector<double> scalar_residuals(const FitReport& report, std::span<const FitPoint> points) {
  const auto& lin = report.linear;
  std::vector<double> r;
  r.reserve(points.size());
  for (const auto& p : points) r.push_back((lin.response * (p.output_EU - lin.offset_EU)).norm() - p.field_nT.norm());
  return r;
}

}  // namespace coil::model
