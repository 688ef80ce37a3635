#include "coil/daemon/history.hpp"

#include <boost/system/error_code.hpp>
#include <chrono>
#include <cmath>

namespace coil::daemon {

using nlohmann::json;

namespace {

json vec_or_null(const std::optional<model::Vec3>& v) {
  return v ? json::array({(*v)[0], (*v)[1], (*v)[2]}) : json(nullptr);
}

}  // namespace

History::History(drivers::Clock& clock, boost::asio::any_io_executor executor,
                 std::vector<Magnetometer> magnetometers, double period_s, double span_s,
                 Source source)
    : clock_(clock),
      timer_(clock, std::move(executor)),
      magnetometers_(std::move(magnetometers)),
      period_(drivers::seconds(period_s)),
      period_s_(period_s),
      span_s_(span_s),
      source_(std::move(source)),
      ring_(static_cast<std::size_t>(std::ceil(span_s / period_s))) {}

void History::start() {
  running_ = true;
  due_ = clock_.now();
  take();
  arm();
}

void History::stop() {
  running_ = false;
  timer_.cancel();
}

void History::take() {
  const double t = std::chrono::duration<double>(clock_.utc().time_since_epoch()).count();
  ring_[next_] = Entry{t, source_()};
  next_ = (next_ + 1) % ring_.size();
  if (count_ < ring_.size()) ++count_;
}

void History::arm() {
  // From the schedule, not from now: a late wake-up does not slow the rate down.
  due_ += period_;
  timer_.expires_at(due_);
  timer_.async_wait([this](boost::system::error_code ec) {
    if (ec || !running_) return;
    take();
    arm();
  });
}

json History::to_json() const {
  json t = json::array(), target = json::array(), field = json::array(), current = json::array();
  std::vector<json> mags(magnetometers_.size(), json::array());
  const std::size_t first = (next_ + ring_.size() - count_) % ring_.size();
  for (std::size_t k = 0; k < count_; ++k) {
    const Entry& e = ring_[(first + k) % ring_.size()];
    t.push_back(e.t_unix_s);
    target.push_back(vec_or_null(e.sample.target_nT));
    field.push_back(vec_or_null(e.sample.field_nT));
    current.push_back(vec_or_null(e.sample.current_A));
    for (std::size_t m = 0; m < mags.size(); ++m) {
      mags[m].push_back(m < e.sample.magnetometers.size() ? vec_or_null(e.sample.magnetometers[m])
                                                          : json(nullptr));
    }
  }
  json magnetometers = json::array();
  for (std::size_t m = 0; m < magnetometers_.size(); ++m) {
    magnetometers.push_back({{"name", magnetometers_[m].name},
                             {"unit", magnetometers_[m].calibrated ? "nT" : "EU"},
                             {"values", std::move(mags[m])}});
  }
  return {{"period_s", period_s_},
          {"span_s", span_s_},
          {"t", std::move(t)},
          {"target_nT", std::move(target)},
          {"field_nT", std::move(field)},
          {"current_A", std::move(current)},
          {"magnetometers", std::move(magnetometers)}};
}

}  // namespace coil::daemon
