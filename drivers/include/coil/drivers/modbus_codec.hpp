// Modbus register codec: engineering values (A) <-> the 16-bit words of one RegisterSpec.
// Pure functions, no I/O; shared by the Modbus driver and the simulated Modbus server.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <span>

#include "coil/drivers/result.hpp"
#include "coil/drivers/settings.hpp"

namespace coil::drivers {

/// The 1 or 2 words of one register value, in register order: `words[0]` lives at
/// `spec.address`, `words[1]` at `spec.address + 1`.
struct RegisterWords {
  std::array<std::uint16_t, 2> words{};
  std::size_t count = 0;

  std::span<const std::uint16_t> span() const noexcept { return {words.data(), count}; }
};

/// Words a value of `spec` occupies: 1 for int16/uint16 and coils, 2 for 32-bit types.
/// \note Thread-safe (pure).
std::size_t register_word_count(const RegisterSpec& spec) noexcept;

/// The step between two values `spec` carries: |scale| for an integer register, 0 for float32
/// (a relative rounding) and coils.
/// \note Thread-safe (pure).
double register_step(const RegisterSpec& spec) noexcept;

/// Encode `value` (engineering units, A) as raw = (value − offset) / scale.
/// Integer types round to the nearest count (halves away from zero); float32 is IEEE-754 single
/// with the spec's word order (big = ABCD, little = CDAB). A coil encodes value ≠ 0 as 1.
/// \returns Errc::out_of_range if the rounded count (or the float) does not fit the type,
///          Errc::invalid_argument for a non-finite value or a zero/non-finite scale.
/// \note Thread-safe (pure).
Result<RegisterWords> encode_register(const RegisterSpec& spec, double value);

/// Decode `words` (register order, at least register_word_count(spec) of them) into
/// raw·scale + offset. A coil decodes to 0 or 1. A float32 NaN/Inf decodes as such.
/// \returns Errc::protocol_error if fewer words than the spec needs are given.
/// \note Thread-safe (pure).
Result<double> decode_register(const RegisterSpec& spec, std::span<const std::uint16_t> words);

/// The unscaled content of `words` (at least register_word_count(spec) of them): the word of a
/// 16-bit register or coil, the two words of a 32-bit one joined in the spec's word order. For
/// registers that hold a state (an output switch, status bits), not a quantity.
/// \note Thread-safe (pure).
std::uint32_t register_raw(const RegisterSpec& spec, std::span<const std::uint16_t> words) noexcept;

}  // namespace coil::drivers
