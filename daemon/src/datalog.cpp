// DataLog: CSV rows with a commented metadata header.
#include "coil/daemon/datalog.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstring>
#include <vector>

#include <fmt/chrono.h>
#include <fmt/format.h>
#include <spdlog/spdlog.h>


namespace coil::daemon {

namespace {

constexpr std::size_t kMaxQueuedRows = 1'000'000;

constexpr const char* kColumns =
    "utc_us,mono_s,magnetometer,sequence,quality,eu_x,eu_y,eu_z,temperature_C,"
    "Bcal_x_nT,Bcal_y_nT,Bcal_z_nT,target_x_nT,target_y_nT,target_z_nT,"
    "commanded_x_A,commanded_y_A,commanded_z_A,readback_x_A,readback_y_A,readback_z_A,"
    "field_x_nT,field_y_nT,field_z_nT,sweep_point,loop_mode,loop_state,"
    "correction_x_nT,correction_y_nT,correction_z_nT,profile_id,profile_index,total_nT,"
    "profile_t_scheduled_s,profile_t_applied_s";

void append3(std::string& out, const std::optional<std::array<double, 3>>& v) {
  for (int i = 0; i < 3; ++i) {
    out += ',';
    if (v) fmt::format_to(std::back_inserter(out), "{:.10g}", (*v)[i]);
  }
}

}  // namespace

std::optional<std::string> check_log_name(const std::string& name) {
  if (name.empty() || name.size() > 128) return "the name must have 1 to 128 characters";
  if (name.front() == '.') return "the name may not start with '.'";
  for (char c : name) {
    bool ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') ||
              c == '.' || c == '_' || c == '-';
    if (!ok) return "allowed characters are letters, digits, '.', '_' and '-' (no path)";
  }
  return std::nullopt;
}

DataLog::DataLog(std::filesystem::path data_dir, std::string metadata, drivers::Clock& clock,
                 std::chrono::milliseconds flush_interval)
    : data_dir_(std::move(data_dir)),
      metadata_(std::move(metadata)),
      clock_(clock),
      flush_interval_(flush_interval) {
  thread_ = std::jthread([this](std::stop_token stop) { run(stop); });
}

DataLog::~DataLog() {
  thread_.request_stop();
  wake_.notify_all();
  if (thread_.joinable()) thread_.join();
  std::lock_guard lock(mutex_);
  close_file();
}

Outcome<std::filesystem::path> DataLog::start(const std::optional<std::string>& name) {
  std::lock_guard lock(mutex_);
  if (file_) {
    return make_error(Reason::invalid_state,
                      fmt::format("a log is already open: {}", status_.path.filename().string()));
  }
  const std::time_t now = std::chrono::system_clock::to_time_t(clock_.utc());
  std::string file_name;
  if (name) {
    if (auto why = check_log_name(*name)) {
      // The name itself is not echoed: it may be long or not even valid UTF-8.
      Error e = make_error(Reason::invalid_argument, fmt::format("bad log name: {}", *why));
      e.path = "/params/name";
      return e;
    }
    file_name = *name;
  } else {
    file_name = fmt::format("coild-{:%Y%m%dT%H%M%SZ}", fmt::gmtime(now));
  }
  if (!file_name.ends_with(".csv")) file_name += ".csv";
  std::error_code ec;
  std::filesystem::create_directories(data_dir_, ec);
  auto path = data_dir_ / file_name;
  // O_EXCL: a log never overwrites an earlier one.
  int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
  if (fd < 0) {
    int err = errno;
    Error e = make_error(err == EEXIST ? Reason::invalid_argument : Reason::invalid_state,
                         err == EEXIST ? fmt::format("log {} exists already", file_name)
                                       : fmt::format("cannot create {}: {}", path.string(), std::strerror(err)));
    if (err == EEXIST) e.path = "/params/name";
    return e;
  }
  file_ = ::fdopen(fd, "w");
  std::string header = metadata_ + notes_;
  fmt::format_to(std::back_inserter(header), "# started: {:%Y-%m-%dT%H:%M:%SZ}\n{}\n",
                 fmt::gmtime(now), kColumns);
  std::fputs(header.c_str(), file_);
  std::fflush(file_);
  status_ = LogStatus{true, path, 0, 0};
  spdlog::info("data log started: {}", path.string());
  return path;
}

Outcome<LogStatus> DataLog::stop() {
  std::unique_lock lock(mutex_);
  if (!file_) return make_error(Reason::invalid_state, "no log is open");
  wake_.notify_all();
  drained_.wait(lock, [&] { return queue_.empty() && !writing_; });
  close_file();
  LogStatus s = status_;
  status_.active = false;
  spdlog::info("data log stopped: {} ({} rows)", s.path.string(), s.rows);
  s.active = false;
  return s;
}

void DataLog::close_file() {
  if (!file_) return;
  std::fflush(file_);
  ::fsync(::fileno(file_));
  std::fclose(file_);
  file_ = nullptr;
}

LogStatus DataLog::status() const {
  std::lock_guard lock(mutex_);
  return status_;
}

void DataLog::push(LogRow row) {
  std::lock_guard lock(mutex_);
  if (!file_) return;
  if (queue_.size() >= kMaxQueuedRows) {
    ++status_.dropped;
    return;
  }
  queue_.push_back(std::move(row));
  wake_.notify_one();
}

void DataLog::annotate(const std::string& text) {
  std::lock_guard lock(mutex_);
  notes_ += "# " + text + "\n";
  if (!file_) return;
  LogRow row;
  row.audit = text;
  queue_.push_back(std::move(row));
  wake_.notify_one();
}

void DataLog::write_row(const LogRow& row) {
  if (!row.audit.empty()) {
    std::fputs(("# audit: " + row.audit + "\n").c_str(), file_);
    return;
  }
  const auto& s = row.sample;
  std::string line;
  line.reserve(400);
  auto utc_us = std::chrono::duration_cast<std::chrono::microseconds>(s.utc.time_since_epoch());
  double mono = std::chrono::duration<double>(s.monotonic.time_since_epoch()).count();
  if (row.profile_record) {
    fmt::format_to(std::back_inserter(line), "{},{:.6f},,,,,,,", utc_us.count(), mono);
  } else {
    fmt::format_to(std::back_inserter(line), "{},{:.6f},{},{},{}", utc_us.count(), mono, row.magnetometer,
                   s.sequence, drivers::to_string(s.quality));
    for (double v : s.eu) {
      line += ',';
      if (std::isfinite(v)) fmt::format_to(std::back_inserter(line), "{:.10g}", v);
    }
    line += ',';
    if (s.temperature_C) fmt::format_to(std::back_inserter(line), "{:.6g}", *s.temperature_C);
  }
  append3(line, row.calibrated_nT);
  append3(line, row.target_nT);
  append3(line, row.commanded_A);
  append3(line, row.readback_A);
  append3(line, row.field_nT);
  line += ',';
  if (row.sweep_point) line += std::to_string(*row.sweep_point);
  fmt::format_to(std::back_inserter(line), ",{},{}", row.loop_mode, row.loop_state);
  append3(line, row.correction_nT);
  line += ',';
  if (row.profile_point) fmt::format_to(std::back_inserter(line), "{},{}", row.profile_point->first, row.profile_point->second);
  else line += ',';
  line += ',';
  if (row.total_nT) fmt::format_to(std::back_inserter(line), "{:.10g}", *row.total_nT);
  if (row.profile_record) {
    fmt::format_to(std::back_inserter(line), ",{:.9f},{:.9f}", row.profile_record->t_scheduled_s,
                   row.profile_record->t_applied_s);
  } else {
    line += ",,";
  }
  line += '\n';
  std::fputs(line.c_str(), file_);
}

void DataLog::run(std::stop_token stop) {
  auto last_flush = std::chrono::steady_clock::now();
  std::vector<LogRow> batch;
  std::unique_lock lock(mutex_);
  while (!stop.stop_requested()) {
    wake_.wait_for(lock, flush_interval_ / 2, [&] { return !queue_.empty() || stop.stop_requested(); });
    batch.assign(std::make_move_iterator(queue_.begin()), std::make_move_iterator(queue_.end()));
    queue_.clear();
    writing_ = true;
    std::FILE* file = file_;
    // The file cannot close while `writing_` is set (stop() waits), so write without the lock.
    lock.unlock();
    if (file) {
      for (const auto& row : batch) write_row(row);
      auto now = std::chrono::steady_clock::now();
      if (now - last_flush >= flush_interval_) {
        std::fflush(file);
        last_flush = now;
      }
    }
    lock.lock();
    if (file) status_.rows += batch.size();
    writing_ = false;
    batch.clear();
    drained_.notify_all();
  }
}

}  // namespace coil::daemon
