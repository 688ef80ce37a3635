// ScpiCurrentSource: a one-channel SCPI current source (Kepco BOP-like) over serial or raw TCP.
#pragma once

#include <chrono>
#include <string>
#include <string_view>

#include "coil/drivers/current_source.hpp"
#include "coil/drivers/line_link.hpp"
#include "coil/drivers/reconnect_backoff.hpp"
#include "coil/drivers/settings.hpp"

namespace coil::drivers {

/// Drivers `scpi-tcp` and `scpi-serial`. connect() sends `identify` (the reply is identity())
/// then `on_connect`; every write is followed by `query_error`, whose non-zero code becomes
/// Errc::device_exception carrying the device's message. A reply that is not a complete number
/// (or 0/1/ON/OFF for the output) is Errc::protocol_error. A reply timeout or I/O error drops
/// the link, because a late reply would otherwise answer the next query; calls then fail fast
/// with Errc::not_connected until the back-off allows one reconnect (which re-identifies and
/// re-sends `on_connect`, never a set-point).
/// \note All methods but stats() on one device thread; stats() from any thread.
class ScpiCurrentSource final : public CurrentSource {
 public:
  /// No I/O.
  ScpiCurrentSource(std::string name, ScpiSettings settings);

  const std::string& name() const override { return name_; }
  std::size_t channel_count() const override { return 1; }
  /// The *IDN? reply of the last successful connect (empty before).
  const std::string& identity() const noexcept { return identity_; }

  Result<void> connect() override;
  void disconnect() noexcept override;

  Result<void> set_current(std::size_t channel, double amps) override;
  Result<ChannelState> read_channel(std::size_t channel) override;
  Result<void> set_output(std::size_t channel, bool on) override;

  IoStats stats() const override { return stats_.snapshot(); }
  /// To the nearest step of ScpiSettings::resolution_A (none when 0).
  double quantise(std::size_t channel, double amps) const override;
  double resolution_A(std::size_t) const override { return settings_.resolution_A; }

 private:
  Result<void> open_and_identify();
  Result<void> ensure_link();
  void lose_link();
  Result<void> check_channel(std::size_t channel) const;
  Result<void> command(const std::string& line);
  Result<std::string> query(const std::string& line);
  Result<void> check_error_queue(const std::string& after);
  Result<double> query_number(const std::string& line);

  std::string name_;
  ScpiSettings settings_;
  std::chrono::milliseconds timeout_;
  LineLink link_;
  ReconnectBackoff backoff_;
  IoStatsRecorder stats_;
  std::string identity_;
};

/// Parse an SCPI numeric reply ("2.71E1", "+1.000E+00", " -0.5 "): the whole trimmed text must
/// be one finite number. \note Thread-safe.
Result<double> parse_scpi_number(std::string_view text);
/// Parse an SCPI boolean reply: "1", "0", "ON", "OFF" (any case, trimmed). \note Thread-safe.
Result<bool> parse_scpi_bool(std::string_view text);
/// Replace every "{A}" in `tmpl` by `amps` printed with "%.9g". \note Thread-safe.
std::string format_scpi_current(std::string_view tmpl, double amps);

}  // namespace coil::drivers
