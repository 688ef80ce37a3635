// Test peers (see peers.hpp).
#include "peers.hpp"

#include <cerrno>
#include <csignal>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <stdexcept>
#include <system_error>

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <pty.h>
#include <spawn.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <termios.h>
#include <unistd.h>

extern char** environ;

namespace coil::drivers::test {
namespace {

using namespace std::chrono_literals;

std::uint16_t local_port(int fd) {
  sockaddr_in addr{};
  socklen_t len = sizeof addr;
  ::getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len);
  return ntohs(addr.sin_port);
}

int listen_loopback() {
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  const int one = 1;
  ::setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (::bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0 || ::listen(fd, 8) != 0) {
    throw std::runtime_error(std::string("listen on loopback: ") + std::strerror(errno));
  }
  return fd;
}

void write_all(int fd, const std::string& bytes) {
  std::size_t off = 0;
  while (off < bytes.size()) {
    const ssize_t n = ::write(fd, bytes.data() + off, bytes.size() - off);
    if (n <= 0) {
      if (n < 0 && errno == EINTR) continue;
      return;
    }
    off += static_cast<std::size_t>(n);
  }
}

}  // namespace

// ---- TempDir ---------------------------------------------------------------------------------

TempDir::TempDir(const std::string& stem) {
  std::string templ = (std::filesystem::temp_directory_path() / (stem + "XXXXXX")).string();
  if (::mkdtemp(templ.data()) == nullptr) {
    throw std::runtime_error("mkdtemp " + templ + ": " + std::strerror(errno));
  }
  path_ = templ;
}

TempDir::~TempDir() {
  std::error_code ignored;
  std::filesystem::remove_all(path_, ignored);
}

// ---- ChildProcess ----------------------------------------------------------------------------

ChildProcess::ChildProcess(std::vector<std::string> argv, const std::string& debian_package) {
  if (::access(argv.at(0).c_str(), X_OK) != 0) {
    throw std::runtime_error(
        "test peer " + argv[0] + " is not installed" +
        (debian_package.empty() ? "" : " (Debian package: " + debian_package + ")") +
        "; .ci/install-deps installs every test peer");
  }
  int in[2], out[2];
  if (::pipe2(in, O_CLOEXEC) != 0 || ::pipe2(out, O_CLOEXEC) != 0) throw std::runtime_error("pipe");
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_adddup2(&actions, in[0], STDIN_FILENO);
  posix_spawn_file_actions_adddup2(&actions, out[1], STDOUT_FILENO);
  std::vector<char*> args;
  for (auto& a : argv) args.push_back(a.data());
  args.push_back(nullptr);
  const int rc = ::posix_spawn(&pid_, args[0], &actions, nullptr, args.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  ::close(in[0]);
  ::close(out[1]);
  in_ = in[1];
  out_ = out[0];
  if (rc != 0) throw std::runtime_error("cannot start " + argv[0] + ": " + std::strerror(rc));
}

ChildProcess::~ChildProcess() {
  kill();
  if (in_ >= 0) ::close(in_);
  if (out_ >= 0) ::close(out_);
}

void ChildProcess::kill() noexcept {
  if (pid_ <= 0) return;
  ::kill(pid_, SIGKILL);
  ::waitpid(pid_, nullptr, 0);
  pid_ = -1;
}

std::optional<std::string> ChildProcess::read_line(std::chrono::milliseconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  for (;;) {
    if (const auto pos = buffer_.find('\n'); pos != std::string::npos) {
      std::string line = buffer_.substr(0, pos);
      buffer_.erase(0, pos + 1);
      return line;
    }
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
        deadline - std::chrono::steady_clock::now());
    if (left.count() <= 0) return std::nullopt;
    pollfd p{out_, POLLIN, 0};
    if (::poll(&p, 1, static_cast<int>(left.count())) <= 0) continue;
    char chunk[4096];
    const ssize_t n = ::read(out_, chunk, sizeof chunk);
    if (n <= 0) return std::nullopt;
    buffer_.append(chunk, static_cast<std::size_t>(n));
  }
}

void ChildProcess::write_line(const std::string& line) { write_all(in_, line + "\n"); }

// ---- PymodbusServer --------------------------------------------------------------------------

PymodbusServer::PymodbusServer(std::vector<std::string> argv)
    : child_(std::make_unique<ChildProcess>(argv, argv.at(0) == "/usr/bin/python3" ? "python3" : "")) {
  // The script's first line is "ready [PORT]", or "error ..." saying why it cannot serve (for a
  // missing module: the import error and the Debian package).
  const auto ready = child_->read_line(5s);
  if (!ready || ready->rfind("ready", 0) != 0) {
    std::string command;
    for (const auto& a : argv) command += (command.empty() ? "" : " ") + a;
    throw std::runtime_error(
        "pymodbus server did not start: " +
        (ready ? *ready : std::string("it printed nothing within 5 s (its stderr is above)")) +
        "\n  command: " + command);
  }
  if (ready->size() > 6) port_ = static_cast<std::uint16_t>(std::stoi(ready->substr(6)));
}

PymodbusServer PymodbusServer::tcp(std::uint16_t port, std::vector<std::string> python) {
  python.insert(python.end(), {COIL_DRIVER_PEERS_DIR "/pymodbus_server.py", "tcp",
                               std::to_string(port)});
  return PymodbusServer(std::move(python));
}

PymodbusServer PymodbusServer::rtu(const std::string& device, unsigned baud,
                                   std::vector<std::string> python) {
  python.insert(python.end(), {COIL_DRIVER_PEERS_DIR "/pymodbus_server.py", "rtu", device,
                               std::to_string(baud)});
  return PymodbusServer(std::move(python));
}

std::vector<std::uint16_t> PymodbusServer::get(char table, int address, int count) {
  child_->write_line(std::string("get ") + table + " " + std::to_string(address) + " " +
                     std::to_string(count));
  const auto reply = child_->read_line(2s);
  if (!reply || reply->rfind("ok", 0) != 0) throw std::runtime_error("pymodbus get failed");
  std::vector<std::uint16_t> out;
  std::size_t pos = 2;
  while (pos < reply->size()) {
    std::size_t used = 0;
    out.push_back(static_cast<std::uint16_t>(std::stoul(reply->substr(pos), &used)));
    pos += used;
    while (pos < reply->size() && (*reply)[pos] == ' ') ++pos;
  }
  return out;
}

void PymodbusServer::set(char table, int address, const std::vector<std::uint16_t>& values) {
  std::string cmd = std::string("set ") + table + " " + std::to_string(address);
  for (auto v : values) cmd += " " + std::to_string(v);
  child_->write_line(cmd);
  const auto reply = child_->read_line(2s);
  if (!reply || *reply != "ok") throw std::runtime_error("pymodbus set failed");
}

// ---- SocatPtyPair ----------------------------------------------------------------------------

SocatPtyPair::SocatPtyPair() : dir_("coil-drivers-") {
  a_ = dir_.path() + "/a";
  b_ = dir_.path() + "/b";
  child_ = std::make_unique<ChildProcess>(
      std::vector<std::string>{"/usr/bin/socat", "pty,raw,echo=0,link=" + a_,
                               "pty,raw,echo=0,link=" + b_},
      "socat");
  const auto deadline = std::chrono::steady_clock::now() + 3s;
  struct stat st{};
  while (::stat(a_.c_str(), &st) != 0 || ::stat(b_.c_str(), &st) != 0) {
    if (std::chrono::steady_clock::now() > deadline) throw std::runtime_error("socat made no ptys");
    std::this_thread::sleep_for(10ms);
  }
}

// ---- LibmodbusTcpServer ----------------------------------------------------------------------

LibmodbusTcpServer::LibmodbusTcpServer(std::uint16_t port) {
  ctx_ = modbus_new_tcp("127.0.0.1", port);
  map_ = modbus_mapping_new(1000, 1000, 1000, 1000);
  listen_fd_ = modbus_tcp_listen(ctx_, 8);
  if (listen_fd_ < 0) throw std::runtime_error("libmodbus server cannot listen");
  port_ = local_port(listen_fd_);
  if (::socketpair(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0, held_replies_.data()) != 0) {
    throw std::runtime_error(std::string("socketpair: ") + std::strerror(errno));
  }
  thread_ = std::thread([this] { run(); });
}

LibmodbusTcpServer::~LibmodbusTcpServer() {
  stop_ = true;
  thread_.join();
  ::close(listen_fd_);
  for (int fd : held_replies_) ::close(fd);
  modbus_mapping_free(map_);
  modbus_free(ctx_);
}

void LibmodbusTcpServer::reset_counts() {
  for (auto& c : fc_count_) c = 0;
}

void LibmodbusTcpServer::set_exception(int address, int code) {
  std::lock_guard lock(mutex_);
  if (code == 0) {
    exceptions_.erase(address);
  } else {
    exceptions_[address] = code;
  }
}

std::uint16_t LibmodbusTcpServer::holding(int address) {
  std::lock_guard lock(mutex_);
  return map_->tab_registers[address];
}

void LibmodbusTcpServer::set_holding(int address, std::uint16_t value) {
  std::lock_guard lock(mutex_);
  map_->tab_registers[address] = value;
}

void LibmodbusTcpServer::set_reshape(Reshape reshape) {
  std::lock_guard lock(mutex_);
  reshape_ = std::move(reshape);
}

void LibmodbusTcpServer::run() {
  std::vector<int> clients;
  while (!stop_) {
    std::vector<pollfd> fds{{listen_fd_, POLLIN, 0}};
    for (int c : clients) fds.push_back({c, POLLIN, 0});
    if (::poll(fds.data(), fds.size(), 20) <= 0) continue;
    if (fds[0].revents & POLLIN) {
      const int c = ::accept4(listen_fd_, nullptr, nullptr, SOCK_CLOEXEC);
      if (c >= 0) clients.push_back(c);
    }
    for (std::size_t i = 1; i < fds.size(); ++i) {
      if (!(fds[i].revents & (POLLIN | POLLHUP | POLLERR)) || serve(fds[i].fd)) continue;
      ::close(fds[i].fd);
      std::erase(clients, fds[i].fd);
    }
  }
  for (int c : clients) ::close(c);
}

bool LibmodbusTcpServer::serve(int fd) {
  // The stall is the subject of the tests that ask for it.
  if (const long ms = delay_ms_.exchange(0); ms > 0) {
    std::this_thread::sleep_for(std::chrono::milliseconds(ms));
  }
  Reshape reshape;
  {
    std::lock_guard lock(mutex_);
    reshape = reshape_;
  }
  const int header = modbus_get_header_length(ctx_);
  std::vector<std::uint8_t> replies;
  // Reshaped, every request already in is answered before anything goes out.
  for (bool more = true; more;) {
    std::uint8_t query[MODBUS_TCP_MAX_ADU_LENGTH];
    modbus_set_socket(ctx_, fd);
    const int rc = modbus_receive(ctx_, query);
    if (rc < 0) return false;
    if (rc == 0) break;  // not for this unit, or nothing whole yet
    ++requests_;
    const int fc = query[header];
    ++fc_count_[static_cast<std::size_t>(fc)];
    if (!stall_) {
      modbus_set_socket(ctx_, reshape ? held_replies_[0] : fd);
      const int address = (query[header + 1] << 8) | query[header + 2];
      std::lock_guard lock(mutex_);
      if (auto it = exceptions_.find(address); it != exceptions_.end()) {
        modbus_reply_exception(ctx_, query, static_cast<unsigned>(it->second));
      } else {
        modbus_reply(ctx_, query, rc, map_);
      }
    }
    std::uint8_t chunk[MODBUS_TCP_MAX_ADU_LENGTH];
    for (ssize_t n; reshape && (n = ::recv(held_replies_[1], chunk, sizeof chunk, MSG_DONTWAIT)) > 0;) {
      replies.insert(replies.end(), chunk, chunk + n);
    }
    pollfd pending{fd, POLLIN, 0};
    more = reshape && ::poll(&pending, 1, 0) > 0;
  }
  if (replies.empty()) return true;
  const Reply reply = reshape(std::move(replies));
  if (!reply.bytes.empty()) (void)::send(fd, reply.bytes.data(), reply.bytes.size(), MSG_NOSIGNAL);
  return !reply.close;
}

// ---- PtyPair ---------------------------------------------------------------------------------

PtyPair::PtyPair() {
  char name[256];
  termios raw{};
  ::cfmakeraw(&raw);
  if (::openpty(&master_, &slave_, name, &raw, nullptr) != 0) throw std::runtime_error("openpty");
  path_ = name;
}

PtyPair::~PtyPair() {
  close_master();
  if (slave_ >= 0) ::close(slave_);
}

void PtyPair::close_master() {
  if (master_ >= 0) ::close(master_);
  master_ = -1;
}

// ---- LineServer ------------------------------------------------------------------------------

LineServer::LineServer(Handler handler) : handler_(std::move(handler)) {
  listen_fd_ = listen_loopback();
  port_ = local_port(listen_fd_);
  thread_ = std::thread([this] { run(); });
}

LineServer::LineServer(int fd, Handler handler) : handler_(std::move(handler)), fixed_fd_(fd) {
  peer_fd_ = fd;
  thread_ = std::thread([this] { run(); });
}

LineServer::~LineServer() {
  stop_ = true;
  thread_.join();
  if (listen_fd_ >= 0) ::close(listen_fd_);
}

void LineServer::send(const std::string& bytes) {
  const int fd = peer_fd_.load();
  if (fd >= 0) write_all(fd, bytes);
}

std::vector<std::string> LineServer::received() {
  std::lock_guard lock(mutex_);
  return received_;
}

void LineServer::run() {
  if (fixed_fd_ >= 0) {
    serve(fixed_fd_);
    return;
  }
  while (!stop_) {
    pollfd p{listen_fd_, POLLIN, 0};
    if (::poll(&p, 1, 20) <= 0) continue;
    const int c = ::accept4(listen_fd_, nullptr, nullptr, SOCK_CLOEXEC);
    if (c < 0) continue;
    peer_fd_ = c;
    serve(c);
    peer_fd_ = -1;
    ::close(c);
  }
}

void LineServer::serve(int fd) {
  std::string buffer;
  while (!stop_) {
    pollfd p{fd, POLLIN, 0};
    if (::poll(&p, 1, 20) <= 0) continue;
    char chunk[1024];
    const ssize_t n = ::read(fd, chunk, sizeof chunk);
    if (n <= 0) return;
    buffer.append(chunk, static_cast<std::size_t>(n));
    for (auto pos = buffer.find('\n'); pos != std::string::npos; pos = buffer.find('\n')) {
      std::string line = buffer.substr(0, pos);
      buffer.erase(0, pos + 1);
      if (!line.empty() && line.back() == '\r') line.pop_back();
      {
        std::lock_guard lock(mutex_);
        received_.push_back(line);
      }
      if (auto reply = handler_(line)) write_all(fd, *reply + "\n");
    }
  }
}

std::string exchange_line(std::uint16_t port, const std::string& line) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(port);
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  std::string reply;
  if (::connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) == 0) {
    const std::string out = line + "\n";
    [[maybe_unused]] auto n = ::send(fd, out.data(), out.size(), MSG_NOSIGNAL);
    char c;
    pollfd p{fd, POLLIN, 0};
    while (::poll(&p, 1, 1000) > 0 && ::recv(fd, &c, 1, 0) == 1 && c != '\n') reply += c;
  }
  ::close(fd);
  return reply;
}

}  // namespace coil::drivers::test
