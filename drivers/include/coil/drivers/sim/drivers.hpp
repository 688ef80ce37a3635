// The in-process `simulated` drivers: CurrentSource and Magnetometer on a SimulatedFacility.
#pragma once

#include <memory>

#include "coil/drivers/current_source.hpp"
#include "coil/drivers/magnetometer.hpp"
#include "coil/drivers/settings.hpp"

namespace coil::drivers::sim {

class SimulatedFacility;

/// A current source whose channel c drives coil axis `config.axes[c]` of `facility` (when
/// `config.axes` is empty, the axes of its SimulatedSourceSettings). It behaves as a real device
/// seen through a real driver, including the injected faults of its axes:
/// disconnected → Errc::io_error on the first call after the loss, then Errc::not_connected
/// (a reconnect is counted when the fault clears); stall ≥ sources.response_timeout_s →
/// Errc::timeout after that timeout, a shorter stall only delays; modbus_exception →
/// Errc::device_exception; readback_frozen → writes acknowledged, reads return the old values;
/// status_bits → ChannelState::status and ::fault. A set-point beyond sources.range_A is
/// refused with Errc::device_exception. Waiting uses the facility's clock.
/// `facility` must outlive the driver. Throws std::invalid_argument for an axis outside 0..2.
std::unique_ptr<CurrentSource> make_simulated_current_source(const CurrentSourceConfig& config,
                                                             SimulatedFacility& facility);

/// A magnetometer reading the simulated sensor named by the config's
/// SimulatedMagnetometerSettings::model (when that is empty, by `config.name`). Samples are
/// paced at the sensor's rate_hz on the facility's clock, numbered by a per-driver sequence,
/// quality overload for an over-range or injected overload, Errc::not_connected while
/// disconnected, Errc::timeout when the next sample (or a stall) exceeds the timeout.
/// `facility` must outlive the driver. Throws std::invalid_argument for an unknown sensor name.
std::unique_ptr<Magnetometer> make_simulated_magnetometer(const MagnetometerConfig& config,
                                                          SimulatedFacility& facility);

}  // namespace coil::drivers::sim
