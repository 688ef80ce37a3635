// The subcommands of coilctl. Each lives in its own source file and registers itself on the
// top-level app through one function declared here; main.cpp calls them all.
#pragma once

#include <CLI/CLI.hpp>

namespace coil::coilctl {

/// Registers `coilctl convert` (offline): coil or sensor axes in any supported form →
/// γ/ξ, U, U⁻¹, deviations, the reciprocal axes and every Table 3 convention, as a table or
/// JSON. Errors in the given axes are thrown as std::invalid_argument from the callback.
void add_convert_command(CLI::App& app);

}  // namespace coil::coilctl
