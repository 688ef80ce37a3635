// The JSON encoders of the daemon's values: the API's results and notifications and the sweep
// result files are all written through these.
#pragma once

#include <chrono>
#include <optional>
#include <string>

#include <nlohmann/json.hpp>

#include "coil/daemon/controller.hpp"
#include "coil/daemon/events.hpp"
#include "coil/daemon/field_loop.hpp"
#include "coil/daemon/profile.hpp"
#include "coil/daemon/readings.hpp"
#include "coil/daemon/sweep.hpp"
#include "coil/drivers/io_stats.hpp"

namespace coil::daemon {

nlohmann::json vec_json(const Vec3& v);
nlohmann::json optional_vec(const std::optional<Vec3>& v);
/// "2026-12-15T13:02:12.123456Z"
std::string iso_time(std::chrono::system_clock::time_point t);
/// The time iso_time wrote ("2026-12-13T05:24:35.396432Z", fraction optional); nothing else.
std::optional<std::chrono::system_clock::time_point> parse_iso_time(const std::string& text);

nlohmann::json to_json(const Average& a);
/// {id, time, severity, source, code?, message, acknowledged_by?, acknowledged_at?}
nlohmann::json to_json(const Event& e);
nlohmann::json to_json(const Fault& f);
nlohmann::json to_json(const LoopStatus& s, const LoopLatency& latency);
nlohmann::json to_json(const ProfileInfo& p);
nlohmann::json to_json(const ProfileStatus& s);
nlohmann::json to_json(const ProfileRecord& r);
nlohmann::json to_json(const ProfileResult& r);
nlohmann::json to_json(const SetResult& r, bool settled);
nlohmann::json to_json(const drivers::IoStats& s);
nlohmann::json to_json(const SweepPoint& p);
nlohmann::json to_json(const SweepProgress& p);
nlohmann::json to_json(const SweepResult& r);
/// A `readings` notification: one sample, with the calibrated field when there is one.
nlohmann::json reading_json(const std::string& name, const drivers::Sample& s,
                            const std::optional<Vec3>& calibrated);

}  // namespace coil::daemon
