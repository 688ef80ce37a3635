// Reading a facility config: from a file, from text, or the built-in simulated facility.
#pragma once

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

#include "coil/config/config_error.hpp"
#include "coil/config/facility_config.hpp"

namespace coil::config {

/// The deepest nesting of objects and arrays a config may have (sim.json needs 5), as the
/// JSON-RPC API bounds its requests.
inline constexpr std::size_t kMaxConfigDepth = 32;

/// Parses and validates the file at `path` (JSON; comments allowed). The source name in
/// messages is the path as given. Throws ConfigError with every problem found, including an
/// unreadable file (path "").
FacilityConfig load_file(const std::filesystem::path& path);

/// Parses and validates `text`; `source_name` prefixes every message. Throws ConfigError with
/// every problem found (a syntax error is one problem, with its line and column).
FacilityConfig parse(std::string_view text, std::string_view source_name);

/// The built-in simulated facility: the content of config/sim.json, embedded at build time.
std::string_view builtin_sim_json() noexcept;

/// parse(builtin_sim_json(), "builtin sim.json"). What coild runs with no --config.
FacilityConfig builtin_sim();

/// The derived description printed by `coild --check-config`: the coil triad (γ, ξ, U, U⁻¹,
/// inter-axis deviations in arcsec, every convention), scales, background, limits, which
/// source channel drives which axis, the magnetometers, the policy and the config hash.
nlohmann::json describe(const FacilityConfig& config);

/// The `coil` part of describe() for `coil` (a running model, e.g. after a coil calibration was
/// applied) with the limits and convention name of `config`.
nlohmann::json describe_coil(const model::CoilSystem& coil, const CoilConfig& config);

/// What each axis's set-point resolves: `setpoint_step_A` (the coil current of one count of the
/// channel that drives it; 0 where it takes any value or a float's rounding) and
/// `field_resolution_nT` (the field of one count at the centre, by eq. 8), with a warning for
/// each axis whose count is coarser than control.readback_tolerance_nT.
struct AxisResolution {
  model::Vec3 setpoint_step_A = model::Vec3::Zero();
  model::Vec3 field_resolution_nT = model::Vec3::Zero();
  std::vector<std::string> warnings;
};
AxisResolution axis_resolution(const FacilityConfig& config, const model::CoilSystem& coil);

/// A parsed "HOST:PORT" (IPv6 hosts in brackets, returned without them).
struct HostPort {
  std::string host;
  std::uint16_t port = 0;
};

/// Parses "HOST:PORT" as `api.listen` and `--listen` take it; nullopt if malformed.
std::optional<HostPort> parse_host_port(std::string_view text);

/// True for "localhost", 127.0.0.0/8 and ::1: addresses that need no api.token.
bool is_loopback_host(std::string_view host);

}  // namespace coil::config
