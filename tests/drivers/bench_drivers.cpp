// bench_drivers: set-point writes per second to three channels over Modbus TCP on loopback,
// through ModbusCurrentSource and through a bare libmodbus loop, against the same in-process
// libmodbus server in the same run. Runs interleave (driver, bare, driver, …) so load from other
// processes hits both alike; the medians and their ratio are printed at the end (target ≥ 90 %).
#include <algorithm>
#include <bit>
#include <cstdio>
#include <map>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include <benchmark/benchmark.h>
#include <modbus.h>

#include "coil/drivers/modbus_current_source.hpp"
#include "peers.hpp"

namespace {

using coil::drivers::ModbusChannel;
using coil::drivers::ModbusCurrentSource;
using coil::drivers::ModbusSettings;
using coil::drivers::RegisterType;
using coil::drivers::TcpEndpoint;
using coil::drivers::WordOrder;

constexpr int kChannels = 3;
constexpr int kRounds = 5;

coil::drivers::test::LibmodbusTcpServer& server() {
  static coil::drivers::test::LibmodbusTcpServer s;
  return s;
}

// Three float32 (big word order) set-points at 0, 2, 4: every write is one FC16 of two words.
ModbusSettings three_channels() {
  ModbusSettings s;
  s.link = TcpEndpoint{"127.0.0.1", server().port()};
  s.response_timeout_s = 0.5;
  for (int c = 0; c < kChannels; ++c) {
    ModbusChannel ch;
    ch.setpoint.address = 2 * c;
    ch.setpoint.type = RegisterType::float32;
    ch.setpoint.word_order = WordOrder::big;
    s.channels.push_back(ch);
  }
  return s;
}

double amps_for(std::int64_t i, int c) { return 0.001 * static_cast<double>(i % 1000) + c; }

void BM_Driver(benchmark::State& state) {
  ModbusCurrentSource source("bench_psu", three_channels());
  if (!source.connect()) {
    state.SkipWithError("driver cannot connect");
    return;
  }
  std::int64_t i = 0;
  for (auto _ : state) {
    for (int c = 0; c < kChannels; ++c) {
      if (!source.set_current(static_cast<std::size_t>(c), amps_for(i, c))) {
        state.SkipWithError("driver write failed");
        return;
      }
    }
    ++i;
  }
  state.SetItemsProcessed(state.iterations() * kChannels);
}

void BM_Bare(benchmark::State& state) {
  modbus_t* ctx = modbus_new_tcp("127.0.0.1", server().port());
  modbus_set_response_timeout(ctx, 0, 500000);
  if (modbus_connect(ctx) != 0) {
    modbus_free(ctx);
    state.SkipWithError("bare libmodbus cannot connect");
    return;
  }
  std::int64_t i = 0;
  for (auto _ : state) {
    for (int c = 0; c < kChannels; ++c) {
      const auto raw = std::bit_cast<std::uint32_t>(static_cast<float>(amps_for(i, c)));
      const std::uint16_t words[2] = {static_cast<std::uint16_t>(raw >> 16),
                                      static_cast<std::uint16_t>(raw)};
      if (modbus_write_registers(ctx, 2 * c, 2, words) != 2) {
        state.SkipWithError("bare write failed");
        break;
      }
    }
    ++i;
  }
  state.SetItemsProcessed(state.iterations() * kChannels);
  modbus_close(ctx);
  modbus_free(ctx);
}

/// Collects items/s per benchmark family while printing the usual console table.
class RatioReporter : public benchmark::ConsoleReporter {
 public:
  void ReportRuns(const std::vector<Run>& runs) override {
    for (const auto& r : runs) {
      const auto it = r.counters.find("items_per_second");
      if (it == r.counters.end() || r.error_occurred) continue;
      const std::string name = r.benchmark_name();
      rates_[name.substr(0, name.find('/'))].push_back(it->second.value);
    }
    ConsoleReporter::ReportRuns(runs);
  }
  double median(const std::string& family) {
    auto v = rates_[family];
    if (v.empty()) return 0.0;
    std::sort(v.begin(), v.end());
    return v[v.size() / 2];
  }

 private:
  std::map<std::string, std::vector<double>> rates_;
};

}  // namespace

int main(int argc, char** argv) {
  for (int r = 0; r < kRounds; ++r) {
    benchmark::RegisterBenchmark(("driver_setpoints/" + std::to_string(r)).c_str(), BM_Driver)
        ->MinTime(0.3)
        ->UseRealTime();
    benchmark::RegisterBenchmark(("bare_libmodbus/" + std::to_string(r)).c_str(), BM_Bare)
        ->MinTime(0.3)
        ->UseRealTime();
  }
  benchmark::Initialize(&argc, argv);
  RatioReporter reporter;
  benchmark::RunSpecifiedBenchmarks(&reporter);
  const double driver = reporter.median("driver_setpoints");
  const double bare = reporter.median("bare_libmodbus");
  std::printf("\nset-point writes/s over Modbus TCP loopback, 3 channels (median of %d runs):\n"
              "  ModbusCurrentSource %.0f /s\n  bare libmodbus      %.0f /s\n"
              "  ratio %.1f %% (target >= 90 %%)\n",
              kRounds, driver, bare, bare > 0 ? 100.0 * driver / bare : 0.0);
  return bare > 0 && driver >= 0.9 * bare ? 0 : 1;
}
