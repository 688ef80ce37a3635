// Small POSIX socket helpers shared by coil-sim's servers (private to coil_sim_servers).
#pragma once

#include <atomic>
#include <cstdint>
#include <string>
#include <string_view>
#include <thread>
#include <utility>

#include "coil/drivers/settings.hpp"

namespace coil::drivers::sim::net {

/// An owned file descriptor, closed on destruction.
class Fd {
 public:
  Fd() = default;
  explicit Fd(int fd) : fd_(fd) {}
  ~Fd() { reset(); }
  Fd(Fd&& o) noexcept : fd_(o.release()) {}
  Fd& operator=(Fd&& o) noexcept {
    if (this != &o) reset(o.release());
    return *this;
  }
  Fd(const Fd&) = delete;
  Fd& operator=(const Fd&) = delete;

  int get() const noexcept { return fd_; }
  bool valid() const noexcept { return fd_ >= 0; }
  int release() noexcept { return std::exchange(fd_, -1); }
  void reset(int fd = -1) noexcept;

 private:
  int fd_ = -1;
};

/// A thread with a stop flag and an eventfd that wakes its poll() at once on stop().
class ServerThread {
 public:
  ServerThread();
  ~ServerThread();
  ServerThread(const ServerThread&) = delete;
  ServerThread& operator=(const ServerThread&) = delete;

  template <class F>
  void start(F&& body) {
    thread_ = std::thread(std::forward<F>(body));
  }
  /// Sets the flag, wakes the thread and joins it; idempotent.
  void stop() noexcept;
  bool stopping() const noexcept { return stop_.load(); }
  /// The eventfd to include in poll() sets (readable once stop() was called).
  int wake_fd() const noexcept { return wake_.get(); }
  /// Sleeps `seconds` unless stopped first; false if stopped.
  bool sleep_s(double seconds) const;

 private:
  std::atomic<bool> stop_{false};
  Fd wake_;
  std::thread thread_;
};

/// A listening TCP socket on `host:port` (port 0: ephemeral). Throws std::runtime_error.
Fd listen_tcp(const std::string& host, std::uint16_t port);
/// The local port of a bound socket.
std::uint16_t local_port(int fd);
/// Accepts one pending connection (non-blocking listener); an invalid Fd if none.
Fd accept_client(int listen_fd);
/// Opens a serial device raw (non-blocking) with the line's baud, parity and bits. Throws
/// std::runtime_error.
Fd open_serial(const SerialLine& line);
/// Writes all of `data`, waiting at most `timeout_ms` for room; false on error or timeout.
/// `socket` false: `fd` is a serial device (write(), not send()).
bool send_all(int fd, std::string_view data, int timeout_ms = 500, bool socket = true);

}  // namespace coil::drivers::sim::net
