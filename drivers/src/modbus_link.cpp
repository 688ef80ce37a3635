// ModbusLink over libmodbus 3.1.x (see modbus_link.hpp). One of the two files that touch devices.
#include "coil/drivers/modbus_link.hpp"

#include <algorithm>
#include <array>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstring>
#include <stdexcept>
#include <variant>
#include <vector>

#include <modbus.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>

#include "coil/drivers/modbus_pdu.hpp"

namespace coil::drivers {
namespace {

const char* table_name(RegisterTable t) noexcept {
  switch (t) {
    case RegisterTable::holding: return "holding register";
    case RegisterTable::input: return "input register";
    case RegisterTable::coil: return "coil";
  }
  return "register";
}

// modbus_strerror() wraps strerror(), which is not thread-safe; the GNU strerror_r is.
std::string os_error_text(int err) {
  char buf[128];
  return ::strerror_r(err, buf, sizeof buf);
}

void set_timeout(modbus_t* ctx, double seconds) {
  const double s = std::max(seconds, 0.001);
  const auto sec = static_cast<std::uint32_t>(s);
  const auto usec = static_cast<std::uint32_t>(std::lround((s - sec) * 1e6)) % 1000000u;
  modbus_set_response_timeout(ctx, sec, usec);
  // Byte timeout 0/0: the response timeout then bounds the whole reply, not just its first byte.
  modbus_set_byte_timeout(ctx, 0, 0);
}

// A server that leaves Nagle's algorithm on (a libmodbus server does) holds each reply behind the
// first until the one before it is acknowledged, and Linux delays that acknowledgement by up to
// 40 ms. TCP_QUICKACK sends an acknowledgement still pending at once. A failure only costs the
// delay, so it is not an error.
void acknowledge_at_once(int socket) noexcept {
  const int one = 1;
  (void)::setsockopt(socket, IPPROTO_TCP, TCP_QUICKACK, &one, sizeof one);
}

// Late replies one exchange skips at most before it calls the stream garbled: more than the
// requests of the exchanges a retry can have left behind.
constexpr int kMaxLateReplies = 64;

}  // namespace

std::string modbus_exception_text(int code) {
  switch (code) {
    case 1: return "illegal function";
    case 2: return "illegal data address";
    case 3: return "illegal data value";
    case 4: return "server device failure";
    case 5: return "acknowledge";
    case 6: return "server device busy";
    case 7: return "negative acknowledge";
    case 8: return "memory parity error";
    case 10: return "gateway path unavailable";
    case 11: return "gateway target device failed to respond";
    default: return "unknown exception";
  }
}

void ModbusLink::Free::operator()(_modbus* ctx) const noexcept {
  modbus_close(ctx);
  modbus_free(ctx);
}

ModbusLink::ModbusLink(std::string device_name, const ModbusSettings& settings)
    : name_(std::move(device_name)),
      unit_(settings.unit),
      tcp_(std::holds_alternative<TcpEndpoint>(settings.link)),
      pipelined_(settings.pipeline && tcp_),
      response_timeout_(std::chrono::duration_cast<std::chrono::steady_clock::duration>(
          std::chrono::duration<double>(std::max(settings.response_timeout_s, 0.001)))) {
  modbus_t* ctx = nullptr;
  if (const auto* tcp = std::get_if<TcpEndpoint>(&settings.link)) {
    ctx = modbus_new_tcp_pi(tcp->host.c_str(), std::to_string(tcp->port).c_str());
  } else {
    const auto& line = std::get<SerialLine>(settings.link);
    ctx = modbus_new_rtu(line.device.c_str(), static_cast<int>(line.baud), line.parity,
                         line.data_bits, line.stop_bits);
  }
  if (ctx == nullptr) {
    throw std::invalid_argument(name_ + ": libmodbus rejected the link settings: " +
                                os_error_text(errno));
  }
  ctx_.reset(ctx);
  if (modbus_set_slave(ctx, settings.unit) != 0) {
    throw std::invalid_argument(name_ + ": invalid Modbus unit id " +
                                std::to_string(settings.unit));
  }
  modbus_set_error_recovery(ctx, MODBUS_ERROR_RECOVERY_NONE);
  set_timeout(ctx, settings.response_timeout_s);
}

ModbusLink::~ModbusLink() = default;

Result<void> ModbusLink::open() {
  close();
  if (modbus_connect(ctx_.get()) != 0) {
    const int err = errno;
    return make_error(err == ETIMEDOUT ? Errc::timeout : Errc::io_error,
                      name_ + ": cannot connect: " + os_error_text(err));
  }
  open_ = true;
  return {};
}

void ModbusLink::close() noexcept {
  if (open_) modbus_close(ctx_.get());
  open_ = false;
  received_.clear();
}

void ModbusLink::flush() noexcept {
  if (open_) modbus_flush(ctx_.get());
  received_.clear();
}

Error ModbusLink::error_from_errno(int err, const char* what, RegisterTable table,
                                   int address) const {
  const std::string where = name_ + ": " + what + " " + table_name(table) + " " +
                            std::to_string(address) + ": ";
  if (err > MODBUS_ENOBASE && err <= MODBUS_ENOBASE + MODBUS_EXCEPTION_GATEWAY_TARGET) {
    const int code = err - MODBUS_ENOBASE;
    return make_error(Errc::device_exception, where + "Modbus exception " + std::to_string(code) +
                                                  " (" + modbus_exception_text(code) + ")");
  }
  switch (err) {
    case ETIMEDOUT: return make_error(Errc::timeout, where + "no reply within the response timeout");
    case EMBBADCRC: return make_error(Errc::protocol_error, where + "bad CRC in reply");
    case EMBBADDATA: return make_error(Errc::protocol_error, where + "malformed reply");
    case EMBBADEXC: return make_error(Errc::protocol_error, where + "invalid exception code");
    case EMBUNKEXC: return make_error(Errc::protocol_error, where + "unknown exception code");
    case EMBMDATA: return make_error(Errc::protocol_error, where + "too many data");
    case EMBBADSLAVE: return make_error(Errc::protocol_error, where + "reply from the wrong unit");
    default: return make_error(Errc::io_error, where + os_error_text(err));
  }
}

Result<void> ModbusLink::read(RegisterTable table, int address, std::span<std::uint16_t> out) {
  if (!open_) return make_error(Errc::not_connected, name_ + ": not connected");
  if (tcp_) {
    const ModbusRead rd{table, address, out};
    return exchange(std::nullopt, std::span(&rd, 1));
  }
  const int n = static_cast<int>(out.size());
  int rc = -1;
  switch (table) {
    case RegisterTable::holding:
      rc = modbus_read_registers(ctx_.get(), address, n, out.data());
      break;
    case RegisterTable::input:
      rc = modbus_read_input_registers(ctx_.get(), address, n, out.data());
      break;
    case RegisterTable::coil: {
      std::uint8_t bits[MODBUS_MAX_READ_BITS];
      if (n > MODBUS_MAX_READ_BITS) return make_error(Errc::invalid_argument, name_ + ": too many bits");
      rc = modbus_read_bits(ctx_.get(), address, n, bits);
      for (int i = 0; i < n && rc == n; ++i) out[static_cast<std::size_t>(i)] = bits[i];
      break;
    }
  }
  if (rc == n) return {};
  if (rc >= 0) {
    return make_error(Errc::protocol_error, name_ + ": read " + table_name(table) + " " +
                                                std::to_string(address) + ": short reply");
  }
  return error_from_errno(errno, "read", table, address);
}

Result<void> ModbusLink::write_registers(int address, std::span<const std::uint16_t> words) {
  if (!open_) return make_error(Errc::not_connected, name_ + ": not connected");
  if (tcp_) return exchange(ModbusWrite{address, words}, {});
  const int n = static_cast<int>(words.size());
  if (modbus_write_registers(ctx_.get(), address, n, words.data()) == n) return {};
  return error_from_errno(errno, "write", RegisterTable::holding, address);
}

Result<void> ModbusLink::write_register(int address, std::uint16_t word) {
  if (!open_) return make_error(Errc::not_connected, name_ + ": not connected");
  if (tcp_) return exchange(ModbusWrite{address, std::span(&word, 1)}, {});
  if (modbus_write_register(ctx_.get(), address, word) == 1) return {};
  return error_from_errno(errno, "write", RegisterTable::holding, address);
}

Result<void> ModbusLink::write_coil(int address, bool on) {
  if (!open_) return make_error(Errc::not_connected, name_ + ": not connected");
  if (tcp_) {
    const TcpTransaction t{write_coil_request(unit_, address, on), "write", RegisterTable::coil,
                           address, {}};
    return transact_tcp(std::span(&t, 1));
  }
  if (modbus_write_bit(ctx_.get(), address, on ? 1 : 0) == 1) return {};
  return error_from_errno(errno, "write", RegisterTable::coil, address);
}

int ModbusLink::receive_frame(int socket, bool acknowledge, std::size_t& size) {
  const auto deadline = std::chrono::steady_clock::now() + response_timeout_;
  // A reply held back for an acknowledgement comes while acknowledge_at_once() runs (on the
  // loopback, within the call), so the read goes first; the first reply is never there yet.
  bool wait = !acknowledge;
  for (;;) {
    const std::optional<std::size_t> framed = tcp_frame_size(received_);
    if (!framed) return EMBBADDATA;
    if (*framed != 0 && received_.size() >= *framed) {
      size = *framed;
      return 0;
    }
    if (acknowledge) acknowledge_at_once(socket);
    acknowledge = false;
    if (wait) {
      const auto left = deadline - std::chrono::steady_clock::now();
      if (left <= std::chrono::steady_clock::duration::zero()) return ETIMEDOUT;
      const auto seconds = std::chrono::duration_cast<std::chrono::seconds>(left);
      const timespec timeout{static_cast<time_t>(seconds.count()),
                             static_cast<long>(std::chrono::nanoseconds(left - seconds).count())};
      pollfd readable{socket, POLLIN, 0};
      const int ready = ::ppoll(&readable, 1, &timeout, nullptr);
      if (ready < 0 && errno != EINTR) return errno;
      if (ready <= 0) continue;
    }
    // All that has come: when replies arrive close together, one call takes them all.
    std::array<std::uint8_t, 4 * kMaxTcpFrameBytes> chunk;
    const ssize_t got = ::recv(socket, chunk.data(), chunk.size(), MSG_DONTWAIT);
    if (got == 0) return ECONNRESET;
    wait = got < 0;
    if (got < 0) {
      if (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) continue;
      return errno;
    }
    received_.insert(received_.end(), chunk.begin(), chunk.begin() + got);
  }
}

Result<void> ModbusLink::exchange(const std::optional<ModbusWrite>& write,
                                  std::span<const ModbusRead> reads) {
  if (!open_) return make_error(Errc::not_connected, name_ + ": not connected");
  if (!tcp_) {
    if (write) {
      auto r = write->words.size() == 1 ? write_register(write->address, write->words[0])
                                        : write_registers(write->address, write->words);
      if (!r) return r;
    }
    for (const ModbusRead& rd : reads) {
      if (auto r = read(rd.table, rd.address, rd.out); !r) return r;
    }
    return {};
  }
  std::vector<TcpTransaction> transactions;
  transactions.reserve((write ? 1 : 0) + reads.size());
  if (write) {
    transactions.push_back({write_request(unit_, write->address, write->words), "write",
                            RegisterTable::holding, write->address, {}});
  }
  for (const ModbusRead& rd : reads) {
    transactions.push_back(
        {read_request(unit_, rd.table, rd.address, rd.out.size()), "read", rd.table, rd.address,
         rd.out});
  }
  return transact_tcp(transactions);
}

Result<void> ModbusLink::transact_tcp(std::span<const TcpTransaction> transactions) {
  const auto fail = [&](int err, std::size_t i) {
    const TcpTransaction& t = transactions[i];
    return error_from_errno(err, t.what, t.table, t.address);
  };
  const int socket = modbus_get_socket(ctx_.get());
  const auto first_transaction = next_transaction_;
  // Pipelined, every request goes out in one send: one system call, and one segment for the
  // server to wake on. Otherwise each request goes out once the reply before it is in.
  const auto send_from = [&](std::size_t i) -> int {
    std::vector<std::uint8_t> frames;
    const std::size_t end = pipelined_ ? transactions.size() : i + 1;
    for (std::size_t k = i; k < end; ++k) {
      append_tcp_frame(static_cast<std::uint16_t>(first_transaction + k), transactions[k].request,
                       frames);
    }
    const ssize_t sent = ::send(socket, frames.data(), frames.size(), MSG_NOSIGNAL);
    if (sent == static_cast<ssize_t>(frames.size())) return 0;
    return sent < 0 ? errno : EIO;
  };
  next_transaction_ = static_cast<std::uint16_t>(first_transaction + transactions.size());
  const auto take = [this](std::size_t n) {
    received_.erase(received_.begin(), received_.begin() + static_cast<std::ptrdiff_t>(n));
  };
  std::optional<Error> refused;
  int late = 0;
  for (std::size_t i = 0; i < transactions.size(); ++i) {
    if (i == 0 || !pipelined_) {
      if (const int err = send_from(i); err != 0) return fail(err, i);
    }
    const auto transaction = static_cast<std::uint16_t>(first_transaction + i);
    std::optional<TcpReply> frame;
    std::size_t frame_size = 0;
    for (;;) {
      // No reply, a broken link or a garbled stream: the owner flushes, or reconnects.
      if (const int err = receive_frame(socket, (pipelined_ && i > 0) || late > 0, frame_size);
          err != 0) {
        return fail(err, i);
      }
      frame = split_tcp_frame(std::span(received_.data(), frame_size));
      if (!frame || frame->transaction == transaction) break;
      // A reply to an earlier request, which came after that request timed out (a retry asks
      // at once, so it comes while this one waits): not this one's, and skipped.
      const auto behind = static_cast<std::uint16_t>(transaction - frame->transaction);
      if (behind >= 0x8000 || ++late > kMaxLateReplies) break;
      take(frame_size);
    }
    // Not a Modbus TCP frame, a reply to a request not yet made, or too many late ones.
    if (!frame || frame->transaction != transaction) return fail(EMBBADDATA, i);
    const TcpTransaction& t = transactions[i];
    // The server copies the unit id of the request into its reply (Messaging on TCP/IP
    // Implementation Guide V1.0b, §4.4.2); another one is another device's reply.
    if (frame->reply.empty() || frame->reply[0] != t.request.bytes[0]) {
      take(frame_size);
      return fail(EMBBADSLAVE, i);
    }
    const ModbusReply checked = check_reply(t.request, frame->reply, t.out);
    take(frame_size);
    switch (checked.kind) {
      case ModbusReply::Kind::ok: break;
      case ModbusReply::Kind::exception:
        if (!refused) refused = fail(MODBUS_ENOBASE + checked.exception_code, i);
        break;
      case ModbusReply::Kind::malformed: return fail(EMBBADDATA, i);
    }
  }
  if (refused) return *refused;
  return {};
}

}  // namespace coil::drivers
