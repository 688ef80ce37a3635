// DataLog: CSV rows with a commented metadata header.
#include "coil/daemon/datalog.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <sys/statvfs.h>
#include <unistd.h>

#include <algorithm>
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

namespace {

/// The header's "# end:" line, padded to its fixed size so that it can be rewritten in place.
std::string end_line(std::string text) {
  std::string line = "# end: " + std::move(text);
  if (line.size() > DataLog::kEndLineBytes - 1) line.resize(DataLog::kEndLineBytes - 1);
  line.resize(DataLog::kEndLineBytes - 1, ' ');
  return line + '\n';
}

constexpr std::string_view kEndOpen = "# end: open";

/// Writes all of `size` bytes unless the writer fails or stops taking them; returns how many
/// went in, and the errno of the failure (0 when all did).
std::pair<std::size_t, int> write_all(const DataLog::Writer& writer, int fd, const char* data,
                                      std::size_t size) {
  std::size_t done = 0;
  while (done < size) {
    const long n = writer(fd, data + done, size - done);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) return {done, errno};
    if (n == 0) return {done, ENOSPC};  // a short write that makes no progress: the disk is full
    done += static_cast<std::size_t>(n);
  }
  return {done, 0};
}

std::string bytes_text(std::uint64_t bytes) {
  if (bytes < 10 * 1024) return fmt::format("{} bytes", bytes);
  if (bytes < 10 * 1024 * 1024) return fmt::format("{} KiB", bytes / 1024);
  return fmt::format("{} MiB", bytes / (1024 * 1024));
}

}  // namespace

DataLog::DataLog(std::filesystem::path data_dir, std::string metadata, drivers::Clock& clock,
                 Writer writer)
    : data_dir_(std::move(data_dir)),
      metadata_(std::move(metadata)),
      clock_(clock),
      writer_(writer ? std::move(writer) : Writer([](int fd, const char* data, std::size_t size) {
        return static_cast<long>(::write(fd, data, size));
      })) {
  repair_open_files();
  thread_ = std::jthread([this](std::stop_token stop) { run(stop); });
}

DataLog::~DataLog() {
  thread_.request_stop();
  wake_.notify_all();
  if (thread_.joinable()) thread_.join();
  std::lock_guard lock(mutex_);
  close_file();
}

void DataLog::repair_open_files() const {
  std::error_code ec;
  for (const auto& entry : std::filesystem::directory_iterator(data_dir_, ec)) {
    if (entry.path().extension() != ".csv" || !entry.is_regular_file(ec)) continue;
    const int fd = ::open(entry.path().c_str(), O_RDWR | O_CLOEXEC);
    if (fd < 0) continue;
    // The "# end:" line is in the header, within its first 64 KiB.
    std::string head(64 * 1024, '\0');
    const ssize_t got = ::pread(fd, head.data(), head.size(), 0);
    head.resize(got > 0 ? static_cast<std::size_t>(got) : 0);
    const auto at = head.find(std::string("\n") + std::string(kEndOpen));
    struct stat st {};
    if (at == std::string::npos || ::fstat(fd, &st) != 0) {
      ::close(fd);
      continue;
    }
    // The last whole row ends at the last '\n'; anything after it is a torn row.
    const auto size = static_cast<std::uint64_t>(st.st_size);
    std::uint64_t whole = size;
    char tail[4096];
    while (whole > 0) {
      const std::uint64_t from = whole > sizeof tail ? whole - sizeof tail : 0;
      const ssize_t n =
          ::pread(fd, tail, static_cast<std::size_t>(whole - from), static_cast<off_t>(from));
      if (n <= 0) break;
      const std::string_view chunk(tail, static_cast<std::size_t>(n));
      if (const auto nl = chunk.rfind('\n'); nl != std::string_view::npos) {
        whole = from + nl + 1;
        break;
      }
      whole = from;
    }
    const std::uint64_t torn = size - whole;
    if (torn > 0 && ::ftruncate(fd, static_cast<off_t>(whole)) != 0) {
      spdlog::error("data log {}: cannot cut its torn last row: {}", entry.path().string(),
                    std::strerror(errno));
      ::close(fd);
      continue;
    }
    const std::string note =
        end_line(fmt::format("not closed (coild stopped without closing it); {} at the next start, "
                             "{:%Y-%m-%dT%H:%M:%SZ}",
                             torn > 0 ? fmt::format("a torn last row of {} bytes cut", torn)
                                      : std::string("no torn row"),
                             fmt::gmtime(std::chrono::system_clock::to_time_t(clock_.utc()))));
    (void)::pwrite(fd, note.data(), note.size(), static_cast<off_t>(at + 1));
    ::fsync(fd);
    ::close(fd);
    spdlog::warn(
        "data log {} was not closed (coild stopped without closing it){}", entry.path().string(),
        torn > 0 ? fmt::format("; cut its torn last row of {} bytes", torn) : std::string());
  }
}

Outcome<std::filesystem::path> DataLog::start(const std::optional<std::string>& name) {
  std::lock_guard lock(mutex_);
  if (fd_ >= 0) {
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
  std::string header = metadata_ + notes_;
  fmt::format_to(std::back_inserter(header), "# started: {:%Y-%m-%dT%H:%M:%SZ}\n",
                 fmt::gmtime(now));
  const std::uint64_t end_offset = header.size();
  header += end_line("open");
  header += kColumns;
  header += '\n';
  // A log that cannot take its header and one row would only ever drop rows: refused up front.
  constexpr std::uint64_t kRowRoom = 4096;
  if (struct statvfs fs{}; ::statvfs(data_dir_.c_str(), &fs) == 0) {
    const std::uint64_t free_bytes = static_cast<std::uint64_t>(fs.f_bavail) * fs.f_frsize;
    if (free_bytes < header.size() + kRowRoom) {
      return make_error(
          Reason::invalid_state,
          fmt::format("{} has {} free; a log needs {} for its header and a row", data_dir_.string(),
                      bytes_text(free_bytes), bytes_text(header.size() + kRowRoom)));
    }
  }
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
  if (auto [n, err] = write_all(writer_, fd, header.data(), header.size()); err != 0) {
    ::close(fd);
    ::unlink(path.c_str());
    return make_error(Reason::invalid_state, fmt::format("cannot write the header of {}: {}",
                                                         path.string(), std::strerror(err)));
  }
  fd_ = fd;
  size_ = header.size();
  end_offset_ = end_offset;
  failing_ = false;
  status_ = LogStatus{true, path, 0, 0, {}};
  spdlog::info("data log started: {}", path.string());
  return path;
}

Outcome<LogStatus> DataLog::stop() {
  std::unique_lock lock(mutex_);
  if (fd_ < 0) return make_error(Reason::invalid_state, "no log is open");
  wake_.notify_all();
  drained_.wait(lock, [&] { return queue_.empty() && !writing_; });
  const std::string end = end_line(
      fmt::format("stopped {:%Y-%m-%dT%H:%M:%SZ}, {} rows, {} dropped{}",
                  fmt::gmtime(std::chrono::system_clock::to_time_t(clock_.utc())), status_.rows,
                  status_.dropped,
                  status_.error.empty() ? std::string() : "; last write error: " + status_.error));
  (void)::pwrite(fd_, end.data(), end.size(), static_cast<off_t>(end_offset_));
  close_file();
  LogStatus s = status_;
  status_.active = false;
  if (s.dropped > 0) {
    spdlog::error("data log stopped: {} ({} rows, {} dropped{})", s.path.string(), s.rows,
                  s.dropped, s.error.empty() ? std::string() : ": " + s.error);
  } else {
    spdlog::info("data log stopped: {} ({} rows)", s.path.string(), s.rows);
  }
  s.active = false;
  return s;
}

void DataLog::close_file() {
  if (fd_ < 0) return;
  ::fsync(fd_);
  ::close(fd_);
  fd_ = -1;
}

LogStatus DataLog::status() const {
  std::lock_guard lock(mutex_);
  return status_;
}

void DataLog::push(LogRow row) {
  std::lock_guard lock(mutex_);
  if (fd_ < 0) return;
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
  if (fd_ < 0) return;
  LogRow row;
  row.audit = text;
  queue_.push_back(std::move(row));
  wake_.notify_one();
}

namespace {

void format_row(const LogRow& row, std::string& line) {
  if (!row.audit.empty()) {
    line += "# audit: " + row.audit + "\n";
    return;
  }
  const auto& s = row.sample;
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
}

}  // namespace

void DataLog::write_batch(int fd, const std::vector<LogRow>& batch) {
  std::string text;
  text.reserve(batch.size() * 400);
  std::vector<std::size_t> ends;  // where each line of `text` ends
  ends.reserve(batch.size());
  for (const auto& row : batch) {
    format_row(row, text);
    ends.push_back(text.size());
  }
  const auto [written, err] = write_all(writer_, fd, text.data(), text.size());
  // Whole lines only: a write cut short is truncated back to the last line it completed.
  const auto whole =
      static_cast<std::size_t>(std::upper_bound(ends.begin(), ends.end(), written) - ends.begin());
  const std::size_t kept = whole == 0 ? 0 : ends[whole - 1];
  std::string cut_error;
  if (kept < written && ::ftruncate(fd, static_cast<off_t>(size_ + kept)) != 0) {
    cut_error = fmt::format("; cutting the torn row failed: {}", std::strerror(errno));
  }
  std::uint64_t rows = 0, lost = 0;
  for (std::size_t i = 0; i < batch.size(); ++i) {
    if (!batch[i].audit.empty()) continue;
    (i < whole ? rows : lost) += 1;
  }
  std::string message;
  {
    std::lock_guard lock(mutex_);
    size_ += kept;
    status_.rows += rows;
    status_.dropped += lost;
    if (err != 0) {
      status_.error = std::strerror(err) + cut_error;
      if (!failing_) {
        message = fmt::format(
            "data log {}: write failed: {}; {} rows dropped (rows are dropped "
            "until writes succeed again)",
            status_.path.string(), status_.error, status_.dropped);
      }
    } else if (failing_) {
      spdlog::warn("data log {}: writing again, {} rows were dropped", status_.path.string(),
                   status_.dropped);
    }
    failing_ = err != 0;
  }
  if (!message.empty()) {
    spdlog::error("{}", message);
    if (on_error_) on_error_(message);
  }
}

void DataLog::run(std::stop_token stop) {
  std::vector<LogRow> batch;
  std::unique_lock lock(mutex_);
  while (!stop.stop_requested()) {
    wake_.wait(lock, [&] { return !queue_.empty() || stop.stop_requested(); });
    batch.assign(std::make_move_iterator(queue_.begin()), std::make_move_iterator(queue_.end()));
    queue_.clear();
    writing_ = true;
    const int fd = fd_;
    // The file cannot close while `writing_` is set (stop() waits), so write without the lock.
    lock.unlock();
    if (fd >= 0 && !batch.empty()) write_batch(fd, batch);
    lock.lock();
    writing_ = false;
    batch.clear();
    drained_.notify_all();
  }
}

}  // namespace coil::daemon
