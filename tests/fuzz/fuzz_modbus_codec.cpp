// libFuzzer harness: the Modbus register codec and the pipelined exchange's reply check. Any
// register spec decodes any words without crashing, and a value it accepts to encode decodes
// back to itself within one count. Any reply bytes are checked against any request without
// reading or writing out of bounds, and a read's reply is accepted only with its words in it;
// any bytes split as a Modbus TCP frame stay within it.
#include <fuzzer/FuzzedDataProvider.h>

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <vector>

#include "coil/drivers/modbus_codec.hpp"
#include "coil/drivers/modbus_pdu.hpp"

using namespace coil::drivers;

namespace {

void check_any_reply(FuzzedDataProvider& in, const RegisterSpec& spec, std::size_t n) {
  const int unit = in.ConsumeIntegral<std::uint8_t>();
  const std::array<std::uint16_t, 2> words{in.ConsumeIntegral<std::uint16_t>(),
                                           in.ConsumeIntegral<std::uint16_t>()};
  const bool write = in.ConsumeBool();
  const ModbusRequest request = write ? write_request(unit, spec.address, std::span(words.data(), n))
                                      : read_request(unit, spec.table, spec.address, n);
  const std::vector<std::uint8_t> framed = in.ConsumeBytes<std::uint8_t>(in.ConsumeIntegralInRange(0, 24));
  if (const auto split = split_tcp_frame(framed)) {
    if (split->reply.size() + 6 != framed.size() || split->reply.data() != framed.data() + 6) std::abort();
  }
  const std::vector<std::uint8_t> reply = in.ConsumeBytes<std::uint8_t>(in.ConsumeIntegralInRange(0, 16));
  std::array<std::uint16_t, 2> out{0xDEAD, 0xDEAD};
  const ModbusReply checked = check_reply(request, reply, std::span(out.data(), n));
  if (checked.kind == ModbusReply::Kind::exception &&
      (checked.exception_code < 1 || checked.exception_code > 11)) {
    std::abort();
  }
  if (checked.kind != ModbusReply::Kind::ok || write) return;
  if (reply[1] != request.function()) std::abort();
  if (spec.table == RegisterTable::coil) {
    if (out[0] != (reply[3] & 1u)) std::abort();
    return;
  }
  for (std::size_t i = 0; i < n; ++i) {
    if (out[i] != ((reply[3 + 2 * i] << 8) | reply[4 + 2 * i])) std::abort();
  }
}

}  // namespace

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
  check_any_reply(in, spec, n);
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
