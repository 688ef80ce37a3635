// SourceWorker: the device thread of a current source.
#include "coil/daemon/source_worker.hpp"

#include <algorithm>

#include <spdlog/spdlog.h>

namespace coil::daemon {

SourceWorker::SourceWorker(std::unique_ptr<drivers::CurrentSource> source,
                           std::chrono::milliseconds poll)
    : source_(std::move(source)),
      name_(source_->name()),
      channel_count_(source_->channel_count()),
      poll_(poll) {
  snapshot_.channels.resize(channel_count_);
  thread_ = std::jthread([this] { run(); });
}

SourceWorker::~SourceWorker() { stop(); }

void SourceWorker::command_current(std::size_t channel, double amps) {
  std::lock_guard lock(mutex_);
  auto same = std::find_if(queue_.begin(), queue_.end(), [&](const Command& c) {
    return c.channel == channel && c.amps.has_value();
  });
  // Only a queued set-point with no later output switch on that channel may be replaced,
  // or the order set-point → output-on would be broken.
  bool replaceable = same != queue_.end() &&
                     std::none_of(same + 1, queue_.end(), [&](const Command& c) {
                       return c.channel == channel;
                     });
  if (replaceable) {
    same->amps = amps;
  } else {
    queue_.push_back(Command{channel, amps, false});
  }
  ++snapshot_.commands_sent;
  if (replaceable) ++snapshot_.commands_done;  // the replaced command will never run
  wake_.notify_one();
}

void SourceWorker::command_output(std::size_t channel, bool on) {
  std::lock_guard lock(mutex_);
  queue_.push_back(Command{channel, std::nullopt, on});
  ++snapshot_.commands_sent;
  wake_.notify_one();
}

void SourceWorker::drop_queue() {
  std::lock_guard lock(mutex_);
  snapshot_.commands_done += queue_.size();
  queue_.clear();
}

SourceSnapshot SourceWorker::snapshot() const {
  std::lock_guard lock(mutex_);
  SourceSnapshot s = snapshot_;
  s.stats = source_->stats();
  return s;
}

void SourceWorker::stop() {
  {
    std::lock_guard lock(mutex_);
    if (stopping_) return;
    stopping_ = true;
    wake_.notify_one();
  }
  if (thread_.joinable()) thread_.join();
  source_->disconnect();
}

void SourceWorker::note_error(drivers::Error error) {
  std::lock_guard lock(mutex_);
  if (!snapshot_.last_error || snapshot_.last_error->message != error.message) {
    spdlog::warn("{}: {}", name_, error.message);  // once per change, not per poll
  }
  snapshot_.last_error = std::move(error);
  ++snapshot_.error_count;
}

void SourceWorker::execute(const Command& command) {
  drivers::Result<void> r = command.amps ? source_->set_current(command.channel, *command.amps)
                                         : source_->set_output(command.channel, command.output_on);
  {
    std::lock_guard lock(mutex_);
    ++snapshot_.commands_done;
    if (!r) {
      // A failed command makes the rest of the queue stale: the controller decides anew.
      snapshot_.commands_done += queue_.size();
      queue_.clear();
    }
  }
  if (!r) note_error(r.error());
}

void SourceWorker::poll_channels() {
  std::vector<drivers::ChannelState> states;
  states.reserve(channel_count_);
  for (std::size_t c = 0; c < channel_count_; ++c) {
    auto r = source_->read_channel(c);
    if (!r) {
      note_error(r.error());
      std::lock_guard lock(mutex_);
      snapshot_.connected = false;
      return;
    }
    states.push_back(std::move(r).value());
  }
  std::lock_guard lock(mutex_);
  snapshot_.channels = std::move(states);
  snapshot_.read_time = std::chrono::steady_clock::now();
  snapshot_.connected = true;
  snapshot_.adopted = true;
}

void SourceWorker::run() {
  // connect() is retried with its own back-off only until the device has answered once; after
  // that the driver reconnects by itself (bounded, spaced) inside its I/O calls.
  constexpr auto kMaxConnectRetry = std::chrono::seconds(5);
  bool opened = false;
  std::chrono::steady_clock::duration retry = poll_;
  auto next_poll = std::chrono::steady_clock::now();
  for (;;) {
    std::optional<Command> command;
    {
      std::unique_lock lock(mutex_);
      wake_.wait_until(lock, next_poll, [&] { return stopping_ || (opened && !queue_.empty()); });
      if (stopping_) return;
      if (opened && !queue_.empty()) {
        command = queue_.front();
        queue_.pop_front();
      }
    }
    if (!opened) {
      auto r = source_->connect();
      if (!r) {
        note_error(r.error());
        drop_queue();
        next_poll = std::chrono::steady_clock::now() + retry;
        retry = std::min<std::chrono::steady_clock::duration>(retry * 2, kMaxConnectRetry);
        continue;
      }
      opened = true;
      spdlog::info("{}: connected", name_);
    }
    if (command) {
      execute(*command);
      continue;  // drain commands before polling: a ramp step must not wait for a full read
    }
    poll_channels();
    {
      std::lock_guard lock(mutex_);
      if (!snapshot_.connected) {
        // The link is down: what was queued before the loss must never reach the device after
        // it comes back.
        snapshot_.commands_done += queue_.size();
        queue_.clear();
      }
    }
    next_poll = std::chrono::steady_clock::now() + poll_;
  }
}

}  // namespace coil::daemon
