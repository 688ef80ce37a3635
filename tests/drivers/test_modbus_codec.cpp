// The Modbus register codec against hand-computed words and libmodbus's own float getters.
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include <gtest/gtest.h>
#include <modbus.h>

#include "coil/drivers/modbus_codec.hpp"

namespace coil::drivers {
namespace {

RegisterSpec spec(RegisterType type, WordOrder order, double scale = 1.0, double offset = 0.0) {
  RegisterSpec s;
  s.address = 10;
  s.type = type;
  s.word_order = order;
  s.scale = scale;
  s.offset = offset;
  return s;
}

constexpr RegisterType kTypes[] = {RegisterType::int16, RegisterType::uint16, RegisterType::int32,
                                   RegisterType::uint32, RegisterType::float32};
constexpr WordOrder kOrders[] = {WordOrder::big, WordOrder::little};

TEST(ModbusCodec, WordCounts) {
  EXPECT_EQ(register_word_count(spec(RegisterType::int16, WordOrder::big)), 1u);
  EXPECT_EQ(register_word_count(spec(RegisterType::uint16, WordOrder::big)), 1u);
  EXPECT_EQ(register_word_count(spec(RegisterType::int32, WordOrder::little)), 2u);
  EXPECT_EQ(register_word_count(spec(RegisterType::uint32, WordOrder::big)), 2u);
  EXPECT_EQ(register_word_count(spec(RegisterType::float32, WordOrder::big)), 2u);
  RegisterSpec coil = spec(RegisterType::float32, WordOrder::big);
  coil.table = RegisterTable::coil;
  EXPECT_EQ(register_word_count(coil), 1u);
}

TEST(ModbusCodec, SixteenBitWords) {
  auto w = encode_register(spec(RegisterType::int16, WordOrder::big, 0.001), -1.5);
  ASSERT_TRUE(w);
  EXPECT_EQ(w.value().count, 1u);
  EXPECT_EQ(w.value().words[0], static_cast<std::uint16_t>(-1500));
  w = encode_register(spec(RegisterType::uint16, WordOrder::big, 0.01, -10.0), 0.0);
  ASSERT_TRUE(w);
  EXPECT_EQ(w.value().words[0], 1000);
}

TEST(ModbusCodec, ThirtyTwoBitWordOrderMatchesLibmodbusMacros) {
  // 0x12345678 counts: big puts the high word at the address, little the low word.
  auto big = encode_register(spec(RegisterType::uint32, WordOrder::big), 305419896.0);
  auto little = encode_register(spec(RegisterType::uint32, WordOrder::little), 305419896.0);
  ASSERT_TRUE(big && little);
  EXPECT_EQ(big.value().words[0], 0x1234);
  EXPECT_EQ(big.value().words[1], 0x5678);
  EXPECT_EQ(little.value().words[0], 0x5678);
  EXPECT_EQ(little.value().words[1], 0x1234);
  EXPECT_EQ(static_cast<std::uint32_t>(MODBUS_GET_INT32_FROM_INT16(big.value().words.data(), 0)),
            0x12345678u);
  auto neg = encode_register(spec(RegisterType::int32, WordOrder::big), -2.0);
  ASSERT_TRUE(neg);
  EXPECT_EQ(MODBUS_GET_INT32_FROM_INT16(neg.value().words.data(), 0), -2);
}

TEST(ModbusCodec, Float32AgainstLibmodbusGetters) {
  for (double v : {0.0, 1.5, -2.75, 1234.5678, -1e-3, 3.0e7}) {
    auto big = encode_register(spec(RegisterType::float32, WordOrder::big), v);
    auto little = encode_register(spec(RegisterType::float32, WordOrder::little), v);
    ASSERT_TRUE(big && little);
    // libmodbus 3.1.6's modbus_set_float_abcd is broken (it byte-swaps); its getters are right.
    EXPECT_EQ(modbus_get_float_abcd(big.value().words.data()), static_cast<float>(v)) << v;
    EXPECT_EQ(modbus_get_float_cdab(little.value().words.data()), static_cast<float>(v)) << v;
  }
  const std::uint16_t one_and_half[2] = {0x3FC0, 0x0000};
  auto d = decode_register(spec(RegisterType::float32, WordOrder::big), one_and_half);
  ASSERT_TRUE(d);
  EXPECT_EQ(d.value(), 1.5);
}

TEST(ModbusCodec, RoundTripEveryTypeOrderScaleOffset) {
  struct Case {
    double scale, offset, value;
  };
  const Case cases[] = {{1.0, 0.0, 7.0}, {0.001, 0.0, 3.217}, {0.01, -5.0, -4.2}, {0.5, 2.0, 12.5}};
  for (auto type : kTypes) {
    for (auto order : kOrders) {
      for (const auto& c : cases) {
        const RegisterSpec s = spec(type, order, c.scale, c.offset);
        auto w = encode_register(s, c.value);
        const bool unsigned_type = type == RegisterType::uint16 || type == RegisterType::uint32;
        if (unsigned_type && (c.value - c.offset) / c.scale < 0) {
          ASSERT_FALSE(w);
          EXPECT_EQ(w.error().code, Errc::out_of_range);
          continue;
        }
        ASSERT_TRUE(w) << w.error().message;
        EXPECT_EQ(w.value().count, register_word_count(s));
        auto back = decode_register(s, w.value().span());
        ASSERT_TRUE(back);
        const double tol = type == RegisterType::float32 ? 1e-6 * std::fabs(c.value) : 1e-9;
        EXPECT_NEAR(back.value(), c.value, tol)
            << static_cast<int>(type) << "/" << static_cast<int>(order) << " scale " << c.scale;
      }
    }
  }
}

TEST(ModbusCodec, RoundsToNearestCount) {
  const auto s = spec(RegisterType::int16, WordOrder::big, 0.5);
  EXPECT_EQ(encode_register(s, 1.2).value().words[0], 2);   // 2.4 counts
  EXPECT_EQ(encode_register(s, 1.3).value().words[0], 3);   // 2.6 counts
  EXPECT_EQ(encode_register(s, 1.25).value().words[0], 3);  // 2.5: half away from zero
  EXPECT_EQ(encode_register(s, -1.25).value().words[0], static_cast<std::uint16_t>(-3));
}

TEST(ModbusCodec, OutOfRangeIsAnErrorNotAWrap) {
  EXPECT_EQ(encode_register(spec(RegisterType::int16, WordOrder::big), 32768.0).error().code,
            Errc::out_of_range);
  EXPECT_EQ(encode_register(spec(RegisterType::int16, WordOrder::big), -32769.0).error().code,
            Errc::out_of_range);
  EXPECT_TRUE(encode_register(spec(RegisterType::int16, WordOrder::big), -32768.0));
  EXPECT_EQ(encode_register(spec(RegisterType::uint16, WordOrder::big), 65536.0).error().code,
            Errc::out_of_range);
  EXPECT_EQ(encode_register(spec(RegisterType::uint16, WordOrder::big), -1.0).error().code,
            Errc::out_of_range);
  EXPECT_EQ(encode_register(spec(RegisterType::int32, WordOrder::big), 2147483648.0).error().code,
            Errc::out_of_range);
  EXPECT_EQ(encode_register(spec(RegisterType::uint32, WordOrder::little), 4294967296.0).error().code,
            Errc::out_of_range);
  EXPECT_TRUE(encode_register(spec(RegisterType::uint32, WordOrder::little), 4294967295.0));
  EXPECT_EQ(encode_register(spec(RegisterType::float32, WordOrder::big), 1e39).error().code,
            Errc::out_of_range);
  // 10 A at 1 mA/count is 10000 counts: fine for int16; 40 A is not.
  EXPECT_TRUE(encode_register(spec(RegisterType::int16, WordOrder::big, 0.001), 10.0));
  const auto e = encode_register(spec(RegisterType::int16, WordOrder::big, 0.001), 40.0);
  ASSERT_FALSE(e);
  EXPECT_EQ(e.error().code, Errc::out_of_range);
  EXPECT_NE(e.error().message.find("register 10"), std::string::npos) << e.error().message;
}

TEST(ModbusCodec, NonFiniteAndBadScaleAreInvalidArguments) {
  EXPECT_EQ(encode_register(spec(RegisterType::float32, WordOrder::big),
                            std::numeric_limits<double>::quiet_NaN())
                .error()
                .code,
            Errc::invalid_argument);
  EXPECT_EQ(encode_register(spec(RegisterType::int16, WordOrder::big),
                            std::numeric_limits<double>::infinity())
                .error()
                .code,
            Errc::invalid_argument);
  EXPECT_EQ(encode_register(spec(RegisterType::int16, WordOrder::big, 0.0), 1.0).error().code,
            Errc::invalid_argument);
}

TEST(ModbusCodec, DecodeNeedsEnoughWords) {
  const std::uint16_t one[1] = {1};
  const auto r = decode_register(spec(RegisterType::int32, WordOrder::big), one);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::protocol_error);
}

TEST(ModbusCodec, CoilsAreZeroOrOne) {
  RegisterSpec c = spec(RegisterType::uint16, WordOrder::big, 0.001);
  c.table = RegisterTable::coil;
  EXPECT_EQ(encode_register(c, 1.0).value().words[0], 1);
  EXPECT_EQ(encode_register(c, 0.0).value().words[0], 0);
  const std::uint16_t on[1] = {1};
  EXPECT_EQ(decode_register(c, on).value(), 1.0);
}

}  // namespace
}  // namespace coil::drivers
