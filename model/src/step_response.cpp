// The step-response fit of coil.identify (MATH.md §9).
#include "coil/model/step_response.hpp"

#include <Eigen/Core>
#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

#include "checks.hpp"
#include "coil/model/fit.hpp"

namespace coil::model {
namespace {

using Vec4 = Eigen::Vector4d;

// θ = (base, amplitude, τ, delay): the model and its Jacobian at t.
double model_at(const Vec4& th, double t, Vec4* grad) {
  const double x = t - th[3];
  if (x <= 0.0) {
    if (grad) *grad << 1.0, 0.0, 0.0, 0.0;
    return th[0];
  }
  const double e = std::exp(-x / th[2]);
  if (grad) *grad << 1.0, 1.0 - e, -th[1] * e * x / (th[2] * th[2]), -th[1] * e / th[2];
  return th[0] + th[1] * (1.0 - e);
}

double sum_squares(std::span<const StepSample> s, const Vec4& th) {
  double sum = 0.0;
  for (const StepSample& p : s) sum += std::pow(p.value_nT - model_at(th, p.t_s, nullptr), 2);
  return sum;
}

}  // namespace

StepResponse fit_step_response(std::span<const StepSample> samples) {
  std::vector<double> before, after_t;
  for (const StepSample& p : samples) {
    detail::require_finite(p.t_s, "step sample time (s)");
    detail::require_finite(p.value_nT, "step sample value (nT)");
    (p.t_s < 0.0 ? before : after_t).push_back(p.value_nT);
  }
  if (before.size() < 2 || after_t.size() < 4) {
    throw FitRefused("step response: " + std::to_string(before.size()) + " samples before and " +
                     std::to_string(after_t.size()) +
                     " after the step; at least 2 before and 4 after are needed");
  }
  double base = 0.0;
  for (double v : before) base += v;
  base /= static_cast<double>(before.size());
  double noise = 0.0;
  for (double v : before) noise += (v - base) * (v - base);
  noise = std::sqrt(noise / static_cast<double>(before.size() - 1));
  // The final value from the last quarter of the samples after the step.
  std::vector<StepSample> post;
  for (const StepSample& p : samples) {
    if (p.t_s >= 0.0) post.push_back(p);
  }
  std::sort(post.begin(), post.end(), [](auto& a, auto& b) { return a.t_s < b.t_s; });
  double final_v = 0.0;
  const std::size_t q = std::max<std::size_t>(1, post.size() / 4);
  for (std::size_t i = post.size() - q; i < post.size(); ++i) final_v += post[i].value_nT;
  final_v /= static_cast<double>(q);
  const double amplitude = final_v - base;
  if (!(std::abs(amplitude) > 10.0 * noise)) {
    throw FitRefused("step response: the step (" + detail::str(amplitude) +
                     " nT) is not above 10 times the noise (" + detail::str(noise) + " nT)");
  }
  // τ from the first sample past 63 % of the step; at least one sample period.
  double t63 = post.back().t_s;
  for (const StepSample& p : post) {
    if ((p.value_nT - base) / amplitude >= 1.0 - std::exp(-1.0)) {
      t63 = p.t_s;
      break;
    }
  }
  const double period =
      post.size() > 1 ? (post.back().t_s - post.front().t_s) / static_cast<double>(post.size() - 1)
                      : 1.0;
  Vec4 th(base, amplitude, std::max(t63, period), 0.0);

  // Levenberg–Marquardt on the sum of squares.
  double lambda = 1e-3;
  double cost = sum_squares(samples, th);
  StepResponse out;
  Eigen::Matrix4d jtj;
  for (bool converged = false; !converged && out.iterations < 200; ++out.iterations) {
    jtj.setZero();
    Vec4 jtr = Vec4::Zero();
    for (const StepSample& p : samples) {
      Vec4 g;
      const double r = p.value_nT - model_at(th, p.t_s, &g);
      jtj += g * g.transpose();
      jtr += g * r;
    }
    bool improved = false;
    for (int tries = 0; tries < 30 && !improved; ++tries) {
      Eigen::Matrix4d a = jtj;
      a.diagonal() *= 1.0 + lambda;
      Vec4 next = th + a.fullPivLu().solve(jtr);
      next[2] = std::max(next[2], 1e-6);
      next[3] = std::max(next[3], 0.0);
      const double c = sum_squares(samples, next);
      if (c < cost) {
        const double gain = cost - c;
        th = next;
        cost = c;
        lambda = std::max(lambda / 3.0, 1e-9);
        improved = true;
        converged = gain <= 1e-12 * cost;
      } else {
        lambda *= 4.0;
      }
    }
    if (!improved) break;
  }
  const auto n = static_cast<double>(samples.size());
  const double s2 = cost / (n - 4.0);
  const Eigen::Matrix4d cov = s2 * jtj.inverse();
  if (!cov.allFinite() || !(cov(2, 2) > 0.0)) {
    throw FitRefused(
        "step response: τ and the dead time are not determined (the transient "
        "falls between two samples)");
  }
  out.base_nT = th[0];
  out.amplitude_nT = th[1];
  out.tau_s = th[2];
  out.delay_s = th[3];
  out.amplitude_sigma_nT = std::sqrt(cov(1, 1));
  out.tau_sigma_s = std::sqrt(cov(2, 2));
  out.delay_sigma_s = std::sqrt(std::max(0.0, cov(3, 3)));
  out.residual_rms_nT = std::sqrt(cost / n);
  out.samples = static_cast<int>(samples.size());
  return out;
}

}  // namespace coil::model
