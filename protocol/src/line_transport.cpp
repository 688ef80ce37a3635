// LineTransport: NDJSON framing over TCP, with the line size and partial-line/idle time limits.
#include <optional>
#include <vector>

#include <boost/asio/as_tuple.hpp>
#include <boost/asio/experimental/awaitable_operators.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/use_awaitable.hpp>
#include <boost/asio/write.hpp>

#include <spdlog/spdlog.h>

#include "transport.hpp"

namespace coil::protocol::detail {

namespace asio = boost::asio;
using boost::system::error_code;
using tcp = asio::ip::tcp;
using namespace asio::experimental::awaitable_operators;

namespace {

constexpr std::size_t kReadChunk = 16 * 1024;

class LineTransport final : public Transport {
 public:
  LineTransport(tcp::socket socket, const ServerConfig& config)
      : socket_(std::move(socket)), config_(config), chunk_(kReadChunk), deadline_(socket_.get_executor()) {
    // For try_write_now's write_some only: the async operations are non-blocking regardless.
    error_code ignored;
    socket_.non_blocking(true, ignored);
  }

  asio::any_io_executor executor() override { return socket_.get_executor(); }
  std::string peer() const override { return peer_string(socket_); }

  asio::awaitable<Inbound> read(bool discarding) override {
    for (;;) {
      if (!discarding) {
        if (auto inbound = next_line()) co_return std::move(*inbound);
      }
      std::optional<std::chrono::steady_clock::time_point> expiry;
      const bool partial = begin_ < buf_.size();
      if (!discarding) {
        if (partial) {
          expiry = line_started_ + config_.partial_line_timeout;
        } else if (config_.idle_timeout.count() > 0) {
          expiry = std::chrono::steady_clock::now() + config_.idle_timeout;
        }
      }
      error_code ec;
      std::size_t n = 0;
      if (expiry) {
        deadline_.expires_at(*expiry);
        auto result = co_await (socket_.async_read_some(asio::buffer(chunk_), kUseTuple) ||
                                deadline_.async_wait(kUseTuple));
        if (result.index() == 1) co_return Inbound{Inbound::Kind::timeout, {}, partial, {}};
        std::tie(ec, n) = std::get<0>(result);
      } else {
        std::tie(ec, n) = co_await socket_.async_read_some(asio::buffer(chunk_), kUseTuple);
      }
      if (ec == asio::error::eof) co_return Inbound{Inbound::Kind::closed, {}, false, ec};
      if (ec) co_return Inbound{Inbound::Kind::failed, {}, false, ec};
      if (discarding) continue;
      // A line is timed from its first byte: the remainder is a new line if nothing was
      // pending before this chunk.
      if (!partial) line_started_ = std::chrono::steady_clock::now();
      buf_.append(chunk_.data(), n);
    }
  }

  asio::awaitable<error_code> write(std::span<const std::shared_ptr<const std::string>> lines) override {
    buffers_.clear();
    for (const auto& line : lines) buffers_.push_back(asio::buffer(*line));
    auto [ec, n] = co_await asio::async_write(socket_, buffers_, kUseTuple);
    co_return ec;
  }

  std::size_t try_write_now(std::string_view bytes) override {
    error_code ec;
    const std::size_t n = socket_.write_some(asio::buffer(bytes.data(), bytes.size()), ec);
    return ec ? 0 : n;
  }

  asio::awaitable<void> shutdown_send() override {
    error_code ignored;
    socket_.shutdown(tcp::socket::shutdown_send, ignored);
    co_return;
  }

  void close() override {
    error_code ignored;
    socket_.shutdown(tcp::socket::shutdown_both, ignored);
    socket_.close(ignored);
    deadline_.cancel();
  }

 private:
  /// The next complete non-blank line in the buffer, a too-large verdict, or nothing yet.
  std::optional<Inbound> next_line() {
    for (;;) {
      const auto pos = buf_.find('\n', begin_ + scanned_);
      if (pos == std::string::npos) break;
      const std::size_t length = pos - begin_;
      if (length > config_.max_line_bytes) return too_large();
      std::string_view view(buf_.data() + begin_, length);
      begin_ = pos + 1;
      scanned_ = 0;
      // What follows the newline arrived with the chunk that completed this line.
      line_started_ = std::chrono::steady_clock::now();
      if (!view.empty() && view.back() == '\r') view.remove_suffix(1);
      if (view.find_first_not_of(" \t\r") == std::string_view::npos) continue;
      return Inbound{Inbound::Kind::message, std::string(view), false, {}};
    }
    scanned_ = buf_.size() - begin_;
    if (scanned_ > config_.max_line_bytes) return too_large();
    buf_.erase(0, begin_);
    begin_ = 0;
    return std::nullopt;
  }

  Inbound too_large() {
    buf_.clear();
    begin_ = 0;
    scanned_ = 0;
    return Inbound{Inbound::Kind::too_large, {}, false, {}};
  }

  tcp::socket socket_;
  const ServerConfig& config_;
  std::vector<char> chunk_;
  asio::steady_timer deadline_;
  std::vector<asio::const_buffer> buffers_;
  std::string buf_;
  std::size_t begin_ = 0;    // start of the unconsumed part of buf_
  std::size_t scanned_ = 0;  // bytes of the partial line already searched for '\n'
  std::chrono::steady_clock::time_point line_started_{};
};

}  // namespace

std::string peer_string(const tcp::socket& socket) {
  error_code ec;
  const auto ep = socket.remote_endpoint(ec);
  if (ec) return "unknown";
  const auto address = ep.address();
  if (address.is_v6()) return "[" + address.to_string() + "]:" + std::to_string(ep.port());
  return address.to_string() + ":" + std::to_string(ep.port());
}

std::uint16_t bind_and_listen(tcp::acceptor& acceptor, const std::string& host, std::uint16_t port,
                              bool has_token, std::string_view what) {
  if (!is_loopback(host) && !has_token) {
    throw std::invalid_argument("refusing to serve " + std::string(what) + " on non-loopback address '" + host +
                                "' without an API token");
  }
  error_code ec;
  const auto address = host == "localhost" ? asio::ip::make_address("127.0.0.1") : asio::ip::make_address(host, ec);
  if (ec) throw std::invalid_argument("invalid " + std::string(what) + " listen address '" + host + "'");
  const tcp::endpoint endpoint(address, port);
  acceptor.open(endpoint.protocol());
  acceptor.set_option(tcp::acceptor::reuse_address(true));
  acceptor.bind(endpoint, ec);
  if (!ec) acceptor.listen(asio::socket_base::max_listen_connections, ec);
  if (ec) {
    acceptor.close();
    throw std::runtime_error("cannot listen for " + std::string(what) + " on " + host + ":" +
                             std::to_string(port) + ": " + ec.message());
  }
  const std::uint16_t bound = acceptor.local_endpoint().port();
  spdlog::info("{}: listening on {}:{}", what, host, bound);
  return bound;
}

std::unique_ptr<Transport> make_line_transport(tcp::socket socket, const ServerConfig& config) {
  return std::make_unique<LineTransport>(std::move(socket), config);
}

}  // namespace coil::protocol::detail
