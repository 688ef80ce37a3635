// Direction sets and sweep ordering (calibration.md §4).
#include "coil/model/directions.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <string>

#include "checks.hpp"

namespace coil::model {
namespace {

// Nodes of the Gauss–Legendre rule with n points in (−1, 1), by Newton's method from the
// Chebyshev-like first guess.
std::vector<double> gauss_legendre_nodes(int n) {
  std::vector<double> nodes(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) {
    double x = std::cos(std::numbers::pi * (i + 0.75) / (n + 0.5));
    for (int iter = 0; iter < 100; ++iter) {
      double p0 = 1.0;
      double p1 = x;
      for (int k = 2; k <= n; ++k) {
        const double p2 = ((2.0 * k - 1.0) * x * p1 - (k - 1.0) * p0) / k;
        p0 = p1;
        p1 = p2;
      }
      const double pn = n == 1 ? x : p1;
      const double pn_1 = n == 1 ? 1.0 : p0;
      const double dp = n * (x * pn - pn_1) / (x * x - 1.0);
      const double dx = pn / dp;
      x -= dx;
      if (std::abs(dx) < 1e-16) break;
    }
    nodes[static_cast<std::size_t>(i)] = x;
  }
  return nodes;
}

}  // namespace

std::vector<Vec3> fibonacci_directions(int count) {
  if (count < 1) throw ModelError("fibonacci_directions: count must be ≥ 1, got " + std::to_string(count));
  const double golden = std::numbers::pi * (3.0 - std::sqrt(5.0));
  std::vector<Vec3> out;
  out.reserve(static_cast<std::size_t>(count));
  for (int i = 0; i < count; ++i) {
    const double z = 1.0 - 2.0 * (i + 0.5) / count;
    const double r = std::sqrt(std::max(0.0, 1.0 - z * z));
    const double phi = i * golden;
    out.emplace_back(r * std::cos(phi), r * std::sin(phi), z);
  }
  return out;
}

std::vector<Vec3> gauss_legendre_directions(int degree) {
  if (degree < 1 || degree > 64) {
    throw ModelError("gauss_legendre_directions: degree must be 1..64, got " +
                     std::to_string(degree));
  }
  const std::vector<double> nodes = gauss_legendre_nodes(degree + 1);
  const int longitudes = 2 * degree + 1;
  std::vector<Vec3> out;
  out.reserve(nodes.size() * static_cast<std::size_t>(longitudes));
  for (const double z : nodes) {
    const double r = std::sqrt(1.0 - z * z);
    for (int j = 0; j < longitudes; ++j) {
      const double phi = 2.0 * std::numbers::pi * j / longitudes;
      out.emplace_back(r * std::cos(phi), r * std::sin(phi), z);
    }
  }
  return out;
}

std::vector<std::size_t> serpentine_order(std::span<const Vec3> points_nT) {
  for (const Vec3& p : points_nT) detail::require_finite(p, "sweep point");
  struct Key {
    std::size_t index;
    double magnitude;
    double colatitude;
    double longitude;
  };
  std::vector<Key> keys;
  keys.reserve(points_nT.size());
  for (std::size_t i = 0; i < points_nT.size(); ++i) {
    const Vec3& p = points_nT[i];
    const double f = p.norm();
    keys.push_back({i, f, f > 0.0 ? std::acos(std::clamp(p.z() / f, -1.0, 1.0)) : 0.0,
                    std::atan2(p.y(), p.x())});
  }
  std::stable_sort(keys.begin(), keys.end(),
                   [](const Key& a, const Key& b) { return a.magnitude < b.magnitude; });
  std::vector<std::size_t> order;
  order.reserve(keys.size());
  auto begin = keys.begin();
  while (begin != keys.end()) {
    const double f0 = begin->magnitude;
    auto end = std::find_if(begin, keys.end(), [f0](const Key& k) {
      return k.magnitude > f0 * (1.0 + 1e-3) + 1e-9;
    });
    const auto n = static_cast<double>(end - begin);
    const int bands = std::max(1, static_cast<int>(std::lround(std::sqrt(n / 2.0))));
    auto band_of = [bands](const Key& k) {
      return std::min(bands - 1, static_cast<int>(k.colatitude / std::numbers::pi * bands));
    };
    std::sort(begin, end, [&](const Key& a, const Key& b) {
      const int ba = band_of(a);
      const int bb = band_of(b);
      if (ba != bb) return ba < bb;
      // Alternate the longitude direction so each band starts where the last one ended.
      return ba % 2 == 0 ? a.longitude < b.longitude : a.longitude > b.longitude;
    });
    for (auto it = begin; it != end; ++it) order.push_back(it->index);
    begin = end;
  }
  return order;
}

std::vector<std::size_t> interleaved_order(std::span<const Vec3> points_nT, int passes) {
  if (passes < 1) throw ModelError("interleaved_order: passes " + std::to_string(passes) + " < 1");
  const std::vector<std::size_t> serpentine = serpentine_order(points_nT);
  std::vector<std::size_t> order;
  order.reserve(serpentine.size());
  auto begin = serpentine.begin();
  while (begin != serpentine.end()) {
    // The same shells as serpentine_order's, which visits them one after another.
    const double f0 = points_nT[*begin].norm();
    const auto end = std::find_if(begin, serpentine.end(), [&](std::size_t k) {
      return points_nT[k].norm() > f0 * (1.0 + 1e-3) + 1e-9;
    });
    const auto n = end - begin;
    for (int pass = 0; pass < passes; ++pass) {
      std::vector<std::size_t> these;
      for (auto i = static_cast<std::ptrdiff_t>(pass); i < n; i += passes)
        these.push_back(begin[i]);
      if (pass % 2 == 1) std::reverse(these.begin(), these.end());
      order.insert(order.end(), these.begin(), these.end());
    }
    begin = end;
  }
  return order;
}

double path_length(std::span<const Vec3> points_nT, std::span<const std::size_t> order) {
  double total = 0.0;
  for (std::size_t i = 0; i < order.size(); ++i) {
    if (order[i] >= points_nT.size()) {
      throw ModelError("path_length: index " + std::to_string(order[i]) + " out of range");
    }
    if (i > 0) total += (points_nT[order[i]] - points_nT[order[i - 1]]).norm();
  }
  return total;
}

}  // namespace coil::model
