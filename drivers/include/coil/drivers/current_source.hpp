// The one interface every current-source driver implements.
#pragma once

#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>

#include "coil/drivers/io_stats.hpp"
#include "coil/drivers/result.hpp"

namespace coil::drivers {

/// What one channel of a source reports about itself.
struct ChannelState {
  double setpoint_A = 0.0;             ///< the programmed set-point as read back from the device
  std::optional<double> measured_A;    ///< the output current it measures, if it can
  std::optional<bool> output_on;       ///< output relay state, if the device reports it
  std::uint32_t status = 0;            ///< raw device status word (0 when not mapped)
  std::string fault;                   ///< non-empty while the device reports a latched fault
};

/// A current source with one or more channels (ros2_control-style narrow hardware interface).
///
/// Lifecycle: constructed (no I/O) → connect() (opens the link and identifies the device; it
/// never writes a set-point or switches an output) → set/read calls → disconnect().
/// A driver never turns a comms failure into zeros: every failed call returns an Error, and a
/// lost link makes later calls return Errc::not_connected until a bounded, back-off-spaced
/// reconnect succeeds. After a reconnect the driver re-sends nothing on its own.
///
/// \note All methods but stats() are called from one device thread (libmodbus contexts and
///       serial ports are not thread-safe); stats() may be called from any thread.
class CurrentSource {
 public:
  virtual ~CurrentSource() = default;
  CurrentSource(const CurrentSource&) = delete;
  CurrentSource& operator=(const CurrentSource&) = delete;

  /// The configured device name, used in every message.
  virtual const std::string& name() const = 0;
  virtual std::size_t channel_count() const = 0;

  virtual Result<void> connect() = 0;
  virtual void disconnect() noexcept = 0;

  /// Program the set-point of `channel` in amperes (already limit-checked by the caller).
  virtual Result<void> set_current(std::size_t channel, double amps) = 0;
  /// Read set-point, measured current, output and status of `channel`.
  virtual Result<ChannelState> read_channel(std::size_t channel) = 0;
  /// Switch the output of `channel` on or off.
  virtual Result<void> set_output(std::size_t channel, bool on) = 0;
  /// Program the set-point of `channel` and read the channel back: what a verified set-point
  /// needs, as one exchange where the link can carry both at once (a pipelined Modbus TCP link),
  /// else set_current() then read_channel(). A failed write is the result, with nothing read.
  virtual Result<ChannelState> set_current_and_read(std::size_t channel, double amps) {
    if (auto r = set_current(channel, amps); !r) return r.error();
    return read_channel(channel);
  }

  virtual IoStats stats() const = 0;

  /// The set-point `channel` holds, and reads back, when asked for `amps`: an integer register's
  /// nearest count, a float32's rounding, a step of the configured resolution; `amps` itself
  /// for a source that takes any value (or a value its write will refuse anyway).
  /// \note Thread-safe: it reads only the settings (the controller calls it on its own thread).
  virtual double quantise(std::size_t /*channel*/, double amps) const { return amps; }
  /// The set-point step of `channel` in A; 0 where it is exact or a float's relative rounding.
  /// \note Thread-safe, as quantise().
  virtual double resolution_A(std::size_t /*channel*/) const { return 0.0; }

  /// Whether a call may wait on the device (I/O, or a simulated stall). One that only computes
  /// its answers needs no thread of its own: the daemon runs it on the control thread, which
  /// saves every set-point two thread hand-offs.
  virtual bool blocks() const { return true; }

 protected:
  CurrentSource() = default;
};

}  // namespace coil::drivers
