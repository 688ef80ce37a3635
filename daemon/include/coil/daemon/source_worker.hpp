// One thread per current-source device: executes commands in order and polls the channels.
#pragma once

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "coil/drivers/current_source.hpp"

namespace coil::daemon {

/// What the worker last learned from its device. Copied out under the worker's lock.
struct SourceSnapshot {
  bool connected = false;
  bool adopted = false;  ///< at least one full read of every channel has succeeded
  std::vector<drivers::ChannelState> channels;
  std::chrono::steady_clock::time_point read_time{};  ///< when `channels` was read
  std::uint64_t commands_done = 0;  ///< commands executed, counting from start
  std::uint64_t commands_sent = 0;  ///< commands accepted by command_*()
  /// The most recent failure (a write, a read or the connection); cleared by nothing but a new
  /// failure, so the controller sees every one through `error_count`.
  std::optional<drivers::Error> last_error;
  std::uint64_t error_count = 0;
  drivers::IoStats stats;
};

/// Owns a CurrentSource and the only thread that talks to it (libmodbus contexts and serial
/// ports are not thread-safe, and a blocking device must not stall the control loop).
///
/// Commands run in the order given; a new set-point for a channel replaces one still queued for
/// it (ramp steps supersede each other). When a command fails, the queue is dropped: nothing
/// queued before a fault is sent after it. Thread-safe.
class SourceWorker {
 public:
  SourceWorker(std::unique_ptr<drivers::CurrentSource> source, std::chrono::milliseconds poll);
  ~SourceWorker();
  SourceWorker(const SourceWorker&) = delete;
  SourceWorker& operator=(const SourceWorker&) = delete;

  const std::string& name() const { return name_; }
  std::size_t channel_count() const { return channel_count_; }

  /// Queue a set-point (A, as commanded to the device).
  void command_current(std::size_t channel, double amps);
  /// Queue an output switch.
  void command_output(std::size_t channel, bool on);
  /// Drop every queued command (e.g. when the device is declared faulted).
  void drop_queue();

  SourceSnapshot snapshot() const;

  /// Stop the thread (after the command it is executing) and disconnect.
  void stop();

 private:
  struct Command {
    std::size_t channel;
    std::optional<double> amps;  ///< set-point, or else an output switch
    bool output_on = false;
  };

  void run();
  void execute(const Command& command);
  void poll_channels();
  void note_error(drivers::Error error);

  std::unique_ptr<drivers::CurrentSource> source_;
  const std::string name_;
  const std::size_t channel_count_;
  const std::chrono::milliseconds poll_;

  mutable std::mutex mutex_;
  std::condition_variable wake_;
  std::deque<Command> queue_;
  SourceSnapshot snapshot_;
  bool stopping_ = false;
  std::jthread thread_;
};

}  // namespace coil::daemon
