// What `coilctl sweep` shares with the commands that run a sweep to fit it (`coilctl coil
// calibrate`): following a sweep in coild to its end, and the JSON files they read and write.
#pragma once

#include <nlohmann/json.hpp>
#include <optional>
#include <string>

#include "client.hpp"

namespace coil::coilctl {

/// The JSON document in `path`; throws std::runtime_error when it cannot be read or parsed.
nlohmann::json read_json_file(const std::string& path);

/// Writes `text` to `path`, replacing it; throws std::runtime_error when it cannot.
void write_file(const std::string& path, const std::string& text);

/// Follows sweep `sweep_id` in coild until it ends, with a progress line on stdout unless
/// `quiet`. `client` must be subscribed to the "sweep" topic (else it falls back to polling
/// sweep.status every few seconds). Ctrl-C asks whether to cancel the sweep, detach from it (it
/// keeps running in coild) or keep watching; `detach_on_interrupt` detaches without asking.
/// Returns the sweep's final sweep.status, or nullopt when the user detached.
std::optional<nlohmann::json> follow_sweep(Client& client, const nlohmann::json& sweep_id,
                                           bool detach_on_interrupt, bool quiet);

/// Throws for a sweep whose final status `final_status` is not "done": RpcFailure carrying the
/// daemon's error for a failed sweep, StoppedError (exit 5) for a cancelled one.
void require_done(Client& client, const nlohmann::json& final_status);

}  // namespace coil::coilctl
