// One worker per current-source device: executes commands in order, reads back, and reports.
#pragma once

#include <atomic>
#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include <boost/asio/any_io_executor.hpp>
#include <boost/asio/executor_work_guard.hpp>
#include <boost/asio/io_context.hpp>

#include "coil/daemon/repeated_warning.hpp"
#include "coil/drivers/clock.hpp"
#include "coil/drivers/current_source.hpp"
#include "coil/drivers/settings.hpp"

namespace coil::daemon {

/// What a worker tells the controller after each batch of commands and each periodic read.
struct SourceReport {
  std::size_t worker = 0;
  bool connected = false;
  /// Every channel, when a full read succeeded in this batch (after its commands).
  std::optional<std::vector<drivers::ChannelState>> channels;
  drivers::Clock::time_point read_time{};
  /// The sequence number of the last command executed (or dropped after a failure); the
  /// channels above were read after it.
  std::uint64_t done = 0;
  /// The failure of this batch (a write, a read or the connection), if any.
  std::optional<drivers::Error> error;
  drivers::IoStats stats;
};

/// An io_context on a thread of its own: the executor of one device's blocking I/O.
class DeviceThread {
 public:
  DeviceThread();
  ~DeviceThread();
  DeviceThread(const DeviceThread&) = delete;
  DeviceThread& operator=(const DeviceThread&) = delete;
  boost::asio::any_io_executor executor() { return io_.get_executor(); }
  /// Finish the handler running now, drop the rest and join. Idempotent.
  void stop();

 private:
  boost::asio::io_context io_{1};
  boost::asio::executor_work_guard<boost::asio::io_context::executor_type> work_;
  std::thread thread_;
};

/// Owns a CurrentSource and is the only one to talk to it, on the device's executor: a
/// DeviceThread in coild for a source that blocks (libmodbus contexts and serial ports are not
/// thread-safe, and blocking device I/O must not stall the control thread); the control
/// io_context itself for one that does not (CurrentSource::blocks) and in unit tests.
///
/// Commands arrive as posted handlers and run in order; a
/// set-point for a channel replaces one still queued for it unless an output switch of that
/// channel lies between them. After each batch the worker reads every channel back and
/// reports; the batch's last set-point takes its channel's read-back with it, as one exchange
/// (CurrentSource::set_current_and_read). It also reads and reports every `poll` on its own
/// timer.
///
/// The fault budget: a transaction that fails in a way that may pass (a timeout, a garbled
/// reply, a lost link) is tried again at once, and only `fault_budget` failures in a row are
/// reported as an error (which the controller latches); the failures a retry recovered are
/// counted as `IoStats::transient_errors`. A refusal by the device (an exception reply, a
/// fault) is reported at once. When a command still fails the rest of the batch is dropped:
/// nothing queued before a fault is sent after it.
class SourceWorker {
 public:
  using Listener = std::function<void(SourceReport)>;

  SourceWorker(std::unique_ptr<drivers::CurrentSource> source, std::size_t index,
               boost::asio::any_io_executor device, drivers::Clock& clock, drivers::Clock::duration poll,
               int fault_budget = drivers::CurrentSourceConfig::kDefaultFaultBudget);
  ~SourceWorker();
  SourceWorker(const SourceWorker&) = delete;
  SourceWorker& operator=(const SourceWorker&) = delete;

  const std::string& name() const { return name_; }
  std::size_t index() const { return index_; }
  std::size_t channel_count() const { return channel_count_; }
  /// What `channel` holds when asked for `amps` (device units), and its set-point step; from any
  /// thread (CurrentSource::quantise reads only the settings).
  double quantise(std::size_t channel, double amps) const { return source_->quantise(channel, amps); }
  double resolution_A(std::size_t channel) const { return source_->resolution_A(channel); }

  /// Start reading; every report goes to `listener`, called on the device executor (the
  /// controller's puts it in its inbox, see controller.hpp).
  void start(Listener listener);
  /// Stop polling and disconnect, on the device executor; call before the executor stops.
  void stop();

  // Called from the controller's thread only; each returns the command's sequence number.
  std::uint64_t command_current(std::size_t channel, double amps);
  std::uint64_t command_output(std::size_t channel, bool on);
  /// A read-back and report as soon as the worker is free, with nothing written.
  std::uint64_t refresh();
  /// Read back every `period` from now on (fast while a write settles, slow while holding).
  void set_poll(drivers::Clock::duration period);

 private:
  struct Command {
    std::uint64_t seq;
    std::size_t channel;
    std::optional<double> amps;  ///< set-point, or else an output switch (or a refresh)
    bool output_on = false;
    bool refresh = false;
  };

  void post(Command command);
  void enqueue(Command command);
  void drain();
  void arm_poll();
  bool ensure_connected(std::optional<drivers::Error>& error);
  /// A channel a write has just read back.
  struct ReadBack {
    std::size_t channel;
    drivers::ChannelState state;
  };
  /// Report `error`, or else every channel: `read_back`'s as it is, the others read now.
  void read_and_report(std::optional<drivers::Error> error, std::optional<ReadBack> read_back);
  template <class Transaction>
  auto within_budget(Transaction&& transaction);

  std::unique_ptr<drivers::CurrentSource> source_;
  const std::string name_;
  const std::size_t index_;
  const std::size_t channel_count_;
  drivers::Clock& clock_;
  drivers::Clock::duration poll_;  ///< device executor
  const int fault_budget_;
  Listener listener_;
  std::uint64_t next_seq_ = 1;  ///< controller thread
  /// Commands posted to the device executor and not yet queued there.
  std::atomic<std::size_t> in_flight_{0};

  // Device executor only.
  boost::asio::any_io_executor device_;
  drivers::Timer poll_timer_;
  std::uint64_t poll_generation_ = 0;
  std::deque<Command> queue_;
  bool opened_ = false;
  drivers::Clock::time_point next_connect_{};
  drivers::Clock::duration connect_retry_;
  std::uint64_t done_ = 0;
  std::uint64_t transient_errors_ = 0;
  RepeatedWarning warning_;
  bool stopped_ = false;
};

}  // namespace coil::daemon
