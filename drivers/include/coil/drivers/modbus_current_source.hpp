// ModbusCurrentSource: a current source behind a Modbus TCP or RTU register map.
#pragma once

#include <chrono>
#include <optional>
#include <string>

#include "coil/drivers/current_source.hpp"
#include "coil/drivers/modbus_codec.hpp"
#include "coil/drivers/modbus_link.hpp"
#include "coil/drivers/reconnect_backoff.hpp"
#include "coil/drivers/settings.hpp"

namespace coil::drivers {

/// Drivers `modbus-tcp` and `modbus-rtu`: one ModbusChannel register map per channel.
///
/// Set-points: 32-bit values are written with one FC16 transaction, 16-bit ones with FC6; an
/// output coil with FC5, an output holding register with FC6/FC16. Reads use FC3 (holding), FC4
/// (input) or FC1 (coil) per the map. A channel's reads, and a set-point's write before them in
/// set_current_and_read(), make one exchange, pipelined on Modbus TCP when `pipeline` is set. A
/// timeout is retried `retries` times; an I/O error drops the link, after which calls fail fast
/// with Errc::not_connected until the back-off allows one reconnect attempt. Nothing is re-sent
/// after a reconnect. Status bits in `status_fault_mask` become ChannelState::fault.
/// \note All methods but stats() on one device thread; stats() from any thread.
class ModbusCurrentSource final : public CurrentSource {
 public:
  /// No I/O. \throws std::invalid_argument for a register map the driver cannot use (no
  ///         channels, a set-point outside the holding table, an output in the input table).
  ModbusCurrentSource(std::string name, ModbusSettings settings);

  const std::string& name() const override { return name_; }
  std::size_t channel_count() const override { return settings_.channels.size(); }

  /// Open the link and read one register to prove the device answers. Writes nothing.
  Result<void> connect() override;
  void disconnect() noexcept override;

  Result<void> set_current(std::size_t channel, double amps) override;
  Result<ChannelState> read_channel(std::size_t channel) override;
  Result<void> set_output(std::size_t channel, bool on) override;
  /// One exchange: the set-point's write and the channel's reads (pipelined if so configured).
  Result<ChannelState> set_current_and_read(std::size_t channel, double amps) override;

  IoStats stats() const override { return stats_.snapshot(); }
  /// Through the set-point register's own encoding.
  double quantise(std::size_t channel, double amps) const override;
  /// |scale| of an integer set-point register; 0 for float32.
  double resolution_A(std::size_t channel) const override;

 private:
  Result<void> open_and_probe();
  Result<void> ensure_link();
  void lose_link();
  Result<void> check_channel(std::size_t channel) const;
  /// `value` in the words of `spec`, or an error naming the device.
  Result<RegisterWords> encode(const RegisterSpec& spec, double value) const;
  /// A coil with FC5; a register as ModbusLink::exchange writes it (pipelined or not).
  Result<void> write_value(const RegisterSpec& spec, double value);
  /// The write (if any) and the reads of `channel`'s state as one transaction, then the state.
  Result<ChannelState> exchange_channel(std::size_t channel,
                                        const std::optional<ModbusWrite>& write);
  /// One Modbus transaction with timing, statistics, retry on timeout and link-loss handling.
  template <class Op>
  Result<void> transact(Op&& op);

  std::string name_;
  ModbusSettings settings_;
  ModbusLink link_;
  ReconnectBackoff backoff_;
  IoStatsRecorder stats_;
};

}  // namespace coil::drivers
