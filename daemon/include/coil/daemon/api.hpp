// The JSON-RPC methods of coild (see daemon/API.md), one file per method group in src/api/.
#pragma once

#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <boost/asio/awaitable.hpp>
#include <nlohmann/json.hpp>

#include "coil/config/facility_config.hpp"
#include "coil/daemon/coil_calibration.hpp"
#include "coil/model/coil_fit.hpp"
#include "coil/daemon/control_lease.hpp"
#include "coil/daemon/controller.hpp"
#include "coil/daemon/datalog.hpp"
#include "coil/daemon/events.hpp"
#include "coil/daemon/field_loop.hpp"
#include "coil/daemon/magnetometer_worker.hpp"
#include "coil/daemon/profile.hpp"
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
  ProfileManager& profiles;
  CoilCalibrations& coil_calibrations;
  EventLog& events;
  FieldLoop* loop = nullptr;  ///< when control.loop is configured
};

/// A write's hold on control (ControlLease::require): commit() once the facility accepted the
/// write; destroyed uncommitted (the write was refused, an exception is leaving), a take it
/// made is withdrawn, so a refused write never takes control.
class ControlClaim {
 public:
  ControlClaim(ControlLease& lease, ControlLease::Session session, bool took)
      : lease_(&lease), session_(std::move(session)), took_(took) {}
  ControlClaim(const ControlClaim&) = delete;
  ControlClaim& operator=(const ControlClaim&) = delete;
  ~ControlClaim() {
    if (took_) lease_->withdraw(session_);
  }
  void commit() {
    if (std::exchange(took_, false)) lease_->confirm(session_);
  }

 private:
  ControlLease* lease_;
  ControlLease::Session session_;
  bool took_;
};

/// Registers every method in a Dispatcher and holds the control lease. Handlers run on the
/// control thread (`control`), like the controller they call.
class Api {
 public:
  Api(Facility facility, protocol::Dispatcher& dispatcher, boost::asio::any_io_executor control);

  /// The session went away: a lease of 0 held by it alone ends (policy.on_client_loss applies).
  void session_closed(const protocol::SessionInfo& session);
  /// Called when the holder of control changes.
  void on_control_change(std::function<void()> listener) { lease_.on_change(std::move(listener)); }
  nlohmann::json status_json() const;

 private:
  void add_field_methods(protocol::Dispatcher& d);
  void add_device_methods(protocol::Dispatcher& d);
  void add_log_methods(protocol::Dispatcher& d);
  void add_control_methods(protocol::Dispatcher& d);
  void add_sweep_methods(protocol::Dispatcher& d);
  void add_profile_methods(protocol::Dispatcher& d);
  void add_coil_methods(protocol::Dispatcher& d);
  void add_event_methods(protocol::Dispatcher& d);
  /// calibration.fit of the coils themselves from sweep `sweep_id`; kept with a calibration_id.
  nlohmann::json fit_coil(model::CoilFitMethod method, std::uint64_t sweep_id, int drift_order,
                          bool include_unstable);
  /// Switches the running coil model (no current step), records and audits it.
  nlohmann::json switch_coil(const std::string& action, const std::string& id, const model::CoilSystem& next);

  /// Refuse a write unless `session`'s owner holds control (taking it, provisionally, if
  /// nobody does: commit the claim once the write is accepted).
  [[nodiscard]] ControlClaim require_control(const protocol::SessionContext& session);
  /// "alice@lab (session 3, 127.0.0.1:4711)", for who stopped a run.
  std::string who(const protocol::SessionContext& session) const;
  /// The lease's refusal as an RpcError; a `locked` one carries `data.holder`.
  [[noreturn]] void refuse(const Error& error) const;
  nlohmann::json holder_json() const;
  static ControlLease::Session session_of(const protocol::SessionContext& session);
  /// The configured magnetometer `name`; invalid params at `path` if there is none.
  const config::MagnetometerEntry& magnetometer_entry(const std::string& name, const std::string& path) const;
  MagnetometerWorker& magnetometer(const std::string& name) const;
  /// `count` valid samples of magnetometer `name`, or the timeout / unavailable error.
  boost::asio::awaitable<std::vector<drivers::Sample>> collect(const std::string& name, std::size_t count,
                                                               double timeout_s);
  /// The answer to a write: at once, or (with `wait`) once settled or failed.
  boost::asio::awaitable<nlohmann::json> respond(const SetResult& r, bool wait, double timeout_s);

  Facility facility_;
  /// The slowest axis's τ and dead time coil.identify measured (loop.tune prefers them).
  std::optional<std::pair<double, double>> identified_tau_delay_s_;
  ControlLease lease_;
};

}  // namespace coil::daemon
