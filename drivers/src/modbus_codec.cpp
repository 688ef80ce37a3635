// Modbus register codec (see modbus_codec.hpp).
#include "coil/drivers/modbus_codec.hpp"

#include <bit>
#include <cmath>
#include <limits>
#include <string>

namespace coil::drivers {
namespace {

const char* type_name(RegisterType t) noexcept {
  switch (t) {
    case RegisterType::int16: return "int16";
    case RegisterType::uint16: return "uint16";
    case RegisterType::int32: return "int32";
    case RegisterType::uint32: return "uint32";
    case RegisterType::float32: return "float32";
  }
  return "?";
}

RegisterWords split32(const RegisterSpec& spec, std::uint32_t raw) noexcept {
  const auto hi = static_cast<std::uint16_t>(raw >> 16);
  const auto lo = static_cast<std::uint16_t>(raw & 0xFFFFu);
  RegisterWords out;
  out.count = 2;
  out.words = spec.word_order == WordOrder::big ? std::array{hi, lo} : std::array{lo, hi};
  return out;
}

std::uint32_t join32(const RegisterSpec& spec, std::span<const std::uint16_t> w) noexcept {
  const std::uint32_t hi = spec.word_order == WordOrder::big ? w[0] : w[1];
  const std::uint32_t lo = spec.word_order == WordOrder::big ? w[1] : w[0];
  return (hi << 16) | lo;
}

// Rounds and range-checks in double, before any integer conversion, so that out-of-range values
// never hit the undefined behaviour of a narrowing float→int cast.
template <class Int>
Result<Int> to_count(const RegisterSpec& spec, double raw, double value) {
  const double counts = std::round(raw);
  if (counts < static_cast<double>(std::numeric_limits<Int>::min()) ||
      counts > static_cast<double>(std::numeric_limits<Int>::max())) {
    return make_error(Errc::out_of_range,
                      std::to_string(value) + " A does not fit " + type_name(spec.type) +
                          " register " + std::to_string(spec.address) + " (scale " +
                          std::to_string(spec.scale) + " A/count)");
  }
  return static_cast<Int>(counts);
}

}  // namespace

double register_step(const RegisterSpec& spec) noexcept {
  if (spec.table == RegisterTable::coil || spec.type == RegisterType::float32) return 0.0;
  return std::abs(spec.scale);
}

std::size_t register_word_count(const RegisterSpec& spec) noexcept {
  if (spec.table == RegisterTable::coil) return 1;
  switch (spec.type) {
    case RegisterType::int16:
    case RegisterType::uint16: return 1;
    case RegisterType::int32:
    case RegisterType::uint32:
    case RegisterType::float32: return 2;
  }
  return 1;
}

Result<RegisterWords> encode_register(const RegisterSpec& spec, double value) {
  if (!std::isfinite(value)) {
    return make_error(Errc::invalid_argument, "non-finite value for register " +
                                                  std::to_string(spec.address));
  }
  if (spec.table == RegisterTable::coil) {
    RegisterWords out;
    out.count = 1;
    out.words[0] = value != 0.0 ? 1 : 0;
    return out;
  }
  if (spec.scale == 0.0 || !std::isfinite(spec.scale) || !std::isfinite(spec.offset)) {
    return make_error(Errc::invalid_argument,
                      "register " + std::to_string(spec.address) + " has an unusable scale");
  }
  const double raw = (value - spec.offset) / spec.scale;
  RegisterWords out;
  switch (spec.type) {
    case RegisterType::int16: {
      auto c = to_count<std::int16_t>(spec, raw, value);
      if (!c) return c.error();
      out.count = 1;
      out.words[0] = static_cast<std::uint16_t>(c.value());
      return out;
    }
    case RegisterType::uint16: {
      auto c = to_count<std::uint16_t>(spec, raw, value);
      if (!c) return c.error();
      out.count = 1;
      out.words[0] = c.value();
      return out;
    }
    case RegisterType::int32: {
      auto c = to_count<std::int32_t>(spec, raw, value);
      if (!c) return c.error();
      return split32(spec, static_cast<std::uint32_t>(c.value()));
    }
    case RegisterType::uint32: {
      auto c = to_count<std::uint32_t>(spec, raw, value);
      if (!c) return c.error();
      return split32(spec, c.value());
    }
    case RegisterType::float32: {
      if (std::fabs(raw) > static_cast<double>(std::numeric_limits<float>::max())) {
        return make_error(Errc::out_of_range, std::to_string(value) +
                                                  " A does not fit float32 register " +
                                                  std::to_string(spec.address));
      }
      return split32(spec, std::bit_cast<std::uint32_t>(static_cast<float>(raw)));
    }
  }
  return make_error(Errc::invalid_argument, "unknown register type");
}

Result<double> decode_register(const RegisterSpec& spec, std::span<const std::uint16_t> words) {
  const std::size_t need = register_word_count(spec);
  if (words.size() < need) {
    return make_error(Errc::protocol_error, "register " + std::to_string(spec.address) +
                                                " needs " + std::to_string(need) + " words, got " +
                                                std::to_string(words.size()));
  }
  if (spec.table == RegisterTable::coil) return words[0] != 0 ? 1.0 : 0.0;
  double raw = 0.0;
  switch (spec.type) {
    case RegisterType::int16: raw = static_cast<std::int16_t>(words[0]); break;
    case RegisterType::uint16: raw = words[0]; break;
    case RegisterType::int32: raw = static_cast<std::int32_t>(join32(spec, words)); break;
    case RegisterType::uint32: raw = join32(spec, words); break;
    case RegisterType::float32: raw = std::bit_cast<float>(join32(spec, words)); break;
  }
  return raw * spec.scale + spec.offset;
}

std::uint32_t register_raw(const RegisterSpec& spec, std::span<const std::uint16_t> words) noexcept {
  return register_word_count(spec) == 1 ? words[0] : join32(spec, words);
}

}  // namespace coil::drivers
