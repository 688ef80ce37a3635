// 4π-normalised real spherical harmonics by the associated-Legendre recursions.
#include "coil/model/spherical_harmonics.hpp"

#include <array>
#include <cmath>
#include <string>

#include "checks.hpp"

namespace coil::model {

void real_spherical_harmonics(const Vec3& direction, int degree, std::span<double> out) {
  detail::require_finite(direction, "harmonic direction");
  constexpr int kMaxDegree = 16;
  if (degree < 0 || degree > kMaxDegree) {
    throw ModelError("spherical harmonic degree must be 0.." + std::to_string(kMaxDegree) +
                     ", got " + std::to_string(degree));
  }
  if (out.size() < static_cast<std::size_t>(harmonic_count(degree))) {
    throw ModelError("spherical harmonic output span too small");
  }
  const double r = direction.norm();
  if (!(r > 0.0)) throw ModelError("spherical harmonic direction is zero");
  const double x = direction.x() / r;
  const double y = direction.y() / r;
  const double z = direction.z() / r;
  const double sin_theta = std::hypot(x, y);
  const double phi = std::atan2(y, x);

  // p[n][m] = P_n^m(z) without the Condon–Shortley phase.
  std::array<std::array<double, kMaxDegree + 1>, kMaxDegree + 1> p{};
  double pmm = 1.0;
  for (int m = 0; m <= degree; ++m) {
    if (m > 0) pmm *= (2.0 * m - 1.0) * sin_theta;
    p[m][m] = pmm;
    if (m + 1 <= degree) p[m + 1][m] = z * (2.0 * m + 1.0) * pmm;
    for (int n = m + 2; n <= degree; ++n) {
      p[n][m] = ((2.0 * n - 1.0) * z * p[n - 1][m] - (n + m - 1.0) * p[n - 2][m]) / (n - m);
    }
  }
  for (int n = 0; n <= degree; ++n) {
    for (int m = 0; m <= n; ++m) {
      // (n − m)!/(n + m)! as a product, exact enough for n ≤ 16.
      double ratio = 1.0;
      for (int k = n - m + 1; k <= n + m; ++k) ratio /= k;
      const double norm = std::sqrt((m == 0 ? 1.0 : 2.0) * (2.0 * n + 1.0) * ratio);
      const double base = norm * p[n][m];
      if (m == 0) {
        out[static_cast<std::size_t>(harmonic_index(n, 0))] = base;
      } else {
        out[static_cast<std::size_t>(harmonic_index(n, m))] = base * std::cos(m * phi);
        out[static_cast<std::size_t>(harmonic_index(n, -m))] = base * std::sin(m * phi);
      }
    }
  }
}

}  // namespace coil::model
