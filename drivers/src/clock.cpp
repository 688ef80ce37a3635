// SteadyClock and ManualClock.
#include "coil/drivers/clock.hpp"

#include <algorithm>
#include <optional>
#include <thread>

#include <boost/asio/bind_cancellation_slot.hpp>
#include <boost/asio/bind_executor.hpp>
#include <boost/asio/error.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/steady_timer.hpp>

namespace coil::drivers {

namespace {

class SteadyTimer final : public Clock::TimerImpl {
 public:
  explicit SteadyTimer(asio::any_io_executor executor) : timer_(std::move(executor)) {}
  void expires_at(Clock::time_point t) override { timer_.expires_at(t); }
  Clock::time_point expiry() const override { return timer_.expiry(); }
  void wait(Clock::Wait w) override {
    timer_.async_wait(asio::bind_cancellation_slot(
        w.slot, asio::bind_executor(w.executor, [cb = std::move(w.callback)](boost::system::error_code ec) { cb(ec); })));
  }
  void cancel() override { timer_.cancel(); }

 private:
  asio::steady_timer timer_;
};

/// Runs the callback on its executor, never inside the caller's frame.
void complete(Clock::Wait w, boost::system::error_code ec) {
  asio::post(w.executor, [cb = std::move(w.callback), ec] { cb(ec); });
}

}  // namespace

Clock::time_point SteadyClock::now() const { return std::chrono::steady_clock::now(); }

std::chrono::system_clock::time_point SteadyClock::utc() const {
  return std::chrono::system_clock::now();
}

void SteadyClock::sleep_until(time_point t) { std::this_thread::sleep_until(t); }

std::unique_ptr<Clock::TimerImpl> SteadyClock::make_timer(asio::any_io_executor executor) {
  return std::make_unique<SteadyTimer>(std::move(executor));
}

class ManualClock::Timer final : public Clock::TimerImpl {
 public:
  // Each wait carries its own executor, so the timer's is not needed.
  Timer(ManualClock& clock, asio::any_io_executor) : clock_(clock), expiry_(clock.now()) {}
  ~Timer() override { cancel(); }

  void expires_at(Clock::time_point t) override { expiry_ = t; }
  Clock::time_point expiry() const override { return expiry_; }

  void wait(Clock::Wait w) override {
    auto slot = w.slot;
    std::uint64_t id;
    {
      std::lock_guard lock(clock_.mutex_);
      id = clock_.next_id_++;
    }
    pending_ = id;
    if (slot.is_connected()) {
      ManualClock* clock = &clock_;
      slot.assign([clock, id](asio::cancellation_type) { clock->abort(id); });
    }
    clock_.add(Waiter{id, expiry_, std::move(w)});
  }

  void cancel() override {
    if (pending_) clock_.abort(*pending_);
    pending_.reset();
  }

 private:
  ManualClock& clock_;
  Clock::time_point expiry_;
  std::optional<std::uint64_t> pending_;  ///< the wait that may not have fired yet
};

ManualClock::ManualClock(time_point start, std::chrono::system_clock::time_point utc_start)
    : start_(start), now_(start), utc_start_(utc_start) {}

Clock::time_point ManualClock::now() const {
  std::lock_guard lock(mutex_);
  return now_;
}

std::chrono::system_clock::time_point ManualClock::utc() const {
  std::lock_guard lock(mutex_);
  return utc_start_ + std::chrono::duration_cast<std::chrono::system_clock::duration>(now_ - start_);
}

void ManualClock::sleep_until(time_point t) { move_to(t); }

std::unique_ptr<Clock::TimerImpl> ManualClock::make_timer(asio::any_io_executor executor) {
  return std::make_unique<Timer>(*this, std::move(executor));
}

void ManualClock::advance(duration d) {
  if (d > duration::zero()) move_to(now() + d);
}

void ManualClock::advance_s(double seconds) {
  advance(std::chrono::duration_cast<duration>(std::chrono::duration<double>(seconds)));
}

bool ManualClock::advance_to_next_timer() {
  time_point next;
  {
    std::lock_guard lock(mutex_);
    if (waiters_.empty()) return false;
    next = std::min_element(waiters_.begin(), waiters_.end(),
                            [](const Waiter& a, const Waiter& b) { return a.at < b.at; })
               ->at;
  }
  move_to(next);
  return true;
}

std::size_t ManualClock::pending_timers() const {
  std::lock_guard lock(mutex_);
  return waiters_.size();
}

void ManualClock::add(Waiter w) {
  std::unique_lock lock(mutex_);
  if (w.at <= now_) {
    lock.unlock();
    complete(std::move(w.wait), {});
    return;
  }
  waiters_.push_back(std::move(w));
}

void ManualClock::abort(std::uint64_t id) {
  std::unique_lock lock(mutex_);
  auto it = std::find_if(waiters_.begin(), waiters_.end(), [&](const Waiter& w) { return w.id == id; });
  if (it == waiters_.end()) return;
  Waiter w = std::move(*it);
  waiters_.erase(it);
  lock.unlock();
  complete(std::move(w.wait), asio::error::operation_aborted);
}

void ManualClock::move_to(time_point t) {
  std::vector<Waiter> due;
  {
    std::lock_guard lock(mutex_);
    now_ = std::max(now_, t);
    auto split = std::stable_partition(waiters_.begin(), waiters_.end(),
                                       [&](const Waiter& w) { return w.at > now_; });
    std::move(split, waiters_.end(), std::back_inserter(due));
    waiters_.erase(split, waiters_.end());
  }
  std::stable_sort(due.begin(), due.end(), [](const Waiter& a, const Waiter& b) { return a.at < b.at; });
  for (auto& w : due) complete(std::move(w.wait), {});
}

}  // namespace coil::drivers
