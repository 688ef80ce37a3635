// Coil calibrations and their history, under data_dir.
#include "coil/daemon/coil_calibration.hpp"

#include <fstream>
#include <stdexcept>
#include <system_error>

#include <fmt/chrono.h>
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include "coil/daemon/json.hpp"
#include "coil/model/triad.hpp"

namespace coil::daemon {

using nlohmann::json;

namespace {

json vec3(const model::Vec3& v) { return json::array({v[0], v[1], v[2]}); }

model::Vec3 vec3_at(const json& j, const char* key) {
  const auto it = j.find(key);
  if (it == j.end() || !it->is_array() || it->size() != 3) throw std::runtime_error(fmt::format("'{}' is not 3 numbers", key));
  return {(*it)[0].get<double>(), (*it)[1].get<double>(), (*it)[2].get<double>()};
}

std::string compact_utc(std::chrono::system_clock::time_point t) {
  return fmt::format("{:%Y%m%dT%H%M%SZ}", std::chrono::floor<std::chrono::seconds>(t));
}

json change_json(const CoilChange& c) {
  json j{{"version", c.version},
         {"action", c.action},
         {"calibration_id", c.calibration_id},
         {"at", iso_time(c.at)},
         {"previous", to_json(c.previous)},
         {"coil", to_json(c.next)}};
  if (!c.details.is_null()) j["details"] = c.details;
  return j;
}

}  // namespace

json to_json(const model::CoilSystem& coil) {
  const auto& t = coil.triad();
  const model::Mat3& u = t.axes();
  return json{{"scale_nT_per_A", vec3(coil.scale_nT_per_A())},
              {"axes", {{"convention", "merayo2000"}, {"gamma1", t.gamma1()}, {"xi1", t.xi1()}, {"xi2", t.xi2()}, {"unit", "rad"}}},
              {"U", json::array({vec3(u.row(0)), vec3(u.row(1)), vec3(u.row(2))})},
              {"background_nT", vec3(coil.background_nT())}};
}

model::CoilSystem coil_system_from_json(const json& j) {
  const auto& rows = j.at("U");
  model::Mat3 u;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) u(r, c) = rows.at(r).at(c).get<double>();
  }
  return model::CoilSystem(model::Triad::from_axes_matrix(u), vec3_at(j, "scale_nT_per_A"), vec3_at(j, "background_nT"));
}

CoilCalibrations::CoilCalibrations(std::filesystem::path data_dir)
    : dir_(data_dir / "coil-calibrations"), history_file_(data_dir / "coil-history.jsonl") {}

const CoilCalibration& CoilCalibrations::add(std::string method, std::uint64_t sweep_id, model::CoilSystem system,
                                             json result) {
  const auto now = std::chrono::system_clock::now();
  std::error_code ec;
  std::filesystem::create_directories(dir_, ec);
  // Unique across runs: the time, then a counter past any file of the same second.
  std::string id;
  do {
    id = fmt::format("coil-{}-{}", compact_utc(now), next_++);
  } while (std::filesystem::exists(dir_ / (id + ".json")));
  result["calibration_id"] = id;
  CoilCalibration cal{id, std::move(method), sweep_id, now, std::move(system), std::move(result)};
  std::ofstream out(dir_ / (id + ".json"));
  out << json{{"calibration_id", id},
              {"method", cal.method},
              {"sweep_id", sweep_id},
              {"created", iso_time(now)},
              {"coil", to_json(cal.system)},
              {"result", cal.result}}
             .dump(2)
      << '\n';
  if (!out) spdlog::error("coil calibration {}: cannot write {}", id, (dir_ / (id + ".json")).string());
  return fits_.emplace(id, std::move(cal)).first->second;
}

Outcome<const CoilCalibration*> CoilCalibrations::find(const std::string& id) {
  if (auto it = fits_.find(id); it != fits_.end()) return &it->second;
  // Ids are names we made: refuse anything that could leave the directory.
  const bool plain = !id.empty() && id.find_first_not_of("abcdefghijklmnopqrstuvwxyzTZ0123456789-") == std::string::npos;
  const auto file = dir_ / (id + ".json");
  if (plain && std::filesystem::exists(file)) {
    try {
      std::ifstream in(file);
      const json j = json::parse(in);
      CoilCalibration cal{id, j.at("method").get<std::string>(), j.at("sweep_id").get<std::uint64_t>(),
                          std::chrono::system_clock::now(), coil_system_from_json(j.at("coil")), j.at("result")};
      return &fits_.emplace(id, std::move(cal)).first->second;
    } catch (const std::exception& e) {
      Error err = make_error(Reason::invalid_state, fmt::format("calibration file {} is unreadable: {}", file.string(), e.what()));
      return err;
    }
  }
  Error err = make_error(Reason::invalid_argument, fmt::format("no coil calibration '{}'", id));
  err.path = "/params/calibration_id";
  return err;
}

const CoilChange& CoilCalibrations::record(std::string action, std::string calibration_id,
                                           const model::CoilSystem& previous,
                                           const model::CoilSystem& next, nlohmann::json details) {
  CoilChange change{changes_.size() + 1,
                    std::move(action),
                    std::move(calibration_id),
                    std::chrono::system_clock::now(),
                    previous,
                    next,
                    std::move(details)};
  std::error_code ec;
  std::filesystem::create_directories(history_file_.parent_path(), ec);
  std::ofstream out(history_file_, std::ios::app);
  out << change_json(change).dump() << '\n';
  if (!out) spdlog::error("coil history: cannot append to {}", history_file_.string());
  changes_.push_back(std::move(change));
  return changes_.back();
}

Outcome<model::CoilSystem> CoilCalibrations::before(const std::string& calibration_id) const {
  for (auto it = changes_.rbegin(); it != changes_.rend(); ++it) {
    if (it->action == "apply" && it->calibration_id == calibration_id) return it->previous;
  }
  Error err = make_error(Reason::invalid_argument,
                         fmt::format("'{}' has not been applied in this run; coil.history lists what has", calibration_id));
  err.path = "/params/calibration_id";
  return err;
}

std::optional<model::CoilSystem> CoilCalibrations::last_applied() const {
  std::ifstream in(history_file_);
  std::string line, last;
  while (std::getline(in, line)) {
    if (!line.empty()) last = line;
  }
  if (last.empty()) return std::nullopt;
  try {
    return coil_system_from_json(json::parse(last).at("coil"));
  } catch (const std::exception& e) {
    spdlog::error("coil history {}: the last entry is unreadable ({}); keeping the configured coil",
                  history_file_.string(), e.what());
    return std::nullopt;
  }
}

}  // namespace coil::daemon
