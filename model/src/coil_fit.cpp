// The coil-system calibration fits, coil-scalar and coil-vector (MATH.md §7.8).
#include "coil/model/coil_fit.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <Eigen/QR>
#include <algorithm>
#include <cmath>
#include <string>

#include "checks.hpp"
#include "coil/model/decompose.hpp"
#include "coil/model/sensor.hpp"
#include "robust.hpp"

namespace coil::model {
namespace {

using Eigen::MatrixXd;
using Eigen::VectorXd;
using Mat9 = Eigen::Matrix<double, 9, 9>;
using Vec9 = Eigen::Matrix<double, 9, 1>;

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

// Residuals r_i = F_i − |B_i| and the Jacobian ∂|B_i|/∂θ, θ = (s, γ1, ξ1, ξ2, B_bg).
void coil_scalar_model(std::span<const CoilScalarPoint> points, const Vec9& theta, VectorXd& r,
                       MatrixXd& jac) {
  const Vec3 s = theta.segment<3>(0);
  const Triad t = fit_triad(skew_of(theta, 3), "coil-scalar");
  const Vec3 bg = theta.segment<3>(6);
  const Mat3& u = t.axes();
  const std::array<Mat3, 3> du = axes_derivatives(t);
  for (std::size_t i = 0; i < points.size(); ++i) {
    const auto row = static_cast<Eigen::Index>(i);
    const Vec3& current = points[i].currents_A;
    const Vec3 si = s.cwiseProduct(current);
    const Vec3 b = bg + u * si;
    const double f = b.norm();
    if (!(f > 0.0)) throw FitRefused("coil-scalar fit diverged: a modelled field is zero");
    const Vec3 g = b / f;  // ∂|B|/∂B
    r[row] = points[i].magnitude_nT - f;
    for (int j = 0; j < 3; ++j) {
      jac(row, j) = g.dot(u.col(j)) * current[j];
      jac(row, 3 + j) = g.dot(du[static_cast<std::size_t>(j)] * si);
      jac(row, 6 + j) = g[j];
    }
  }
}

// The normalised Jacobian's reciprocal condition number; refuses below the threshold, naming
// the parameters of the worst-determined combination.
double require_conditioning(const MatrixXd& jac_scaled, double f_mean, std::string_view fit) {
  const auto n = static_cast<double>(jac_scaled.rows());
  const MatrixXd gram = jac_scaled.transpose() * jac_scaled / (f_mean * f_mean * n);
  const Eigen::SelfAdjointEigenSolver<MatrixXd> es(gram);
  const VectorXd ev = es.eigenvalues().cwiseMax(0.0);
  const double rcond = ev.maxCoeff() > 0.0 ? std::sqrt(ev[0] / ev.maxCoeff()) : 0.0;
  if (rcond >= kMinCoilScalarConditioning) return rcond;
  // Every parameter with a large share in a combination below the threshold.
  std::array<bool, 9> weak{};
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
    names += kCoilScalarParameters[j];
  }
  throw FitRefused(std::string(fit) + " fit: the points cannot separate " + names +
                   " (normalised Jacobian conditioning " + detail::str(rcond) + " < " +
                   detail::str(kMinCoilScalarConditioning) +
                   "): currents in a plane or along one axis, or total fields in a plane or a "
                   "small cap, do not determine all nine parameters");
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

CoilSystem CoilScalarFit::system() const {
  return CoilSystem(axes.triad(), scale_nT_per_A, background_nT);
}

CoilSystem CoilVectorDecomposition::system() const {
  return CoilSystem(axes.triad(), scale_nT_per_A, background_nT);
}

CoilScalarFit fit_coil_scalar(std::span<const CoilScalarPoint> points, const CoilSystem& configured,
                              const FitOptions& options) {
  for (const CoilScalarPoint& p : points) {
    detail::require_finite(p.currents_A, "coil-scalar point currents (A)");
    detail::require_finite(p.magnitude_nT, "coil-scalar point magnitude (nT)");
    if (!(p.magnitude_nT > 0.0))
      throw ModelError("coil-scalar fit: a field magnitude is not positive");
  }
  detail::require_points(points.size(), 10, "coil-scalar");

  const auto n = static_cast<Eigen::Index>(points.size());
  double f_mean = 0.0;
  for (const CoilScalarPoint& p : points) f_mean += p.magnitude_nT;
  f_mean /= static_cast<double>(n);

  Vec9 theta;
  const SkewAngles skew0 = configured.triad().skew();
  theta << configured.scale_nT_per_A(), skew0.gamma1, skew0.xi1, skew0.xi2,
      configured.background_nT();
  // Column scales: relative scale, rad, and background per F̄, so that J·D/F̄ is O(1).
  Vec9 col_scale;
  col_scale << configured.scale_nT_per_A().cwiseAbs(), Vec3::Ones(), Vec3::Constant(f_mean);
  Vec9 tiny;
  tiny << Vec3(1e-12 * configured.scale_nT_per_A().cwiseAbs()), Vec3::Constant(1e-12),
      Vec3::Constant(1e-12 * f_mean);
  const double floor_scale = 1e-12 * f_mean;

  MatrixXd jac(n, 9);
  VectorXd r(n);
  CoilScalarFit out;
  out.points = static_cast<int>(n);
  for (bool converged = false; !converged;) {
    if (out.iterations >= options.max_iterations) {
      throw FitRefused("coil-scalar fit did not converge in " +
                       std::to_string(options.max_iterations) + " Gauss-Newton iterations");
    }
    coil_scalar_model(points, theta, r, jac);
    const MatrixXd js = jac * col_scale.asDiagonal();
    require_conditioning(js, f_mean, "coil-scalar");
    const detail::HuberWeights w = detail::huber_weights(r, 9, options.robust, floor_scale);
    const MatrixXd h_w = js.transpose() * w.w.asDiagonal() * js;
    const VectorXd g_w = js.transpose() * w.w.cwiseProduct(r);
    const Vec9 step = col_scale.cwiseProduct(VectorXd(h_w.ldlt().solve(g_w)));
    const Mat9 cov_unit =
        col_scale.asDiagonal() * MatrixXd((js.transpose() * js).inverse()) * col_scale.asDiagonal();
    const Vec9 sigma = (w.variance_factor * cov_unit.diagonal()).cwiseMax(0.0).cwiseSqrt();
    theta += step;
    ++out.iterations;
    converged = true;
    out.last_step_sigma = 0.0;
    for (int j = 0; j < 9; ++j) {
      if (std::abs(step[j]) > std::max(1e-4 * sigma[j], tiny[j])) converged = false;
      if (sigma[j] > 0.0)
        out.last_step_sigma = std::max(out.last_step_sigma, std::abs(step[j]) / sigma[j]);
    }
  }

  // Weights, residuals and covariance at the solution itself.
  coil_scalar_model(points, theta, r, jac);
  const MatrixXd js = jac * col_scale.asDiagonal();
  out.conditioning = require_conditioning(js, f_mean, "coil-scalar");
  const detail::HuberWeights w = detail::huber_weights(r, 9, options.robust, floor_scale);
  out.covariance = w.variance_factor * col_scale.asDiagonal() *
                   MatrixXd((js.transpose() * js).inverse()) * col_scale.asDiagonal();
  const Vec9 sigma = out.covariance.diagonal().cwiseMax(0.0).cwiseSqrt();
  out.scale_nT_per_A = theta.segment<3>(0);
  out.scale_sigma_nT_per_A = sigma.segment<3>(0);
  out.axes = make_axes(skew_of(theta, 3), out.covariance.block<3, 3>(3, 3));
  out.background_nT = theta.segment<3>(6);
  out.background_sigma_nT = sigma.segment<3>(6);
  out.residual_rms_nT = std::sqrt(r.squaredNorm() / static_cast<double>(n));
  out.sigma_nT = std::sqrt(w.variance_factor);
  out.residuals_nT = to_std(r);
  out.weights = to_std(w.w);
  out.downweighted = below_one(w.w);
  return out;
}

CoilVectorFit fit_coil_vector(std::span<const CoilVectorPoint> points, const FitOptions& options,
                              const std::optional<Vec3>& polarity) {
  for (const CoilVectorPoint& p : points) {
    detail::require_finite(p.currents_A, "coil-vector point currents (A)");
    detail::require_finite(p.field_nT, "coil-vector point field (nT)");
  }
  if (polarity) detail::require_finite(*polarity, "coil-vector polarity");
  detail::require_points(points.size(), 13, "coil-vector");

  const auto n = static_cast<Eigen::Index>(points.size());
  Vec3 mean_current = Vec3::Zero();
  for (const CoilVectorPoint& p : points) mean_current += p.currents_A;
  mean_current /= static_cast<double>(n);
  double spread_scale = 0.0;
  for (const CoilVectorPoint& p : points)
    spread_scale += (p.currents_A - mean_current).squaredNorm();
  spread_scale = std::sqrt(spread_scale / static_cast<double>(n));
  if (!(spread_scale > 0.0)) throw FitRefused("coil-vector fit: every point has the same currents");

  // Design [1, (I − Ī)/c]: centring decouples the background from M, so the design's
  // conditioning is that of the currents' spread, whatever current the background needs.
  MatrixXd x(n, 4);
  MatrixXd y(n, 3);
  for (Eigen::Index i = 0; i < n; ++i) {
    const CoilVectorPoint& p = points[static_cast<std::size_t>(i)];
    x(i, 0) = 1.0;
    x.block<1, 3>(i, 1) = ((p.currents_A - mean_current) / spread_scale).transpose();
    y.row(i) = p.field_nT.transpose();
  }
  const Eigen::Matrix3d scatter =
      x.rightCols<3>().transpose() * x.rightCols<3>() / static_cast<double>(n);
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
  if (qr.rank() < 4) throw FitRefused("coil-vector fit: the design matrix is rank deficient");
  const MatrixXd coef = qr.solve(y);
  const Eigen::Matrix4d xtx_inv = (x.transpose() * x).inverse();
  // (a0, a1..3) of the centred design → (M_k, b_k): M_k = a/c, b_k = a0 − M_k·Ī.
  Eigen::Matrix4d to_theta = Eigen::Matrix4d::Zero();
  to_theta.block<3, 3>(0, 1) = Mat3::Identity() / spread_scale;
  to_theta(3, 0) = 1.0;
  to_theta.block<1, 3>(3, 1) = -mean_current.transpose() / spread_scale;

  Eigen::Matrix<double, 12, 1> theta;
  out.residuals_nT.assign(points.size(), Vec3::Zero());
  out.weights.assign(points.size(), Vec3::Ones());
  VectorXd any_down = VectorXd::Ones(n);
  for (int k = 0; k < 3; ++k) {
    const detail::RobustSolution sol =
        detail::robust_linear_solve(x, y.col(k), coef.col(k), options);
    out.iterations = std::max(out.iterations, sol.iterations);
    const Eigen::Vector4d t = to_theta * sol.coef;
    theta.segment<3>(3 * k) = t.head<3>();
    theta[9 + k] = t[3];
    const Eigen::Matrix4d cov =
        sol.weights.variance_factor * to_theta * xtx_inv * to_theta.transpose();
    out.covariance.block<3, 3>(3 * k, 3 * k) = cov.topLeftCorner<3, 3>();
    out.covariance.block<3, 1>(3 * k, 9 + k) = cov.topRightCorner<3, 1>();
    out.covariance.block<1, 3>(9 + k, 3 * k) = cov.bottomLeftCorner<1, 3>();
    out.covariance(9 + k, 9 + k) = cov(3, 3);
    const VectorXd r = y.col(k) - x * sol.coef;
    out.residual_rms_nT[k] = std::sqrt(r.squaredNorm() / static_cast<double>(n));
    for (Eigen::Index i = 0; i < n; ++i) {
      out.residuals_nT[static_cast<std::size_t>(i)][k] = r[i];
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
