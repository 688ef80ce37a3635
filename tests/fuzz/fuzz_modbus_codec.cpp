// libFuzzer harness: the Modbus register codec. Any register spec decodes any words without
// crashing, and a value it accepts to encode decodes back to itself within one count.
#include <fuzzer/FuzzedDataProvider.h>

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdlib>

#include "coil/drivers/modbus_codec.hpp"

using namespace coil::drivers;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  FuzzedDataProvider in(data, size);
  RegisterSpec spec;
  spec.table = in.PickValueInArray({RegisterTable::holding, RegisterTable::input, RegisterTable::coil});
  spec.type = in.PickValueInArray(
      {RegisterType::int16, RegisterType::uint16, RegisterType::int32, RegisterType::uint32, RegisterType::float32});
  spec.word_order = in.PickValueInArray({WordOrder::big, WordOrder::little});
  spec.address = in.ConsumeIntegralInRange<int>(0, 65535);
  spec.scale = in.ConsumeFloatingPoint<double>();
  spec.offset = in.ConsumeFloatingPoint<double>();
  const double value = in.ConsumeFloatingPoint<double>();
  std::array<std::uint16_t, 2> words{in.ConsumeIntegral<std::uint16_t>(), in.ConsumeIntegral<std::uint16_t>()};

  const std::size_t n = register_word_count(spec);
  if (n < 1 || n > 2) std::abort();
  (void)decode_register(spec, std::span<const std::uint16_t>(words.data(), in.ConsumeBool() ? n : 1));

  const auto encoded = encode_register(spec, value);
  if (!encoded) return 0;
  const RegisterWords w = encoded.value();
  if (w.count != n) std::abort();
  const auto decoded = decode_register(spec, w.span());
  if (!decoded) std::abort();  // what encodes must decode
  if (spec.table == RegisterTable::coil) return 0;
  // Integers round to the nearest count and float32 to its precision, so allow one count and a
  // relative float32 step (times the scale) on top of the offset's rounding.
  const double count = std::abs(spec.scale);
  const double tolerance = count + 1e-6 * (std::abs(value) + std::abs(spec.offset)) + 1e-300;
  if (std::isfinite(decoded.value()) && !(std::abs(decoded.value() - value) <= tolerance)) std::abort();
  return 0;
}
