// The one clock of coild: steady and UTC time, blocking waits for device threads, and timers
// for the event-driven core. Tests run the same code on a ManualClock, in virtual time.
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <mutex>
#include <vector>

#include <functional>

#include <boost/asio/any_io_executor.hpp>
#include <boost/asio/associated_cancellation_slot.hpp>
#include <boost/asio/associated_executor.hpp>
#include <boost/asio/async_result.hpp>
#include <boost/asio/cancellation_signal.hpp>
#include <boost/system/error_code.hpp>

namespace coil::drivers {

namespace asio = boost::asio;

/// Monotonic time, UTC, and waiting on that time. The controller, the device workers, the
/// sweep engine, the data log and the simulated physics read time only through this interface.
/// \note Implementations are thread-safe.
class Clock {
 public:
  using time_point = std::chrono::steady_clock::time_point;
  using duration = std::chrono::steady_clock::duration;
  /// A pending wait, type-erased: where to complete, how it may be cancelled, what to call.
  struct Wait {
    asio::any_io_executor executor;
    asio::cancellation_slot slot;  ///< unconnected when the waiter cannot be cancelled
    std::function<void(boost::system::error_code)> callback;
  };

  /// One pending wait at a time; a new expiry or wait replaces nothing on its own: callers
  /// cancel() first (as with asio::steady_timer).
  class TimerImpl {
   public:
    virtual ~TimerImpl() = default;
    virtual void expires_at(time_point t) = 0;
    virtual time_point expiry() const = 0;
    /// Calls `w.callback` on `w.executor` once now() ≥ expiry (no error), or with
    /// operation_aborted when cancelled, by cancel() or through `w.slot`.
    virtual void wait(Wait w) = 0;
    virtual void cancel() = 0;
  };

  virtual ~Clock() = default;
  Clock(const Clock&) = delete;
  Clock& operator=(const Clock&) = delete;

  virtual time_point now() const = 0;
  virtual std::chrono::system_clock::time_point utc() const = 0;
  /// Block the calling (device) thread until now() ≥ `t`.
  virtual void sleep_until(time_point t) = 0;
  /// A timer whose waits complete on `executor` (or the handler's associated executor).
  virtual std::unique_ptr<TimerImpl> make_timer(asio::any_io_executor executor) = 0;

 protected:
  Clock() = default;
};

/// std::chrono::steady_clock and system_clock; timers are asio::steady_timer.
class SteadyClock final : public Clock {
 public:
  SteadyClock() = default;
  time_point now() const override;
  std::chrono::system_clock::time_point utc() const override;
  void sleep_until(time_point t) override;
  std::unique_ptr<TimerImpl> make_timer(asio::any_io_executor executor) override;
};

/// Virtual time for tests: now() moves only when told. advance() (and sleep_until(), which
/// advances instead of waiting) completes every timer that falls due, in expiry order, by
/// posting its handler; the test then runs its io_context to let them execute.
class ManualClock final : public Clock {
 public:
  /// Starts at `start` (default: one hour after the steady clock's epoch, so that time_point
  /// arithmetic in tests never goes below the epoch); utc() is `utc_start` plus the elapsed time.
  explicit ManualClock(time_point start = time_point{} + std::chrono::hours(1),
                       std::chrono::system_clock::time_point utc_start =
                           std::chrono::system_clock::time_point{} + std::chrono::hours(24 * 365 * 56));

  time_point now() const override;
  std::chrono::system_clock::time_point utc() const override;
  void sleep_until(time_point t) override;
  std::unique_ptr<TimerImpl> make_timer(asio::any_io_executor executor) override;

  /// Moves the time forward by `d` (≥ 0) and fires what fell due.
  void advance(duration d);
  void advance_s(double seconds);
  /// Moves the time to the earliest pending expiry, if any is pending; returns false if none.
  bool advance_to_next_timer();
  /// Timers waiting now.
  std::size_t pending_timers() const;

 private:
  class Timer;
  struct Waiter {
    std::uint64_t id;
    time_point at;
    Wait wait;
  };
  void move_to(time_point t);
  void add(Waiter w);
  /// Removes waiter `id` and completes it with operation_aborted (no-op if it already fired).
  void abort(std::uint64_t id);

  mutable std::mutex mutex_;
  time_point start_;
  time_point now_;
  std::chrono::system_clock::time_point utc_start_;
  std::vector<Waiter> waiters_;
  std::uint64_t next_id_ = 1;
};

/// A one-shot timer on a Clock, used like asio::steady_timer: `co_await t.async_wait(use_awaitable)`.
class Timer {
 public:
  Timer(Clock& clock, asio::any_io_executor executor)
      : clock_(&clock), executor_(executor), impl_(clock.make_timer(std::move(executor))) {}

  void expires_at(Clock::time_point t) { impl_->expires_at(t); }
  void expires_after(Clock::duration d) { impl_->expires_at(clock_->now() + d); }
  Clock::time_point expiry() const { return impl_->expiry(); }
  void cancel() { impl_->cancel(); }

  template <asio::completion_token_for<void(boost::system::error_code)> Token>
  auto async_wait(Token&& token) {
    return asio::async_initiate<Token, void(boost::system::error_code)>(
        [this](auto handler) {
          using Handler = decltype(handler);
          asio::any_io_executor ex = asio::get_associated_executor(handler, executor_);
          asio::cancellation_slot slot = asio::get_associated_cancellation_slot(handler);
          auto shared = std::make_shared<Handler>(std::move(handler));
          impl_->wait(Clock::Wait{std::move(ex), slot,
                                  [shared](boost::system::error_code ec) { std::move(*shared)(ec); }});
        },
        token);
  }

 private:
  Clock* clock_;
  asio::any_io_executor executor_;
  std::unique_ptr<Clock::TimerImpl> impl_;
};

/// Seconds as the clock's duration.
inline Clock::duration seconds(double s) {
  return std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s));
}

}  // namespace coil::drivers
