// MagnetometerWorker: the reading thread of a magnetometer.
#include "coil/daemon/magnetometer_worker.hpp"

#include <algorithm>

#include <spdlog/spdlog.h>

namespace coil::daemon {

MagnetometerWorker::MagnetometerWorker(std::unique_ptr<drivers::Magnetometer> magnetometer,
                                       Sink sink)
    : magnetometer_(std::move(magnetometer)), name_(magnetometer_->name()), sink_(std::move(sink)) {
  thread_ = std::jthread([this](std::stop_token stop) { run(stop); });
}

MagnetometerWorker::~MagnetometerWorker() { stop(); }

void MagnetometerWorker::stop() {
  thread_.request_stop();
  if (thread_.joinable()) thread_.join();
  magnetometer_->disconnect();
}

std::shared_ptr<SampleCollection> MagnetometerWorker::collect(std::size_t count) {
  auto c = std::make_shared<SampleCollection>();
  c->wanted = count;
  c->samples.reserve(count);
  std::lock_guard lock(mutex_);
  collections_.push_back(c);
  return c;
}

void MagnetometerWorker::cancel(const std::shared_ptr<SampleCollection>& collection) {
  std::lock_guard lock(mutex_);
  std::erase(collections_, collection);
}

MagnetometerSnapshot MagnetometerWorker::snapshot() const {
  std::lock_guard lock(mutex_);
  MagnetometerSnapshot s = snapshot_;
  s.stats = magnetometer_->stats();
  return s;
}

void MagnetometerWorker::deliver(const drivers::Sample& sample) {
  {
    std::lock_guard lock(mutex_);
    if (snapshot_.last && sample.sequence > snapshot_.last->sequence + 1) {
      snapshot_.lost += sample.sequence - snapshot_.last->sequence - 1;
    }
    snapshot_.last = sample;
    ++snapshot_.samples;
    if (sample.quality == drivers::SampleQuality::invalid) ++snapshot_.invalid;
    if (sample.quality == drivers::SampleQuality::overload) ++snapshot_.overload;
    for (auto& c : collections_) {
      std::lock_guard clock(c->mutex);
      c->samples.push_back(sample);
      c->done = c->samples.size() >= c->wanted;
    }
    std::erase_if(collections_, [](const auto& c) {
      std::lock_guard clock(c->mutex);
      return c->done;
    });
  }
  sink_(name_, sample);
}

void MagnetometerWorker::run(std::stop_token stop) {
  constexpr auto kReadTimeout = std::chrono::milliseconds(500);
  constexpr auto kMaxRetry = std::chrono::seconds(5);
  std::chrono::milliseconds retry(100);
  bool connected = false;
  std::string last_error;
  while (!stop.stop_requested()) {
    if (!connected) {
      auto r = magnetometer_->connect();
      if (!r) {
        if (r.error().message != last_error) spdlog::warn("{}: {}", name_, r.error().message);
        last_error = r.error().message;
        // Sleep in small steps so a stop request is honoured promptly.
        auto until = std::chrono::steady_clock::now() + retry;
        while (!stop.stop_requested() && std::chrono::steady_clock::now() < until) {
          std::this_thread::sleep_for(std::chrono::milliseconds(20));
        }
        retry = std::min<std::chrono::milliseconds>(retry * 2, kMaxRetry);
        continue;
      }
      connected = true;
      retry = std::chrono::milliseconds(100);
      std::lock_guard lock(mutex_);
      snapshot_.connected = true;
      snapshot_.identity = magnetometer_->identity();
      spdlog::info("{}: connected ({})", name_, snapshot_.identity);
    }
    auto r = magnetometer_->read_sample(kReadTimeout);
    if (!r) {
      if (r.error().code == drivers::Errc::timeout) continue;  // counted in the driver's stats
      if (r.error().message != last_error) spdlog::warn("{}: {}", name_, r.error().message);
      last_error = r.error().message;
      connected = false;
      std::lock_guard lock(mutex_);
      snapshot_.connected = false;
      continue;
    }
    last_error.clear();
    deliver(r.value());
  }
}

}  // namespace coil::daemon
