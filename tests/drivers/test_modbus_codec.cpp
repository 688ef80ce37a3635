// The Modbus register codec against hand-computed words and libmodbus's own float getters; the
// request and reply PDUs of a pipelined exchange against the bytes of the Modbus specification.
#include <cmath>
#include <cstdint>
#include <limits>
#include <span>
#include <vector>

#include <gtest/gtest.h>
#include <modbus.h>

#include "coil/drivers/modbus_codec.hpp"
#include "coil/drivers/modbus_pdu.hpp"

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

// A state register is its bits: scale and offset do not apply, the word order does.
TEST(ModbusCodec, RawContentIsTheWordOrTheWordsJoinedInTheirOrder) {
  const std::uint16_t words[2] = {0x8001, 0x0004};
  EXPECT_EQ(register_raw(spec(RegisterType::uint32, WordOrder::big, 0.001, 5.0), words), 0x80010004u);
  EXPECT_EQ(register_raw(spec(RegisterType::int32, WordOrder::little), words), 0x00048001u);
  EXPECT_EQ(register_raw(spec(RegisterType::int16, WordOrder::little, 0.5), words), 0x8001u);
  RegisterSpec coil = spec(RegisterType::float32, WordOrder::big);
  coil.table = RegisterTable::coil;
  EXPECT_EQ(register_raw(coil, words), 0x8001u);
}

using Bytes = std::vector<std::uint8_t>;

Bytes bytes_of(const ModbusRequest& r) { return {r.span().begin(), r.span().end()}; }

// Modbus Application Protocol V1.1b3: §6.3 and §6.4 (unit, function, address, count), §6.1 the
// same for coils, §6.6 (address, value) and §6.12 (address, count, byte count, values).
TEST(ModbusPdu, RequestsAreTheSpecificationsBytes) {
  EXPECT_EQ(bytes_of(read_request(7, RegisterTable::holding, 0x0102, 2)),
            (Bytes{0x07, 0x03, 0x01, 0x02, 0x00, 0x02}));
  EXPECT_EQ(bytes_of(read_request(1, RegisterTable::input, 100, 1)),
            (Bytes{0x01, 0x04, 0x00, 0x64, 0x00, 0x01}));
  EXPECT_EQ(bytes_of(read_request(247, RegisterTable::coil, 65535, 1)),
            (Bytes{0xF7, 0x01, 0xFF, 0xFF, 0x00, 0x01}));
  const std::uint16_t one[] = {500};
  EXPECT_EQ(bytes_of(write_request(1, 30, one)), (Bytes{0x01, 0x06, 0x00, 0x1E, 0x01, 0xF4}));
  const std::uint16_t two[] = {0x4120, 0x0001};
  EXPECT_EQ(bytes_of(write_request(2, 100, two)),
            (Bytes{0x02, 0x10, 0x00, 0x64, 0x00, 0x02, 0x04, 0x41, 0x20, 0x00, 0x01}));
  EXPECT_EQ(read_request(1, RegisterTable::holding, 0, 2).read_count(), 2u);
  EXPECT_EQ(write_request(2, 100, two).read_count(), 0u);
}

ModbusReply::Kind kind_of(const ModbusRequest& q, const Bytes& reply, std::span<std::uint16_t> out = {}) {
  return check_reply(q, reply, out).kind;
}

TEST(ModbusPdu, AReadsReplyMustCarryExactlyTheWordsAsked) {
  using K = ModbusReply::Kind;
  const ModbusRequest q = read_request(1, RegisterTable::holding, 100, 2);
  std::uint16_t out[2] = {};
  EXPECT_EQ(kind_of(q, {0x01, 0x03, 0x04, 0x41, 0x20, 0xAB, 0xCD}, out), K::ok);
  EXPECT_EQ(out[0], 0x4120);
  EXPECT_EQ(out[1], 0xABCD);
  // A gateway may answer with its own unit id; libmodbus does not compare it on TCP either.
  EXPECT_EQ(kind_of(q, {0xFF, 0x03, 0x04, 0, 0, 0, 0}, out), K::ok);
  EXPECT_EQ(kind_of(q, {0x01, 0x03, 0x02, 0x41, 0x20}, out), K::malformed);        // one word
  EXPECT_EQ(kind_of(q, {0x01, 0x03, 0x04, 0x41, 0x20, 0xAB}, out), K::malformed);  // cut short
  EXPECT_EQ(kind_of(q, {0x01, 0x03, 0x04, 1, 2, 3, 4, 5}, out), K::malformed);     // one too many
  EXPECT_EQ(kind_of(q, {0x01, 0x04, 0x04, 1, 2, 3, 4}, out), K::malformed);        // input, not holding
  EXPECT_EQ(kind_of(q, {0x01, 0x03}, out), K::malformed);
  EXPECT_EQ(kind_of(q, {0x01, 0x03, 0x04, 1, 2, 3, 4}, std::span(out, 1)), K::malformed);

  const ModbusRequest coil = read_request(1, RegisterTable::coil, 3, 1);
  std::uint16_t bit[1] = {7};
  EXPECT_EQ(kind_of(coil, {0x01, 0x01, 0x01, 0x01}, bit), K::ok);
  EXPECT_EQ(bit[0], 1);
  // Bits past the count asked for are padding (§6.1): only bit 0 is read.
  EXPECT_EQ(kind_of(coil, {0x01, 0x01, 0x01, 0xFE}, bit), K::ok);
  EXPECT_EQ(bit[0], 0);
  EXPECT_EQ(kind_of(coil, {0x01, 0x01, 0x02, 0x01, 0x00}, bit), K::malformed);
}

TEST(ModbusPdu, AWritesReplyMustEchoItAndAnExceptionCarriesAValidCode) {
  using K = ModbusReply::Kind;
  const std::uint16_t two[] = {0x4120, 0x0001};
  const ModbusRequest fc16 = write_request(1, 100, two);
  EXPECT_EQ(kind_of(fc16, {0x01, 0x10, 0x00, 0x64, 0x00, 0x02}), K::ok);
  EXPECT_EQ(kind_of(fc16, {0x01, 0x10, 0x00, 0x64, 0x00, 0x01}), K::malformed);  // count
  EXPECT_EQ(kind_of(fc16, {0x01, 0x10, 0x00, 0x65, 0x00, 0x02}), K::malformed);  // address
  const std::uint16_t one[] = {500};
  const ModbusRequest fc6 = write_request(1, 30, one);
  EXPECT_EQ(kind_of(fc6, {0x01, 0x06, 0x00, 0x1E, 0x01, 0xF4}), K::ok);
  EXPECT_EQ(kind_of(fc6, {0x01, 0x06, 0x00, 0x1E, 0x01, 0xF5}), K::malformed);  // value

  const ModbusReply refused = check_reply(fc16, Bytes{0x01, 0x90, 0x04}, {});
  EXPECT_EQ(refused.kind, K::exception);
  EXPECT_EQ(refused.exception_code, 4);
  EXPECT_EQ(check_reply(fc16, Bytes{0x01, 0x90, 0x0B}, {}).exception_code, 11);
  EXPECT_EQ(kind_of(fc16, {0x01, 0x90, 0x00}), K::malformed);
  EXPECT_EQ(kind_of(fc16, {0x01, 0x90, 0x0C}), K::malformed);
  EXPECT_EQ(kind_of(fc16, {0x01, 0x90, 0x02, 0x00}), K::malformed);
  EXPECT_EQ(kind_of(fc16, {0x01, 0x83, 0x02}), K::malformed);  // another request's exception
}

// Messaging on TCP/IP Implementation Guide V1.0b §3.1.3: transaction id, protocol id 0 and the
// length of the unit id and PDU that follow.
TEST(ModbusPdu, TcpFramesCarryTheirOwnTransactionIds) {
  std::vector<std::uint8_t> frames;
  append_tcp_frame(0x1234, read_request(1, RegisterTable::holding, 100, 2), frames);
  append_tcp_frame(0xFFFF, write_request(1, 30, std::vector<std::uint16_t>{500}), frames);
  EXPECT_EQ(frames, (Bytes{0x12, 0x34, 0x00, 0x00, 0x00, 0x06, 0x01, 0x03, 0x00, 0x64, 0x00, 0x02,
                           0xFF, 0xFF, 0x00, 0x00, 0x00, 0x06, 0x01, 0x06, 0x00, 0x1E, 0x01, 0xF4}));

  const Bytes reply{0x12, 0x34, 0x00, 0x00, 0x00, 0x07, 0x01, 0x03, 0x04, 0x41, 0x20, 0x00, 0x00};
  const auto split = split_tcp_frame(reply);
  ASSERT_TRUE(split);
  EXPECT_EQ(split->transaction, 0x1234);
  EXPECT_EQ(Bytes(split->reply.begin(), split->reply.end()),
            (Bytes{0x01, 0x03, 0x04, 0x41, 0x20, 0x00, 0x00}));
  Bytes other_protocol = reply;
  other_protocol[3] = 0x01;
  EXPECT_FALSE(split_tcp_frame(other_protocol));
  Bytes wrong_length = reply;
  wrong_length[5] = 0x08;
  EXPECT_FALSE(split_tcp_frame(wrong_length));
  EXPECT_FALSE(split_tcp_frame(Bytes{0x12, 0x34, 0x00, 0x00, 0x00, 0x00}));
}

// A frame's size from its MBAP header: known once six bytes are in, refused when the header
// cannot start one (the stream cannot then be resynchronised).
TEST(ModbusPdu, AFramesSizeIsKnownFromItsFirstSixBytes) {
  const Bytes reply{0x12, 0x34, 0x00, 0x00, 0x00, 0x07, 0x01, 0x03, 0x04, 0x41, 0x20, 0x00, 0x00};
  for (std::size_t n = 0; n < 6; ++n) {
    EXPECT_EQ(tcp_frame_size(std::span(reply.data(), n)), std::optional<std::size_t>(0)) << n;
  }
  for (std::size_t n = 6; n <= reply.size(); ++n) {
    EXPECT_EQ(tcp_frame_size(std::span(reply.data(), n)), std::optional<std::size_t>(13)) << n;
  }
  Bytes two = reply;
  two.insert(two.end(), reply.begin(), reply.end());
  EXPECT_EQ(tcp_frame_size(two), std::optional<std::size_t>(13));
  Bytes other_protocol = reply;
  other_protocol[2] = 0x01;
  EXPECT_FALSE(tcp_frame_size(other_protocol));
  // A length of 1 leaves no function code; 255 makes a frame longer than the 260 bytes of an ADU.
  for (std::uint8_t length : {0x00, 0x01}) {
    Bytes short_length = reply;
    short_length[5] = length;
    EXPECT_FALSE(tcp_frame_size(short_length)) << int(length);
  }
  Bytes longest = reply;
  longest[5] = 254;
  EXPECT_EQ(tcp_frame_size(longest), std::optional<std::size_t>(kMaxTcpFrameBytes));
  longest[5] = 255;
  EXPECT_FALSE(tcp_frame_size(longest));
}

}  // namespace
}  // namespace coil::drivers
