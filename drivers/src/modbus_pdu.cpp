// Modbus PDUs and TCP frames for a pipelined exchange (see modbus_pdu.hpp); the layouts are those
// of the Modbus Application Protocol Specification V1.1b3, §6.1 (FC1), §6.3 (FC3), §6.4 (FC4),
// §6.5 (FC5), §6.6 (FC6) and §6.12 (FC16), and of the MBAP header, all with big-endian words.
#include "coil/drivers/modbus_pdu.hpp"

namespace coil::drivers {
namespace {

constexpr std::uint8_t kReadCoils = 0x01;
constexpr std::uint8_t kReadHolding = 0x03;
constexpr std::uint8_t kReadInput = 0x04;
constexpr std::uint8_t kWriteCoil = 0x05;
constexpr std::uint8_t kWriteSingle = 0x06;
constexpr std::uint8_t kWriteMultiple = 0x10;
constexpr std::uint8_t kExceptionBit = 0x80;
constexpr int kLastExceptionCode = 11;  // gateway target device failed to respond
// Transaction id, protocol id and length; the unit id that ends the MBAP header starts the
// request and the reply as this file sees them.
constexpr std::size_t kMbapBytes = 6;

std::uint16_t word_at(std::span<const std::uint8_t> b, std::size_t i) noexcept {
  return static_cast<std::uint16_t>((b[i] << 8) | b[i + 1]);
}

void put_word(ModbusRequest& r, std::uint16_t w) noexcept {
  r.bytes[r.size++] = static_cast<std::uint8_t>(w >> 8);
  r.bytes[r.size++] = static_cast<std::uint8_t>(w & 0xFF);
}

ModbusRequest head(int unit, std::uint8_t function, int address) noexcept {
  ModbusRequest r;
  r.bytes[r.size++] = static_cast<std::uint8_t>(unit);
  r.bytes[r.size++] = function;
  put_word(r, static_cast<std::uint16_t>(address));
  return r;
}

constexpr ModbusReply kOk{ModbusReply::Kind::ok, 0};
constexpr ModbusReply kMalformed{ModbusReply::Kind::malformed, 0};

}  // namespace

std::size_t ModbusRequest::read_count() const noexcept {
  const std::uint8_t f = function();
  if (f != kReadCoils && f != kReadHolding && f != kReadInput) return 0;
  return word_at(span(), 4);
}

ModbusRequest read_request(int unit, RegisterTable table, int address, std::size_t count) noexcept {
  const std::uint8_t function = table == RegisterTable::coil    ? kReadCoils
                                : table == RegisterTable::input ? kReadInput
                                                                : kReadHolding;
  ModbusRequest r = head(unit, function, address);
  put_word(r, static_cast<std::uint16_t>(count));
  return r;
}

ModbusRequest write_request(int unit, int address, std::span<const std::uint16_t> words) noexcept {
  if (words.size() == 1) {
    ModbusRequest r = head(unit, kWriteSingle, address);
    put_word(r, words[0]);
    return r;
  }
  ModbusRequest r = head(unit, kWriteMultiple, address);
  put_word(r, static_cast<std::uint16_t>(words.size()));
  r.bytes[r.size++] = static_cast<std::uint8_t>(2 * words.size());
  for (std::uint16_t w : words) put_word(r, w);
  return r;
}

ModbusRequest write_coil_request(int unit, int address, bool on) noexcept {
  ModbusRequest r = head(unit, kWriteCoil, address);
  put_word(r, on ? 0xFF00 : 0x0000);
  return r;
}

ModbusReply check_reply(const ModbusRequest& request, std::span<const std::uint8_t> reply,
                        std::span<std::uint16_t> out) noexcept {
  if (reply.size() < 3) return kMalformed;
  const std::uint8_t function = request.function();
  if (reply[1] == (function | kExceptionBit)) {
    const int code = reply[2];
    if (reply.size() != 3 || code < 1 || code > kLastExceptionCode) return kMalformed;
    return {ModbusReply::Kind::exception, code};
  }
  if (reply[1] != function) return kMalformed;
  const auto body = reply.subspan(2);
  const auto asked = request.span().subspan(2);
  switch (function) {
    case kWriteCoil:
    case kWriteSingle:
    case kWriteMultiple:
      // FC5 and FC6 echo address and value, FC16 address and count: the request's first four bytes.
      if (body.size() != 4) return kMalformed;
      for (std::size_t i = 0; i < 4; ++i) {
        if (body[i] != asked[i]) return kMalformed;
      }
      return kOk;
    case kReadHolding:
    case kReadInput: {
      const std::size_t n = request.read_count();
      if (out.size() < n || body[0] != 2 * n || body.size() != 1 + 2 * n) return kMalformed;
      for (std::size_t i = 0; i < n; ++i) out[i] = word_at(body, 1 + 2 * i);
      return kOk;
    }
    case kReadCoils: {
      const std::size_t n = request.read_count();
      const std::size_t bytes = (n + 7) / 8;
      if (out.size() < n || body[0] != bytes || body.size() != 1 + bytes) return kMalformed;
      for (std::size_t i = 0; i < n; ++i) out[i] = (body[1 + i / 8] >> (i % 8)) & 1u;
      return kOk;
    }
    default: return kMalformed;
  }
}

void append_tcp_frame(std::uint16_t transaction, const ModbusRequest& request,
                      std::vector<std::uint8_t>& frames) {
  const auto put = [&](std::uint16_t w) {
    frames.push_back(static_cast<std::uint8_t>(w >> 8));
    frames.push_back(static_cast<std::uint8_t>(w & 0xFF));
  };
  put(transaction);
  put(0);
  put(static_cast<std::uint16_t>(request.size));
  frames.insert(frames.end(), request.bytes.begin(),
                request.bytes.begin() + static_cast<std::ptrdiff_t>(request.size));
}

std::optional<std::size_t> tcp_frame_size(std::span<const std::uint8_t> stream) noexcept {
  if (stream.size() < kMbapBytes) return 0;
  const std::size_t length = word_at(stream, 4);  // the unit id and the PDU
  if (word_at(stream, 2) != 0 || length < 2 || kMbapBytes + length > kMaxTcpFrameBytes) {
    return std::nullopt;
  }
  return kMbapBytes + length;
}

std::optional<TcpReply> split_tcp_frame(std::span<const std::uint8_t> frame) noexcept {
  if (frame.size() <= kMbapBytes || word_at(frame, 2) != 0 ||
      word_at(frame, 4) != frame.size() - kMbapBytes) {
    return std::nullopt;
  }
  return TcpReply{word_at(frame, 0), frame.subspan(kMbapBytes)};
}

}  // namespace coil::drivers
