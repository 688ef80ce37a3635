// coild: the coil facility control daemon.
#include <cstdio>
#include <iostream>
#include <optional>
#include <string>

#include <CLI/CLI.hpp>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include "coil/config/load.hpp"
#include "coil/daemon/application.hpp"
#include "coil/daemon/instance_lock.hpp"
#include "coil/daemon/log_format.hpp"
#include "coil/daemon/version.hpp"

namespace {

// sysexits.h EX_CONFIG: systemd's RestartPreventExitStatus keeps a bad config from looping.
constexpr int kExitConfig = 78;
// EX_CANTCREAT: another coild holds the facility; restarting does not free it.
constexpr int kExitLocked = 73;
constexpr int kExitInvalid = 2;

coil::config::FacilityConfig load(const std::string& path) {
  return path.empty() ? coil::config::builtin_sim() : coil::config::load_file(path);
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"coild: control daemon of a three-axis magnetic coil facility"};
  std::string config_path;
  std::string check_path;
  std::optional<std::string> listen;
  std::optional<std::string> http_listen;
  std::string log_level = "info";
  app.add_option("--config", config_path,
                 "facility config (JSON); without it, the built-in simulated facility");
  app.add_option("--check-config", check_path,
                 "validate FILE, print the derived coil description and exit (0 valid, 2 not)");
  app.add_option("--listen", listen, "HOST:PORT to serve the API on (overrides api.listen)");
  app.add_option("--http-listen", http_listen,
                 "HOST:PORT to serve the dashboard, /ws and /metrics on (overrides api.http_listen)");
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error")
      ->check(CLI::IsMember({"trace", "debug", "info", "warn", "error"}));
  app.set_version_flag("--version", coil::daemon::kVersion);
  CLI11_PARSE(app, argc, argv);

  auto sink = std::make_shared<spdlog::sinks::stderr_color_sink_mt>();
  spdlog::set_default_logger(std::make_shared<spdlog::logger>("coild", sink));
  coil::daemon::use_escaped_messages(*spdlog::default_logger());
  spdlog::set_level(spdlog::level::from_str(log_level));

  if (!check_path.empty()) {
    try {
      auto config = coil::config::load_file(check_path);
      const nlohmann::json description = coil::config::describe(config);
      for (const auto& warning : description["warnings"]) {
        std::cerr << "warning: " << warning.get<std::string>() << '\n';
      }
      std::cout << description.dump(2) << '\n';
      return 0;
    } catch (const coil::config::ConfigError& e) {
      std::cerr << e.what() << '\n';
      return kExitInvalid;
    }
  }

  try {
    auto config = load(config_path);
    coil::daemon::ApplicationOptions options;
    options.listen = listen;
    options.http_listen = http_listen;
    coil::daemon::Application application(std::move(config), options);
    return application.run();
  } catch (const coil::config::ConfigError& e) {
    std::cerr << e.what() << '\n';
    return kExitConfig;
  } catch (const coil::daemon::InstanceLockError& e) {
    spdlog::critical("{}", e.what());
    return kExitLocked;
  } catch (const std::invalid_argument& e) {
    spdlog::critical("{}", e.what());
    return kExitConfig;
  } catch (const std::exception& e) {
    spdlog::critical("{}", e.what());
    return 1;
  }
}
