// Benchmarks: field → currents through CoilSystem against a bare 3×3 back substitution; an
// IGRF-14 orbit profile.
#include <benchmark/benchmark.h>

#include "coil/model/coil_system.hpp"
#include "coil/model/profile.hpp"

namespace {

using coil::model::CoilSystem;
using coil::model::Mat3;
using coil::model::Triad;
using coil::model::Vec3;

CoilSystem bench_system() {
  return CoilSystem(Triad::from_skew({-0.00145114, 0.00047535, 0.00041433}),
                    Vec3(3.1e4, 2.9e4, -3.3e4), Vec3(1.2e4, -3.0e3, 4.1e4));
}

void BM_CoilSystemCurrentsFor(benchmark::State& state) {
  const CoilSystem sys = bench_system();
  Vec3 target(2.0e4, -1.0e4, 3.0e4);
  for (auto _ : state) {
    benchmark::DoNotOptimize(target);
    Vec3 currents = sys.currents_for(target);
    benchmark::DoNotOptimize(currents);
  }
}
BENCHMARK(BM_CoilSystemCurrentsFor);

// The floor: solve U x = b by hand and divide by s, no checks.
void BM_BareBackSubstitution(benchmark::State& state) {
  const CoilSystem sys = bench_system();
  const Mat3 u = sys.triad().axes();
  const Vec3 s = sys.scale_nT_per_A();
  const Vec3 bg = sys.background_nT();
  Vec3 target(2.0e4, -1.0e4, 3.0e4);
  for (auto _ : state) {
    benchmark::DoNotOptimize(target);
    const Vec3 b = target - bg;
    const double x3 = b[2] / u(2, 2);
    const double x2 = (b[1] - u(1, 2) * x3) / u(1, 1);
    const double x1 = b[0] - u(0, 1) * x2 - u(0, 2) * x3;
    Vec3 currents(x1 / s[0], x2 / s[1], x3 / s[2]);
    benchmark::DoNotOptimize(currents);
  }
}
BENCHMARK(BM_BareBackSubstitution);

void BM_CoilSystemFieldFrom(benchmark::State& state) {
  const CoilSystem sys = bench_system();
  Vec3 currents(0.5, -0.3, 0.9);
  for (auto _ : state) {
    benchmark::DoNotOptimize(currents);
    Vec3 field = sys.field_from(currents);
    benchmark::DoNotOptimize(field);
  }
}
BENCHMARK(BM_CoilSystemFieldFrom);

// A 90-minute orbit at 10 Hz (54 001 points), the IGRF-14 field to degree 13 at each, in NED.
void BM_OrbitProfile90min10Hz(benchmark::State& state) {
  using namespace coil::model;
  const KeplerElements iss_like{kEarthEquatorialRadius_km + 420.0, 0.0005, 0.9012, 1.0, 0.5, 0.0};
  const OrbitProfile profile{iss_like, 1742515200.0, 5400.0, 0.1, true, FieldFrame::ned, 1.0};
  const Igrf& igrf = Igrf::igrf14();
  for (auto _ : state) {
    std::vector<ProfilePoint> points = generate(profile, igrf);
    benchmark::DoNotOptimize(points.data());
  }
  state.SetItemsProcessed(state.iterations() * 54001);
}
BENCHMARK(BM_OrbitProfile90min10Hz)->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
