// coil-sim: serves the simulated facility of a coild config over the real device protocols.
//
//   coil-sim --config FILE [--backdoor HOST:PORT] [--verbose]
//
// Every modbus-tcp / modbus-rtu / scpi-tcp / scpi-serial current source and every stream-tcp /
// stream-serial / scpi-tcp / scpi-serial magnetometer of FILE is served at its own endpoint or
// serial device (e.g. one end of a socat pty pair), with the physics of FILE's `simulation`.
// stdout gets one "serving ..." line per endpoint and then "ready"; logs go to stderr.
// Runs until SIGINT or SIGTERM (exit 0); a bad config exits 78, an endpoint that cannot be
// opened 69, a usage error 64.
#include <csignal>
#include <cstdio>
#include <exception>
#include <iostream>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <pthread.h>

#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include "coil/config/config_error.hpp"
#include "coil/config/load.hpp"
#include "coil/drivers/sim/facility.hpp"
#include "coil/drivers/sim/servers.hpp"

namespace {

constexpr int kExitUsage = 64;        // EX_USAGE
constexpr int kExitUnavailable = 69;  // EX_UNAVAILABLE
constexpr int kExitConfig = 78;       // EX_CONFIG

struct Options {
  std::string config;
  std::optional<std::string> backdoor;
  bool verbose = false;
};

void usage(std::FILE* out) {
  std::fputs(
      "usage: coil-sim --config FILE [--backdoor HOST:PORT] [--verbose]\n"
      "Serves the simulated facility of a coild config over Modbus TCP/RTU, SCPI and the\n"
      "magnetometer line stream (TCP or serial); --backdoor opens the fault-injection port\n"
      "(JSON lines, e.g. {\"source\":0,\"fault\":{\"disconnected\":true}}).\n",
      out);
}

std::optional<Options> parse_args(int argc, char** argv) {
  Options o;
  for (int i = 1; i < argc; ++i) {
    const std::string_view a = argv[i];
    auto value = [&]() -> const char* { return i + 1 < argc ? argv[++i] : nullptr; };
    if (a == "--config" || a == "-c") {
      const char* v = value();
      if (!v) return std::nullopt;
      o.config = v;
    } else if (a == "--backdoor") {
      const char* v = value();
      if (!v) return std::nullopt;
      o.backdoor = v;
    } else if (a == "--verbose" || a == "-v") {
      o.verbose = true;
    } else {
      return std::nullopt;
    }
  }
  if (o.config.empty()) return std::nullopt;
  return o;
}

}  // namespace

int main(int argc, char** argv) {
  namespace sim = coil::drivers::sim;
  for (int i = 1; i < argc; ++i) {
    if (std::string_view(argv[i]) == "--help" || std::string_view(argv[i]) == "-h") {
      usage(stdout);
      return 0;
    }
  }
  const auto options = parse_args(argc, argv);
  if (!options) {
    usage(stderr);
    return kExitUsage;
  }
  // stdout carries the "serving"/"ready" lines a test harness waits for; logs go to stderr.
  spdlog::set_default_logger(spdlog::stderr_color_mt("coil-sim"));
  spdlog::set_level(options->verbose ? spdlog::level::debug : spdlog::level::info);

  std::optional<coil::config::FacilityConfig> loaded;
  try {
    loaded.emplace(coil::config::load_file(options->config));
  } catch (const coil::config::ConfigError& e) {
    std::cerr << e.what() << '\n';
    return kExitConfig;
  }
  const coil::config::FacilityConfig& config = *loaded;

  // Block the stop signals before any server thread exists, so that every thread inherits
  // the mask and only sigwait() below ever sees them.
  sigset_t stop_signals;
  sigemptyset(&stop_signals);
  sigaddset(&stop_signals, SIGINT);
  sigaddset(&stop_signals, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &stop_signals, nullptr);

  const sim::SimulationSettings settings = config.simulation.value_or(sim::SimulationSettings{});
  std::unique_ptr<sim::SimulatedFacility> facility;
  sim::ServedFacility served;
  std::unique_ptr<sim::Server> backdoor;
  try {
    facility = std::make_unique<sim::SimulatedFacility>(
        settings, sim::SimulatedFacility::true_coil(settings, config.coil.system()));
    std::vector<coil::drivers::MagnetometerConfig> magnetometers;
    for (const auto& m : config.magnetometers) magnetometers.push_back(m.device);
    served = sim::serve(config.current_sources, magnetometers, *facility);
    if (options->backdoor) {
      const auto hp = coil::config::parse_host_port(*options->backdoor);
      if (!hp) {
        std::cerr << "coil-sim: --backdoor expects HOST:PORT, got " << *options->backdoor << '\n';
        return kExitUsage;
      }
      backdoor = sim::make_backdoor({hp->host, hp->port}, *facility, served.source_axes,
                                    served.magnetometer_sensors);
    }
  } catch (const std::invalid_argument& e) {
    spdlog::error("{}: {}", options->config, e.what());
    return kExitConfig;
  } catch (const std::exception& e) {
    spdlog::error("{}", e.what());
    return kExitUnavailable;
  }

  for (const std::string& s : served.skipped) spdlog::info("not served: {}", s);
  for (const auto& s : served.servers) {
    spdlog::info("serving {}", s->describe());
    std::cout << "serving " << s->describe() << '\n';
  }
  if (backdoor) {
    spdlog::info("{}", backdoor->describe());
    std::cout << "serving " << backdoor->describe() << '\n';
  }
  std::cout << "ready" << std::endl;

  int signal = 0;
  sigwait(&stop_signals, &signal);
  spdlog::info("coil-sim: signal {}, stopping", signal);
  if (backdoor) backdoor->stop();
  for (auto& s : served.servers) s->stop();
  return 0;
}
