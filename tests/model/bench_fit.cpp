// Benchmark: the calibration fits on 10 000 points (vector, scalar, thin-shell L = 4).
// Writes the vector problem to /tmp/coil_bench_fit_vector.csv so bench_fit_numpy.py times
// numpy.linalg.lstsq on identical data.
#include <benchmark/benchmark.h>

#include <cstdio>
#include <random>
#include <vector>

#include "coil/model/directions.hpp"
#include "coil/model/fit.hpp"
#include "coil/model/sensor.hpp"

namespace {

using namespace coil::model;

std::vector<FitPoint> bench_points(bool two_shells) {
  const SensorResponse s =
      lower_sensor(Vec3(0.99865057, 1.00278896, 1.00441988), {-0.00145114, 0.00047535, 0.00041433},
                   Vec3(-14.858, 1.287, -31.138));
  std::mt19937_64 rng(12345);
  std::normal_distribution<double> n(0.0, 0.1);
  std::vector<FitPoint> pts;
  const auto dirs = fibonacci_directions(two_shells ? 5000 : 10000);
  for (const double f : two_shells ? std::vector<double>{25000.0, 50000.0} : std::vector<double>{50000.0}) {
    for (const Vec3& d : dirs) {
      const Vec3 b = d * f;
      pts.push_back({b, s.output_for_field(b) + Vec3(n(rng), n(rng), n(rng))});
    }
  }
  return pts;
}

void write_csv(const std::vector<FitPoint>& pts) {
  if (FILE* f = std::fopen("/tmp/coil_bench_fit_vector.csv", "w")) {
    for (const FitPoint& p : pts) {
      std::fprintf(f, "%.17g,%.17g,%.17g,%.17g,%.17g,%.17g\n", p.field_nT.x(), p.field_nT.y(),
                   p.field_nT.z(), p.output_EU.x(), p.output_EU.y(), p.output_EU.z());
    }
    std::fclose(f);
  }
}

void BM_FitVector(benchmark::State& state) {
  const auto pts = bench_points(false);
  write_csv(pts);
  FitOptions opt;
  opt.robust = state.range(0) != 0;
  for (auto _ : state) benchmark::DoNotOptimize(fit_vector(pts, opt));
}
BENCHMARK(BM_FitVector)->Arg(0)->Arg(1)->ArgNames({"robust"})->Unit(benchmark::kMillisecond);

void BM_FitScalar(benchmark::State& state) {
  const auto pts = bench_points(false);
  for (auto _ : state) benchmark::DoNotOptimize(fit_scalar(pts));
}
BENCHMARK(BM_FitScalar)->Unit(benchmark::kMillisecond);

void BM_FitThinShellL4TwoShells(benchmark::State& state) {
  const auto pts = bench_points(true);
  for (auto _ : state) benchmark::DoNotOptimize(fit_thin_shell(pts, 4));
}
BENCHMARK(BM_FitThinShellL4TwoShells)->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
