// LineClient: a blocking NDJSON test client with timeouts on every read.
#pragma once

#include <chrono>
#include <cstdint>
#include <optional>
#include <string>

#include <boost/asio/connect.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/read_until.hpp>
#include <boost/asio/write.hpp>
#include <nlohmann/json.hpp>

namespace coil::protocol::test {

namespace asio = boost::asio;
using namespace std::chrono_literals;

/// Connects to 127.0.0.1:port. Each read runs the client's own io_context for at most the
/// timeout, so a test never hangs on a server that does not answer.
class LineClient {
 public:
  explicit LineClient(std::uint16_t port, int receive_buffer_bytes = 0) : socket_(io_) {
    socket_.open(asio::ip::tcp::v4());
    // A small receive window makes a client that does not read fill the server's buffers fast.
    if (receive_buffer_bytes > 0) {
      socket_.set_option(asio::socket_base::receive_buffer_size(receive_buffer_bytes));
    }
    socket_.connect({asio::ip::make_address("127.0.0.1"), port});
    socket_.set_option(asio::ip::tcp::no_delay(true));
  }

  void send(const std::string& bytes) { asio::write(socket_, asio::buffer(bytes)); }

  /// Sends one request line and returns the next line read, parsed.
  nlohmann::json call(const nlohmann::json& request, std::chrono::milliseconds timeout = 2s) {
    send(request.dump() + "\n");
    return read_json(timeout);
  }

  /// The next line without '\n', or nothing on timeout / EOF (then `eof()` tells which).
  std::optional<std::string> read_line(std::chrono::milliseconds timeout = 2s) {
    if (auto line = take_line()) return line;
    bool done = false;
    boost::system::error_code result;
    asio::async_read_until(socket_, asio::dynamic_buffer(buf_), '\n',
                           [&](boost::system::error_code ec, std::size_t) {
                             done = true;
                             result = ec;
                           });
    run(done, timeout);
    if (!done) return std::nullopt;
    if (result) {
      eof_ = true;
      return std::nullopt;
    }
    return take_line();
  }

  /// The next line parsed; a discarded value (and a test failure) on timeout or EOF.
  nlohmann::json read_json(std::chrono::milliseconds timeout = 2s) {
    auto line = read_line(timeout);
    if (!line) {
      ADD_FAILURE() << (eof_ ? "connection closed" : "read timed out");
      return nlohmann::json::value_t::discarded;
    }
    return nlohmann::json::parse(*line);
  }

  /// True if the server closes (EOF or reset) within the timeout; data read meanwhile is dropped.
  bool closed_within(std::chrono::milliseconds timeout) {
    if (eof_) return true;
    const auto until = std::chrono::steady_clock::now() + timeout;
    char sink[4096];
    while (std::chrono::steady_clock::now() < until) {
      bool done = false;
      boost::system::error_code result;
      socket_.async_read_some(asio::buffer(sink), [&](boost::system::error_code ec, std::size_t) {
        done = true;
        result = ec;
      });
      run(done, std::chrono::duration_cast<std::chrono::milliseconds>(
                    until - std::chrono::steady_clock::now()));
      if (!done) return false;
      if (result) return eof_ = true;
    }
    return false;
  }

  bool eof() const noexcept { return eof_; }
  asio::ip::tcp::socket& socket() { return socket_; }

 private:
  std::optional<std::string> take_line() {
    const auto pos = buf_.find('\n');
    if (pos == std::string::npos) return std::nullopt;
    std::string line = buf_.substr(0, pos);
    buf_.erase(0, pos + 1);
    return line;
  }

  void run(bool& done, std::chrono::milliseconds timeout) {
    io_.restart();
    io_.run_for(timeout);
    if (!done) {
      // Abandon the read, but let its handler run so no reference to `done` outlives us.
      socket_.cancel();
      io_.restart();
      io_.run();
      done = false;
    }
  }

  asio::io_context io_;
  asio::ip::tcp::socket socket_;
  std::string buf_;
  bool eof_ = false;
};

}  // namespace coil::protocol::test
