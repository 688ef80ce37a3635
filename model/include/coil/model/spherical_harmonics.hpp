// Real spherical harmonics of a direction, 4π-normalised (the mean of Y_nm² over the sphere
// is 1), for the thin-shell fit (calibration.md §3).
#pragma once

#include <span>

#include "coil/model/types.hpp"

namespace coil::model {

/// The number of harmonics up to degree L: (L + 1)².
constexpr int harmonic_count(int degree) { return (degree + 1) * (degree + 1); }

/// The index of Y_nm (|m| ≤ n) in real_spherical_harmonics' output: n² + n + m.
constexpr int harmonic_index(int n, int m) { return n * n + n + m; }

/// Writes Y_nm(direction) for n = 0..degree, m = −n..n into out[harmonic_index(n, m)]
/// (dimensionless): m > 0 ∝ cos mφ, m < 0 ∝ sin |m|φ, no Condon–Shortley phase, so
/// Y_1,1 = √3 x, Y_1,−1 = √3 y, Y_1,0 = √3 z. `direction` need not be unit (it is
/// normalised). Throws ModelError for a zero or non-finite direction, degree < 0 or > 16, or
/// out.size() < harmonic_count(degree).
void real_spherical_harmonics(const Vec3& direction, int degree, std::span<double> out);

}  // namespace coil::model
