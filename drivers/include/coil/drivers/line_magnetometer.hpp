// LineMagnetometer: a magnetometer that sends ASCII lines (streaming or SCPI query mode).
#pragma once

#include <array>
#include <chrono>
#include <cstdint>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>

#include "coil/drivers/line_link.hpp"
#include "coil/drivers/magnetometer.hpp"
#include "coil/drivers/reconnect_backoff.hpp"
#include "coil/drivers/settings.hpp"

namespace coil::drivers {

/// Result of parsing one line: quality valid/overload with numbers, or invalid with NaN and why.
struct ParsedLine {
  std::array<double, 3> eu{};
  std::optional<double> temperature_C;
  SampleQuality quality = SampleQuality::invalid;
  std::string problem;  ///< why the line is invalid; empty otherwise
};

/// Parse `line` per `settings` (separator, column mapping and count, scales, range). Every
/// mapped field must be one complete finite number (std::from_chars over the whole trimmed
/// field); anything else makes the line invalid with NaN outputs. \note Thread-safe (pure).
ParsedLine parse_magnetometer_line(std::string_view line, const LineMagnetometerSettings& settings);

/// Drivers `stream-tcp`, `stream-serial` (the instrument streams lines) and `scpi-tcp`,
/// `scpi-serial` (`query` is sent per sample, `identify` on connect).
///
/// A malformed line is a Sample of quality invalid (NaN EU), counted in stats().errors; a
/// timeout is Errc::timeout; a lost link is Errc::io_error, then Errc::not_connected until the
/// back-off allows a reconnect. On a serial stream the first line after opening is dropped,
/// because the port may have been opened in the middle of it.
/// \note All methods but stats() and identity() on the magnetometer's thread; those two from any.
class LineMagnetometer final : public Magnetometer {
 public:
  /// No I/O. \throws std::invalid_argument for an empty separator or a negative column.
  LineMagnetometer(std::string name, LineMagnetometerSettings settings);

  const std::string& name() const override { return name_; }
  std::string identity() const override;

  Result<void> connect() override;
  void disconnect() noexcept override;
  Result<Sample> read_sample(std::chrono::milliseconds timeout) override;
  double query_rate_hz() const noexcept override { return query_mode() ? settings_.rate_hz : 0.0; }

  IoStats stats() const override { return stats_.snapshot(); }

 private:
  bool query_mode() const noexcept { return !settings_.query.empty(); }
  Result<void> open_link(std::chrono::milliseconds timeout);
  Result<void> ensure_link(std::chrono::milliseconds timeout);
  void lose_link();

  std::string name_;
  LineMagnetometerSettings settings_;
  LineLink link_;
  ReconnectBackoff backoff_;
  IoStatsRecorder stats_;
  mutable std::mutex identity_mutex_;
  std::string identity_;
  std::uint64_t sequence_ = 0;
  bool drop_partial_line_ = false;
};

}  // namespace coil::drivers
