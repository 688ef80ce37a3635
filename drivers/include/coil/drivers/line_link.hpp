// LineLink: a terminator-framed byte link (SCPI, ASCII streams) over a serial port or raw TCP.
#pragma once

#include <chrono>
#include <memory>
#include <string>
#include <string_view>

#include "coil/drivers/result.hpp"
#include "coil/drivers/settings.hpp"

namespace coil::drivers {

/// Blocking, deadline-bounded line I/O on a serial port (Boost.Asio `serial_port`, raw mode with
/// the configured baud/parity/bits) or a TCP socket, with a private io_context per link.
///
/// Errors: Errc::timeout when the deadline passes, Errc::io_error when the link breaks (EOF, reset,
/// serial error; the link is then closed), Errc::protocol_error for a line longer than
/// kMaxLineBytes (the buffered bytes are dropped), Errc::not_connected before open().
/// \note Not thread-safe: a link belongs to its device's thread.
class LineLink {
 public:
  static constexpr std::size_t kMaxLineBytes = 4096;

  /// No I/O. `terminator` ends every line in both directions (e.g. "\n", "\r\n").
  LineLink(std::string device_name, Link link, std::string terminator);
  ~LineLink();
  LineLink(const LineLink&) = delete;
  LineLink& operator=(const LineLink&) = delete;

  /// Connect (TCP, bounded by `timeout`) or open and configure the serial port.
  Result<void> open(std::chrono::milliseconds timeout);
  void close() noexcept;
  bool is_open() const noexcept;
  bool is_serial() const noexcept;

  /// Send `line` followed by the terminator, within `timeout`.
  Result<void> write_line(std::string_view line, std::chrono::milliseconds timeout);
  /// The next line without its terminator (a '\r' before a "\n" terminator is dropped too).
  Result<std::string> read_line(std::chrono::milliseconds timeout);
  /// Drop what is buffered or already received, so that a reply is not confused with an old one.
  void discard_input() noexcept;

  /// "tcp host:port" or "serial /dev/…", for messages.
  std::string describe() const;
  const std::string& device_name() const noexcept { return name_; }

 private:
  struct Impl;
  std::string name_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace coil::drivers
