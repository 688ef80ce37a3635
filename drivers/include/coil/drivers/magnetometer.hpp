// The one interface every magnetometer driver implements.
#pragma once

#include <array>
#include <chrono>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>

#include "coil/drivers/io_stats.hpp"
#include "coil/drivers/result.hpp"

namespace coil::drivers {

enum class SampleQuality { valid, invalid, overload };
std::string_view to_string(SampleQuality q) noexcept;

/// One reading, timestamped when the driver received it.
struct Sample {
  std::chrono::system_clock::time_point utc;
  std::chrono::steady_clock::time_point monotonic;
  std::array<double, 3> eu{};          ///< raw outputs in engineering units (NaN when invalid)
  std::optional<double> temperature_C;
  SampleQuality quality = SampleQuality::invalid;
  std::uint64_t sequence = 0;          ///< per-driver counter, +1 per sample delivered
};

/// A vector magnetometer delivering a stream of samples.
///
/// read_sample() blocks until the next sample or the timeout. A malformed line or reply is
/// returned as a Sample with quality `invalid` (and counted in stats().errors), never as numbers;
/// a lost link is an Error.
/// \note Called from the magnetometer's own thread; stats() from any thread.
class Magnetometer {
 public:
  virtual ~Magnetometer() = default;
  Magnetometer(const Magnetometer&) = delete;
  Magnetometer& operator=(const Magnetometer&) = delete;

  virtual const std::string& name() const = 0;
  /// Device identity (e.g. the *IDN? reply, or the simulated model), empty until connected.
  virtual std::string identity() const = 0;

  virtual Result<void> connect() = 0;
  virtual void disconnect() noexcept = 0;
  virtual Result<Sample> read_sample(std::chrono::milliseconds timeout) = 0;
  /// How often to ask an instrument that answers queries (each read_sample() sends one), in
  /// Hz; 0 for one that streams at its own rate, whose reader just waits for the next sample.
  virtual double query_rate_hz() const noexcept { return 0.0; }
  /// For a magnetometer whose samples are computed, not waited for (the built-in simulation):
  /// when its next sample is due on the facility's clock. read_sample(0 ms) at or after that
  /// time then never blocks, so the reader may take samples on a timer of an executor it shares
  /// instead of a thread of its own (a thread's wake-up per sample costs more than the sample).
  /// nullopt (every real instrument): read_sample blocks, on a thread.
  virtual std::optional<std::chrono::steady_clock::time_point> next_sample_due() const { return std::nullopt; }

  virtual IoStats stats() const = 0;

 protected:
  Magnetometer() = default;
};

}  // namespace coil::drivers
