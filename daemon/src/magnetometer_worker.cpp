// MagnetometerWorker: the reading thread of a magnetometer and its control-side bookkeeping.
#include "coil/daemon/magnetometer_worker.hpp"

#include <algorithm>
#include <condition_variable>
#include <mutex>

#include <boost/asio/post.hpp>
#include <fmt/format.h>
#include <spdlog/spdlog.h>

namespace coil::daemon {

struct MagnetometerWorker::Collection {
  Collection(asio::any_io_executor ex, drivers::Clock& clock) : done(ex), timer(clock, ex) {}
  std::size_t wanted = 0;
  std::size_t valid = 0;
  Samples samples;
  Pending<Samples> done;
  drivers::Timer timer;
};

MagnetometerWorker::MagnetometerWorker(std::unique_ptr<drivers::Magnetometer> magnetometer,
                                       asio::any_io_executor control, drivers::Clock& clock,
                                       Sink sink)
    : magnetometer_(std::move(magnetometer)), control_(std::move(control)), clock_(clock), sink_(std::move(sink)) {
  status_.name = magnetometer_->name();
}

MagnetometerWorker::~MagnetometerWorker() { stop(); }

namespace {
constexpr auto kReadTimeout = std::chrono::milliseconds(500);
constexpr auto kMaxRetry = std::chrono::milliseconds(5000);
}  // namespace

void MagnetometerWorker::start() {
  if (magnetometer_->next_sample_due()) {
    computed_timer_.emplace(clock_, control_);
    arm_computed(clock_.now());
    return;
  }
  thread_ = std::jthread([this](std::stop_token stop) { run(stop); });
}

void MagnetometerWorker::stop() {
  if (computed_timer_) {
    computed_timer_.reset();  // cancels the wait; its handler sees operation_aborted
    magnetometer_->disconnect();
    return;
  }
  if (!thread_.joinable()) return;
  thread_.request_stop();
  thread_.join();
  magnetometer_->disconnect();
}

void MagnetometerWorker::arm_computed(drivers::Clock::time_point at) {
  computed_timer_->expires_at(at);
  computed_timer_->async_wait([this](boost::system::error_code ec) {
    if (!ec && computed_timer_) take_computed();
  });
}

void MagnetometerWorker::take_computed() {
  if (!status_.connected) {
    if (auto r = magnetometer_->connect(); !r) {
      computed_warning_.warn(name() + ": " + r.error().message);
      arm_computed(clock_.now() + computed_retry_);
      computed_retry_ = std::min(computed_retry_ * 2, kMaxRetry);
      return;
    }
    computed_retry_ = std::chrono::milliseconds(100);
    spdlog::info("{}: connected ({})", name(), magnetometer_->identity());
    set_connected(true, magnetometer_->identity());
    return arm_computed(*magnetometer_->next_sample_due());
  }
  // Due now: read_sample does not wait (a stall reads as a timeout at once).
  auto r = magnetometer_->read_sample(std::chrono::milliseconds(0));
  if (!r) {
    if (r.error().code == drivers::Errc::timeout) {
      // A stalled sensor: ask again after the read timeout, as the reading thread would.
      return arm_computed(clock_.now() + kReadTimeout);
    }
    computed_warning_.warn(name() + ": " + r.error().message);
    set_connected(false, {});
    return arm_computed(clock_.now() + computed_retry_);
  }
  computed_warning_.clear();
  deliver(r.value());
  arm_computed(*magnetometer_->next_sample_due());
}

MagnetometerStatus MagnetometerWorker::status() const {
  MagnetometerStatus s = status_;
  s.stats = magnetometer_->stats();
  s.missed_deadlines = missed_deadlines_.load(std::memory_order_relaxed);
  return s;
}

Pending<MagnetometerWorker::Samples> MagnetometerWorker::start_collection(
    std::size_t valid, drivers::Clock::duration timeout) {
  auto c = std::make_shared<Collection>(control_, clock_);
  if (!status_.connected) {
    c->done.complete(make_error(Reason::device_unavailable, fmt::format("{} is not connected", name())));
    return c->done;
  }
  c->wanted = std::max<std::size_t>(1, valid);
  collections_.push_back(c);
  c->timer.expires_after(timeout);
  std::weak_ptr<Collection> weak = c;
  c->timer.async_wait([this, weak, timeout](boost::system::error_code ec) {
    auto c = weak.lock();
    if (ec || !c || c->done.done()) return;
    c->done.complete(make_error(
        Reason::timeout, fmt::format("{}: {} of {} valid samples within {:.3g} s ({} received)", name(),
                                     c->valid, c->wanted,
                                     std::chrono::duration<double>(timeout).count(), c->samples.size())));
    std::erase(collections_, c);
  });
  return c->done;
}

void MagnetometerWorker::set_connected(bool connected, std::string identity) {
  status_.connected = connected;
  if (connected) status_.identity = std::move(identity);
}

void MagnetometerWorker::deliver(const drivers::Sample& sample) {
  if (status_.last && sample.sequence > status_.last->sequence + 1) {
    status_.lost += sample.sequence - status_.last->sequence - 1;
  }
  status_.last = sample;
  ++status_.samples;
  if (sample.quality == drivers::SampleQuality::invalid) ++status_.invalid;
  if (sample.quality == drivers::SampleQuality::overload) ++status_.overload;
  for (auto& c : collections_) {
    if (c->done.done()) continue;
    c->samples.push_back(sample);
    if (sample.quality == drivers::SampleQuality::valid && ++c->valid >= c->wanted) {
      c->timer.cancel();
      c->done.complete(std::move(c->samples));
    }
  }
  std::erase_if(collections_, [](const auto& c) { return c->done.done(); });
  sink_(name(), sample);
}

void MagnetometerWorker::run(std::stop_token stop) {
  std::chrono::milliseconds retry(100);
  bool connected = false;
  RepeatedWarning warning;
  std::mutex mutex;
  std::condition_variable_any stopped;
  auto post = [this](auto f) { asio::post(control_, std::move(f)); };
  // Device time, not the injected clock: this thread paces real I/O.
  using Steady = std::chrono::steady_clock;
  const double rate_hz = magnetometer_->query_rate_hz();
  const auto period = rate_hz > 0.0 ? std::chrono::duration_cast<Steady::duration>(
                                          std::chrono::duration<double>(1.0 / rate_hz))
                                    : Steady::duration::zero();
  Steady::time_point next_query{};
  while (!stop.stop_requested()) {
    if (!connected) {
      auto r = magnetometer_->connect();
      if (!r) {
        warning.warn(name() + ": " + r.error().message);
        // Wait out the back-off, but wake at once for a stop request.
        std::unique_lock lock(mutex);
        stopped.wait_for(lock, stop, retry, [] { return false; });
        retry = std::min<std::chrono::milliseconds>(retry * 2, kMaxRetry);
        continue;
      }
      connected = true;
      retry = std::chrono::milliseconds(100);
      spdlog::info("{}: connected ({})", name(), magnetometer_->identity());
      post([this, id = magnetometer_->identity()]() mutable { set_connected(true, std::move(id)); });
      next_query = Steady::now();
    }
    if (period > Steady::duration::zero()) {
      {
        std::unique_lock lock(mutex);
        stopped.wait_until(lock, stop, next_query, [] { return false; });
      }
      if (stop.stop_requested()) break;
      next_query += period;
    }
    auto r = magnetometer_->read_sample(kReadTimeout);
    if (period > Steady::duration::zero()) {
      if (const auto now = Steady::now(); now > next_query) {
        const auto missed = (now - next_query) / period + 1;
        missed_deadlines_.fetch_add(static_cast<std::uint64_t>(missed), std::memory_order_relaxed);
        next_query += missed * period;
      }
    }
    if (!r) {
      if (r.error().code == drivers::Errc::timeout) continue;  // counted in the driver's stats
      warning.warn(name() + ": " + r.error().message);
      connected = false;
      post([this] { set_connected(false, {}); });
      continue;
    }
    warning.clear();
    post([this, s = r.value()] { deliver(s); });
  }
}

}  // namespace coil::daemon
