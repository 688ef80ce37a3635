// ControlLease: who may write to the facility, and for how long without a word from them.
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <map>
#include <optional>
#include <string>
#include <string_view>

#include <boost/asio/any_io_executor.hpp>

#include "coil/daemon/error.hpp"
#include "coil/drivers/clock.hpp"

namespace coil::daemon {

/// The control lock, held by an *owner*: a name a client gives (coilctl sends $COILD_OWNER or
/// user@host), shared by every connection that gives it, so each short-lived coilctl call of
/// one operator holds the same lock. A connection that gives no name is an owner of its own.
///
/// A lease of `lease_s` > 0 lasts that long after the owner's last request (every request from
/// a connection of the owner renews it): when it runs out, control ends and `on_lost` runs (the
/// daemon applies policy.on_client_loss), a dead-man that does not depend on connections. A
/// lease of 0 lasts while a connection of the owner is open, and ends when the last one closes.
/// An owner that names itself gets the lease it last asked for (by control.acquire, even one
/// released since), else `kDefaultLease_s`; a connection without a name takes control (by
/// acquiring, or by its first write) with a lease of 0.
///
/// A write takes control only provisionally (`require`): the take is confirmed once the
/// facility accepted the write (`confirm`), and withdrawn (`withdraw`) when it was refused, so
/// a refused write never takes control. Requests renew the lease only once they succeeded
/// (`touch`, after the request), so a refused one does not extend it either.
///
/// \note Not thread-safe: the control executor only, like the API handlers that call it.
class ControlLease {
 public:
  static constexpr double kDefaultLease_s = 60.0;
  static constexpr double kMaxLease_s = 86400.0;

  struct Session {
    std::uint64_t id = 0;
    std::string peer;
  };
  struct Holder {
    std::string owner;
    std::uint64_t session = 0;  ///< the connection that took control, or renewed it last
    std::string peer;           ///< of that connection
    bool named = false;         ///< the owner is a name a client gave, not a connection's own
    double lease_s = 0.0;       ///< 0: until the owner's last connection closes
    drivers::Clock::time_point expires{};                 ///< lease_s > 0
    std::chrono::system_clock::time_point expires_utc{};  ///< lease_s > 0
  };
  /// Control ended without a release; `why` says how (for the log and the policy).
  using Lost = std::function<void(const Holder& former, std::string_view why)>;

  ControlLease(drivers::Clock& clock, boost::asio::any_io_executor executor, Lost on_lost);

  /// Called after every change of holder (taken, renewed by acquire, released, ended), not on
  /// a mere renewal by a request.
  void on_change(std::function<void()> listener) { on_change_ = std::move(listener); }

  /// control.acquire: `owner` names the connection's owner from now on (none: keep the name it
  /// gave before, or its own); `lease_s` in [0, kMaxLease_s] (none: the holder's owner keeps
  /// its lease, others get the default). Reason::locked when another owner holds control and
  /// `force` is false; with `force` the take is logged as an audit line.
  Outcome<Holder> acquire(const Session& session, std::optional<std::string> owner,
                          std::optional<double> lease_s, bool force);
  /// control.release: Reason::invalid_state unless the connection's owner holds control.
  Outcome<> release(const Session& session);
  /// control.renew: Reason::invalid_state unless the connection's owner holds control.
  Outcome<Holder> renew(const Session& session);
  /// Before a write: fine when the connection's owner holds control or nobody does (then it
  /// takes control provisionally and says so with `true`: confirm or withdraw it once the
  /// write's fate is known); Reason::locked otherwise.
  Outcome<bool> require(const Session& session);
  /// The write that took control provisionally was accepted: the take is announced.
  void confirm(const Session& session);
  /// The write that took control provisionally was refused: as if it had never been taken.
  void withdraw(const Session& session);
  /// A request succeeded: renews the lease when the connection's owner holds control.
  void touch(const Session& session);
  /// "alice@lab (session 3, 127.0.0.1:4711)": who a connection is, for messages and audits.
  std::string describe(const Session& session) const;
  /// The connection closed: forget its name; ends a lease of 0 with the owner's last one.
  void closed(std::uint64_t session);

  const std::optional<Holder>& holder() const { return holder_; }

 private:
  std::string owner_of(const Session& session) const;
  bool holds(const Session& session) const;
  void take(const Session& session, double lease_s, bool announce = true);
  void announce_take() const;
  /// The lease a take by `session` gets when it asks for none.
  double default_lease(const Session& session) const;
  void extend(const Session& session);
  void arm();
  void end(std::string_view why);

  drivers::Clock& clock_;
  drivers::Timer timer_;
  Lost on_lost_;
  std::function<void()> on_change_;
  std::optional<Holder> holder_;
  std::map<std::uint64_t, std::string> owners_;  ///< the names connections gave
  std::map<std::string, double> asked_;          ///< the lease each owner asked for last
  bool provisional_ = false;                     ///< the holder's take awaits confirm/withdraw
  std::uint64_t generation_ = 0;                 ///< which take the armed timer belongs to
};

}  // namespace coil::daemon
