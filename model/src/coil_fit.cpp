// The coil-system calibration fits, coil-scalar and coil-vector (MATH.md §7.8).
#include "coil/model/coil_fit.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <Eigen/QR>
#include <algorithm>
#include <boost/math/distributions/chi_squared.hpp>
#include <cmath>
#include <cstdio>
#include <string>

#include "checks.hpp"
#include "coil/model/decompose.hpp"
#include "coil/model/sensor.hpp"
#include "robust.hpp"

namespace coil::model {
namespace {

using Eigen::MatrixXd;
using Eigen::VectorXd;

// ∂U/∂(γ1, ξ1, ξ2) = −U·(∂U⁻¹/∂θ)·U, with U⁻¹ of MATH.md §1:
//   ∂γ2/∂γ1 = γ1/γ2,  ∂ξ3/∂γ1 = −ξ1ξ2/(γ2³ξ3)  (n12 = −γ1/γ2, ∂n12/∂γ1 = −1/γ2³),
//   ∂ξ3/∂ξ1 = (ξ1 + ξ2 n12)/ξ3,  ∂ξ3/∂ξ2 = (ξ2 + ξ1 n12)/ξ3.
std::array<Mat3, 3> axes_derivatives(const Triad& t) {
  const double g1 = t.gamma1(), g2 = t.gamma2(), x1 = t.xi1(), x2 = t.xi2(), x3 = t.xi3();
  const double n12 = -g1 / g2;
  std::array<Mat3, 3> d_inv;
  for (Mat3& m : d_inv) m.setZero();
  d_inv[0](0, 1) = 1.0;
  d_inv[0](1, 1) = g1 / g2;
  d_inv[0](2, 2) = -x1 * x2 / (g2 * g2 * g2 * x3);
  d_inv[1](0, 2) = 1.0;
  d_inv[1](2, 2) = (x1 + x2 * n12) / x3;
  d_inv[2](1, 2) = 1.0;
  d_inv[2](2, 2) = (x2 + x1 * n12) / x3;
  std::array<Mat3, 3> d;
  for (int k = 0; k < 3; ++k) d[k] = -t.axes() * d_inv[k] * t.axes();
  return d;
}

SkewAngles skew_of(const VectorXd& theta, Eigen::Index at) {
  return {theta[at], theta[at + 1], theta[at + 2]};
}

// The triad of a fit's current skew terms; a fit that wandered to degenerate axes has diverged.
Triad fit_triad(const SkewAngles& skew, std::string_view fit) {
  try {
    return Triad::from_skew(skew);
  } catch (const ModelError& e) {
    throw FitRefused(std::string(fit) + " fit diverged: " + e.what());
  }
}

// The drift polynomial's time axis: τ = (t − t_ref)/half ∈ [−1, 1] over the points, so that
// its columns are O(1) whatever the sweep's length (MATH.md §7.10).
struct DriftTime {
  int order = 0;
  double ref_s = 0.0;
  double half_s = 1.0;
  double tau(double t_s) const { return (t_s - ref_s) / half_s; }
};

template <class Point>
DriftTime drift_time(std::span<const Point> points, int order, std::string_view fit) {
  if (order < 0 || order > kMaxCoilDriftOrder) {
    throw ModelError(std::string(fit) + " fit: drift_order " + std::to_string(order) +
                     " is outside 0.." + std::to_string(kMaxCoilDriftOrder));
  }
  DriftTime dt;
  dt.order = order;
  if (order == 0 || points.empty()) return dt;
  double lo = points.front().t_s, hi = lo;
  for (const Point& p : points) {
    lo = std::min(lo, p.t_s);
    hi = std::max(hi, p.t_s);
  }
  if (!(hi > lo)) {
    throw FitRefused(std::string(fit) + " fit: a drift model of order " + std::to_string(order) +
                     " needs points measured at different times (every t_s is " + detail::str(lo) +
                     " s)");
  }
  dt.ref_s = (lo + hi) / 2.0;
  dt.half_s = (hi - lo) / 2.0;
  return dt;
}

// The fitted polynomial in physical units: a_k (nT at τ = 1) → c_k = a_k/half^k (nT/s^k).
CoilDrift make_drift(const DriftTime& dt, const VectorXd& a, const VectorXd& a_sigma) {
  CoilDrift d;
  d.order = dt.order;
  d.reference_t_s = dt.ref_s;
  for (int k = 1; k <= dt.order; ++k) {
    const double unit = std::pow(dt.half_s, k);
    d.coefficients.push_back(Vec3(a.segment<3>(3 * (k - 1))) / unit);
    d.coefficients_sigma.push_back(Vec3(a_sigma.segment<3>(3 * (k - 1))) / unit);
  }
  return d;
}

std::vector<std::string> drift_names(int order) {
  std::vector<std::string> names;
  for (int k = 1; k <= order; ++k) {
    for (const char* c : {"x", "y", "z"}) names.push_back("drift" + std::to_string(k) + "_" + c);
  }
  return names;
}

// Residuals r_i = F_i − |B_i| and the Jacobian ∂|B_i|/∂θ, θ = (s, γ1, ξ1, ξ2, B_bg, a_1..K),
// B_i = B_bg + Σ a_k τ_i^k + U diag(s) I_i.
void coil_scalar_model(std::span<const CoilScalarPoint> points, const VectorXd& theta,
                       const DriftTime& dt, VectorXd& r, MatrixXd& jac) {
  const Vec3 s = theta.segment<3>(0);
  const Triad t = fit_triad(skew_of(theta, 3), "coil-scalar");
  const Vec3 bg = theta.segment<3>(6);
  const Mat3& u = t.axes();
  const std::array<Mat3, 3> du = axes_derivatives(t);
  for (std::size_t i = 0; i < points.size(); ++i) {
    const auto row = static_cast<Eigen::Index>(i);
    const Vec3& current = points[i].currents_A;
    const Vec3 si = s.cwiseProduct(current);
    const double tau = dt.tau(points[i].t_s);
    Vec3 b = bg + u * si;
    for (int k = 1; k <= dt.order; ++k) b += theta.segment<3>(6 + 3 * k) * std::pow(tau, k);
    const double f = b.norm();
    if (!(f > 0.0)) throw FitRefused("coil-scalar fit diverged: a modelled field is zero");
    const Vec3 g = b / f;  // ∂|B|/∂B
    r[row] = points[i].magnitude_nT - f;
    for (int j = 0; j < 3; ++j) {
      jac(row, j) = g.dot(u.col(j)) * current[j];
      jac(row, 3 + j) = g.dot(du[static_cast<std::size_t>(j)] * si);
      jac(row, 6 + j) = g[j];
      for (int k = 1; k <= dt.order; ++k) jac(row, 6 + 3 * k + j) = g[j] * std::pow(tau, k);
    }
  }
}

// Σ r²/σ̄² with σ̄² the mean of the σ_i² (MATH.md §7.10): one sensor's noise, pooled, because
// each point's own σ comes from a few samples (4 give a σ² with 3 degrees of freedom, whose
// small values would swamp Σ (r_i/σ_i)²). nullopt unless every σ is known.
std::optional<double> pooled_chi_square(const VectorXd& r, const VectorXd& sigma) {
  if (r.size() == 0 || !(sigma.minCoeff() > 0.0)) return std::nullopt;
  return r.squaredNorm() / (sigma.squaredNorm() / static_cast<double>(sigma.size()));
}

std::optional<ChiSquareTest> chi_square_test(std::optional<double> chi_square, Eigen::Index n,
                                             int parameters) {
  if (!chi_square) return std::nullopt;
  ChiSquareTest test;
  test.chi_square = *chi_square;
  test.dof = static_cast<int>(n) - parameters;
  if (test.dof < 1) return std::nullopt;
  const boost::math::chi_squared dist(test.dof);
  test.probability = boost::math::cdf(boost::math::complement(dist, test.chi_square));
  return test;
}

std::optional<std::string> chi_square_warning(const std::optional<ChiSquareTest>& test,
                                              double residual_rms, double sigma_rms) {
  if (!test || test->probability >= kMinChiSquareProbability) return std::nullopt;
  return "residual RMS " + detail::str(residual_rms) + " nT is not the points' own noise (RMS 1σ " +
         detail::str(sigma_rms) + " nT): χ² " + detail::str(test->chi_square) + " for " +
         std::to_string(test->dof) + " degrees of freedom, probability " +
         detail::str(test->probability) + " < " + detail::str(kMinChiSquareProbability) +
         "; the model misses something (background drift or disturbances it does not fit, a "
         "coil time constant longer than the settling, outliers), so the 1σ understate the "
         "errors";
}

// One warning naming every parameter whose 1σ exceeds kMaxFloorRatio × its sphere floor.
std::optional<std::string> floor_warning(std::string_view fit,
                                         const std::vector<std::string>& names,
                                         const VectorXd& sigma, const VectorXd& floor,
                                         const std::vector<std::string>& units) {
  std::string list;
  for (Eigen::Index j = 0; j < sigma.size(); ++j) {
    if (!(floor[j] > 0.0) || sigma[j] <= kMaxFloorRatio * floor[j]) continue;
    if (!list.empty()) list += ", ";
    const auto k = static_cast<std::size_t>(j);
    char ratio[16];
    std::snprintf(ratio, sizeof ratio, "%.1f", sigma[j] / floor[j]);
    list += names[k] + " ±" + detail::str(sigma[j]) + " " + units[k] + " (" + ratio + "×)";
  }
  if (list.empty()) return std::nullopt;
  return std::string(fit) + " fit: the points' design leaves parameters more than " +
         detail::str(kMaxFloorRatio) +
         " times their floor on a sphere of the same points and noise (MATH.md §7.10): " + list +
         "; a cap or a plane of directions, or drift aliased into the coil by the visiting "
         "order, does this";
}

double median(std::vector<double> v) {
  std::nth_element(v.begin(), v.begin() + static_cast<long>(v.size() / 2), v.end());
  return v[v.size() / 2];
}

// The normalised Jacobian's reciprocal condition number; refuses below the threshold, naming
// the parameters of the worst-determined combination.
double require_conditioning(const MatrixXd& jac_scaled, double f_mean, std::string_view fit,
                            const std::vector<std::string>& parameter_names) {
  const auto n = static_cast<double>(jac_scaled.rows());
  const MatrixXd gram = jac_scaled.transpose() * jac_scaled / (f_mean * f_mean * n);
  const Eigen::SelfAdjointEigenSolver<MatrixXd> es(gram);
  const VectorXd ev = es.eigenvalues().cwiseMax(0.0);
  const double rcond = ev.maxCoeff() > 0.0 ? std::sqrt(ev[0] / ev.maxCoeff()) : 0.0;
  if (rcond >= kMinCoilScalarConditioning) return rcond;
  // Every parameter with a large share in a combination below the threshold.
  std::vector<bool> weak(parameter_names.size(), false);
  for (Eigen::Index c = 0; c < ev.size(); ++c) {
    if (ev.maxCoeff() > 0.0 && std::sqrt(ev[c] / ev.maxCoeff()) >= kMinCoilScalarConditioning)
      break;
    const VectorXd v = es.eigenvectors().col(c);
    for (Eigen::Index j = 0; j < v.size(); ++j) {
      if (std::abs(v[j]) >= 0.3 * v.cwiseAbs().maxCoeff()) weak[static_cast<std::size_t>(j)] = true;
    }
  }
  std::string names;
  for (std::size_t j = 0; j < weak.size(); ++j) {
    if (!weak[j]) continue;
    if (!names.empty()) names += ", ";
    names += parameter_names[j];
  }
  throw FitRefused(std::string(fit) + " fit: the points cannot separate " + names +
                   " (normalised Jacobian conditioning " + detail::str(rcond) + " < " +
                   detail::str(kMinCoilScalarConditioning) +
                   "): currents in a plane or along one axis, or total fields in a plane or a "
                   "small cap, do not determine every parameter");
}

// The axes report: every convention, with 1σ propagated from the skew covariance.
CoilAxes make_axes(const SkewAngles& skew, const Mat3& skew_cov) {
  CoilAxes a;
  a.skew = skew;
  a.skew_sigma = skew_cov.diagonal().cwiseMax(0.0).cwiseSqrt();
  const Triad t = Triad::from_skew(skew);
  a.deviations_rad = t.deviations();
  a.conventions = all_conventions(t);
  auto derived = [](const VectorXd& x) {
    const Triad tx = Triad::from_skew(skew_of(x, 0));
    VectorXd d(3 + 3 * 6);
    d.segment<3>(0) = tx.deviations();
    const auto all = all_conventions(tx);
    for (std::size_t c = 0; c < all.size(); ++c) {
      d.segment<3>(3 + 3 * static_cast<Eigen::Index>(c)) = all[c].parameters;
    }
    return d;
  };
  const VectorXd theta = Vec3(skew.gamma1, skew.xi1, skew.xi2);
  const VectorXd sigma =
      detail::propagate_covariance(theta, skew_cov, VectorXd::Constant(3, 1e-7), derived)
          .diagonal()
          .cwiseMax(0.0)
          .cwiseSqrt();
  a.deviations_sigma_rad = sigma.segment<3>(0);
  for (std::size_t c = 0; c < a.convention_sigma.size(); ++c) {
    a.convention_sigma[c] = sigma.segment<3>(3 + 3 * static_cast<Eigen::Index>(c));
  }
  return a;
}

std::vector<double> to_std(const VectorXd& v) { return {v.data(), v.data() + v.size()}; }

std::vector<std::size_t> below_one(const VectorXd& w) {
  std::vector<std::size_t> out;
  for (Eigen::Index i = 0; i < w.size(); ++i) {
    if (w[i] < 1.0) out.push_back(static_cast<std::size_t>(i));
  }
  return out;
}

// Named report values, shared by both coil fits.
class Values {
 public:
  void scalar(std::string name, double v, std::string unit) {
    out_.push_back({std::move(name), {v}, std::move(unit)});
  }
  void vec(std::string name, const Vec3& v, double factor, std::string unit) {
    out_.push_back(
        {std::move(name), {v[0] * factor, v[1] * factor, v[2] * factor}, std::move(unit)});
  }
  void mat(std::string name, const MatrixXd& m, std::string unit) {
    std::vector<double> values;
    for (Eigen::Index i = 0; i < m.rows(); ++i) {
      for (Eigen::Index j = 0; j < m.cols(); ++j) values.push_back(m(i, j));
    }
    out_.push_back({std::move(name), std::move(values), std::move(unit)});
  }
  void list(std::string name, std::vector<double> values, std::string unit) {
    out_.push_back({std::move(name), std::move(values), std::move(unit)});
  }
  void axes(const std::string& prefix, const CoilAxes& a) {
    vec(prefix + "gamma1_xi1_xi2", Vec3(a.skew.gamma1, a.skew.xi1, a.skew.xi2), 1.0, "1");
    vec(prefix + "gamma1_xi1_xi2_sigma", a.skew_sigma, 1.0, "1");
    vec(prefix + "deviations", a.deviations_rad, detail::kArcsecPerRad, "arcsec");
    vec(prefix + "deviations_sigma", a.deviations_sigma_rad, detail::kArcsecPerRad, "arcsec");
    for (std::size_t c = 0; c < a.conventions.size(); ++c) {
      const ConventionInfo& ci = info(a.conventions[c].convention);
      const double factor = ci.angular ? detail::kArcsecPerRad : 1.0;
      const std::string unit = ci.angular ? "arcsec" : "1";
      const std::string name = prefix + "conventions." + std::string(ci.name);
      vec(name, a.conventions[c].parameters, factor, unit);
      vec(name + "_sigma", a.convention_sigma[c], factor, unit);
    }
  }
  void drift(const CoilDrift& d, const std::optional<ChiSquareTest>& chi, std::size_t warnings) {
    scalar("drift.order", d.order, "1");
    scalar("drift.reference_t", d.reference_t_s, "s");
    for (std::size_t k = 0; k < d.coefficients.size(); ++k) {
      const std::string name = "drift.c" + std::to_string(k + 1);
      const std::string unit = k == 0 ? "nT/s" : "nT/s^" + std::to_string(k + 1);
      vec(name, d.coefficients[k], 1.0, unit);
      vec(name + "_sigma", d.coefficients_sigma[k], 1.0, unit);
    }
    if (chi) {
      scalar("chi_square", chi->chi_square, "1");
      scalar("chi_square_dof", chi->dof, "1");
      scalar("chi_square_probability", chi->probability, "1");
    }
    scalar("warnings", static_cast<double>(warnings), "1");
  }
  std::vector<ReportValue> take() { return std::move(out_); }

 private:
  std::vector<ReportValue> out_;
};

std::vector<double> indices(const std::vector<std::size_t>& idx) {
  return {idx.begin(), idx.end()};
}

}  // namespace

std::string_view to_string(CoilFitMethod method) {
  switch (method) {
    case CoilFitMethod::coil_scalar:
      return "coil-scalar";
    case CoilFitMethod::coil_vector:
      return "coil-vector";
  }
  return "unknown";
}

std::optional<CoilFitMethod> parse_coil_fit_method(std::string_view name) {
  for (const CoilFitMethod m : {CoilFitMethod::coil_scalar, CoilFitMethod::coil_vector}) {
    if (to_string(m) == name) return m;
  }
  return std::nullopt;
}

Vec3 CoilDrift::at(double t_s) const {
  Vec3 d = Vec3::Zero();
  for (std::size_t k = 0; k < coefficients.size(); ++k)
    d += coefficients[k] * std::pow(t_s - reference_t_s, static_cast<double>(k + 1));
  return d;
}

CoilSystem CoilScalarFit::system() const {
  return CoilSystem(axes.triad(), scale_nT_per_A, background_nT);
}

CoilSystem CoilVectorDecomposition::system() const {
  return CoilSystem(axes.triad(), scale_nT_per_A, background_nT);
}

CoilScalarFit fit_coil_scalar(std::span<const CoilScalarPoint> points, const CoilSystem& configured,
                              const FitOptions& options, int drift_order) {
  for (const CoilScalarPoint& p : points) {
    detail::require_finite(p.currents_A, "coil-scalar point currents (A)");
    detail::require_finite(p.magnitude_nT, "coil-scalar point magnitude (nT)");
    detail::require_finite(p.t_s, "coil-scalar point time (s)");
    detail::require_finite(p.sigma_nT, "coil-scalar point sigma (nT)");
    if (!(p.magnitude_nT > 0.0))
      throw ModelError("coil-scalar fit: a field magnitude is not positive");
  }
  const DriftTime dt = drift_time(points, drift_order, "coil-scalar");
  const int np = 9 + 3 * dt.order;
  detail::require_points(points.size(), static_cast<std::size_t>(np) + 1, "coil-scalar");
  std::vector<std::string> names(kCoilScalarParameters.begin(), kCoilScalarParameters.end());
  for (std::string& d : drift_names(dt.order)) names.push_back(std::move(d));

  const auto n = static_cast<Eigen::Index>(points.size());
  // The shells' magnitude; the median, so that zero-field points do not pull it down.
  std::vector<double> magnitudes;
  for (const CoilScalarPoint& p : points) magnitudes.push_back(p.magnitude_nT);
  const double f_mean = median(magnitudes);

  VectorXd theta = VectorXd::Zero(np);
  const SkewAngles skew0 = configured.triad().skew();
  theta.head<9>() << configured.scale_nT_per_A(), skew0.gamma1, skew0.xi1, skew0.xi2,
      configured.background_nT();
  // Column scales: relative scale, rad, and background and drift per F̄, so that J·D/F̄ is O(1).
  VectorXd col_scale = VectorXd::Constant(np, f_mean);
  col_scale.head<6>() << configured.scale_nT_per_A().cwiseAbs(), Vec3::Ones();
  const VectorXd tiny = 1e-12 * col_scale;
  const double floor_scale = 1e-12 * f_mean;

  MatrixXd jac(n, np);
  VectorXd r(n);
  CoilScalarFit out;
  out.points = static_cast<int>(n);
  for (bool converged = false; !converged;) {
    if (out.iterations >= options.max_iterations) {
      throw FitRefused("coil-scalar fit did not converge in " +
                       std::to_string(options.max_iterations) + " Gauss-Newton iterations");
    }
    coil_scalar_model(points, theta, dt, r, jac);
    const MatrixXd js = jac * col_scale.asDiagonal();
    require_conditioning(js, f_mean, "coil-scalar", names);
    const detail::HuberWeights w = detail::huber_weights(r, np, options.robust, floor_scale);
    const MatrixXd h_w = js.transpose() * w.w.asDiagonal() * js;
    const VectorXd g_w = js.transpose() * w.w.cwiseProduct(r);
    const VectorXd step = col_scale.cwiseProduct(VectorXd(h_w.ldlt().solve(g_w)));
    const MatrixXd cov_unit =
        col_scale.asDiagonal() * MatrixXd((js.transpose() * js).inverse()) * col_scale.asDiagonal();
    const VectorXd sigma = (w.variance_factor * cov_unit.diagonal()).cwiseMax(0.0).cwiseSqrt();
    theta += step;
    ++out.iterations;
    converged = true;
    out.last_step_sigma = 0.0;
    for (int j = 0; j < np; ++j) {
      if (std::abs(step[j]) > std::max(1e-4 * sigma[j], tiny[j])) converged = false;
      if (sigma[j] > 0.0)
        out.last_step_sigma = std::max(out.last_step_sigma, std::abs(step[j]) / sigma[j]);
    }
  }

  // Weights, residuals and covariance at the solution itself.
  coil_scalar_model(points, theta, dt, r, jac);
  const MatrixXd js = jac * col_scale.asDiagonal();
  out.conditioning = require_conditioning(js, f_mean, "coil-scalar", names);
  const detail::HuberWeights w = detail::huber_weights(r, np, options.robust, floor_scale);
  const MatrixXd cov = w.variance_factor * col_scale.asDiagonal() *
                       MatrixXd((js.transpose() * js).inverse()) * col_scale.asDiagonal();
  const VectorXd sigma = cov.diagonal().cwiseMax(0.0).cwiseSqrt();
  out.covariance = cov.topLeftCorner<9, 9>();
  out.scale_nT_per_A = theta.segment<3>(0);
  out.scale_sigma_nT_per_A = sigma.segment<3>(0);
  out.axes = make_axes(skew_of(theta, 3), out.covariance.block<3, 3>(3, 3));
  out.background_nT = theta.segment<3>(6);
  out.background_sigma_nT = sigma.segment<3>(6);
  out.drift = make_drift(dt, theta.tail(3 * dt.order), sigma.tail(3 * dt.order));
  out.residual_rms_nT = std::sqrt(r.squaredNorm() / static_cast<double>(n));
  out.sigma_nT = std::sqrt(w.variance_factor);
  out.residuals_nT = to_std(r);
  out.weights = to_std(w.w);
  out.downweighted = below_one(w.w);

  VectorXd point_sigma(n);
  for (Eigen::Index i = 0; i < n; ++i)
    point_sigma[i] = points[static_cast<std::size_t>(i)].sigma_nT;
  out.chi_square = chi_square_test(pooled_chi_square(r, point_sigma), n, np);
  if (auto warn = chi_square_warning(out.chi_square, out.residual_rms_nT,
                                     std::sqrt(point_sigma.squaredNorm() / static_cast<double>(n))))
    out.warnings.push_back(*warn);
  // The sphere floors of MATH.md §7.8 for the shell points (|B| near the shells'), with the
  // fit's own noise scale: what the same points would give in a sphere of directions.
  double shell = 0.0;
  for (const double m : magnitudes) shell += m >= f_mean / 2.0 ? 1.0 : 0.0;
  const double noise_per_point = out.sigma_nT / std::sqrt(shell);
  VectorXd floor = VectorXd::Zero(9);
  const Vec3 b = out.background_nT / f_mean;
  for (int j = 0; j < 3; ++j) {
    floor[j] = std::sqrt(6.0) * noise_per_point / f_mean * std::abs(out.scale_nT_per_A[j]);
    floor[3 + j] = std::sqrt(15.0) * noise_per_point / f_mean;
    double v = 3.0 + 6.0 * b[j] * b[j];
    for (int k = j + 1; k < 3; ++k) v += 15.0 * b[k] * b[k];
    floor[6 + j] = std::sqrt(v) * noise_per_point;
  }
  const std::vector<std::string> units{"nT/A", "nT/A", "nT/A", "rad", "rad",
                                       "rad",  "nT",   "nT",   "nT"};
  if (auto warn = floor_warning("coil-scalar", names, sigma.head<9>(), floor, units))
    out.warnings.push_back(*warn);
  return out;
}

CoilVectorFit fit_coil_vector(std::span<const CoilVectorPoint> points, const FitOptions& options,
                              const std::optional<Vec3>& polarity, int drift_order) {
  for (const CoilVectorPoint& p : points) {
    detail::require_finite(p.currents_A, "coil-vector point currents (A)");
    detail::require_finite(p.field_nT, "coil-vector point field (nT)");
    detail::require_finite(p.t_s, "coil-vector point time (s)");
    detail::require_finite(p.sigma_nT, "coil-vector point sigma (nT)");
  }
  if (polarity) detail::require_finite(*polarity, "coil-vector polarity");
  const DriftTime dt = drift_time(points, drift_order, "coil-vector");
  const int nc = 4 + dt.order;  // design columns per component
  detail::require_points(points.size(), static_cast<std::size_t>(nc) + 9, "coil-vector");

  const auto n = static_cast<Eigen::Index>(points.size());
  Vec3 mean_current = Vec3::Zero();
  for (const CoilVectorPoint& p : points) mean_current += p.currents_A;
  mean_current /= static_cast<double>(n);
  double spread_scale = 0.0;
  for (const CoilVectorPoint& p : points)
    spread_scale += (p.currents_A - mean_current).squaredNorm();
  spread_scale = std::sqrt(spread_scale / static_cast<double>(n));
  if (!(spread_scale > 0.0)) throw FitRefused("coil-vector fit: every point has the same currents");

  // Design [1, (I − Ī)/c, τ … τ^K]: centring decouples the background from M, so the design's
  // conditioning is that of the currents' spread, whatever current the background needs.
  MatrixXd x(n, nc);
  MatrixXd y(n, 3);
  for (Eigen::Index i = 0; i < n; ++i) {
    const CoilVectorPoint& p = points[static_cast<std::size_t>(i)];
    x(i, 0) = 1.0;
    x.block<1, 3>(i, 1) = ((p.currents_A - mean_current) / spread_scale).transpose();
    for (int k = 1; k <= dt.order; ++k) x(i, 3 + k) = std::pow(dt.tau(p.t_s), k);
    y.row(i) = p.field_nT.transpose();
  }
  const Eigen::Matrix3d scatter =
      x.middleCols<3>(1).transpose() * x.middleCols<3>(1) / static_cast<double>(n);
  const VectorXd ev = detail::symmetric_eigenvalues(scatter).cwiseMax(0.0);
  CoilVectorFit out;
  out.points = static_cast<int>(n);
  out.current_spread = std::sqrt(ev[0] / ev[2]);
  if (!(out.current_spread >= kMinCurrentSpread)) {
    throw FitRefused("coil-vector fit: the currents do not span three dimensions (spread " +
                     detail::str(out.current_spread) + " < " + detail::str(kMinCurrentSpread) +
                     "): currents in a plane or along one axis cannot determine every column of "
                     "the coil matrix");
  }
  const Eigen::ColPivHouseholderQR<MatrixXd> qr(x);
  if (qr.rank() < nc) {
    throw FitRefused(dt.order > 0 ? "coil-vector fit: the design matrix is rank deficient (the "
                                    "drift polynomial is not separable from the currents)"
                                  : "coil-vector fit: the design matrix is rank deficient");
  }
  const MatrixXd coef = qr.solve(y);
  const MatrixXd xtx_inv = (x.transpose() * x).inverse();
  // (a0, a1..3, d1..K) of the centred design → (M_k, b_k, d): M_k = a/c, b_k = a0 − M_k·Ī.
  MatrixXd to_theta = MatrixXd::Identity(nc, nc);
  to_theta.topLeftCorner<4, 4>().setZero();
  to_theta.block<3, 3>(0, 1) = Mat3::Identity() / spread_scale;
  to_theta(3, 0) = 1.0;
  to_theta.block<1, 3>(3, 1) = -mean_current.transpose() / spread_scale;
  VectorXd drift_a = VectorXd::Zero(3 * dt.order), drift_sigma = VectorXd::Zero(3 * dt.order);
  VectorXd chi_r(3 * n), chi_sigma(3 * n);

  Eigen::Matrix<double, 12, 1> theta;
  out.residuals_nT.assign(points.size(), Vec3::Zero());
  out.weights.assign(points.size(), Vec3::Ones());
  VectorXd any_down = VectorXd::Ones(n);
  for (int k = 0; k < 3; ++k) {
    const detail::RobustSolution sol =
        detail::robust_linear_solve(x, y.col(k), coef.col(k), options);
    out.iterations = std::max(out.iterations, sol.iterations);
    const VectorXd t = to_theta * sol.coef;
    theta.segment<3>(3 * k) = t.head<3>();
    theta[9 + k] = t[3];
    const MatrixXd cov_all =
        sol.weights.variance_factor * to_theta * xtx_inv * to_theta.transpose();
    const Eigen::Matrix4d cov = cov_all.topLeftCorner<4, 4>();
    for (int d = 0; d < dt.order; ++d) {
      drift_a[3 * d + k] = t[4 + d];
      drift_sigma[3 * d + k] = std::sqrt(std::max(0.0, cov_all(4 + d, 4 + d)));
    }
    out.covariance.block<3, 3>(3 * k, 3 * k) = cov.topLeftCorner<3, 3>();
    out.covariance.block<3, 1>(3 * k, 9 + k) = cov.topRightCorner<3, 1>();
    out.covariance.block<1, 3>(9 + k, 3 * k) = cov.bottomLeftCorner<1, 3>();
    out.covariance(9 + k, 9 + k) = cov(3, 3);
    const VectorXd r = y.col(k) - x * sol.coef;
    out.residual_rms_nT[k] = std::sqrt(r.squaredNorm() / static_cast<double>(n));
    for (Eigen::Index i = 0; i < n; ++i) {
      out.residuals_nT[static_cast<std::size_t>(i)][k] = r[i];
      chi_r[k * n + i] = r[i];
      chi_sigma[k * n + i] = points[static_cast<std::size_t>(i)].sigma_nT[k];
      out.weights[static_cast<std::size_t>(i)][k] = sol.weights.w[i];
      any_down[i] = std::min(any_down[i], sol.weights.w[i]);
    }
  }
  out.downweighted = below_one(any_down);
  for (int k = 0; k < 3; ++k) out.field_per_current.row(k) = theta.segment<3>(3 * k).transpose();
  out.background_nT = theta.tail<3>();
  const Eigen::Matrix<double, 12, 1> sigma = out.covariance.diagonal().cwiseMax(0.0).cwiseSqrt();
  for (int k = 0; k < 3; ++k)
    out.field_per_current_sigma.row(k) = sigma.segment<3>(3 * k).transpose();
  out.background_sigma_nT = sigma.tail<3>();
  out.drift = make_drift(dt, drift_a, drift_sigma);
  // Pooled per component: the reference's axes may differ in noise.
  std::optional<double> chi_sum = 0.0;
  for (int k = 0; k < 3 && chi_sum; ++k) {
    const auto part = pooled_chi_square(chi_r.segment(k * n, n), chi_sigma.segment(k * n, n));
    chi_sum = part ? std::optional<double>(*chi_sum + *part) : std::nullopt;
  }
  out.chi_square = chi_square_test(chi_sum, 3 * n, 3 * nc);
  if (auto warn = chi_square_warning(out.chi_square, std::sqrt(chi_r.squaredNorm() / (3.0 * n)),
                                     std::sqrt(chi_sigma.squaredNorm() / (3.0 * n))))
    out.warnings.push_back(*warn);
  // Sphere floor of M (MATH.md §7.10): the same points with currents spread evenly in every
  // direction, σ(M_kj) = σ_k/(√N·c/√3), c the RMS of |I − Ī|.
  VectorXd m_sigma(9), m_floor(9);
  std::vector<std::string> m_names, m_units(9, "nT/A");
  for (int k = 0; k < 3; ++k) {
    for (int j = 0; j < 3; ++j) {
      m_sigma[3 * k + j] = out.field_per_current_sigma(k, j);
      m_floor[3 * k + j] = std::sqrt(3.0) * out.residual_rms_nT[k] /
                           (std::sqrt(static_cast<double>(n)) * spread_scale);
      m_names.push_back("M" + std::to_string(k + 1) + std::to_string(j + 1));
    }
  }
  if (auto warn = floor_warning("coil-vector", m_names, m_sigma, m_floor, m_units))
    out.warnings.push_back(*warn);

  // M·diag(polarity) = R·U·diag(|s|).
  Vec3 sign;
  for (int j = 0; j < 3; ++j) {
    const double v = polarity ? (*polarity)[j] : out.field_per_current(j, j);
    sign[j] = v < 0.0 ? -1.0 : 1.0;
  }
  auto factor = [&sign](const VectorXd& th) {
    Mat3 m;
    for (int k = 0; k < 3; ++k) m.row(k) = th.segment<3>(3 * k).transpose();
    return decompose_upper(m * sign.asDiagonal());
  };
  TriangularDecomposition dec;
  try {
    dec = factor(theta);
  } catch (const ModelError& e) {
    out.decomposition_note = std::string("the coil matrix with polarity (") +
                             (sign[0] > 0 ? "+" : "-") + ", " + (sign[1] > 0 ? "+" : "-") + ", " +
                             (sign[2] > 0 ? "+" : "-") +
                             ") is not a rotation times right-handed axes: " + e.what();
    return out;
  }
  const Mat3 r0 = dec.rotation;
  auto derived = [&](const VectorXd& th) {
    const TriangularDecomposition d = factor(th);
    VectorXd v(12);
    v.segment<3>(0) = sign.cwiseProduct(d.p);
    v.segment<3>(3) = Vec3(d.skew.gamma1, d.skew.xi1, d.skew.xi2);
    v.segment<3>(6) = rotation_vector(d.rotation * r0.transpose());
    v.segment<3>(9) = d.rotation.transpose() * th.segment<3>(9);
    return v;
  };
  VectorXd step(12);
  step.head<9>().setConstant(1e-6 * out.field_per_current.cwiseAbs().maxCoeff());
  step.tail<3>().setConstant(1e-6 * std::max(1.0, out.background_nT.cwiseAbs().maxCoeff()));
  const MatrixXd cov_d = detail::propagate_covariance(theta, out.covariance, step, derived);
  const VectorXd sd = cov_d.diagonal().cwiseMax(0.0).cwiseSqrt();
  CoilVectorDecomposition cd;
  cd.scale_nT_per_A = sign.cwiseProduct(dec.p);
  cd.scale_sigma_nT_per_A = sd.segment<3>(0);
  cd.axes = make_axes(dec.skew, cov_d.block<3, 3>(3, 3));
  cd.coil_to_reference = dec.rotation;
  cd.rotation_rad = rotation_vector(dec.rotation);
  cd.rotation_sigma_rad = sd.segment<3>(6);
  cd.background_nT = dec.rotation.transpose() * out.background_nT;
  cd.background_sigma_nT = sd.segment<3>(9);
  out.decomposition = cd;
  return out;
}

std::vector<ReportValue> report_values(const CoilScalarFit& fit) {
  Values v;
  v.scalar("points", fit.points, "1");
  v.scalar("iterations", fit.iterations, "1");
  v.scalar("last_step_sigma", fit.last_step_sigma, "1");
  v.scalar("conditioning", fit.conditioning, "1");
  v.scalar("residual_rms", fit.residual_rms_nT, "nT");
  v.scalar("sigma", fit.sigma_nT, "nT");
  v.scalar("downweighted_points", static_cast<double>(fit.downweighted.size()), "1");
  v.list("downweighted", indices(fit.downweighted), "1");
  v.vec("scale", fit.scale_nT_per_A, 1.0, "nT/A");
  v.vec("scale_sigma", fit.scale_sigma_nT_per_A, 1.0, "nT/A");
  v.axes("axes.", fit.axes);
  v.vec("background", fit.background_nT, 1.0, "nT");
  v.vec("background_sigma", fit.background_sigma_nT, 1.0, "nT");
  v.mat("covariance", fit.covariance, "s: nT/A, gamma1 xi1 xi2: 1, background: nT");
  v.drift(fit.drift, fit.chi_square, fit.warnings.size());
  return v.take();
}

std::vector<ReportValue> report_values(const CoilVectorFit& fit) {
  Values v;
  v.scalar("points", fit.points, "1");
  v.scalar("iterations", fit.iterations, "1");
  v.scalar("current_spread", fit.current_spread, "1");
  v.vec("residual_rms", fit.residual_rms_nT, 1.0, "nT");
  v.scalar("downweighted_points", static_cast<double>(fit.downweighted.size()), "1");
  v.list("downweighted", indices(fit.downweighted), "1");
  v.mat("field_per_current", fit.field_per_current, "nT/A");
  v.mat("field_per_current_sigma", fit.field_per_current_sigma, "nT/A");
  v.vec("background", fit.background_nT, 1.0, "nT");
  v.vec("background_sigma", fit.background_sigma_nT, 1.0, "nT");
  v.mat("covariance", fit.covariance, "M: nT/A, background: nT");
  v.drift(fit.drift, fit.chi_square, fit.warnings.size());
  v.scalar("decomposed", fit.decomposition ? 1.0 : 0.0, "1");
  if (fit.decomposition) {
    const CoilVectorDecomposition& d = *fit.decomposition;
    v.vec("coil.scale", d.scale_nT_per_A, 1.0, "nT/A");
    v.vec("coil.scale_sigma", d.scale_sigma_nT_per_A, 1.0, "nT/A");
    v.axes("coil.axes.", d.axes);
    v.vec("coil.rotation", d.rotation_rad, detail::kArcsecPerRad, "arcsec");
    v.vec("coil.rotation_sigma", d.rotation_sigma_rad, detail::kArcsecPerRad, "arcsec");
    v.vec("coil.background", d.background_nT, 1.0, "nT");
    v.vec("coil.background_sigma", d.background_sigma_nT, 1.0, "nT");
  }
  return v.take();
}

}  // namespace coil::model
