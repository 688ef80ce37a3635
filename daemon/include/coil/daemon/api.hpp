// The JSON-RPC methods of coild (see daemon/API.md), one file per method group in src/api/.
#pragma once

#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <boost/asio/awaitable.hpp>
#include <nlohmann/json.hpp>

#include "coil/config/facility_config.hpp"
#include "coil/daemon/controller.hpp"
#include "coil/daemon/datalog.hpp"
#include "coil/daemon/magnetometer_worker.hpp"
#include "coil/daemon/sweep.hpp"
#include "coil/drivers/clock.hpp"
#include "coil/protocol/dispatcher.hpp"
#include "coil/protocol/session.hpp"

namespace coil::daemon {

/// The parts of the running facility the API works on (borrowed).
struct Facility {
  const config::FacilityConfig& config;
  drivers::Clock& clock;
  Controller& controller;
  std::vector<std::unique_ptr<MagnetometerWorker>>& magnetometers;
  DataLog& log;
  SweepManager& sweeps;
};

/// Registers every method in a Dispatcher and holds the control lock. Handlers run on the
/// control thread, like the controller they call.
class Api {
 public:
  Api(Facility facility, protocol::Dispatcher& dispatcher);

  /// The session went away: release its control, apply policy.on_client_loss.
  void session_closed(const protocol::SessionInfo& session);
  nlohmann::json status_json() const;

 private:
  void add_field_methods(protocol::Dispatcher& d);
  void add_device_methods(protocol::Dispatcher& d);
  void add_log_methods(protocol::Dispatcher& d);
  void add_control_methods(protocol::Dispatcher& d);
  void add_sweep_methods(protocol::Dispatcher& d);

  /// Refuse a write unless `session` holds control (taking it if nobody does).
  void require_control(const protocol::SessionContext& session);
  nlohmann::json holder_json() const;
  /// The configured magnetometer `name`; invalid params at `path` if there is none.
  const config::MagnetometerEntry& magnetometer_entry(const std::string& name, const std::string& path) const;
  MagnetometerWorker& magnetometer(const std::string& name) const;
  /// `count` valid samples of magnetometer `name`, or the timeout / unavailable error.
  boost::asio::awaitable<std::vector<drivers::Sample>> collect(const std::string& name, std::size_t count,
                                                               double timeout_s);
  /// The answer to a write: at once, or (with `wait`) once settled or failed.
  boost::asio::awaitable<nlohmann::json> respond(const SetResult& r, bool wait, double timeout_s);

  Facility facility_;
  std::optional<protocol::SessionInfo> holder_;
};

}  // namespace coil::daemon
