// SourceWorker: the device thread of a current source.
#include "coil/daemon/source_worker.hpp"

#include <algorithm>

#include <boost/asio/post.hpp>
#include <spdlog/spdlog.h>

namespace coil::daemon {

namespace asio = boost::asio;

namespace {
// connect() is retried with this back-off only until the device has answered once; after that
// the driver reconnects by itself (bounded, spaced) inside its I/O calls.
constexpr auto kMaxConnectRetry = std::chrono::seconds(5);

/// Failures a retry may cure. A device's refusal or a request it cannot take is final.
bool may_pass(drivers::Errc code) {
  switch (code) {
    case drivers::Errc::timeout:
    case drivers::Errc::not_connected:
    case drivers::Errc::io_error:
    case drivers::Errc::protocol_error: return true;
    case drivers::Errc::device_exception:
    case drivers::Errc::device_fault:
    case drivers::Errc::invalid_argument:
    case drivers::Errc::out_of_range: return false;
  }
  return false;
}
}  // namespace

DeviceThread::DeviceThread() : work_(io_.get_executor()), thread_([this] { io_.run(); }) {}

DeviceThread::~DeviceThread() { stop(); }

void DeviceThread::stop() {
  if (!thread_.joinable()) return;
  asio::post(io_, [this] { io_.stop(); });
  thread_.join();
}

SourceWorker::SourceWorker(std::unique_ptr<drivers::CurrentSource> source, std::size_t index,
                           asio::any_io_executor device, drivers::Clock& clock, drivers::Clock::duration poll,
                           int fault_budget)
    : source_(std::move(source)),
      name_(source_->name()),
      index_(index),
      channel_count_(source_->channel_count()),
      clock_(clock),
      poll_(poll),
      fault_budget_(std::max(fault_budget, 1)),
      device_(device),
      poll_timer_(clock, device),
      connect_retry_(poll) {}

SourceWorker::~SourceWorker() { source_->disconnect(); }

void SourceWorker::start(Listener listener) {
  listener_ = std::move(listener);
  asio::post(device_, [this] {
    // The first read at once: the controller adopts what the device holds before anything else.
    read_and_report(std::nullopt, std::nullopt);
    arm_poll();
  });
}

void SourceWorker::stop() {
  asio::post(device_, [this] {
    stopped_ = true;
    poll_timer_.cancel();
    queue_.clear();
  });
}

std::uint64_t SourceWorker::command_current(std::size_t channel, double amps) {
  Command c{next_seq_++, channel, amps, false, false};
  post(c);
  return c.seq;
}

std::uint64_t SourceWorker::command_output(std::size_t channel, bool on) {
  Command c{next_seq_++, channel, std::nullopt, on, false};
  post(c);
  return c.seq;
}

std::uint64_t SourceWorker::refresh() {
  Command c{next_seq_++, 0, std::nullopt, false, true};
  post(c);
  return c.seq;
}

void SourceWorker::set_poll(drivers::Clock::duration period) {
  asio::post(device_, [this, period] {
    if (stopped_ || period == poll_) return;
    poll_ = period;
    poll_timer_.cancel();
    arm_poll();
  });
}

void SourceWorker::post(Command command) {
  in_flight_.fetch_add(1, std::memory_order_relaxed);
  asio::post(device_, [this, command] { enqueue(command); });
}

void SourceWorker::enqueue(Command command) {
  const bool last_in_flight = in_flight_.fetch_sub(1, std::memory_order_relaxed) == 1;
  if (stopped_) return;
  if (command.amps) {
    auto same = std::find_if(queue_.begin(), queue_.end(), [&](const Command& c) {
      return c.channel == command.channel && c.amps.has_value();
    });
    // Only a queued set-point with no later output switch on that channel may be replaced, or
    // the order set-point → output-on would be broken.
    bool replaceable = same != queue_.end() &&
                       std::none_of(same + 1, queue_.end(), [&](const Command& c) {
                         return c.channel == command.channel && !c.refresh;
                       });
    if (replaceable) {
      same->amps = command.amps;
      same->seq = command.seq;
      // Keep the queue in sequence order: what was queued after the replaced one now runs first.
      Command moved = *same;
      queue_.erase(same);
      queue_.push_back(moved);
    } else {
      queue_.push_back(command);
    }
  } else {
    queue_.push_back(command);
  }
  // Run once every command posted so far is queued, so that ramp steps still waiting collapse
  // into one write; the last of them drains at once, with no further turn of the executor.
  if (last_in_flight) drain();
}

bool SourceWorker::ensure_connected(std::optional<drivers::Error>& error) {
  if (opened_) return true;
  if (clock_.now() < next_connect_) {
    error = drivers::make_error(drivers::Errc::not_connected, name_ + ": not connected (waiting to retry)");
    return false;
  }
  auto r = source_->connect();
  if (!r) {
    error = r.error();
    next_connect_ = clock_.now() + connect_retry_;
    connect_retry_ = std::min<drivers::Clock::duration>(connect_retry_ * 2, kMaxConnectRetry);
    return false;
  }
  opened_ = true;
  spdlog::info("{}: connected", name_);
  return true;
}

template <class Transaction>
auto SourceWorker::within_budget(Transaction&& transaction) {
  for (int failures = 0;;) {
    auto r = transaction();
    if (r) {
      transient_errors_ += static_cast<std::uint64_t>(failures);
      return r;
    }
    if (!may_pass(r.error().code) || ++failures >= fault_budget_) return r;
  }
}

void SourceWorker::drain() {
  if (stopped_) return;
  std::optional<drivers::Error> error;
  std::optional<ReadBack> read_back;
  if (ensure_connected(error)) {
    while (!queue_.empty()) {
      Command c = queue_.front();
      queue_.pop_front();
      if (c.refresh) {
        done_ = c.seq;
        continue;
      }
      // A set-point or switch is absolute, so sending it again is safe.
      if (c.amps && queue_.empty()) {
        // The batch's last write takes its channel's read-back with it: one exchange, which a
        // pipelined link makes one round trip.
        auto r = within_budget([&] { return source_->set_current_and_read(c.channel, *c.amps); });
        done_ = c.seq;
        if (r) read_back = ReadBack{c.channel, std::move(r).value()};
        else error = r.error();
        break;
      }
      drivers::Result<void> r = within_budget([&] {
        return c.amps ? source_->set_current(c.channel, *c.amps)
                      : source_->set_output(c.channel, c.output_on);
      });
      done_ = c.seq;
      if (!r) {
        error = r.error();
        break;
      }
    }
  }
  // A failed command makes the rest stale: the controller decides anew.
  if (!queue_.empty()) done_ = queue_.back().seq;
  queue_.clear();
  read_and_report(std::move(error), std::move(read_back));
}

void SourceWorker::arm_poll() {
  poll_timer_.expires_after(poll_);
  poll_timer_.async_wait([this, armed = ++poll_generation_](boost::system::error_code ec) {
    // A wait replaced by set_poll() may complete without an error: only the latest re-arms.
    if (ec || stopped_ || armed != poll_generation_) return;
    // Commands still queued mean a drain is to come, which reads back after them.
    if (queue_.empty()) read_and_report(std::nullopt, std::nullopt);
    arm_poll();
  });
}

void SourceWorker::read_and_report(std::optional<drivers::Error> error,
                                   std::optional<ReadBack> read_back) {
  SourceReport report;
  report.worker = index_;
  if (!error && ensure_connected(error)) {
    std::vector<drivers::ChannelState> states;
    states.reserve(channel_count_);
    for (std::size_t c = 0; c < channel_count_ && !error; ++c) {
      if (read_back && read_back->channel == c) {
        states.push_back(std::move(read_back->state));
        continue;
      }
      auto r = within_budget([&] { return source_->read_channel(c); });
      if (r) states.push_back(std::move(r).value());
      else error = r.error();
    }
    if (!error) {
      report.channels = std::move(states);
      report.read_time = clock_.now();
      report.connected = true;
      warning_.clear();
    }
  }
  // Driver messages name the device already.
  if (error) warning_.warn(error->message);
  report.error = std::move(error);
  report.done = done_;
  report.stats = source_->stats();
  report.stats.transient_errors = transient_errors_;
  if (listener_) listener_(std::move(report));
}

}  // namespace coil::daemon
