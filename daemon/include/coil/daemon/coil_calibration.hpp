// Coil calibrations: fits of the facility's own coils (calibration.fit coil-scalar/coil-vector),
// kept in the daemon and under data_dir, and the history of the ones applied.
#pragma once

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "coil/daemon/error.hpp"
#include "coil/model/coil_system.hpp"

namespace coil::daemon {

/// One fit of the coil system.
struct CoilCalibration {
  std::string id;      ///< "coil-YYYYMMDDTHHMMSSZ-N", unique per data_dir
  std::string method;  ///< "coil-scalar" | "coil-vector"
  std::uint64_t sweep_id = 0;
  std::chrono::system_clock::time_point created;
  model::CoilSystem system;  ///< the fitted coils and background (coil frame)
  nlohmann::json result;     ///< what calibration.fit returned
};

/// A coil model switch by coil.apply or coil.revert.
struct CoilChange {
  std::uint64_t version = 0;           ///< 1, 2, ... in the order applied
  std::string action;                  ///< "apply" | "revert" | "identify" (no model change)
  std::string calibration_id;          ///< applied, or whose application was reverted
  std::chrono::system_clock::time_point at;
  model::CoilSystem previous;          ///< the model before the change, exactly
  model::CoilSystem next;              ///< the model after it
  nlohmann::json details;              ///< what an "identify" measured; null otherwise
};

/// The coil system as JSON: scales, the axes (merayo2000 angles, rad, and U), background.
nlohmann::json to_json(const model::CoilSystem& coil);
/// Reads what to_json wrote (U restored from its matrix); throws std::runtime_error naming the
/// key when it cannot.
model::CoilSystem coil_system_from_json(const nlohmann::json& j);

/// Keeps every fit of this run and finds older ones in `data_dir/coil-calibrations/`; appends
/// each change to `data_dir/coil-history.jsonl`. Control thread only.
class CoilCalibrations {
 public:
  explicit CoilCalibrations(std::filesystem::path data_dir);

  /// Stores the fit (memory and file) under a new id and returns it.
  const CoilCalibration& add(std::string method, std::uint64_t sweep_id, model::CoilSystem system,
                             nlohmann::json result);
  /// The calibration, from memory or its file; Reason::invalid_argument if there is none.
  Outcome<const CoilCalibration*> find(const std::string& id);

  /// Records a switch of the running model (memory and history file), or with `details` a
  /// measurement of it that changes nothing (coil.identify: previous == next).
  const CoilChange& record(std::string action, std::string calibration_id,
                           const model::CoilSystem& previous, const model::CoilSystem& next,
                           nlohmann::json details = nullptr);
  /// The model in effect before `calibration_id` was last applied: what coil.revert restores.
  Outcome<model::CoilSystem> before(const std::string& calibration_id) const;
  /// The changes, oldest first (this run's; earlier runs' are in the history file).
  const std::vector<CoilChange>& changes() const { return changes_; }
  /// The model of the last change in the history file, for coil.load_applied at start.
  std::optional<model::CoilSystem> last_applied() const;

  const std::filesystem::path& history_file() const { return history_file_; }

 private:
  std::filesystem::path dir_;
  std::filesystem::path history_file_;
  std::map<std::string, CoilCalibration> fits_;
  std::vector<CoilChange> changes_;
  std::uint64_t next_ = 1;
};

}  // namespace coil::daemon
