// Test peers for the driver tests: child processes (pymodbus, socat), an in-process libmodbus
// TCP server, ptys and a line-based fake instrument. Real I/O, no mocks.
#pragma once

#include <array>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include <sys/types.h>

#include <modbus.h>

namespace coil::drivers::test {

/// A fresh directory under $TMPDIR (default /tmp), removed with everything in it on destruction.
class TempDir {
 public:
  /// `stem` starts the name: "<stem>XXXXXX".
  explicit TempDir(const std::string& stem);
  ~TempDir();
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  const std::string& path() const { return path_; }

 private:
  std::string path_;
};

/// A child process with its stdin and stdout on pipes. Killed (SIGKILL) and reaped on destruction.
class ChildProcess {
 public:
  /// \throws std::runtime_error if argv[0] is not executable (a missing peer fails the test,
  /// naming `debian_package` as what to install).
  explicit ChildProcess(std::vector<std::string> argv, const std::string& debian_package = {});
  ~ChildProcess();
  ChildProcess(const ChildProcess&) = delete;
  ChildProcess& operator=(const ChildProcess&) = delete;

  std::optional<std::string> read_line(std::chrono::milliseconds timeout);
  void write_line(const std::string& line);
  void kill() noexcept;

 private:
  pid_t pid_ = -1;
  int in_ = -1;
  int out_ = -1;
  std::string buffer_;
};

/// tests/drivers/peers/pymodbus_server.py under /usr/bin/python3 (python3-pymodbus 3.0), not the
/// python3 on PATH, which may be one (pyenv, venv) that cannot see Debian's packages.
class PymodbusServer {
 public:
  /// The interpreter command the script is appended to.
  static std::vector<std::string> default_python() { return {"/usr/bin/python3"}; }
  /// Modbus TCP on 127.0.0.1:`port` (0: any free port).
  /// \throws std::runtime_error if the server does not start; the message carries the server's
  /// own reason, for a missing module the import error and the Debian package to install.
  static PymodbusServer tcp(std::uint16_t port = 0,
                            std::vector<std::string> python = default_python());
  /// Modbus RTU on a serial device (one end of a socat pty pair). Throws as tcp() does.
  static PymodbusServer rtu(const std::string& device, unsigned baud,
                            std::vector<std::string> python = default_python());

  std::uint16_t port() const { return port_; }
  /// Read from the server's own datastore: table 'h', 'i' or 'c'.
  std::vector<std::uint16_t> get(char table, int address, int count);
  void set(char table, int address, const std::vector<std::uint16_t>& values);
  void kill() { child_->kill(); }

 private:
  explicit PymodbusServer(std::vector<std::string> argv);
  std::unique_ptr<ChildProcess> child_;
  std::uint16_t port_ = 0;
};

/// `socat pty,raw,echo=0,link=A pty,raw,echo=0,link=B`: two linked serial devices. A and B live in
/// a TempDir of their own, so nothing is left in /tmp when socat is killed.
class SocatPtyPair {
 public:
  SocatPtyPair();
  const std::string& a() const { return a_; }
  const std::string& b() const { return b_; }

 private:
  // Declared first so that it is destroyed last: socat, killed with SIGKILL, cannot remove its
  // links; removing the directory does.
  TempDir dir_;
  std::string a_, b_;
  std::unique_ptr<ChildProcess> child_;
};

/// A libmodbus Modbus TCP server on 127.0.0.1 in its own thread, serving several clients,
/// counting function codes and able to inject exceptions and stalls, and to send its replies
/// framed as no conforming server does (set_reshape).
class LibmodbusTcpServer {
 public:
  struct Reply {
    std::vector<std::uint8_t> bytes;
    bool close = false;  ///< end the link after the bytes
  };
  /// Takes the replies, as libmodbus built them, to every request a client had sent by the time
  /// the server read; returns what the server sends instead, in one write.
  using Reshape = std::function<Reply(std::vector<std::uint8_t> replies)>;

  explicit LibmodbusTcpServer(std::uint16_t port = 0);
  ~LibmodbusTcpServer();

  std::uint16_t port() const { return port_; }
  int function_count(int fc) const { return fc_count_[static_cast<std::size_t>(fc)].load(); }
  void reset_counts();
  /// Requests whose start address is `address` get exception `code` (0 clears).
  void set_exception(int address, int code);
  /// While set, requests are read but never answered.
  void set_stall(bool on) { stall_ = on; }
  /// The next request waits `delay` before the server reads it; then it and every request that
  /// came meanwhile are answered in order: late replies, as from a device that stalled.
  void delay_next(std::chrono::milliseconds delay) { delay_ms_ = delay.count(); }
  std::uint16_t holding(int address);
  void set_holding(int address, std::uint16_t value);
  std::uint64_t requests() const { return requests_.load(); }
  /// Replies go out one by one, as libmodbus sends them, while no reshape is set.
  void set_reshape(Reshape reshape);

 private:
  void run();
  /// Serves what client `fd` has sent; false once the link is closed.
  bool serve(int fd);

  modbus_t* ctx_ = nullptr;
  modbus_mapping_t* map_ = nullptr;
  int listen_fd_ = -1;
  std::uint16_t port_ = 0;
  std::mutex mutex_;
  std::map<int, int> exceptions_;
  Reshape reshape_;
  /// A reshaped reply is sent into [0] and taken back from [1].
  std::array<int, 2> held_replies_{-1, -1};
  std::array<std::atomic<int>, 256> fc_count_{};
  std::atomic<std::uint64_t> requests_{0};
  std::atomic<bool> stall_{false};
  std::atomic<long> delay_ms_{0};
  std::atomic<bool> stop_{false};
  std::thread thread_;
};

/// openpty() in raw mode: the driver opens slave_path(), the test uses master_fd().
class PtyPair {
 public:
  PtyPair();
  ~PtyPair();
  int master_fd() const { return master_; }
  const std::string& slave_path() const { return path_; }
  void close_master();

 private:
  int master_ = -1;
  int slave_ = -1;
  std::string path_;
};

/// A line-oriented fake instrument: each received line (terminator "\n", '\r' dropped) is given to
/// `handler`; a returned string is sent back followed by "\n". Serves a pty master fd or TCP
/// connections on 127.0.0.1 (one at a time, accepting again after a disconnect).
class LineServer {
 public:
  using Handler = std::function<std::optional<std::string>(const std::string&)>;

  /// TCP on 127.0.0.1:0.
  explicit LineServer(Handler handler);
  /// On an existing fd (a pty master, or a file opened on a socat pty); the fd is not closed.
  LineServer(int fd, Handler handler);
  ~LineServer();

  std::uint16_t port() const { return port_; }
  /// Send raw bytes to the current peer (stream instruments).
  void send(const std::string& bytes);
  /// Every line received so far.
  std::vector<std::string> received();
  bool has_peer() const { return peer_fd_.load() >= 0; }

 private:
  void run();
  void serve(int fd);

  Handler handler_;
  int listen_fd_ = -1;
  int fixed_fd_ = -1;
  std::uint16_t port_ = 0;
  std::atomic<int> peer_fd_{-1};
  std::mutex mutex_;
  std::vector<std::string> received_;
  std::atomic<bool> stop_{false};
  std::thread thread_;
};

/// Connects to 127.0.0.1:`port`, sends `line` + '\n' and returns the reply line (without its
/// '\n'); empty when nothing answers within 1 s.
std::string exchange_line(std::uint16_t port, const std::string& line);

}  // namespace coil::drivers::test
