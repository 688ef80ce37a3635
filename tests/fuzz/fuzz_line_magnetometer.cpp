// libFuzzer harness: the line-magnetometer parser with fuzzed settings (separator, columns,
// count, scales, range). A line is valid with finite numbers, or invalid with NaN and a reason;
// never a crash, and never a "valid" line with a non-finite value.
#include <fuzzer/FuzzedDataProvider.h>

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <string>

#include "coil/drivers/line_magnetometer.hpp"

using namespace coil::drivers;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  FuzzedDataProvider in(data, size);
  LineMagnetometerSettings s;
  // The settings come from the end of the input, so a seed that is a plain line stays one.
  s.separator = in.PickValueInArray({",", " ", ";", "\t", ", "});
  for (int& column : s.columns.xyz) column = in.ConsumeIntegralInRange<int>(0, 8);
  if (in.ConsumeBool()) s.columns.temperature = in.ConsumeIntegralInRange<int>(0, 8);
  if (in.ConsumeBool()) s.columns.column_count = in.ConsumeIntegralInRange<int>(1, 12);
  if (in.ConsumeBool()) s.range_nT = in.ConsumeFloatingPointInRange<double>(1.0, 1e6);
  if (in.ConsumeBool()) s.columns.scale = {0.5, -2.0, 1e3};
  const std::string line = in.ConsumeRemainingBytesAsString();

  const ParsedLine p = parse_magnetometer_line(line, s);
  switch (p.quality) {
    case SampleQuality::valid:
    case SampleQuality::overload:
      for (double v : p.eu) {
        if (!std::isfinite(v)) std::abort();
      }
      if (!p.problem.empty()) std::abort();
      break;
    case SampleQuality::invalid:
      if (p.problem.empty()) std::abort();
      for (double v : p.eu) {
        if (!std::isnan(v)) std::abort();
      }
      break;
  }
  return 0;
}
