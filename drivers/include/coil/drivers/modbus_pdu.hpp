// Modbus request and reply PDUs, and their Modbus TCP frames. libmodbus builds a request and
// checks its reply one transaction at a time, and takes a reply whose transaction id is an
// earlier request's (one that came after that request timed out) as a malformed answer to the
// next; its raw send gives every request transaction id 0. So ModbusLink frames and numbers its
// own Modbus TCP requests here, and finds and checks their replies here in what it receives,
// one at a time or pipelined (several transactions sent before the first reply). Pure
// functions, no I/O.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <vector>

#include "coil/drivers/settings.hpp"

namespace coil::drivers {

/// A request without its framing: unit id, function code, data. append_tcp_frame() puts the
/// MBAP header in front.
struct ModbusRequest {
  std::array<std::uint8_t, 11> bytes{};  ///< the longest: FC16 of two registers
  std::size_t size = 0;

  std::uint8_t function() const noexcept { return bytes[1]; }
  /// Words (or bits) a read asks for; 0 for a write.
  std::size_t read_count() const noexcept;
  std::span<const std::uint8_t> span() const noexcept { return {bytes.data(), size}; }
};

/// FC1 (coil), FC3 (holding) or FC4 (input) for `count` (1 or 2) words or bits at `address`.
ModbusRequest read_request(int unit, RegisterTable table, int address, std::size_t count) noexcept;
/// FC6 for one word, FC16 for two, at holding register `address` (as ModbusLink's own writes).
ModbusRequest write_request(int unit, int address, std::span<const std::uint16_t> words) noexcept;
/// FC5: coil `address` on (0xFF00) or off (0x0000).
ModbusRequest write_coil_request(int unit, int address, bool on) noexcept;

/// What a reply says of the request it answers.
struct ModbusReply {
  enum class Kind { ok, exception, malformed };
  Kind kind = Kind::malformed;
  int exception_code = 0;  ///< 1..11 for Kind::exception
};

/// Check `reply` (unit id, function code, data: the ADU without MBAP header or CRC) against
/// `request`. A read's reply must carry exactly the words (bits) asked for, which go to `out`
/// (bits as 0/1; `out` holds request.read_count()); a write's reply must echo its address and
/// value (FC5, FC6) or count (FC16). The unit id is the caller's to compare.
/// \note Thread-safe (pure).
ModbusReply check_reply(const ModbusRequest& request, std::span<const std::uint8_t> reply,
                        std::span<std::uint16_t> out) noexcept;

/// Modbus TCP (Messaging on TCP/IP Implementation Guide V1.0b, §3.1.3): the MBAP header
/// (transaction id, protocol id 0, the length of what follows) and then `request`, appended to
/// `frames`.
void append_tcp_frame(std::uint16_t transaction, const ModbusRequest& request,
                      std::vector<std::uint8_t>& frames);

/// A Modbus TCP reply frame, split: its transaction id and the reply as check_reply() takes it.
struct TcpReply {
  std::uint16_t transaction = 0;
  std::span<const std::uint8_t> reply;
};

/// The longest Modbus TCP frame: the MBAP header and a PDU of 253 bytes (§4.1 of the protocol
/// specification).
inline constexpr std::size_t kMaxTcpFrameBytes = 260;

/// How many bytes of `stream` the Modbus TCP frame at its start takes, once its header is in: 0
/// while fewer than its first 6 bytes (transaction id, protocol id, length) are; nothing if they
/// cannot start a frame (protocol id not 0, or a length that leaves no function code or makes the
/// frame longer than kMaxTcpFrameBytes), after which the stream cannot be resynchronised.
/// \note Thread-safe (pure).
std::optional<std::size_t> tcp_frame_size(std::span<const std::uint8_t> stream) noexcept;

/// Split `frame` (MBAP header and PDU, as tcp_frame_size() delimits it); nothing if
/// its header is not a Modbus TCP one (too short, protocol id not 0, a length not the rest).
/// \note Thread-safe (pure).
std::optional<TcpReply> split_tcp_frame(std::span<const std::uint8_t> frame) noexcept;

}  // namespace coil::drivers
