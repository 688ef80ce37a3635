// ControlLease (see control_lease.hpp).
#include "coil/daemon/control_lease.hpp"

#include <fmt/format.h>
#include <spdlog/spdlog.h>

namespace coil::daemon {

namespace {

std::string describe_holder(const ControlLease::Holder& h) {
  if (!h.named) return fmt::format("{} ({})", h.owner, h.peer);  // the owner is "session N"
  return fmt::format("{} (session {}, {})", h.owner, h.session, h.peer);
}

}  // namespace

ControlLease::ControlLease(drivers::Clock& clock, boost::asio::any_io_executor executor, Lost on_lost)
    : clock_(clock), timer_(clock, std::move(executor)), on_lost_(std::move(on_lost)) {}

/// Owners remembered with the lease they asked for; beyond this the oldest names are dropped,
/// so that clients inventing names cannot grow the map without bound.
constexpr std::size_t kMaxRemembered = 256;

std::string ControlLease::owner_of(const Session& session) const {
  if (auto it = owners_.find(session.id); it != owners_.end()) return it->second;
  return fmt::format("session {}", session.id);
}

bool ControlLease::holds(const Session& session) const {
  if (!holder_) return false;
  if (auto it = owners_.find(session.id); it != owners_.end()) {
    return holder_->named && it->second == holder_->owner;
  }
  return !holder_->named && holder_->session == session.id;
}

Outcome<ControlLease::Holder> ControlLease::acquire(const Session& session, std::optional<std::string> owner,
                                                    std::optional<double> lease_s, bool force) {
  if (lease_s && !(*lease_s >= 0.0 && *lease_s <= kMaxLease_s)) {
    Error e = make_error(Reason::invalid_argument,
                         fmt::format("lease_s {} is out of range; allowed: 0 .. {}", *lease_s, kMaxLease_s));
    e.path = "/params/lease_s";
    return e;
  }
  // The name is the connection's only once control is granted: a refused acquire changes nothing.
  std::optional<std::string> previous;
  if (owner) {
    if (auto it = owners_.find(session.id); it != owners_.end()) previous = it->second;
    owners_[session.id] = *owner;
  }
  if (holder_ && !holds(session)) {
    if (!force) {
      Error e = make_error(
          Reason::locked,
          fmt::format("control is held by {}; use force to take it", describe_holder(*holder_)));
      if (owner) {
        if (previous) owners_[session.id] = *previous;
        else owners_.erase(session.id);
      }
      return e;
    }
    spdlog::warn("audit: control taken by force from {} by {} ({})", describe_holder(*holder_),
                 owner_of(session), session.peer);
  }
  if (lease_s) {
    if (asked_.size() >= kMaxRemembered && !asked_.contains(owner_of(session))) {
      asked_.erase(asked_.begin());
    }
    asked_[owner_of(session)] = *lease_s;
  }
  // The holder's owner acquiring again keeps its lease unless it asks for another one.
  take(session, lease_s.value_or(holds(session) ? holder_->lease_s : default_lease(session)));
  return *holder_;
}

double ControlLease::default_lease(const Session& session) const {
  if (auto it = asked_.find(owner_of(session)); it != asked_.end()) return it->second;
  return owners_.contains(session.id) ? kDefaultLease_s : 0.0;
}

std::string ControlLease::describe(const Session& session) const {
  if (!owners_.contains(session.id)) return fmt::format("{} ({})", owner_of(session), session.peer);
  return fmt::format("{} (session {}, {})", owner_of(session), session.id, session.peer);
}

Outcome<> ControlLease::release(const Session& session) {
  if (!holds(session)) return make_error(Reason::invalid_state, "this connection's owner does not hold control");
  spdlog::info("control released by {}", describe_holder(*holder_));
  holder_.reset();
  provisional_ = false;
  ++generation_;
  timer_.cancel();
  if (on_change_) on_change_();
  return {};
}

Outcome<ControlLease::Holder> ControlLease::renew(const Session& session) {
  if (!holds(session)) return make_error(Reason::invalid_state, "this connection's owner does not hold control");
  extend(session);
  return *holder_;
}

Outcome<bool> ControlLease::require(const Session& session) {
  if (!holder_) {
    // Nobody holds control: the first writer takes it, once its write is accepted.
    take(session, default_lease(session), false);
    return true;
  }
  if (!holds(session))
    return make_error(Reason::locked,
                      fmt::format("control is held by {}", describe_holder(*holder_)));
  return false;
}

void ControlLease::confirm(const Session& session) {
  if (!provisional_ || !holds(session)) return;
  provisional_ = false;
  announce_take();
}

void ControlLease::withdraw(const Session& session) {
  if (!provisional_ || !holds(session)) return;
  spdlog::debug("control not taken by {}: its write was refused", describe_holder(*holder_));
  provisional_ = false;
  holder_.reset();
  ++generation_;
  timer_.cancel();
}

void ControlLease::touch(const Session& session) {
  if (holds(session)) extend(session);
}

void ControlLease::closed(std::uint64_t session) {
  owners_.erase(session);
  if (!holder_ || holder_->lease_s > 0.0) return;
  if (!holder_->named) {
    if (holder_->session == session) end("its connection closed");
    return;
  }
  for (const auto& [id, owner] : owners_) {
    if (owner == holder_->owner) return;
  }
  end("its last connection closed");
}

void ControlLease::take(const Session& session, double lease_s, bool announce) {
  holder_ = Holder{owner_of(session), session.id, session.peer, owners_.contains(session.id), lease_s, {}, {}};
  ++generation_;
  timer_.cancel();
  extend(session);
  if (lease_s > 0.0) arm();
  provisional_ = !announce;
  if (announce) announce_take();
}

void ControlLease::announce_take() const {
  spdlog::info("control taken by {}{}", describe_holder(*holder_),
               holder_->lease_s > 0.0 ? fmt::format(", lease {} s", holder_->lease_s)
                                      : std::string(", while connected"));
  if (on_change_) on_change_();
}

void ControlLease::extend(const Session& session) {
  holder_->session = session.id;
  holder_->peer = session.peer;
  if (holder_->lease_s <= 0.0) return;
  const auto lease = drivers::seconds(holder_->lease_s);
  holder_->expires = clock_.now() + lease;
  holder_->expires_utc = clock_.utc() + std::chrono::duration_cast<std::chrono::system_clock::duration>(lease);
}

void ControlLease::arm() {
  timer_.expires_at(holder_->expires);
  timer_.async_wait([this, generation = generation_](boost::system::error_code ec) {
    if (ec || generation != generation_ || !holder_) return;
    // Renewals only move the expiry; the timer catches up with it here.
    if (clock_.now() < holder_->expires) return arm();
    end(fmt::format("its lease of {} s ran out", holder_->lease_s));
  });
}

void ControlLease::end(std::string_view why) {
  const Holder former = *holder_;
  holder_.reset();
  provisional_ = false;
  ++generation_;
  timer_.cancel();
  spdlog::warn("control of {} ended: {}", describe_holder(former), why);
  if (on_lost_) on_lost_(former, why);
  if (on_change_) on_change_();
}

}  // namespace coil::daemon
