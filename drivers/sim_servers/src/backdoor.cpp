// coil-sim's fault-injection backdoor (ISIS Lewis style): JSON lines over TCP.
#include <poll.h>
#include <sys/socket.h>

#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include "coil/drivers/sim/facility.hpp"
#include "coil/sim_servers/servers.hpp"
#include "net.hpp"

namespace coil::drivers::sim {
namespace {

using nlohmann::json;

InjectedFaults faults_from(const json& j) {
  if (!j.is_object()) throw std::invalid_argument("\"fault\" must be an object");
  InjectedFaults f;
  for (const auto& [key, value] : j.items()) {
    if (key == "disconnected") {
      f.disconnected = value.get<bool>();
    } else if (key == "stall_s") {
      f.stall_s = value.get<double>();
    } else if (key == "modbus_exception") {
      f.modbus_exception = value.get<int>();
    } else if (key == "readback_frozen") {
      f.readback_frozen = value.get<bool>();
    } else if (key == "overload") {
      f.overload = value.get<bool>();
    } else if (key == "status_bits") {
      f.status_bits = value.get<std::uint32_t>();
    } else {
      throw std::invalid_argument("unknown fault \"" + key + "\"");
    }
  }
  return f;
}

json faults_to(const InjectedFaults& f) {
  return {{"disconnected", f.disconnected},       {"stall_s", f.stall_s},
          {"modbus_exception", f.modbus_exception}, {"readback_frozen", f.readback_frozen},
          {"overload", f.overload},               {"status_bits", f.status_bits}};
}

class Backdoor final : public Server {
 public:
  Backdoor(const TcpEndpoint& endpoint, SimulatedFacility& facility,
           std::map<std::string, std::vector<int>> source_axes,
           std::map<std::string, std::string> magnetometer_sensors)
      : facility_(facility),
        source_axes_(std::move(source_axes)),
        magnetometer_sensors_(std::move(magnetometer_sensors)),
        host_(endpoint.host.empty() ? "127.0.0.1" : endpoint.host),
        listen_(net::listen_tcp(host_, endpoint.port)),
        port_(net::local_port(listen_.get())) {
    thread_.start([this] { run(); });
  }
  ~Backdoor() override { stop(); }

  void stop() noexcept override { thread_.stop(); }
  std::string describe() const override {
    return "backdoor: fault injection on " + host_ + ":" + std::to_string(port_);
  }
  std::uint16_t port() const override { return port_; }

  /// The reply to one request line.
  json handle(const std::string& line) {
    try {
      const json req = json::parse(line);
      if (!req.is_object()) throw std::invalid_argument("a request is a JSON object");
      if (req.contains("get")) {
        if (req.at("get") != "state") throw std::invalid_argument("\"get\" takes \"state\"");
        return state();
      }
      if (req.value("clear", false)) {
        facility_.clear_faults();
        spdlog::info("backdoor: all faults cleared");
        return {{"ok", true}};
      }
      if (!req.contains("fault")) throw std::invalid_argument("expected \"fault\", \"clear\" or \"get\"");
      const InjectedFaults f = faults_from(req.at("fault"));
      if (req.contains("source")) {
        for (int axis : axes_of(req.at("source"))) facility_.set_source_faults(axis, f);
        spdlog::info("backdoor: source {} faults {}", req.at("source").dump(), faults_to(f).dump());
        return {{"ok", true}};
      }
      if (req.contains("magnetometer")) {
        const std::string sensor = sensor_of(req.at("magnetometer").get<std::string>());
        facility_.set_magnetometer_faults(sensor, f);
        spdlog::info("backdoor: magnetometer {} faults {}", sensor, faults_to(f).dump());
        return {{"ok", true}};
      }
      throw std::invalid_argument("a fault needs \"source\" or \"magnetometer\"");
    } catch (const std::exception& e) {
      return {{"ok", false}, {"error", e.what()}};
    }
  }

 private:
  std::vector<int> axes_of(const json& source) const {
    if (source.is_number_integer()) {
      const int axis = source.get<int>();
      if (axis < 0 || axis > 2) throw std::invalid_argument("source axis not in 0..2");
      return {axis};
    }
    const std::string name = source.get<std::string>();
    auto it = source_axes_.find(name);
    if (it == source_axes_.end()) throw std::invalid_argument("no current source \"" + name + "\"");
    return it->second;
  }

  std::string sensor_of(const std::string& name) const {
    auto it = magnetometer_sensors_.find(name);
    const std::string sensor = it != magnetometer_sensors_.end() ? it->second : name;
    if (!facility_.has_magnetometer(sensor))
      throw std::invalid_argument("no magnetometer \"" + name + "\"");
    return sensor;
  }

  json state() const {
    json axes = json::array();
    for (int i = 0; i < 3; ++i) {
      // source_state, not read_source: the backdoor must not draw from the noise streams.
      const SourceReading s = facility_.source_state(i);
      axes.push_back({{"setpoint_A", s.setpoint_A},
                      {"delivered_A", s.measured_A},
                      {"output_on", s.output_on},
                      {"faults", faults_to(facility_.source_faults(i))}});
    }
    const model::Vec3 b = facility_.field_at_centre_noise_free();
    json mags = json::object();
    for (const std::string& name : facility_.magnetometer_names())
      mags[name] = {{"faults", faults_to(facility_.magnetometer_faults(name))}};
    return {{"ok", true}, {"axes", axes}, {"field_nT", {b[0], b[1], b[2]}}, {"magnetometers", mags}};
  }

  void run() {
    std::vector<std::pair<net::Fd, std::string>> clients;
    while (!thread_.stopping()) {
      std::vector<pollfd> fds{{thread_.wake_fd(), POLLIN, 0}, {listen_.get(), POLLIN, 0}};
      for (const auto& c : clients) fds.push_back({c.first.get(), POLLIN, 0});
      if (::poll(fds.data(), fds.size(), 200) <= 0) continue;
      if (thread_.stopping()) break;
      if (fds[1].revents & POLLIN) {
        net::Fd c = net::accept_client(listen_.get());
        if (c.valid()) clients.emplace_back(std::move(c), std::string());
      }
      std::vector<bool> closed(clients.size(), false);
      for (std::size_t i = 2; i < fds.size(); ++i) {
        if (!(fds[i].revents & (POLLIN | POLLHUP | POLLERR))) continue;
        auto& [fd, buffer] = clients[i - 2];
        char buf[4096];
        const ssize_t n = ::recv(fd.get(), buf, sizeof buf, MSG_DONTWAIT);
        if (n <= 0) {
          closed[i - 2] = n == 0 || (errno != EAGAIN && errno != EINTR);
          continue;
        }
        buffer.append(buf, static_cast<std::size_t>(n));
        std::size_t pos;
        while ((pos = buffer.find('\n')) != std::string::npos) {
          const std::string line = buffer.substr(0, pos);
          buffer.erase(0, pos + 1);
          if (line.find_first_not_of(" \t\r") == std::string::npos) continue;
          if (!net::send_all(fd.get(), handle(line).dump() + "\n")) closed[i - 2] = true;
        }
      }
      for (std::size_t i = clients.size(); i-- > 0;) {
        if (closed[i]) clients.erase(clients.begin() + static_cast<long>(i));
      }
    }
  }

  SimulatedFacility& facility_;
  std::map<std::string, std::vector<int>> source_axes_;
  std::map<std::string, std::string> magnetometer_sensors_;
  std::string host_;
  net::Fd listen_;
  std::uint16_t port_ = 0;
  net::ServerThread thread_;
};

}  // namespace

std::unique_ptr<Server> make_backdoor(const TcpEndpoint& endpoint, SimulatedFacility& facility,
                                      std::map<std::string, std::vector<int>> source_axes,
                                      std::map<std::string, std::string> magnetometer_sensors) {
  return std::make_unique<Backdoor>(endpoint, facility, std::move(source_axes),
                                    std::move(magnetometer_sensors));
}

}  // namespace coil::drivers::sim
