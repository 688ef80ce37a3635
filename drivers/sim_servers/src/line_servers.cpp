// coil-sim's line-oriented TCP servers: a Kepco-like SCPI source and a magnetometer stream.
#include <poll.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cctype>
#include <charconv>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <deque>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include <spdlog/spdlog.h>

#include "coil/drivers/sim/facility.hpp"
#include "coil/sim_servers/servers.hpp"
#include "net.hpp"

namespace coil::drivers::sim {
namespace {

using SteadyTime = std::chrono::steady_clock;

constexpr std::size_t kMaxLineBytes = 4096;

std::string_view trim(std::string_view s) {
  while (!s.empty() && std::isspace(static_cast<unsigned char>(s.front()))) s.remove_prefix(1);
  while (!s.empty() && std::isspace(static_cast<unsigned char>(s.back()))) s.remove_suffix(1);
  return s;
}

/// Upper case, trimmed, inner blank runs collapsed: SCPI headers are case-insensitive.
std::string normalise(std::string_view s) {
  std::string out;
  bool blank = false;
  for (char c : trim(s)) {
    if (std::isspace(static_cast<unsigned char>(c))) {
      blank = true;
      continue;
    }
    if (blank) out += ' ';
    blank = false;
    out += static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
  }
  return out;
}

std::optional<double> parse_number(std::string_view t) {
  t = trim(t);
  if (!t.empty() && t.front() == '+') t.remove_prefix(1);
  double v = 0.0;
  const auto [end, ec] = std::from_chars(t.data(), t.data() + t.size(), v);
  if (t.empty() || ec != std::errc() || end != t.data() + t.size()) return std::nullopt;
  return v;
}

std::string format(const char* fmt, double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, fmt, v);
  return buf;
}

/// Accepts clients on a TCP endpoint, splits what they send into lines and answers each line;
/// optionally pushes a line to every client at a fixed period. Subclasses provide the hooks
/// and call start() at the end of their constructor and stop() in their destructor, so the
/// thread never sees a half-built or half-destroyed object.
class LineServer : public Server {
 public:
  void stop() noexcept override { thread_.stop(); }
  std::uint16_t port() const override { return port_; }

 protected:
  /// TCP: listens on the endpoint. Serial: opens the device (e.g. one end of a socat pty pair)
  /// with the line's settings and serves whoever is on the other end.
  LineServer(std::string name, const Link& link, std::string terminator)
      : name_(std::move(name)), terminator_(terminator.empty() ? "\n" : std::move(terminator)) {
    if (const auto* tcp = std::get_if<TcpEndpoint>(&link)) {
      host_ = tcp->host.empty() ? "127.0.0.1" : tcp->host;
      listen_ = net::listen_tcp(host_, tcp->port);
      port_ = net::local_port(listen_.get());
    } else {
      const auto& line = std::get<SerialLine>(link);
      serial_.push_back({net::open_serial(line), {}});
      device_ = line.device;
    }
  }

  void start() {
    thread_.start([this] { run(); });
  }

  const std::string& name() const { return name_; }
  std::string endpoint() const {
    return device_.empty() ? host_ + ":" + std::to_string(port_) : device_;
  }
  bool serial() const { return !device_.empty(); }

  virtual InjectedFaults faults() const = 0;
  /// The reply to one received line (without terminator), or nothing.
  virtual std::optional<std::string> on_line(std::string_view line) = 0;
  /// The stream period in s, when the server pushes lines by itself.
  virtual std::optional<double> stream_period_s() const { return std::nullopt; }
  /// The next streamed line (without terminator).
  virtual std::string stream_line() { return {}; }

 private:
  struct Client {
    net::Fd fd;
    std::string buffer;
  };

  void run() {
    if (serial()) {
      run_serial();
      return;
    }
    const auto period = stream_period_s();
    auto next_tick = SteadyTime::now();
    while (!thread_.stopping()) {
      const InjectedFaults f = faults();
      if (f.disconnected) {
        if (listen_.valid()) spdlog::info("{}: simulated disconnect, closing", name_);
        clients_.clear();
        listen_.reset();
        thread_.sleep_s(0.02);
        continue;
      }
      if (!listen_.valid()) {
        try {
          listen_ = net::listen_tcp(host_, port_);
          spdlog::info("{}: listening again on {}", name_, endpoint());
        } catch (const std::exception& e) {
          spdlog::warn("{}", e.what());
          thread_.sleep_s(0.1);
          continue;
        }
      }

      int timeout_ms = 50;
      if (period) {
        const auto until = std::chrono::duration_cast<std::chrono::milliseconds>(
            next_tick - SteadyTime::now());
        timeout_ms = static_cast<int>(std::clamp<long long>(until.count(), 0, 50));
      }
      std::vector<pollfd> fds{{thread_.wake_fd(), POLLIN, 0}, {listen_.get(), POLLIN, 0}};
      for (const Client& c : clients_) fds.push_back({c.fd.get(), POLLIN, 0});
      ::poll(fds.data(), fds.size(), timeout_ms);
      if (thread_.stopping()) break;

      if (fds[1].revents & POLLIN) {
        net::Fd c = net::accept_client(listen_.get());
        if (c.valid()) clients_.push_back({std::move(c), {}});
      }
      // fds[2 + i] is clients_[i] as it was when polled; new clients are at the end.
      std::vector<bool> closed(clients_.size(), false);
      for (std::size_t i = 2; i < fds.size(); ++i) {
        if (fds[i].revents & (POLLIN | POLLHUP | POLLERR)) closed[i - 2] = !receive(clients_[i - 2]);
      }
      if (period && SteadyTime::now() >= next_tick) {
        // A stalled instrument stops streaming; one that was late does not burst to catch up.
        if (faults().stall_s <= 0.0 && !clients_.empty()) {
          const std::string line = stream_line() + terminator_;
          for (std::size_t i = 0; i < clients_.size(); ++i) {
            if (!net::send_all(clients_[i].fd.get(), line)) closed[i] = true;
          }
        }
        next_tick += std::chrono::duration_cast<SteadyTime::duration>(
            std::chrono::duration<double>(*period));
        if (next_tick < SteadyTime::now()) next_tick = SteadyTime::now();
      }
      for (std::size_t i = clients_.size(); i-- > 0;) {
        if (i < closed.size() && closed[i]) clients_.erase(clients_.begin() + static_cast<long>(i));
      }
    }
    clients_.clear();
  }

  /// The serial device is never "closed" by its peer: a disconnected instrument just stays
  /// silent, and a pty whose other end is not open yet is waited on.
  void run_serial() {
    const auto period = stream_period_s();
    auto next_tick = SteadyTime::now();
    Client& c = serial_.front();
    while (!thread_.stopping()) {
      std::array<pollfd, 2> fds{{{thread_.wake_fd(), POLLIN, 0}, {c.fd.get(), POLLIN, 0}}};
      ::poll(fds.data(), fds.size(), 20);
      if (thread_.stopping()) break;
      if ((fds[1].revents & (POLLIN | POLLHUP | POLLERR)) && !receive(c)) thread_.sleep_s(0.02);
      if (period && SteadyTime::now() >= next_tick) {
        const InjectedFaults f = faults();
        if (!f.disconnected && f.stall_s <= 0.0) {
          (void)net::send_all(c.fd.get(), stream_line() + terminator_, 50, false);
        }
        next_tick += std::chrono::duration_cast<SteadyTime::duration>(
            std::chrono::duration<double>(*period));
        if (next_tick < SteadyTime::now()) next_tick = SteadyTime::now();
      }
    }
  }

  /// Reads what a client sent and answers every complete line; false when it has gone.
  bool receive(Client& c) {
    char buf[1024];
    // read(), not recv(): the client may be a serial device. poll() said there is data, so a
    // blocking socket does not block here.
    const ssize_t n = ::read(c.fd.get(), buf, sizeof buf);
    if (n == 0) return false;
    if (n < 0) return errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR;
    c.buffer.append(buf, static_cast<std::size_t>(n));
    const char end = terminator_.back();
    std::size_t pos;
    while ((pos = c.buffer.find(end)) != std::string::npos) {
      const std::string line(trim(std::string_view(c.buffer).substr(0, pos)));
      c.buffer.erase(0, pos + 1);
      if (line.empty()) continue;
      const InjectedFaults f = faults();  // now, not when the poll started
      if (f.disconnected) continue;       // (serial) a dead instrument answers nothing
      if (f.stall_s > 0.0 && !thread_.sleep_s(f.stall_s)) return false;
      if (auto reply = on_line(line)) {
        if (!net::send_all(c.fd.get(), *reply + terminator_, 500, !serial())) return false;
      }
    }
    if (c.buffer.size() > kMaxLineBytes) c.buffer.clear();  // garbage without a terminator
    return true;
  }

  std::string name_;
  std::string terminator_;
  std::string host_;
  std::uint16_t port_ = 0;
  net::Fd listen_;
  std::vector<Client> clients_;
  std::string device_;           // serial: the device path
  std::vector<Client> serial_;   // serial: the one "client", the device itself
  net::ServerThread thread_;
};

// ---- SCPI current source ----------------------------------------------------------------------

class ScpiServer final : public LineServer {
 public:
  ScpiServer(const std::string& name, const ScpiSettings& settings, int axis,
             SimulatedFacility& facility)
      : LineServer(name, settings.link, settings.terminator),
        commands_(settings.commands),
        axis_(axis),
        facility_(facility) {
    if (axis < 0 || axis > 2) throw std::invalid_argument(name + ": axis not in 0..2");
    const std::string set = normalise(commands_.set_current);
    const auto at = set.find("{A}");
    if (at == std::string::npos)
      throw std::invalid_argument(name + ": set_current template has no {A}");
    set_prefix_ = set.substr(0, at);
    set_suffix_ = set.substr(at + 3);
    start();
  }
  ~ScpiServer() override { stop(); }

  std::string describe() const override {
    return name() + (serial() ? ": scpi-serial on " : ": scpi-tcp on ") + endpoint() + " (axis " +
           std::to_string(axis_) + ")";
  }

 private:
  InjectedFaults faults() const override { return facility_.source_faults(axis_); }

  bool is(const std::string& line, const std::string& command) const {
    return !command.empty() && line == normalise(command);
  }

  void push_error(int code, const char* text) {
    if (errors_.size() >= 16) errors_.pop_front();  // a real queue overflows and drops too
    errors_.push_back(std::to_string(code) + ",\"" + text + "\"");
  }

  /// A write while a device exception is injected: refused into the error queue.
  bool refused() {
    if (facility_.source_faults(axis_).modbus_exception == 0) return false;
    push_error(-300, "Device-specific error");
    return true;
  }

  /// A program message may hold several units separated by ';' ("FUNC:MODE CURR;:VOLT 20");
  /// the replies of its queries are joined with ';', as IEEE 488.2 does.
  std::optional<std::string> on_line(std::string_view raw) override {
    std::optional<std::string> reply;
    const std::string whole = normalise(raw);
    // A configured command may itself contain ';' (an on_connect of two units): it is one.
    const ScpiCommands& c = commands_;
    const bool single = whole.find(';') == std::string::npos ||
                        std::ranges::any_of(std::array{&c.on_connect, &c.output_on, &c.output_off},
                                            [&](const std::string* cmd) { return is(whole, *cmd); });
    if (single) {
      if (!on_unit(whole, reply)) push_error(-113, "Undefined header");
      return reply;
    }
    std::string_view rest = raw;
    while (!rest.empty()) {
      const std::size_t semi = rest.find(';');
      std::string unit = normalise(rest.substr(0, semi));
      rest = semi == std::string_view::npos ? std::string_view() : rest.substr(semi + 1);
      if (unit.starts_with(':')) unit.erase(0, 1);
      if (unit.empty()) continue;
      std::optional<std::string> r;
      if (!on_unit(unit, r)) {
        push_error(-113, "Undefined header");
      } else if (r) {
        reply = reply ? *reply + ";" + *r : *r;
      }
    }
    return reply;
  }

  /// Executes one normalised message unit; `reply` gets a query's answer. False for a unit it
  /// does not know (an unknown query gets no reply at all, as on a real instrument).
  bool on_unit(const std::string& line, std::optional<std::string>& reply) {
    if (is(line, commands_.query_error)) {
      if (errors_.empty()) {
        reply = "0,\"No error\"";
      } else {
        reply = errors_.front();
        errors_.pop_front();
      }
    } else if (is(line, commands_.identify) || line == "*IDN?") {
      reply = "COIL-SIM,BOP-SIM " + name() + ",0,1.0";
    } else if (is(line, commands_.query_setpoint)) {
      reply = format("%+.9E", facility_.read_source(axis_).setpoint_A);
    } else if (is(line, commands_.query_measured)) {
      reply = format("%+.9E", facility_.read_source(axis_).measured_A);
    } else if (is(line, commands_.query_output)) {
      reply = facility_.read_source(axis_).output_on ? "1" : "0";
    }
    if (reply) return true;
    if (is(line, commands_.output_on) || is(line, commands_.output_off)) {
      if (!refused()) facility_.set_output(axis_, is(line, commands_.output_on));
      return true;
    }
    if (is(line, commands_.on_connect)) {
      (void)refused();
      return true;
    }
    if (line == "*CLS") {
      errors_.clear();
      return true;
    }
    if (line == "*RST") {
      if (!refused()) {
        (void)facility_.set_setpoint(axis_, 0.0);
        facility_.set_output(axis_, false);
      }
      return true;
    }
    if (line.size() > set_prefix_.size() + set_suffix_.size() && line.starts_with(set_prefix_) &&
        line.ends_with(set_suffix_)) {
      const auto v = parse_number(std::string_view(line).substr(
          set_prefix_.size(), line.size() - set_prefix_.size() - set_suffix_.size()));
      if (!v || !std::isfinite(*v)) {
        push_error(-104, "Data type error");
      } else if (!refused() && facility_.set_setpoint(axis_, *v) == SetpointOutcome::out_of_range) {
        push_error(-222, "Data out of range");
      }
      return true;
    }
    // The compliance limit: accepted, the coil load never reaches it.
    return line.starts_with("VOLT ") && parse_number(std::string_view(line).substr(5));
  }

  ScpiCommands commands_;
  int axis_;
  SimulatedFacility& facility_;
  std::string set_prefix_;
  std::string set_suffix_;
  std::deque<std::string> errors_;
};

// ---- Magnetometer line stream -----------------------------------------------------------------

class StreamServer final : public LineServer {
 public:
  StreamServer(const std::string& name, const LineMagnetometerSettings& settings,
               const std::string& sensor, SimulatedFacility& facility)
      : LineServer(name, settings.link, settings.terminator),
        settings_(settings),
        sensor_(sensor),
        facility_(facility) {
    if (!facility.has_magnetometer(sensor))
      throw std::invalid_argument(name + ": simulation.magnetometers has no '" + sensor + "'");
    const StreamColumns& c = settings_.columns;
    int highest = std::max({c.xyz[0], c.xyz[1], c.xyz[2], c.temperature.value_or(0)});
    columns_ = c.column_count.value_or(highest + 1);
    if (std::min({c.xyz[0], c.xyz[1], c.xyz[2], c.temperature.value_or(0)}) < 0 ||
        highest >= columns_)
      throw std::invalid_argument(name + ": stream columns outside the line");
    start();
  }
  ~StreamServer() override { stop(); }

  std::string describe() const override {
    const char* kind = settings_.query.empty() ? "stream" : "scpi";
    return name() + ": " + kind + (serial() ? "-serial" : "-tcp") +
           " magnetometer on " + endpoint() + " (simulated sensor " + sensor_ + ", " +
           format("%g", facility_.magnetometer_settings(sensor_).rate_hz) + " Hz)";
  }

 private:
  InjectedFaults faults() const override { return facility_.magnetometer_faults(sensor_); }

  std::optional<double> stream_period_s() const override {
    if (!settings_.query.empty()) return std::nullopt;
    return 1.0 / facility_.magnetometer_settings(sensor_).rate_hz;
  }

  std::string stream_line() override {
    const MagnetometerReading r = facility_.sample_magnetometer(sensor_);
    const double range = facility_.magnetometer_settings(sensor_).range_nT;
    const bool railed = faults().overload;
    std::vector<std::string> fields(static_cast<std::size_t>(columns_), "0");
    for (std::size_t i = 0; i < 3; ++i) {
      const double eu = railed ? std::copysign(2.0 * range, r.eu[i]) : r.eu[i];
      const double scale = settings_.columns.scale[i];
      fields[static_cast<std::size_t>(settings_.columns.xyz[i])] =
          format("%.6f", scale != 0.0 ? eu / scale : eu);
    }
    if (settings_.columns.temperature) {
      const double s = settings_.columns.temperature_scale;
      fields[static_cast<std::size_t>(*settings_.columns.temperature)] =
          format("%.3f", s != 0.0 ? r.temperature_C / s : r.temperature_C);
    }
    std::string line;
    for (std::size_t i = 0; i < fields.size(); ++i) {
      if (i > 0) line += settings_.separator;
      line += fields[i];
    }
    return line;
  }

  std::optional<std::string> on_line(std::string_view raw) override {
    if (settings_.query.empty()) return std::nullopt;  // a streaming instrument ignores input
    const std::string line = normalise(raw);
    if (!settings_.identify.empty() && line == normalise(settings_.identify))
      return "COIL-SIM,MAG-SIM " + sensor_ + ",0,1.0";
    if (line == normalise(settings_.query)) return stream_line();
    return std::nullopt;
  }

  LineMagnetometerSettings settings_;
  std::string sensor_;
  SimulatedFacility& facility_;
  int columns_ = 3;
};

}  // namespace

std::unique_ptr<Server> make_scpi_server(const std::string& name, const ScpiSettings& settings,
                                         int axis, SimulatedFacility& facility) {
  return std::make_unique<ScpiServer>(name, settings, axis, facility);
}

std::unique_ptr<Server> make_stream_server(const std::string& name,
                                           const LineMagnetometerSettings& settings,
                                           const std::string& sensor, SimulatedFacility& facility) {
  return std::make_unique<StreamServer>(name, settings, sensor, facility);
}

}  // namespace coil::drivers::sim
