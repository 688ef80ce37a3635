// The dashboard's memory of the last minutes: a ring buffer of the facility's state.
#pragma once

#include <boost/asio/any_io_executor.hpp>
#include <cstddef>
#include <functional>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "coil/drivers/clock.hpp"
#include "coil/model/types.hpp"

namespace coil::daemon {

/// The last `span_s` of target, field (eq. 8 of the read-back currents), coil currents and each
/// magnetometer's reading (nT when it has a calibration, else EU), a sample every `period_s` on
/// the control thread, so that a dashboard loaded or reloaded shows the minutes before it, not
/// only what arrives after (GET /history). Control thread only.
class History {
 public:
  struct Magnetometer {
    std::string name;
    bool calibrated = false;  ///< its readings are nT; else EU
  };
  struct Sample {
    std::optional<model::Vec3> target_nT;
    std::optional<model::Vec3> field_nT;
    std::optional<model::Vec3> current_A;
    /// One per magnetometer, in the constructor's order; none before its first valid sample.
    std::vector<std::optional<model::Vec3>> magnetometers;
  };
  using Source = std::function<Sample()>;

  History(drivers::Clock& clock, boost::asio::any_io_executor executor,
          std::vector<Magnetometer> magnetometers, double period_s, double span_s, Source source);

  /// Samples now and every period after, on the clock's schedule (no drift: the rate holds).
  void start();
  void stop();

  std::size_t size() const { return count_; }
  /// `{period_s, span_s, t[] (Unix s), target_nT[], field_nT[], current_A[], magnetometers:
  /// [{name, unit ("nT" or "EU"), values[]}]}`, oldest first; a value is [x, y, z] or null.
  nlohmann::json to_json() const;

 private:
  struct Entry {
    double t_unix_s = 0.0;
    Sample sample;
  };
  void take();
  void arm();

  drivers::Clock& clock_;
  drivers::Timer timer_;
  std::vector<Magnetometer> magnetometers_;
  drivers::Clock::duration period_;
  double period_s_;
  double span_s_;
  Source source_;
  std::vector<Entry> ring_;
  std::size_t next_ = 0;   ///< where the next sample goes
  std::size_t count_ = 0;  ///< samples held, up to ring_.size()
  drivers::Clock::time_point due_;
  bool running_ = false;
};

}  // namespace coil::daemon
