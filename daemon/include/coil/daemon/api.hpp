// The JSON-RPC methods of coild (see docs in daemon/API.md).
#pragma once

#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <vector>

#include <boost/asio/io_context.hpp>
#include <nlohmann/json.hpp>

#include "coil/config/facility_config.hpp"
#include "coil/daemon/controller.hpp"
#include "coil/daemon/datalog.hpp"
#include "coil/daemon/magnetometer_worker.hpp"
#include "coil/daemon/sweep.hpp"
#include "coil/protocol/dispatcher.hpp"
#include "coil/protocol/params.hpp"
#include "coil/protocol/session.hpp"

namespace coil::daemon {

/// The parts of the running facility the API works on (borrowed).
struct Facility {
  const config::FacilityConfig& config;
  Controller& controller;
  std::vector<std::unique_ptr<MagnetometerWorker>>& magnetometers;
  DataLog& log;
  SweepManager& sweeps;
};

/// Samples averaged for magnetometer.read, background.measure and sweeps.
struct Average {
  std::size_t count = 0;  ///< valid samples in the mean
  std::size_t invalid = 0;
  std::size_t overload = 0;
  model::Vec3 eu_mean = model::Vec3::Zero();
  model::Vec3 eu_std = model::Vec3::Zero();
  std::optional<double> temperature_C;
  std::optional<model::Vec3> field_mean_nT;  ///< through the magnetometer's calibration
  std::optional<model::Vec3> field_std_nT;
  std::chrono::system_clock::time_point first, last;
};

/// Mean and standard deviation of the valid samples (and the calibrated field if `cal`).
Average average(const std::vector<drivers::Sample>& samples,
                const std::optional<model::SensorResponse>& cal);
nlohmann::json to_json(const Average& a);
nlohmann::json to_json(const Fault& f);
nlohmann::json vec_json(const model::Vec3& v);
nlohmann::json sweep_progress_json(const SweepProgress& s);

/// Registers every method in a Dispatcher and holds the control lock.
/// Handlers run on the io thread; the lock state is guarded for the close callback.
class Api {
 public:
  Api(Facility facility, protocol::Dispatcher& dispatcher);

  /// The session went away: release its control, apply policy.on_client_loss.
  void session_closed(const protocol::SessionInfo& session);
  nlohmann::json status_json() const;

  /// Refuse a write unless `session` holds control (taking it if nobody does).
  void require_control(const protocol::SessionContext& session);
  /// Wait (without blocking the io thread) for `count` samples of magnetometer `name`.
  boost::asio::awaitable<std::vector<drivers::Sample>> collect(const std::string& name,
                                                               std::size_t count,
                                                               double timeout_s);
  const config::MagnetometerEntry& magnetometer_entry(const std::string& name) const;
  Facility& facility() { return facility_; }

 private:
  void add_methods(protocol::Dispatcher& d);
  void add_sweep_methods(protocol::Dispatcher& d);
  /// `wait` and `timeout_s` of field.set, field.zero and currents.set.
  struct WaitParams {
    bool wait = false;
    double timeout_s = 60.0;
  };
  static WaitParams read_wait(protocol::Params& p);
  /// The answer to a write: at once, or (with wait) once settled or failed.
  boost::asio::awaitable<nlohmann::json> respond(const SetResult& r, WaitParams w);
  boost::asio::awaitable<nlohmann::json> wait_settled(const SetResult& r, double timeout_s);

  Facility facility_;
  mutable std::mutex mutex_;
  std::optional<protocol::SessionInfo> holder_;
};

}  // namespace coil::daemon
