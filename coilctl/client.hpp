// A blocking JSON-RPC 2.0 client for coild: one TCP connection, one line per message.
#pragma once

#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/streambuf.hpp>
#include <chrono>
#include <cstdint>
#include <deque>
#include <nlohmann/json.hpp>
#include <optional>
#include <stdexcept>
#include <string>

namespace coil::coilctl {

/// The documented exit codes of coilctl (also in `coilctl --help` and daemon/API.md).
enum ExitCode : int {
  kExitOk = 0,       ///< Success.
  kExitLocal = 1,    ///< Usage or local error (bad arguments, unreadable file, ...).
  kExitConnect = 2,  ///< Cannot connect to coild (or the connection was lost).
  kExitRpc = 3,      ///< coild answered with a JSON-RPC error.
  kExitTimeout = 4,  ///< No answer in time, or coild answered -32008 timeout.
  kExitStopped = 5,  ///< A sweep or profile run ended before its end: cancelled or stopped.
};

/// The connection could not be made or was lost.
struct ConnectError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

/// No reply arrived within the client's timeout.
struct TimeoutError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

/// The run coilctl followed (a sweep, a profile) was cancelled or stopped, here or by anyone.
struct StoppedError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

/// coild answered a request with a JSON-RPC error object.
struct RpcFailure : std::runtime_error {
  RpcFailure(int code, std::string message, nlohmann::json data);
  /// `data.reason` when the daemon gave one, else "".
  std::string reason() const;
  /// The error as the daemon sent it: {code, message, data?}.
  nlohmann::json to_json() const;

  int code;
  std::string message;
  nlohmann::json data;
};

/// Where and how to reach coild; filled from coilctl's global options.
struct ConnectOptions {
  std::string host = "127.0.0.1";
  std::uint16_t port = 7700;
  std::string token;        ///< Sent with `auth` right after `hello` when not empty.
  double timeout_s = 10.0;  ///< Connect timeout and the default per-request reply timeout.
  /// Who holds control for this operator: every coilctl call of one owner shares the lock.
  std::string owner = default_owner();
  std::optional<double> lease_s;  ///< the lease to ask for (none: coild's default)

  /// $COILD_OWNER, else user@host.
  static std::string default_owner();
};

/// One connection to coild. Requests are answered strictly in order, so a call reads lines until
/// the reply with its id; notifications read meanwhile are queued for `next_notification`.
class Client {
 public:
  /// Connects, reads `hello` and authenticates when a token is given.
  /// Throws ConnectError, TimeoutError or RpcFailure.
  explicit Client(const ConnectOptions& options);

  /// Sends `method` with `params` and returns the `result`; throws RpcFailure for an error reply.
  /// `timeout_s` overrides the default reply timeout for slow methods (e.g. `field.set` with wait).
  nlohmann::json call(const std::string& method, const nlohmann::json& params = nullptr,
                      std::optional<double> timeout_s = std::nullopt);

  /// Sends a complete request object as is (an `id` is added if it has none) and returns the whole
  /// reply object, error or not. Used by `coilctl raw`.
  nlohmann::json call_raw(nlohmann::json request, std::optional<double> timeout_s = std::nullopt);

  /// The next queued or arriving notification, or nullopt if none arrives within `wait`.
  std::optional<nlohmann::json> next_notification(std::chrono::milliseconds wait);

  /// `control.acquire {owner, lease_s}`: before a write, so that it is made as this owner (and
  /// renews its lease). Throws RpcFailure `locked` when another owner holds control.
  nlohmann::json take_control(bool force = false);

  /// For a client following a run it started (sweep, profile play): renews control
  /// (control.renew) once a third of the lease taken by take_control() has passed without a
  /// request, so that the lease lasts as long as the follower does. Once a renewal is refused
  /// (control was taken or ran out meanwhile), says so on stderr and renews no more.
  void keep_control();

  /// The `hello` params the server sent on connect.
  const nlohmann::json& hello() const { return hello_; }

 private:
  /// One line, or nullopt after `wait`; throws ConnectError when the server closed.
  std::optional<std::string> read_line(std::chrono::steady_clock::duration wait);
  void write_line(const std::string& line, std::chrono::steady_clock::duration wait);
  nlohmann::json await_reply(const nlohmann::json& id, double timeout_s);

  boost::asio::io_context io_;
  boost::asio::ip::tcp::socket socket_{io_};
  boost::asio::streambuf buffer_;
  std::deque<nlohmann::json> notifications_;
  nlohmann::json hello_;
  std::string peer_;
  double timeout_s_;
  std::string owner_;
  std::optional<double> lease_s_;
  double held_lease_s_ = 0.0;  ///< the lease take_control() got; 0: none to renew
  std::chrono::steady_clock::time_point last_request_{};
  std::int64_t next_id_ = 1;
};

/// The name of the first magnetometer `facility.status` lists, the default for commands whose
/// magnetometer is optional.
std::string first_magnetometer(Client& client);

/// Exit code for an RPC error: kExitTimeout for -32008, else kExitRpc.
int exit_code_for(const RpcFailure& e);

}  // namespace coil::coilctl
