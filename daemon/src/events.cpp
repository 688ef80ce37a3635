// EventLog: the event list, kept in memory and in DATA_DIR/events.jsonl.
#include "coil/daemon/events.hpp"

#include <algorithm>
#include <fstream>

#include <fmt/format.h>
#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include "coil/daemon/json.hpp"

namespace coil::daemon {

using nlohmann::json;

namespace {

constexpr std::array<std::string_view, 3> kSeverities{"info", "minor", "major"};

std::optional<Severity> severity_of(std::string_view name) {
  for (std::size_t i = 0; i < kSeverities.size(); ++i) {
    if (kSeverities[i] == name) return static_cast<Severity>(i);
  }
  return std::nullopt;
}

}  // namespace

std::string_view to_string(Severity s) noexcept { return kSeverities[static_cast<std::size_t>(s)]; }

EventLog::EventLog(std::filesystem::path file, drivers::Clock& clock)
    : file_(std::move(file)), clock_(clock) {
  load();
}

void EventLog::on_event(Listener listener) {
  std::lock_guard lock(mutex_);
  listener_ = std::move(listener);
}

void EventLog::load() {
  std::ifstream in(file_);
  std::string line;
  std::size_t unreadable = 0;
  while (std::getline(in, line)) {
    if (line.empty()) continue;
    const json j = json::parse(line, nullptr, false);
    if (!j.is_object()) {
      ++unreadable;  // a line torn by a crash, most likely the last one
      continue;
    }
    if (j.contains("ack")) {
      const auto id = j.value("ack", std::uint64_t{0});
      for (auto& e : events_) {
        if (e.id == id && !e.acknowledged_by) {
          e.acknowledged_by = j.value("by", std::string());
          e.acknowledged_at = parse_iso_time(j.value("time", std::string()));
        }
      }
      continue;
    }
    const auto severity = severity_of(j.value("severity", std::string()));
    const auto time = parse_iso_time(j.value("time", std::string()));
    if (!severity || !time || !j.contains("id") || !j["id"].is_number_unsigned()) {
      ++unreadable;
      continue;
    }
    Event e;
    e.id = j["id"].get<std::uint64_t>();
    e.time = *time;
    e.severity = *severity;
    e.source = j.value("source", std::string());
    if (j.contains("code") && j["code"].is_string()) e.code = j["code"].get<std::string>();
    e.message = j.value("message", std::string());
    next_id_ = std::max(next_id_, e.id + 1);
    ++totals_[static_cast<std::size_t>(e.severity)];
    events_.push_back(std::move(e));
    if (events_.size() > kKept) events_.pop_front();
  }
  if (unreadable > 0) {
    spdlog::warn("events {}: {} unreadable lines skipped", file_.string(), unreadable);
  }
}

void EventLog::append(const std::string& line) {
  std::error_code ec;
  std::filesystem::create_directories(file_.parent_path(), ec);
  std::ofstream out(file_, std::ios::app);
  out << line << '\n';
  // The list in memory is complete either way; only the copy that outlives a restart is not.
  if (!out.flush())
    spdlog::error("events {}: cannot append: the event list will not survive a restart",
                  file_.string());
}

std::uint64_t EventLog::post(Severity severity, std::string source, std::optional<std::string> code,
                             std::string message) {
  Event e;
  Listener listener;
  {
    std::lock_guard lock(mutex_);
    e.id = next_id_++;
    e.time = clock_.utc();
    e.severity = severity;
    e.source = std::move(source);
    e.code = std::move(code);
    e.message = std::move(message);
    json line = to_json(e);
    append(line.dump(-1, ' ', false, json::error_handler_t::replace));
    ++totals_[static_cast<std::size_t>(severity)];
    events_.push_back(e);
    if (events_.size() > kKept) events_.pop_front();
    listener = listener_;
  }
  if (listener) listener(e);
  return e.id;
}

std::vector<Event> EventLog::list(std::optional<std::uint64_t> since, std::size_t limit) const {
  std::lock_guard lock(mutex_);
  std::vector<Event> out;
  for (const auto& e : events_) {
    if (since && e.id <= *since) continue;
    if (out.size() >= limit) break;
    out.push_back(e);
  }
  return out;
}

Outcome<Event> EventLog::ack(std::uint64_t id, std::string by) {
  Event acknowledged;
  Listener listener;
  {
    std::lock_guard lock(mutex_);
    auto it =
        std::find_if(events_.begin(), events_.end(), [id](const Event& e) { return e.id == id; });
    if (it == events_.end()) {
      Error err =
          make_error(Reason::invalid_argument,
                     fmt::format("no event {} (event.list lists the {} latest)", id, kKept));
      err.path = "/params/id";
      return err;
    }
    if (it->acknowledged_by) return *it;
    it->acknowledged_by = std::move(by);
    it->acknowledged_at = clock_.utc();
    append(json{{"ack", id}, {"by", *it->acknowledged_by}, {"time", iso_time(*it->acknowledged_at)}}
               .dump(-1, ' ', false, json::error_handler_t::replace));
    acknowledged = *it;
    listener = listener_;
  }
  if (listener) listener(acknowledged);
  return acknowledged;
}

std::array<std::uint64_t, 3> EventLog::totals() const {
  std::lock_guard lock(mutex_);
  return totals_;
}

}  // namespace coil::daemon
