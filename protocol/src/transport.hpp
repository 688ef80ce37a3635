// Transport: how a session's messages travel — NDJSON lines over TCP, or WebSocket text frames.
//
// The session (server.cpp) owns everything JSON-RPC: auth, concurrency, back-pressure, queue
// limits and the close protocol. A transport only frames: it turns the byte stream into whole
// messages within the configured size and time limits, and writes queued lines out.
#pragma once

#include <chrono>
#include <memory>
#include <span>
#include <string>
#include <string_view>

#include <boost/asio/any_io_executor.hpp>
#include <boost/asio/as_tuple.hpp>
#include <boost/asio/awaitable.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/use_awaitable.hpp>
#include <boost/system/error_code.hpp>

#include "coil/protocol/server.hpp"

namespace coil::protocol::detail {

/// The completion token of every transport and listener coroutine: errors as values, not throws.
constexpr auto kUseTuple = boost::asio::as_tuple(boost::asio::use_awaitable);
/// Back-off after a failed accept (e.g. EMFILE), so a full fd table does not spin the io thread.
constexpr std::chrono::milliseconds kAcceptBackoff{100};

/// What one read produced.
struct Inbound {
  enum class Kind {
    message,      ///< `text` holds one whole message (a line without its '\n', or a frame)
    closed,       ///< the peer closed its side in order (EOF, WebSocket close frame)
    failed,       ///< a transport error (`error`); the session closes without flushing
    too_large,    ///< a message over `max_line_bytes`; the rest of the input is garbage
    timeout,      ///< `partial`: a message begun but not finished in time; else idle too long
    unsupported,  ///< a message of a kind this transport refuses; `text` says which
  };
  Kind kind = Kind::message;
  std::string text;
  bool partial = false;
  boost::system::error_code error;
};

class Transport {
 public:
  virtual ~Transport() = default;
  Transport(const Transport&) = delete;
  Transport& operator=(const Transport&) = delete;

  /// The session's executor (the io thread's): every call below is made on it.
  virtual boost::asio::any_io_executor executor() = 0;
  /// "127.0.0.1:53012" (IPv6 as "[::1]:53012"), or "unknown".
  virtual std::string peer() const = 0;
  /// The next message. With `discarding`, input is only drained, to see the peer's close: no
  /// message and no timeout is reported.
  virtual boost::asio::awaitable<Inbound> read(bool discarding) = 0;
  /// Writes serialised JSON-RPC lines (each ending in '\n'), in order.
  virtual boost::asio::awaitable<boost::system::error_code> write(
      std::span<const std::shared_ptr<const std::string>> lines) = 0;
  /// For a writer with nothing in flight: sends as much of `bytes` as the connection takes
  /// without waiting, and says how much that was (0 also for a transport that cannot, and on
  /// any error, which the next write() then meets). The rest goes through write().
  virtual std::size_t try_write_now(std::string_view bytes) {
    (void)bytes;
    return 0;
  }
  /// After the last write: tells the peer nothing more comes (TCP half-close, WebSocket close
  /// frame). The caller bounds how long it may take.
  virtual boost::asio::awaitable<void> shutdown_send() = 0;
  /// Closes at once; pending operations complete with an error. Idempotent.
  virtual void close() = 0;

 protected:
  Transport() = default;
};

/// '\n'-framed JSON over a TCP socket, with `max_line_bytes`, `partial_line_timeout` and
/// `idle_timeout` of `config` (which must outlive the transport).
std::unique_ptr<Transport> make_line_transport(boost::asio::ip::tcp::socket socket,
                                               const ServerConfig& config);

std::string peer_string(const boost::asio::ip::tcp::socket& socket);

/// Opens, binds and listens `acceptor` on `host`:`port` (numeric or "localhost"), so the port is
/// known on return; `what` names the listener in errors and the log. Throws
/// std::invalid_argument for an unparsable host or a non-loopback one without a token, and
/// boost::system::system_error when the bind fails. Returns the bound port.
std::uint16_t bind_and_listen(boost::asio::ip::tcp::acceptor& acceptor, const std::string& host,
                              std::uint16_t port, bool has_token, std::string_view what);

/// Compares in a time that depends only on the lengths, so a token guess learns no prefix.
bool constant_time_equal(std::string_view a, std::string_view b);

}  // namespace coil::protocol::detail
