// InstanceLocks (see instance_lock.hpp).
#include "coil/daemon/instance_lock.hpp"

#include <cctype>
#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <system_error>
#include <variant>

#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <fmt/format.h>
#include <spdlog/spdlog.h>

namespace coil::daemon {

namespace fs = std::filesystem;

namespace {

/// `protocol host:port`, or `serial DEVICE`: a serial line carries one conversation whatever
/// protocol speaks on it.
std::string link_endpoint(std::string_view protocol, const drivers::Link& link) {
  if (const auto* tcp = std::get_if<drivers::TcpEndpoint>(&link)) {
    return fmt::format("{} {}:{}", protocol, tcp->host, tcp->port);
  }
  return "serial " + std::get<drivers::SerialLine>(link).device;
}

/// A file name for `endpoint`: its letters and digits, the rest as '_'.
std::string lock_file_name(const std::string& endpoint) {
  std::string name = "coild-";
  for (char c : endpoint) name += std::isalnum(static_cast<unsigned char>(c)) || c == '.' ? c : '_';
  return name + ".lock";
}

/// The PID the holder wrote into `fd`, or "unknown".
std::string holder_of(int fd) {
  char buf[32] = {};
  const ssize_t n = ::pread(fd, buf, sizeof buf - 1, 0);
  std::string pid = n > 0 ? std::string(buf, static_cast<std::size_t>(n)) : std::string();
  while (!pid.empty() && (pid.back() == '\n' || pid.back() == ' ')) pid.pop_back();
  return pid.empty() ? "unknown" : pid;
}

}  // namespace

std::vector<std::string> device_endpoints(const config::FacilityConfig& config) {
  std::vector<std::string> endpoints;
  for (const auto& source : config.current_sources) {
    if (const auto* modbus = std::get_if<drivers::ModbusSettings>(&source.settings)) {
      std::string e = link_endpoint("modbus-tcp", modbus->link);
      // Units behind one Modbus TCP gateway are separate devices.
      if (std::holds_alternative<drivers::TcpEndpoint>(modbus->link)) {
        e += fmt::format(" unit {}", modbus->unit);
      }
      endpoints.push_back(std::move(e));
    } else if (const auto* scpi = std::get_if<drivers::ScpiSettings>(&source.settings)) {
      endpoints.push_back(link_endpoint("tcp", scpi->link));
    }
  }
  for (const auto& m : config.magnetometers) {
    const auto* line = std::get_if<drivers::LineMagnetometerSettings>(&m.device.settings);
    // A TCP stream may have several readers; a serial line one.
    if (line && std::holds_alternative<drivers::SerialLine>(line->link)) {
      endpoints.push_back(link_endpoint("stream", line->link));
    }
  }
  return endpoints;
}

fs::path lock_directory() {
  if (const char* dir = std::getenv("COILD_LOCK_DIR"); dir != nullptr && *dir != '\0') return dir;
  std::error_code ec;
  if (fs::is_directory("/run/lock", ec)) return "/run/lock";
  return fs::temp_directory_path();
}

InstanceLocks::InstanceLocks(const config::FacilityConfig& config) {
  try {
    std::error_code ec;
    fs::create_directories(config.data_dir, ec);
    if (ec) {
      throw InstanceLockError(
          fmt::format("cannot create data_dir {}: {}", config.data_dir, ec.message()));
    }
    take(fs::path(config.data_dir) / "coild.lock", "data_dir " + config.data_dir);
    const fs::path dir = lock_directory();
    for (const auto& endpoint : device_endpoints(config)) {
      take(dir / lock_file_name(endpoint), "device endpoint " + endpoint);
    }
  } catch (...) {
    for (int fd : fds_) ::close(fd);
    throw;
  }
}

InstanceLocks::~InstanceLocks() {
  for (int fd : fds_) ::close(fd);
}

void InstanceLocks::take(const fs::path& file, const std::string& what) {
  const int fd = ::open(file.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0666);
  if (fd < 0) {
    throw InstanceLockError(
        fmt::format("cannot open the lock {} of {}: {}", file.string(), what, std::strerror(errno)));
  }
  // Another user's coild must be able to open it to find it held, whatever the umask.
  (void)::fchmod(fd, 0666);
  if (::flock(fd, LOCK_EX | LOCK_NB) != 0) {
    const int err = errno;
    const std::string holder = holder_of(fd);
    ::close(fd);
    if (err == EWOULDBLOCK) {
      throw InstanceLockError(fmt::format(
          "another coild (PID {}) holds {} ({}); one coild drives a facility", holder, what,
          file.string()));
    }
    throw InstanceLockError(
        fmt::format("cannot lock {} of {}: {}", file.string(), what, std::strerror(err)));
  }
  const std::string pid = std::to_string(::getpid()) + "\n";
  const bool written = ::ftruncate(fd, 0) == 0 &&
                       ::pwrite(fd, pid.data(), pid.size(), 0) == static_cast<ssize_t>(pid.size());
  // The lock holds all the same; only a second coild's message lacks the PID.
  if (!written) spdlog::warn("{}: cannot write the PID: {}", file.string(), std::strerror(errno));
  fds_.push_back(fd);
}

}  // namespace coil::daemon
