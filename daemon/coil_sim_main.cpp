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

#include <CLI/CLI.hpp>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include "coil/config/config_error.hpp"
#include "coil/config/load.hpp"
#include "coil/drivers/sim/facility.hpp"
#include "coil/sim_servers/servers.hpp"

namespace {

constexpr int kExitUsage = 64;        // EX_USAGE
constexpr int kExitUnavailable = 69;  // EX_UNAVAILABLE
constexpr int kExitConfig = 78;       // EX_CONFIG

}  // namespace

int main(int argc, char** argv) {
  namespace sim = coil::drivers::sim;
  CLI::App app{"coil-sim: the simulated facility of a coild config, served over Modbus TCP/RTU, "
               "SCPI and the magnetometer line stream"};
  struct {
    std::string config;
    std::optional<std::string> backdoor;
    bool verbose = false;
  } options;
  app.add_option("-c,--config", options.config, "the coild config whose devices to serve")->required();
  app.add_option("--backdoor", options.backdoor,
                 "HOST:PORT of the fault-injection port (JSON lines, e.g. "
                 "{\"source\":0,\"fault\":{\"disconnected\":true}})");
  app.add_flag("-v,--verbose", options.verbose, "debug logging");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    int code = app.exit(e);
    return e.get_exit_code() == 0 ? code : kExitUsage;
  }
  // stdout carries the "serving"/"ready" lines a test harness waits for; logs go to stderr.
  spdlog::set_default_logger(spdlog::stderr_color_mt("coil-sim"));
  spdlog::set_level(options.verbose ? spdlog::level::debug : spdlog::level::info);

  std::optional<coil::config::FacilityConfig> loaded;
  try {
    loaded.emplace(coil::config::load_file(options.config));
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
    if (options.backdoor) {
      const auto hp = coil::config::parse_host_port(*options.backdoor);
      if (!hp) {
        std::cerr << "coil-sim: --backdoor expects HOST:PORT, got " << *options.backdoor << '\n';
        return kExitUsage;
      }
      backdoor = sim::make_backdoor({hp->host, hp->port}, *facility, served.source_axes,
                                    served.magnetometer_sensors);
    }
  } catch (const std::invalid_argument& e) {
    spdlog::error("{}: {}", options.config, e.what());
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
