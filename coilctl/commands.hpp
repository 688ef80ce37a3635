// The subcommands of coilctl. Each lives in its own source file and registers itself on the
// top-level app through one function declared here; main.cpp calls them all.
#pragma once

#include <CLI/CLI.hpp>
#include <memory>

#include "client.hpp"

namespace coil::coilctl {

/// The options every remote subcommand shares, set on the top-level app.
struct GlobalOptions {
  ConnectOptions connect;
  bool json = false;  ///< Print the raw result JSON instead of tables.
};

/// Registers `coilctl convert` (offline): coil or sensor axes in any supported form →
/// γ/ξ, U, U⁻¹, deviations, the reciprocal axes and every Table 3 convention, as a table or
/// JSON. Errors in the given axes are thrown as std::invalid_argument from the callback.
void add_convert_command(CLI::App& app);

/// Registers the commands that talk to coild: status, field, zero, currents, loop, read, watch, log,
/// faults, describe, raw, background, control. They throw ConnectError, TimeoutError or
/// RpcFailure, which main maps to the exit codes.
void add_remote_commands(CLI::App& app, std::shared_ptr<const GlobalOptions> options);

/// Registers `coilctl sweep` (start and follow a thin-shell sweep; status, pause, resume, cancel,
/// result) and `coilctl calibrate FILE` (fit a sweep result; a JSON report or an HTML certificate,
/// and an SVG residual plot).
void add_sweep_commands(CLI::App& app, std::shared_ptr<const GlobalOptions> options);

/// Registers `coilctl coil`: calibrate (a sweep of a scalar or calibrated vector magnetometer,
/// then calibration.fit coil-scalar or coil-vector, with an optional certificate), apply,
/// revert and history of the coil models coild runs with.
void add_coil_commands(CLI::App& app, std::shared_ptr<const GlobalOptions> options);

/// Registers `coilctl profile` (load, generate, list, play and follow, pause, resume, stop,
/// status, result, plot, delete).
void add_profile_commands(CLI::App& app, std::shared_ptr<const GlobalOptions> options);

/// Registers `coilctl events` (event.list; --follow prints each new one) and `events ack ID`.
void add_event_commands(CLI::App& app, std::shared_ptr<const GlobalOptions> options);

}  // namespace coil::coilctl
