// One thread per instrument reads samples (a simulated one is sampled on a timer of the control
// thread instead); the control thread keeps their counts and feeds the waiting averages, the
// data log and the subscribers.
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include <boost/asio/any_io_executor.hpp>
#include <boost/asio/async_result.hpp>

#include "coil/daemon/pending.hpp"
#include "coil/daemon/repeated_warning.hpp"
#include "coil/drivers/clock.hpp"
#include "coil/drivers/magnetometer.hpp"

namespace coil::daemon {

struct MagnetometerStatus {
  std::string name;
  bool connected = false;
  std::string identity;
  std::optional<drivers::Sample> last;
  std::uint64_t samples = 0;   ///< delivered by the driver
  std::uint64_t invalid = 0;   ///< of those, flagged invalid
  std::uint64_t overload = 0;  ///< of those, flagged overload
  std::uint64_t lost = 0;      ///< gaps in the driver's sequence numbers
  /// Query slots a polled instrument missed because the read before them ran over.
  std::uint64_t missed_deadlines = 0;
  drivers::IoStats stats;
};

/// Owns a Magnetometer and its reading thread. The thread blocks in the driver and posts
/// every sample and every change of connection to the control executor; everything else
/// happens there: counting, gap detection, the sink (data log, subscribers) and the averages
/// being collected. No sample is dropped here. A polled instrument (query_rate_hz() > 0) is
/// asked on a steady schedule, slot k at start + k/rate: a read that runs over skips the slots
/// it missed (counted) instead of catching up in a burst.
/// A magnetometer whose samples are computed (the simulation: next_sample_due()) has no
/// thread: a timer on the control executor takes each sample when it is due.
class MagnetometerWorker {
 public:
  using Sink = std::function<void(const std::string& name, const drivers::Sample&)>;
  using Samples = std::vector<drivers::Sample>;

  MagnetometerWorker(std::unique_ptr<drivers::Magnetometer> magnetometer,
                     asio::any_io_executor control, drivers::Clock& clock, Sink sink);
  ~MagnetometerWorker();
  MagnetometerWorker(const MagnetometerWorker&) = delete;
  MagnetometerWorker& operator=(const MagnetometerWorker&) = delete;

  const std::string& name() const { return status_.name; }
  void start();
  void stop();

  // Control thread only.
  MagnetometerStatus status() const;
  /// Completes with the samples that arrive from now on, once `valid` of them are valid
  /// (invalid and overloaded ones are included, for the counts), or with Reason::timeout
  /// after `timeout`, or Reason::device_unavailable at once when not connected.
  template <asio::completion_token_for<void(Outcome<Samples>)> Token>
  auto async_collect(std::size_t valid, drivers::Clock::duration timeout, Token&& token) {
    return start_collection(valid, timeout).async_wait(std::forward<Token>(token));
  }
  /// What the reading thread posts (tests on a manual clock call them directly instead).
  void deliver(const drivers::Sample& sample);
  void set_connected(bool connected, std::string identity);

 private:
  struct Collection;
  Pending<Samples> start_collection(std::size_t valid, drivers::Clock::duration timeout);
  void run(std::stop_token stop);
  /// The computed magnetometer's timer: connect (with back-off), then one sample per due time.
  void arm_computed(drivers::Clock::time_point at);
  void take_computed();

  std::unique_ptr<drivers::Magnetometer> magnetometer_;
  asio::any_io_executor control_;
  drivers::Clock& clock_;
  Sink sink_;
  MagnetometerStatus status_;  ///< control thread
  std::vector<std::shared_ptr<Collection>> collections_;  ///< control thread
  std::atomic<std::uint64_t> missed_deadlines_{0};  ///< reading thread writes, control reads
  std::jthread thread_;
  /// Computed magnetometers only (control thread).
  std::optional<drivers::Timer> computed_timer_;
  std::chrono::milliseconds computed_retry_{100};
  RepeatedWarning computed_warning_;
};

}  // namespace coil::daemon
