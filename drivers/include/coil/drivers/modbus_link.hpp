// ModbusLink: a Modbus master link, with errors mapped onto Errc. libmodbus connects (TCP) and
// carries Modbus RTU whole; every Modbus TCP transaction is framed, numbered and checked here
// (modbus_pdu), so one rule covers both the one-at-a-time and the pipelined exchange: a reply
// belongs to the request whose transaction id it carries, from the unit asked.
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "coil/drivers/modbus_pdu.hpp"
#include "coil/drivers/result.hpp"
#include "coil/drivers/settings.hpp"

struct _modbus;  // libmodbus's modbus_t; kept opaque so only modbus_link.cpp includes <modbus.h>

namespace coil::drivers {

/// The write of a ModbusLink::exchange: `words` (1 or 2) at holding register `address`.
struct ModbusWrite {
  int address = 0;
  std::span<const std::uint16_t> words;
};

/// A read of a ModbusLink::exchange: `out.size()` (1 or 2) words, or bits as 0/1, of `table`.
struct ModbusRead {
  RegisterTable table = RegisterTable::holding;
  int address = 0;
  std::span<std::uint16_t> out;
};

/// A Modbus master link to one device: `TcpEndpoint` → Modbus TCP, `SerialLine` → Modbus RTU.
///
/// Error recovery of libmodbus is off: a failed call returns an Error and the owner decides when
/// to reconnect. Errors name the device, the table, the register and (for exceptions) the code:
/// Errc::device_exception for Modbus exception replies, Errc::timeout for no reply within the
/// response timeout, Errc::protocol_error for a malformed reply, Errc::io_error for a broken link.
/// \note Not thread-safe: a link belongs to its device's thread (libmodbus contexts are not
///       thread-safe).
class ModbusLink {
 public:
  /// No I/O. \throws std::invalid_argument if libmodbus refuses the parameters.
  ModbusLink(std::string device_name, const ModbusSettings& settings);
  ~ModbusLink();
  ModbusLink(const ModbusLink&) = delete;
  ModbusLink& operator=(const ModbusLink&) = delete;

  /// Open the TCP connection or the serial port (bounded by the response timeout for TCP).
  Result<void> open();
  void close() noexcept;
  bool is_open() const noexcept { return open_; }

  /// Read `out.size()` words (FC3 holding, FC4 input) or bits (FC1 coil, 0/1 per word).
  Result<void> read(RegisterTable table, int address, std::span<std::uint16_t> out);
  /// FC16: all words in one transaction (atomic for 32-bit values).
  Result<void> write_registers(int address, std::span<const std::uint16_t> words);
  /// FC6.
  Result<void> write_register(int address, std::uint16_t word);
  /// FC5.
  Result<void> write_coil(int address, bool on);

  /// The write, if any, then every read, in order. Pipelined (ModbusSettings::pipeline, Modbus
  /// TCP): every request goes out before the first reply is awaited and the replies are taken in
  /// order, one round trip for all. Otherwise one transaction after the other, as the single
  /// calls make them. Errors as theirs; an exception reply does not end a pipelined exchange
  /// early (the replies behind it are still taken, so the link stays in step), and the first
  /// failure is the result. Each request carries a transaction id of its own, so a late reply
  /// to an earlier exchange that timed out is skipped, not taken for this one's.
  Result<void> exchange(const std::optional<ModbusWrite>& write, std::span<const ModbusRead> reads);

  /// Drop any bytes still in flight (a late reply after a timeout) before the next request.
  void flush() noexcept;

  const std::string& device_name() const noexcept { return name_; }

 private:
  Error error_from_errno(int err, const char* what, RegisterTable table, int address) const;
  /// Receives until `received_` starts with a whole Modbus TCP frame, whose length goes to
  /// `size`, within the response timeout; `acknowledge`: acknowledge what has come before it
  /// waits (see acknowledge_at_once). 0, or the errno of the failure (EMBBADDATA: not a frame).
  /// libmodbus takes one reply in up to three reads, each after a select(); this takes all that
  /// has come in one read, and is what a pipelined exchange's replies, which often come together,
  /// need.
  int receive_frame(int socket, bool acknowledge, std::size_t& size);
  /// One Modbus TCP request of an exchange, and what its errors and its reply's words name.
  struct TcpTransaction {
    ModbusRequest request;
    const char* what;  ///< "read" or "write"
    RegisterTable table;
    int address;
    std::span<std::uint16_t> out;  ///< a read's words (bits as 0/1); empty for a write
  };
  /// Every Modbus TCP transaction, pipelined or one at a time: each request numbered, a reply
  /// taken only by its own transaction id (a late one skipped), with the unit id, protocol id and
  /// length of the request checked.
  Result<void> transact_tcp(std::span<const TcpTransaction> transactions);

  struct Free {
    void operator()(_modbus* ctx) const noexcept;
  };
  std::string name_;
  std::unique_ptr<_modbus, Free> ctx_;
  int unit_;
  bool tcp_;        ///< Modbus TCP: every transaction framed here; RTU: libmodbus's own
  bool pipelined_;
  std::chrono::steady_clock::duration response_timeout_;  ///< of each reply a pipelined exchange awaits
  std::uint16_t next_transaction_ = 0;  ///< of the next Modbus TCP request
  /// What a Modbus TCP exchange has received and not yet taken: a reply that came with the one
  /// before it, a late one, or the start of one.
  std::vector<std::uint8_t> received_;
  bool open_ = false;
};

/// Text of a Modbus exception code (1 "illegal function" … 11 "gateway target failed").
/// \note Thread-safe.
std::string modbus_exception_text(int code);

}  // namespace coil::drivers
