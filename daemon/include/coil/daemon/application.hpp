// Application: coild wired together — devices, controller, data log, API server, systemd.
#pragma once

#include <memory>
#include <optional>
#include <string>

#include "coil/config/facility_config.hpp"

namespace coil::daemon {

struct ApplicationOptions {
  /// Overrides api.listen ("HOST:PORT").
  std::optional<std::string> listen;
  /// Overrides api.http_listen ("HOST:PORT"): the dashboard, /ws and /metrics.
  std::optional<std::string> http_listen;
  /// How long start-up waits for every current source to be read before latching it as
  /// unavailable.
  double adopt_timeout_s = 5.0;
};

/// Runs coild until SIGTERM/SIGINT (or stop()). Construction builds everything and adopts the
/// sources; run() serves the API on the calling thread.
class Application {
 public:
  /// Throws config::ConfigError-like std::runtime_error for what the config could not say
  /// (e.g. a listen address that cannot be bound) and std::invalid_argument for a non-loopback
  /// listen address without a token.
  Application(config::FacilityConfig config, ApplicationOptions options);
  ~Application();
  Application(const Application&) = delete;
  Application& operator=(const Application&) = delete;

  /// Serve until a stop signal; follows policy.on_stop, flushes the data log. Returns the exit
  /// status (0 after an orderly stop).
  int run();
  /// Ask run() to return (thread-safe), as SIGTERM does.
  void stop();
  /// The bound API port (for tests that listen on port 0).
  std::uint16_t port() const;
  /// The bound HTTP port; 0 without HTTP.
  std::uint16_t http_port() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace coil::daemon
