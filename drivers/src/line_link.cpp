// LineLink over Boost.Asio (see line_link.hpp). One of the two files that touch devices.
#include "coil/drivers/line_link.hpp"

#include <optional>
#include <variant>

#include <termios.h>

#include <boost/asio/connect.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/serial_port.hpp>
#include <boost/asio/write.hpp>

namespace coil::drivers {

namespace asio = boost::asio;
using boost::system::error_code;

struct LineLink::Impl {
  Impl(Link l, std::string term) : link(std::move(l)), terminator(std::move(term)) {}

  Link link;
  std::string terminator;
  asio::io_context io;
  std::optional<asio::ip::tcp::socket> socket;
  std::optional<asio::serial_port> serial;
  std::string buffer;

  bool is_open() const { return (socket && socket->is_open()) || (serial && serial->is_open()); }

  void cancel() {
    error_code ignored;
    if (socket) socket->cancel(ignored);
    if (serial) serial->cancel(ignored);
  }

  void close() {
    error_code ignored;
    if (socket) socket->close(ignored);
    if (serial) serial->close(ignored);
    socket.reset();
    serial.reset();
    buffer.clear();
  }

  // Runs one started async operation to completion or the deadline. Each device has its own
  // thread and io_context, so blocking here blocks nobody else. On timeout the operation is
  // cancelled and its handler drained before returning, so no handler outlives the call.
  bool run_until(const bool& done, std::chrono::steady_clock::time_point deadline) {
    io.restart();
    while (!done && !io.stopped()) {
      if (io.run_one_until(deadline) == 0 && std::chrono::steady_clock::now() >= deadline) break;
    }
    if (done) return true;
    cancel();
    io.restart();
    while (!done) io.run_one();
    return false;
  }

  template <class Buffer, class Handler>
  void async_read_some(const Buffer& b, Handler&& h) {
    if (socket) socket->async_read_some(b, std::forward<Handler>(h));
    else serial->async_read_some(b, std::forward<Handler>(h));
  }
  template <class Buffer, class Handler>
  void async_write(const Buffer& b, Handler&& h) {
    if (socket) asio::async_write(*socket, b, std::forward<Handler>(h));
    else asio::async_write(*serial, b, std::forward<Handler>(h));
  }
};

LineLink::LineLink(std::string device_name, Link link, std::string terminator)
    : name_(std::move(device_name)),
      impl_(std::make_unique<Impl>(std::move(link), std::move(terminator))) {}

LineLink::~LineLink() { close(); }

bool LineLink::is_open() const noexcept { return impl_->is_open(); }
bool LineLink::is_serial() const noexcept {
  return std::holds_alternative<SerialLine>(impl_->link);
}

std::string LineLink::describe() const {
  if (const auto* tcp = std::get_if<TcpEndpoint>(&impl_->link)) {
    return "tcp " + tcp->host + ":" + std::to_string(tcp->port);
  }
  return "serial " + std::get<SerialLine>(impl_->link).device;
}

void LineLink::close() noexcept { impl_->close(); }

Result<void> LineLink::open(std::chrono::milliseconds timeout) {
  close();
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  auto& d = *impl_;
  if (const auto* tcp = std::get_if<TcpEndpoint>(&d.link)) {
    error_code ec;
    asio::ip::tcp::resolver resolver(d.io);
    // Numeric hosts resolve without I/O; a name lookup is the one step not bounded by `timeout`.
    auto endpoints = resolver.resolve(tcp->host, std::to_string(tcp->port), ec);
    if (ec) return make_error(Errc::io_error, name_ + ": cannot resolve " + describe() + ": " + ec.message());
    d.socket.emplace(d.io);
    bool done = false;
    asio::async_connect(*d.socket, endpoints, [&](const error_code& e, const auto&) {
      ec = e;
      done = true;
    });
    if (!d.run_until(done, deadline)) {
      d.close();
      return make_error(Errc::timeout, name_ + ": connect to " + describe() + " timed out");
    }
    if (ec) {
      d.close();
      return make_error(Errc::io_error, name_ + ": cannot connect to " + describe() + ": " + ec.message());
    }
    d.socket->set_option(asio::ip::tcp::no_delay(true), ec);
    return {};
  }
  const auto& line = std::get<SerialLine>(d.link);
  error_code ec;
  d.serial.emplace(d.io);
  d.serial->open(line.device, ec);
  using sp = asio::serial_port_base;
  const auto parity = line.parity == 'E'   ? sp::parity::even
                      : line.parity == 'O' ? sp::parity::odd
                                           : sp::parity::none;
  if (!ec) d.serial->set_option(sp::baud_rate(line.baud), ec);
  if (!ec) d.serial->set_option(sp::character_size(static_cast<unsigned>(line.data_bits)), ec);
  if (!ec) d.serial->set_option(sp::parity(parity), ec);
  if (!ec) d.serial->set_option(sp::stop_bits(line.stop_bits == 2 ? sp::stop_bits::two : sp::stop_bits::one), ec);
  if (!ec) d.serial->set_option(sp::flow_control(sp::flow_control::none), ec);
  if (ec) {
    d.close();
    return make_error(Errc::io_error, name_ + ": cannot open " + describe() + ": " + ec.message());
  }
  // Bytes the kernel buffered before we opened belong to nobody's request.
  ::tcflush(d.serial->native_handle(), TCIFLUSH);
  return {};
}

Result<void> LineLink::write_line(std::string_view line, std::chrono::milliseconds timeout) {
  auto& d = *impl_;
  if (!d.is_open()) return make_error(Errc::not_connected, name_ + ": not connected");
  std::string out;
  out.reserve(line.size() + d.terminator.size());
  out.append(line).append(d.terminator);
  bool done = false;
  error_code ec;
  d.async_write(asio::buffer(out), [&](const error_code& e, std::size_t) {
    ec = e;
    done = true;
  });
  if (!d.run_until(done, std::chrono::steady_clock::now() + timeout)) {
    return make_error(Errc::timeout, name_ + ": write to " + describe() + " timed out");
  }
  if (ec) {
    d.close();
    return make_error(Errc::io_error, name_ + ": write to " + describe() + ": " + ec.message());
  }
  return {};
}

Result<std::string> LineLink::read_line(std::chrono::milliseconds timeout) {
  auto& d = *impl_;
  if (!d.is_open()) return make_error(Errc::not_connected, name_ + ": not connected");
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  std::size_t searched = 0;
  for (;;) {
    const auto pos = d.buffer.find(d.terminator, searched);
    if (pos != std::string::npos) {
      std::string line = d.buffer.substr(0, pos);
      d.buffer.erase(0, pos + d.terminator.size());
      if (d.terminator == "\n" && !line.empty() && line.back() == '\r') line.pop_back();
      return line;
    }
    if (d.buffer.size() > kMaxLineBytes) {
      d.buffer.clear();
      return make_error(Errc::protocol_error, name_ + ": line longer than " +
                                                  std::to_string(kMaxLineBytes) + " bytes");
    }
    searched = d.buffer.size() >= d.terminator.size() ? d.buffer.size() - d.terminator.size() + 1 : 0;
    char chunk[512];
    bool done = false;
    error_code ec;
    std::size_t n = 0;
    d.async_read_some(asio::buffer(chunk), [&](const error_code& e, std::size_t k) {
      ec = e;
      n = k;
      done = true;
    });
    const bool completed = d.run_until(done, deadline);
    d.buffer.append(chunk, n);
    if (!completed) {
      return make_error(Errc::timeout, name_ + ": no reply from " + describe() + " within " +
                                           std::to_string(timeout.count()) + " ms");
    }
    if (ec) {
      d.close();
      return make_error(Errc::io_error, name_ + ": read from " + describe() + ": " +
                                            (ec == asio::error::eof ? std::string("closed by peer")
                                                                    : ec.message()));
    }
  }
}

void LineLink::discard_input() noexcept {
  auto& d = *impl_;
  d.buffer.clear();
  if (!d.is_open()) return;
  error_code ec;
  if (d.socket) {
    std::size_t avail = d.socket->available(ec);
    char chunk[512];
    while (!ec && avail > 0) {
      avail -= d.socket->read_some(asio::buffer(chunk, std::min(avail, sizeof chunk)), ec);
    }
  } else {
    ::tcflush(d.serial->native_handle(), TCIFLUSH);
  }
}

}  // namespace coil::drivers
