// The current sources as the controller sees them: what each worker last reported, the
// commands sent and done, and the inbox through which the device threads hand over their
// reports (the thread diagram is in controller.hpp).
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include <boost/asio/io_context.hpp>

#include "coil/daemon/source_worker.hpp"
#include "coil/drivers/clock.hpp"
#include "coil/model/coil_system.hpp"

namespace coil::daemon {

using model::Vec3;

/// Which worker channel drives a coil axis.
struct ChannelRef {
  std::size_t worker = 0;
  std::size_t channel = 0;
};

struct DeviceStatus {
  std::string name;
  bool connected = false;
  drivers::IoStats stats;
};

/// Owns the bookkeeping of the source workers (not the workers) on the control thread. It
/// speaks coil currents: each axis's SourceCalibration turns them into the device's, and each
/// channel's quantisation into what it carries.
class SourceBank {
 public:
  /// What the last report of a worker told.
  struct Snapshot {
    bool read = false;  ///< one full read has succeeded
    bool connected = false;
    /// Why the currents the last read gave cannot be true (not finite, or more than ten times
    /// the axis's current limit), naming the device and axis; empty when they can. No read-back
    /// of the device is used while it is set.
    std::string implausible;
    std::vector<drivers::ChannelState> channels;
    drivers::Clock::time_point report_time{};
    std::uint64_t done = 0;
    drivers::IoStats stats;
  };
  using ReportHandler = std::function<void(std::size_t worker, const SourceReport& report)>;

  /// `most_A`: per axis, the largest coil current a read-back may give (ten times the current
  /// limit; +inf where there is none).
  SourceBank(boost::asio::io_context& io, drivers::Clock& clock, std::vector<SourceWorker*> workers,
             const std::array<ChannelRef, 3>& channels,
             const std::array<model::SourceCalibration, 3>& calibration, const Vec3& most_A,
             double tick_s);
  ~SourceBank();
  SourceBank(const SourceBank&) = delete;
  SourceBank& operator=(const SourceBank&) = delete;

  /// Starts every worker; from now on each report taken updates its snapshot and then goes to
  /// `handler`, on the control thread (its channels, if any, are in the snapshot by then).
  void start(ReportHandler handler);
  /// Hands every report waiting in the inbox to the handler now (a tick, a timeout).
  void take_reports();

  std::size_t size() const { return workers_.size(); }
  const std::string& name(std::size_t worker) const { return workers_[worker]->name(); }
  const Snapshot& snapshot(std::size_t worker) const { return snaps_[worker]; }
  std::size_t worker_of(int axis) const { return channel_of(axis).worker; }
  /// Every worker has read its channels once.
  bool all_read() const;
  /// The worker has commands not yet done.
  bool busy(std::size_t worker) const { return snaps_[worker].done < inbox_.sent[worker]; }

  /// What axis `axis`'s channel carries when asked for `coil_A`, as coil current.
  double quantised(int axis, double coil_A) const;
  /// The coil current of one count of the axis's set-point, A (0: any value).
  double step_A(int axis) const;
  double to_device(int axis, double coil_A) const;
  /// Sends the set-point for `coil_A`, a current quantised() has given (the driver's encoding
  /// rounds to the same count).
  void command_current(int axis, double coil_A);
  void command_output(int axis, bool on);
  /// A read-back now from every device that has nothing left to do.
  void refresh_idle();
  /// Read back every tick while a write settles; once a field has been held a while, slower.
  void pace_settling();
  void pace_holding();

  /// The channel state of `axis` as last read, if read and plausible.
  const drivers::ChannelState* channel_state(int axis) const;
  /// The coil current of `axis` by the one read-back rule: 0 A while the output is off, else
  /// the measured current where the device measures it, else the set-point read back; nothing
  /// while unknown (not read, not connected, implausible).
  std::optional<double> readback_current(int axis) const;
  /// The set-point read back, as coil current.
  std::optional<double> setpoint_readback(int axis) const;
  /// What `axis` reads back off `commanded_A` (coil current) by `tolerance_A`, if anything: the
  /// set-point (exactly the quantised command on a channel with a known step, else within the
  /// tolerance) or the measured current (within the tolerance or half a step; 0 A while the
  /// output is off).
  std::optional<std::string> mismatch(int axis, double commanded_A, double tolerance_A) const;
  /// Time since the least recent report of any worker.
  drivers::Clock::duration report_age() const;
  std::vector<DeviceStatus> devices() const;

 private:
  const ChannelRef& channel_of(int axis) const { return channels_[static_cast<std::size_t>(axis)]; }
  double from_device(int axis, double device_A) const;
  /// Why `snap`'s currents of `worker` cannot be true, or empty.
  std::string implausible(std::size_t worker, const Snapshot& snap) const;
  /// Takes what `report` read into its worker's snapshot (its channels are moved there).
  void update(SourceReport& report);
  /// On the device thread of `report`'s worker.
  void deliver(SourceReport report);
  void note_sent(std::size_t worker, std::uint64_t seq);

  boost::asio::io_context& io_;
  drivers::Clock& clock_;
  std::vector<SourceWorker*> workers_;
  std::array<ChannelRef, 3> channels_;
  std::array<model::SourceCalibration, 3> calibration_;
  Vec3 most_A_;
  double tick_s_;
  ReportHandler handler_;
  std::vector<Snapshot> snaps_;

  /// The device threads' reports on their way to the control thread. A report waits here only
  /// while another worker is still busy with a command, so at most as long as that worker's
  /// exchange or a ramp tick; until then the snapshot shows the read-back before it.
  struct Inbox {
    std::mutex mutex;
    std::vector<SourceReport> reports;
    /// Per worker: the last command sent. Only the control thread writes it (note_sent, under
    /// the lock), so it reads it without the lock.
    std::vector<std::uint64_t> sent;
    std::vector<std::uint64_t> reported;  ///< per worker: the last command a report has done
    bool posted = false;                  ///< a take_reports() is on its way
  };
  Inbox inbox_;
  std::vector<SourceReport> taken_;  ///< take_reports()'s, kept for its capacity
  drivers::Timer slow_pace_timer_;
  bool fast_pace_ = true;  ///< workers start at tick_s
};

}  // namespace coil::daemon
