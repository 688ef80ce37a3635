// One thread per magnetometer: reads samples continuously and hands each one on.
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "coil/drivers/magnetometer.hpp"

namespace coil::daemon {

/// Collects the next `wanted` samples of one magnetometer for a caller that waits for them.
struct SampleCollection {
  std::size_t wanted = 0;
  std::mutex mutex;
  std::vector<drivers::Sample> samples;
  bool done = false;
};

struct MagnetometerSnapshot {
  bool connected = false;
  std::string identity;
  std::optional<drivers::Sample> last;
  std::uint64_t samples = 0;   ///< delivered by the driver
  std::uint64_t invalid = 0;   ///< of those, flagged invalid
  std::uint64_t overload = 0;  ///< of those, flagged overload
  std::uint64_t lost = 0;      ///< gaps in the driver's sequence numbers
  drivers::IoStats stats;
};

/// Owns a Magnetometer and its reading thread. Every sample goes to the sink (the data log and
/// the subscribers) and to every pending collection; none is dropped here, and gaps in the
/// driver's sequence are counted. Thread-safe.
class MagnetometerWorker {
 public:
  using Sink = std::function<void(const std::string& name, const drivers::Sample&)>;

  MagnetometerWorker(std::unique_ptr<drivers::Magnetometer> magnetometer, Sink sink);
  ~MagnetometerWorker();
  MagnetometerWorker(const MagnetometerWorker&) = delete;
  MagnetometerWorker& operator=(const MagnetometerWorker&) = delete;

  const std::string& name() const { return name_; }

  /// Start collecting the next `count` samples (count ≥ 1).
  std::shared_ptr<SampleCollection> collect(std::size_t count);
  void cancel(const std::shared_ptr<SampleCollection>& collection);

  MagnetometerSnapshot snapshot() const;
  void stop();

 private:
  void run(std::stop_token stop);
  void deliver(const drivers::Sample& sample);

  std::unique_ptr<drivers::Magnetometer> magnetometer_;
  const std::string name_;
  Sink sink_;
  mutable std::mutex mutex_;
  MagnetometerSnapshot snapshot_;
  std::vector<std::shared_ptr<SampleCollection>> collections_;
  std::jthread thread_;
};

}  // namespace coil::daemon
