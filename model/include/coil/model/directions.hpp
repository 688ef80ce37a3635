// Direction sets for calibration sweeps and the order to visit them in (calibration.md §4).
#pragma once

#include <cstddef>
#include <span>
#include <vector>

#include "coil/model/types.hpp"

namespace coil::model {

/// `count` unit vectors on the Fibonacci spiral: z = 1 − 2(i + ½)/N, φ = i·π(3 − √5).
/// Throws ModelError for count < 1.
std::vector<Vec3> fibonacci_directions(int count);

/// The Gauss–Legendre grid of degree L: (L + 1) colatitudes at the Gauss–Legendre nodes ×
/// (2L + 1) equally spaced longitudes (unit vectors), exact for products up to degree 2L.
/// Throws ModelError for degree < 1 or > 64.
std::vector<Vec3> gauss_legendre_directions(int degree);

/// A visiting order (a permutation of indices into `points_nT`) that keeps successive field
/// steps small: shells by increasing magnitude (relative tolerance 1e-3), and on each shell
/// round(√(N/2)) colatitude bands with longitude running alternately up and down
/// (serpentine). Zero fields come first. Throws ModelError for non-finite points.
std::vector<std::size_t> serpentine_order(std::span<const Vec3> points_nT);

/// serpentine_order visited in `passes` interleaved passes per shell (MATH.md §7.6): pass j
/// takes the shell's serpentine positions j, j + passes, j + 2·passes, …, the odd passes in
/// reverse, so that every pass covers the whole shell and a background drift polynomial of
/// order < passes is not a function of the direction (it is then separable from the coil's
/// scales, skew and background). `passes` 1 is serpentine_order. Throws ModelError for
/// non-finite points or passes < 1.
std::vector<std::size_t> interleaved_order(std::span<const Vec3> points_nT, int passes = 2);

/// The sum of |p[order[i+1]] − p[order[i]]| (nT): the path length of a visiting order.
/// Throws ModelError if `order` indexes outside `points_nT`.
double path_length(std::span<const Vec3> points_nT, std::span<const std::size_t> order);

}  // namespace coil::model
