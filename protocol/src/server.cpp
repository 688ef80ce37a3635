// Server: accept loop, session registry and the per-session reader / requests / writer.
//
// Everything runs on the one thread that runs the io_context, with no strands: the dispatcher's
// handlers share that thread with the rest of the daemon, and a strand per session would only add
// a hand-off to every completion. notify/publish from other threads post onto it.
//
// A session:
//
//   socket --read_loop--+--> line coroutine --+
//                       +--> line coroutine --+--> out_ --write_loop--> socket
//                       +--> ... (at most         ^
//                            max_pending_requests) |
//                 notify/publish (any thread, via post)
//
// The reader frames lines, enforces size and time limits and starts each request line as its
// own coroutine, so a handler that waits does not hold up the lines after it; replies are
// queued as they complete. With max_pending_requests lines in flight, or the outgoing queue
// over max_queued_messages, the reader stops (back-pressure). Each line's coroutine is bound
// to a cancellation slot of the session: closing the session cancels them all (terminal).
// A framing violation or a timeout stops the reader; its error line is queued once the lines
// before it are answered, then the session flushes and closes.
#include "coil/protocol/server.hpp"

#include <algorithm>
#include <cstdio>
#include <atomic>
#include <deque>
#include <map>
#include <mutex>
#include <optional>
#include <set>
#include <stdexcept>
#include <utility>
#include <vector>

#include <boost/asio/as_tuple.hpp>
#include <boost/asio/bind_cancellation_slot.hpp>
#include <boost/asio/cancellation_signal.hpp>
#include <boost/asio/co_spawn.hpp>
#include <boost/asio/experimental/awaitable_operators.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/this_coro.hpp>
#include <boost/asio/use_awaitable.hpp>
#include <boost/asio/write.hpp>
#include <spdlog/spdlog.h>

#include "coil/protocol/errors.hpp"
#include "coil/protocol/params.hpp"
#include "transport.hpp"

namespace coil::protocol {

using boost::system::error_code;
using nlohmann::json;
using tcp = asio::ip::tcp;
using namespace asio::experimental::awaitable_operators;
using detail::kAcceptBackoff;
using detail::kUseTuple;

namespace {

/// How long a closing session waits for the client to close its side after our last byte, so
/// that unread input does not turn our final error line into a connection reset.
constexpr std::chrono::milliseconds kLinger{1000};
constexpr std::size_t kMaxWriteBatch = 64;

std::string fatal_line(ErrorCode code, std::string message, std::string_view reason,
                       json extra = json::object()) {
  extra["reason"] = reason;
  return to_line(make_error(nullptr, RpcError(code, std::move(message), std::move(extra))));
}

std::string seconds_text(std::chrono::milliseconds ms) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g s", static_cast<double>(ms.count()) / 1000.0);
  return buf;
}

std::string timeout_line(bool partial, std::chrono::milliseconds limit) {
  return fatal_line(
      ErrorCode::invalid_request,
      std::string(partial ? "incomplete line not finished within " : "no request within ") +
          seconds_text(limit),
      "timeout");
}

std::string too_large_line(std::size_t max_line_bytes) {
  return fatal_line(
      ErrorCode::invalid_request,
      "Invalid Request: line longer than " + std::to_string(max_line_bytes) + " bytes",
      "request too large", json{{"max_line_bytes", max_line_bytes}});
}

void log_exception(std::string_view where, std::exception_ptr e) {
  if (!e) return;
  try {
    std::rethrow_exception(e);
  } catch (const std::exception& x) {
    spdlog::error("protocol: {}: {}", where, x.what());
  } catch (...) {
    spdlog::error("protocol: {}: unknown exception", where);
  }
}

}  // namespace

namespace detail {

bool constant_time_equal(std::string_view a, std::string_view b) {
  // Runs over the longer input whatever the content, so the time reveals no matching prefix.
  volatile unsigned char diff = a.size() == b.size() ? 0 : 1;
  const std::size_t n = std::max(a.size(), b.size());
  for (std::size_t i = 0; i < n; ++i) {
    const auto x = static_cast<unsigned char>(i < a.size() ? a[i] : 0);
    const auto y = static_cast<unsigned char>(i < b.size() ? b[i] : 0);
    diff = diff | static_cast<unsigned char>(x ^ y);
  }
  return diff == 0;
}

class Session;

struct ServerState : std::enable_shared_from_this<ServerState> {
  ServerState(asio::io_context& io_context, ServerConfig cfg, const Dispatcher& d)
      : io(io_context), config(std::move(cfg)), dispatcher(d), acceptor(io) {}

  void admit(std::unique_ptr<Transport> transport);

  /// The token check of every session and the HTTP side: a wrong token is counted in a window
  /// of one minute, and once the window holds max_auth_failures_per_minute no token is
  /// compared at all, so opening more connections does not buy more guesses.
  TokenVerdict check_token(std::string_view guess, std::string_view token) {
    if (token.empty()) return TokenVerdict::ok;
    const auto now = std::chrono::steady_clock::now();
    std::lock_guard lock(mutex);
    while (!auth_failures.empty() && now - auth_failures.front() >= std::chrono::minutes(1)) {
      auth_failures.pop_front();
    }
    const auto limit = static_cast<std::size_t>(std::max(0, config.max_auth_failures_per_minute));
    if (limit > 0 && auth_failures.size() >= limit) return TokenVerdict::limited;
    if (constant_time_equal(guess, token)) return TokenVerdict::ok;
    auth_failures.push_back(now);
    return TokenVerdict::wrong;
  }

  asio::io_context& io;
  const ServerConfig config;
  const Dispatcher& dispatcher;
  Server::SessionCallback on_open;
  Server::SessionCallback on_close;
  tcp::acceptor acceptor;
  std::atomic<std::uint16_t> port{0};
  std::atomic<std::uint64_t> dropped{0};
  std::atomic<std::size_t> queued_bytes{0};
  std::atomic<std::size_t> peak_queued_bytes{0};
  std::atomic<std::uint64_t> overflow_closes{0};
  std::atomic<std::uint64_t> auth_timeouts{0};
  std::atomic<std::size_t> in_flight{0};

  mutable std::mutex mutex;
  bool stopped = false;       // guarded by mutex
  std::uint64_t next_id = 1;  // guarded by mutex
  // Weak: sessions are kept alive by their own coroutines, never by the registry.
  std::map<std::uint64_t, std::weak_ptr<Session>> sessions;  // guarded by mutex
  std::deque<std::chrono::steady_clock::time_point> auth_failures;  // guarded by mutex
};

/// One connection. All members except the topic set and the atomics are touched only on the io
/// thread.
class Session final : public SessionContext, public std::enable_shared_from_this<Session> {
 public:
  Session(std::unique_ptr<Transport> transport, std::shared_ptr<ServerState> server, SessionInfo info)
      : transport_(std::move(transport)),
        executor_(transport_->executor()),
        server_(std::move(server)),
        config_(server_->config),
        info_(std::move(info)),
        max_in_flight_(std::max<std::size_t>(1, config_.max_pending_requests)),
        write_signal_(executor_),
        space_signal_(executor_),
        auth_timer_(executor_),
        authenticated_(config_.token.empty()) {}

  /// Thread-safe.
  void start() {
    asio::post(executor_, [self = shared_from_this()] { self->begin(); });
  }

  /// Thread-safe: closes at once, discarding queued output.
  void stop() {
    asio::post(executor_, [self = shared_from_this()] { self->close(); });
  }

  /// Thread-safe: queues an already serialised notification.
  void deliver(std::shared_ptr<const std::string> line) {
    asio::post(executor_, [self = shared_from_this(), line = std::move(line)] {
      self->enqueue_notification(line);
    });
  }

  const SessionInfo& info() const noexcept override { return info_; }
  bool authenticated() const noexcept override { return authenticated_; }
  bool open() const noexcept override { return open_; }

  void subscribe(std::string topic) override {
    std::lock_guard lock(topics_mutex_);
    topics_.insert(std::move(topic));
  }
  void unsubscribe(std::string_view topic) override {
    std::lock_guard lock(topics_mutex_);
    if (auto it = topics_.find(topic); it != topics_.end()) topics_.erase(it);
  }
  bool subscribed(std::string_view topic) const override {
    std::lock_guard lock(topics_mutex_);
    return topics_.find(topic) != topics_.end();
  }
  std::vector<std::string> topics() const override {
    std::lock_guard lock(topics_mutex_);
    return {topics_.begin(), topics_.end()};
  }
  void notify(std::string_view method, json params) override {
    deliver(
        std::make_shared<const std::string>(to_line(make_notification(method, std::move(params)))));
  }
  std::uint64_t dropped_notifications() const noexcept override { return dropped_; }

 private:
  /// The cancellation signal of one request line in flight. Slots are reused, so starting a
  /// request allocates no signal; a deque keeps their addresses stable as it grows.
  struct Slot {
    asio::cancellation_signal signal;
    bool busy = false;
  };

  void begin() {
    json hello = config_.hello.is_object() ? config_.hello : json::object();
    if (!hello.contains("auth_required")) hello["auth_required"] = !config_.token.empty();
    if (!hello.contains("session")) hello["session"] = info_.id;
    enqueue_response(to_line(make_notification("hello", std::move(hello))));

    spawn("read", [](std::shared_ptr<Session> s) { return s->read_loop(); });
    spawn("write", [](std::shared_ptr<Session> s) { return s->write_loop(); });
    if (!authenticated_ && config_.auth_timeout.count() > 0) {
      auth_timer_.expires_after(config_.auth_timeout);
      auth_timer_.async_wait([self = shared_from_this()](error_code ec) {
        if (!ec) self->auth_timed_out();
      });
    }
    spdlog::info("session {} ({}): open", info_.id, info_.peer);
    invoke(server_->on_open, "open callback");
  }

  template <class Loop>
  void spawn(const char* name, Loop loop) {
    auto self = shared_from_this();
    asio::co_spawn(executor_, loop(self), [self, name](std::exception_ptr e) {
      if (!e) return;
      log_exception(std::string("session ") + std::to_string(self->info_.id) + " " + name, e);
      self->close();
    });
  }

  void invoke(const Server::SessionCallback& callback, const char* what) {
    if (!callback) return;
    try {
      callback(info_);
    } catch (const std::exception& e) {
      spdlog::error("session {}: {} threw: {}", info_.id, what, e.what());
    } catch (...) {
      spdlog::error("session {}: {} threw", info_.id, what);
    }
  }

  asio::awaitable<void> read_loop() {
    using Kind = Inbound::Kind;
    for (;;) {
      if (socket_closed_) co_return;
      // Once stopping, input is read only to see the client's close, which ends the linger.
      Inbound in = co_await transport_->read(stopping_);
      switch (in.kind) {
        case Kind::timeout: {
          const auto limit = in.partial ? config_.partial_line_timeout : config_.idle_timeout;
          spdlog::info("session {} ({}): {} timeout", info_.id, info_.peer,
                       in.partial ? "partial-line" : "idle");
          finish(timeout_line(in.partial, limit));
          continue;
        }
        case Kind::too_large:
          spdlog::info("session {} ({}): message over {} bytes", info_.id, info_.peer,
                       config_.max_line_bytes);
          finish(too_large_line(config_.max_line_bytes));
          continue;
        case Kind::unsupported:
          spdlog::info("session {} ({}): {}", info_.id, info_.peer, in.text);
          finish(fatal_line(ErrorCode::invalid_request, "Invalid Request: " + in.text,
                            "unsupported frame"));
          continue;
        case Kind::closed:
        case Kind::failed:
          reader_done_ = true;
          if (in.kind == Kind::closed) {
            // The client is gone or sends nothing more: either way nothing waits for it.
            if (!closed_) conclude();
          } else if (in.error != asio::error::operation_aborted) {
            spdlog::debug("session {}: read: {}", info_.id, in.error.message());
            close();
          }
          write_signal_.cancel();  // ends the writer's linger
          co_return;
        case Kind::message:
          break;
      }
      if (stopping_) continue;
      // Back-pressure: with too many requests in flight or too many replies unread, the
      // client stops being read until one completes or the writer makes progress.
      while (!stopping_ &&
             (in_flight_ >= max_in_flight_ || out_.size() > config_.max_queued_messages)) {
        reader_waiting_ = true;
        space_signal_.expires_at(asio::steady_timer::time_point::max());
        co_await space_signal_.async_wait(kUseTuple);
        reader_waiting_ = false;
      }
      if (stopping_) continue;
      start_request(std::move(in.text));
    }
  }

  /// Runs one request line as its own coroutine, so a handler that waits does not hold up the
  /// lines after it; the slot's signal cancels it when the session closes.
  void start_request(std::string line) {
    Slot* slot = nullptr;
    if (free_slots_.empty()) {
      slot = &slots_.emplace_back();
    } else {
      slot = free_slots_.back();
      free_slots_.pop_back();
    }
    slot->busy = true;
    ++in_flight_;
    ++server_->in_flight;
    asio::co_spawn(executor_, process_line(std::move(line)),
                   asio::bind_cancellation_slot(
                       slot->signal.slot(), [self = shared_from_this(), slot](std::exception_ptr e) {
                         self->request_done(*slot, e);
                       }));
  }

  void request_done(Slot& slot, std::exception_ptr e) {
    slot.busy = false;
    free_slots_.push_back(&slot);
    --in_flight_;
    --server_->in_flight;
    if (e) {
      // Once closed, an exception is the cancellation the line was sent.
      if (!closed_) {
        log_exception("session " + std::to_string(info_.id) + " request", e);
        close();
      }
      return;
    }
    if (stopping_ && in_flight_ == 0 && !closed_) conclude();
    if (reader_waiting_) space_signal_.cancel();
  }

  asio::awaitable<void> process_line(std::string line) {
    Message message = parse_message(line, config_.parse_limits);
    if (!message.batch) {
      auto reply = co_await handle_entry(message.entries.front());
      if (reply) enqueue_response(to_line(*reply));
      co_return;
    }
    json replies = json::array();
    for (auto& entry : message.entries) {
      // Nothing more starts for a closed session, nor once the close for wrong tokens is
      // decided.
      if (closed_ || auth_closing_) break;
      auto reply = co_await handle_entry(entry);
      if (reply) replies.push_back(std::move(*reply));
    }
    if (!replies.empty()) enqueue_response(to_line(replies));
  }

  asio::awaitable<std::optional<json>> handle_entry(Entry& entry) {
    if (auto* error = std::get_if<json>(&entry)) co_return std::move(*error);
    co_return co_await handle_request(std::get<Request>(entry));
  }

  asio::awaitable<std::optional<json>> handle_request(const Request& request) {
    std::optional<RpcError> error;
    json result;
    bool auth_failed = false;
    try {
      if (request.method == "auth") {
        // One guess per auth_failure_delay, in turn, even when auth calls are pipelined.
        const auto now = std::chrono::steady_clock::now();
        const auto turn = std::max(now, next_auth_turn_);
        next_auth_turn_ = turn + config_.auth_failure_delay;
        if (turn > now) {
          asio::steady_timer wait(executor_, turn);
          co_await wait.async_wait(kUseTuple);
        }
        if (closed_ || auth_closing_) co_return std::nullopt;
        result = authenticate(request.params, auth_failed);
      } else if (!authenticated_) {
        throw RpcError(ErrorCode::unauthorized,
                       "authentication required: call 'auth' with the token first");
      } else {
        result = co_await server_->dispatcher.call(*this, request);
      }
    } catch (const RpcError& e) {
      error = e;
    } catch (const std::exception& e) {
      // After a close, failures are the cancellation the handler was sent: nobody to tell.
      if (!closed_) {
        spdlog::error("session {} ({}): method {} failed: {}", info_.id, info_.peer,
                      quote_bounded(request.method), e.what());
      }
      error = RpcError(ErrorCode::internal_error, "Internal error");
    } catch (...) {
      spdlog::error("session {} ({}): method {} failed with a non-standard exception", info_.id,
                    info_.peer, quote_bounded(request.method));
      error = RpcError(ErrorCode::internal_error, "Internal error");
    }
    if (closed_) co_return std::nullopt;
    if (auth_failed && config_.auth_failure_delay.count() > 0) {
      asio::steady_timer delay(executor_, config_.auth_failure_delay);
      co_await delay.async_wait(kUseTuple);
    }
    if (request.is_notification()) co_return std::nullopt;
    if (error) co_return make_error(*request.id, *error);
    co_return make_result(*request.id, std::move(result));
  }

  json authenticate(const json& params, bool& failed) {
    Params p(params);
    const std::string token = p.require_string("token", 1024, true);
    p.finish();
    const auto verdict = server_->check_token(token, config_.token);
    if (verdict == TokenVerdict::ok) {
      authenticated_ = true;
      auth_failures_ = 0;
      auth_timer_.cancel();
      return json{{"authenticated", true}};
    }
    failed = true;
    if (verdict == TokenVerdict::limited) {
      spdlog::warn("session {} ({}): token not checked: {} wrong tokens within a minute", info_.id,
                   info_.peer, config_.max_auth_failures_per_minute);
      throw RpcError(ErrorCode::unauthorized,
                     "too many wrong tokens on this server (limit " +
                         std::to_string(config_.max_auth_failures_per_minute) +
                         " a minute); try again later",
                     json{{"rate_limited", true}, {"retry_after_s", 60}});
    }
    ++auth_failures_;
    const int left = std::max(0, config_.max_auth_failures - auth_failures_);
    spdlog::warn("session {} ({}): wrong token ({} attempts left)", info_.id, info_.peer, left);
    if (left == 0) {
      auth_closing_ = true;
      finish(std::string());
    }
    throw RpcError(ErrorCode::unauthorized,
                   left == 0 ? "invalid token; closing the connection" : "invalid token",
                   json{{"attempts_left", left}});
  }

  void auth_timed_out() {
    if (authenticated_ || stopping_) return;
    spdlog::info("session {} ({}): not authenticated within {}, closing", info_.id, info_.peer,
                 seconds_text(config_.auth_timeout));
    ++server_->auth_timeouts;
    finish(fatal_line(ErrorCode::unauthorized,
                      "not authenticated within " + seconds_text(config_.auth_timeout) +
                          "; closing the connection",
                      to_string(ErrorCode::unauthorized)));
  }

  asio::awaitable<void> write_loop() {
    std::vector<std::shared_ptr<const std::string>> batch;
    asio::steady_timer deadline(executor_);
    while (!socket_closed_) {
      if (out_.empty()) {
        if (closed_) {
          co_await linger();
          co_return;
        }
        write_signal_.expires_at(asio::steady_timer::time_point::max());
        writer_parked_ = true;
        co_await write_signal_.async_wait(kUseTuple);
        writer_parked_ = false;
        continue;
      }
      const std::size_t count = std::min(out_.size(), kMaxWriteBatch);
      batch.assign(out_.begin(), out_.begin() + static_cast<std::ptrdiff_t>(count));
      deadline.expires_after(config_.write_timeout);
      auto result = co_await (transport_->write(batch) || deadline.async_wait(kUseTuple));
      if (result.index() == 1) {
        spdlog::warn("session {} ({}): write stalled for {}, closing", info_.id, info_.peer,
                     seconds_text(config_.write_timeout));
        close();
        co_return;
      }
      if (const error_code ec = std::get<0>(result)) {
        spdlog::debug("session {}: write: {}", info_.id, ec.message());
        close();
        co_return;
      }
      // The socket may have closed while the completed write was waiting to resume; out_ is gone.
      if (socket_closed_) co_return;
      std::size_t written = 0;
      for (std::size_t i = 0; i < count; ++i) written += out_[i]->size();
      out_.erase(out_.begin(), out_.begin() + static_cast<std::ptrdiff_t>(count));
      release_queued(written);
      if (reader_waiting_) space_signal_.cancel();
    }
  }

  /// Everything is sent: half-close, then give the client a moment to close its side.
  asio::awaitable<void> linger() {
    asio::steady_timer bound(executor_, kLinger);
    co_await (transport_->shutdown_send() || bound.async_wait(kUseTuple));
    if (!reader_done_ && !socket_closed_) {
      // A client that stalled mid-line is not waited for longer than it was allowed to stall.
      write_signal_.expires_after(std::min(kLinger, config_.partial_line_timeout));
      co_await write_signal_.async_wait(kUseTuple);
    }
    close_socket();
  }

  /// The session will close: no further request line starts. `final_line` (if any) is sent
  /// after the replies of the requests in flight, then the session closes.
  void finish(std::string final_line) {
    if (stopping_) return;
    stopping_ = true;
    final_line_ = std::move(final_line);
    if (reader_waiting_) space_signal_.cancel();
    if (in_flight_ == 0) conclude();
  }

  /// Queues the final line owed and closes, flushing what is queued.
  void conclude() {
    if (!final_line_.empty()) enqueue_response(std::exchange(final_line_, std::string()));
    end(true);
  }

  void enqueue_response(std::string line) {
    if (closed_) return;
    // One reply is always taken into an empty queue: it is already in memory either way.
    if (!out_.empty() && queued_bytes_ + line.size() > config_.max_queued_bytes) {
      spdlog::warn("session {} ({}): client not reading its replies, {} bytes queued (limit {}), "
                   "closing",
                   info_.id, info_.peer, queued_bytes_ + line.size(), config_.max_queued_bytes);
      ++server_->overflow_closes;
      close();
      return;
    }
    queue(std::make_shared<const std::string>(std::move(line)));
  }

  void enqueue_notification(const std::shared_ptr<const std::string>& line) {
    if (closed_) return;
    if (out_.size() >= config_.max_queued_messages ||
        queued_bytes_ + line->size() > config_.max_queued_bytes) {
      const std::uint64_t dropped = ++dropped_;
      ++server_->dropped;
      // Logged at 1, 2, 4, 8, ... drops: visible without flooding the log at 1 kHz.
      if ((dropped & (dropped - 1)) == 0) {
        spdlog::warn("session {} ({}): slow reader, {} notifications dropped", info_.id, info_.peer,
                     dropped);
      }
      return;
    }
    queue(line);
  }

  void queue(std::shared_ptr<const std::string> line) {
    // With nothing in flight, what the socket takes at once goes now: through the writer it
    // would wait a scheduler turn, on the critical path of every reply. The writer is woken all
    // the same, so the lines that follow in this turn (a pipelined burst) queue behind it and
    // go out batched.
    if (std::exchange(writer_parked_, false)) {
      const std::size_t sent = transport_->try_write_now(*line);
      if (sent == line->size()) {
        write_signal_.cancel();
        return;
      }
      if (sent > 0) line = std::make_shared<const std::string>(line->substr(sent));
    }
    queued_bytes_ += line->size();
    server_->queued_bytes += line->size();
    auto peak = server_->peak_queued_bytes.load(std::memory_order_relaxed);
    while (queued_bytes_ > peak &&
           !server_->peak_queued_bytes.compare_exchange_weak(peak, queued_bytes_,
                                                             std::memory_order_relaxed)) {
    }
    out_.push_back(std::move(line));
    write_signal_.cancel();
  }

  void release_queued(std::size_t bytes) {
    queued_bytes_ -= bytes;
    server_->queued_bytes -= bytes;
  }

  /// Closes at once, discarding queued output.
  void close() { end(false); }

  /// Ends the session for the application: cancels every handler in flight (they resume with
  /// operation_aborted), so no batch entry starts any more, and runs the close callback now,
  /// not after the handlers finish. With `flush`, the writer still sends what is queued, then
  /// closes the socket; otherwise the socket closes at once.
  void end(bool flush) {
    const bool first = !closed_;
    if (first) {
      closed_ = true;
      open_ = false;
      stopping_ = true;
      auth_timer_.cancel();
      // Emitted from a handler of its own, when every request coroutine is suspended: a
      // coroutine cancelled while it runs (this may be one) throws out of co_spawn's epilogue.
      asio::post(executor_, [self = shared_from_this()] {
        for (auto& slot : self->slots_) {
          if (slot.busy) slot.signal.emit(asio::cancellation_type::terminal);
        }
      });
    }
    if (flush && !socket_closed_ && !(out_.empty() && reader_done_)) {
      write_signal_.cancel();
      if (reader_waiting_) space_signal_.cancel();
    } else {
      close_socket();  // before the callback, so the client slot is free when it runs
    }
    if (first) {
      spdlog::info("session {} ({}): closed", info_.id, info_.peer);
      invoke(server_->on_close, "close callback");
    }
  }

  void close_socket() {
    if (socket_closed_) return;
    socket_closed_ = true;
    transport_->close();
    write_signal_.cancel();
    space_signal_.cancel();
    out_.clear();
    release_queued(queued_bytes_);
    std::lock_guard lock(server_->mutex);
    server_->sessions.erase(info_.id);
  }

  std::unique_ptr<Transport> transport_;
  asio::any_io_executor executor_;
  std::shared_ptr<ServerState> server_;
  const ServerConfig& config_;
  const SessionInfo info_;
  const std::size_t max_in_flight_;
  asio::steady_timer write_signal_;  // wakes the writer: output queued, closing, EOF
  bool writer_parked_ = false;       // the writer waits on write_signal_, and no line has come since
  asio::steady_timer space_signal_;  // wakes the reader: a request completed, output written
  asio::steady_timer auth_timer_;
  std::deque<std::shared_ptr<const std::string>> out_;
  std::size_t queued_bytes_ = 0;  // bytes in out_, including a write in progress
  std::deque<Slot> slots_;
  std::vector<Slot*> free_slots_;
  std::size_t in_flight_ = 0;
  std::string final_line_;     // owed once the requests in flight are answered
  bool stopping_ = false;      // no further request line starts
  bool auth_closing_ = false;  // not even the rest of a running batch
  bool closed_ = false;        // closed for the application; output may still be flushing
  bool socket_closed_ = false;
  bool reader_waiting_ = false;
  bool reader_done_ = false;
  int auth_failures_ = 0;
  std::chrono::steady_clock::time_point next_auth_turn_{};
  std::atomic<bool> authenticated_;
  std::atomic<bool> open_{true};
  std::atomic<std::uint64_t> dropped_{0};
  mutable std::mutex topics_mutex_;
  std::set<std::string, std::less<>> topics_;  // guarded by topics_mutex_
};

namespace {

/// A client over max_clients: one error line, half-close, brief linger, close.
asio::awaitable<void> reject(std::unique_ptr<Transport> transport, std::string line) {
  asio::steady_timer timer(transport->executor(), kLinger);
  const std::shared_ptr<const std::string> lines[] = {std::make_shared<const std::string>(std::move(line))};
  co_await (transport->write(lines) || timer.async_wait(kUseTuple));
  timer.expires_after(kLinger);
  co_await (transport->shutdown_send() || timer.async_wait(kUseTuple));
  timer.expires_after(kLinger);
  co_await (transport->read(true) || timer.async_wait(kUseTuple));  // the client's close
  transport->close();
}

asio::awaitable<void> accept_loop(std::shared_ptr<ServerState> state) {
  for (;;) {
    tcp::socket socket(state->io);
    const auto accepted = co_await state->acceptor.async_accept(socket, kUseTuple);
    if (const error_code ec = std::get<0>(accepted)) {
      if (ec == asio::error::operation_aborted || !state->acceptor.is_open()) co_return;
      spdlog::warn("protocol: accept failed: {}", ec.message());
      asio::steady_timer backoff(state->acceptor.get_executor(), kAcceptBackoff);
      co_await backoff.async_wait(kUseTuple);
      continue;
    }
    error_code ignored;
    socket.set_option(tcp::no_delay(true), ignored);
    state->admit(make_line_transport(std::move(socket), state->config));
  }
}

}  // namespace

void ServerState::admit(std::unique_ptr<Transport> transport) {
  SessionInfo info{0, transport->peer()};
  std::shared_ptr<Session> session;
  {
    std::lock_guard lock(mutex);
    if (stopped) return;  // the socket closes as it goes out of scope
    if (sessions.size() >= config.max_clients) {
      spdlog::warn("protocol: rejecting {}: {} clients connected", info.peer, sessions.size());
    } else {
      info.id = next_id++;
      session = std::make_shared<Session>(std::move(transport), shared_from_this(), info);
      sessions.emplace(info.id, session);
    }
  }
  if (session) {
    session->start();
    return;
  }
  auto executor = transport->executor();
  asio::co_spawn(executor,
                 reject(std::move(transport), fatal_line(ErrorCode::busy,
                                                      "too many clients (limit " +
                                                          std::to_string(config.max_clients) + ")",
                                                      to_string(ErrorCode::busy))),
                 [](std::exception_ptr e) { log_exception("reject", e); });
}

}  // namespace detail

bool is_loopback(const std::string& host) {
  if (host == "localhost") return true;
  error_code ec;
  const auto address = asio::ip::make_address(host, ec);
  if (ec) return false;
  if (address.is_v4()) return address.to_v4().is_loopback();
  const auto v6 = address.to_v6();
  if (v6.is_loopback()) return true;
  return v6.is_v4_mapped() && asio::ip::make_address_v4(asio::ip::v4_mapped, v6).is_loopback();
}

Server::Server(asio::io_context& io, ServerConfig config, const Dispatcher& dispatcher)
    : state_(std::make_shared<detail::ServerState>(io, std::move(config), dispatcher)) {}

Server::~Server() { stop(); }

void Server::on_session_open(SessionCallback callback) { state_->on_open = std::move(callback); }

void Server::on_session_close(SessionCallback callback) { state_->on_close = std::move(callback); }

void Server::listen() {
  const auto& config = state_->config;
  if (state_->acceptor.is_open()) return;
  state_->port = detail::bind_and_listen(state_->acceptor, config.host, config.port,
                                         !config.token.empty(), "JSON-RPC");
}

void Server::start() {
  listen();
  auto& acceptor = state_->acceptor;
  asio::co_spawn(acceptor.get_executor(), detail::accept_loop(state_),
                 [](std::exception_ptr e) { log_exception("accept loop", e); });
}

void Server::stop() {
  std::vector<std::shared_ptr<detail::Session>> sessions;
  {
    std::lock_guard lock(state_->mutex);
    if (state_->stopped) return;
    state_->stopped = true;
    for (const auto& [id, weak] : state_->sessions) {
      if (auto session = weak.lock()) sessions.push_back(std::move(session));
    }
  }
  // Closing the acceptor on the io thread also ends the accept loop.
  asio::post(state_->acceptor.get_executor(), [state = state_] {
    error_code ignored;
    state->acceptor.close(ignored);
  });
  for (const auto& session : sessions) session->stop();
}

std::uint16_t Server::port() const noexcept { return state_->port; }

void Server::admit(std::unique_ptr<detail::Transport> transport) { state_->admit(std::move(transport)); }

const ServerConfig& Server::config() const noexcept { return state_->config; }

TokenVerdict Server::check_token(std::string_view guess, std::string_view token) {
  return state_->check_token(guess, token);
}

bool Server::notify(std::uint64_t session_id, std::string_view method, const json& params) {
  std::shared_ptr<detail::Session> session;
  {
    std::lock_guard lock(state_->mutex);
    const auto it = state_->sessions.find(session_id);
    if (it != state_->sessions.end()) session = it->second.lock();
  }
  if (!session) return false;
  session->deliver(std::make_shared<const std::string>(to_line(make_notification(method, params))));
  return true;
}

std::size_t Server::publish(std::string_view topic, std::string_view method, const json& params) {
  std::vector<std::shared_ptr<detail::Session>> targets;
  {
    std::lock_guard lock(state_->mutex);
    for (const auto& [id, weak] : state_->sessions) {
      auto session = weak.lock();
      if (session && session->subscribed(topic)) targets.push_back(std::move(session));
    }
  }
  if (targets.empty()) return 0;
  auto line = std::make_shared<const std::string>(to_line(make_notification(method, params)));
  for (const auto& session : targets) session->deliver(line);
  return targets.size();
}

bool Server::has_subscribers(std::string_view topic) const {
  std::lock_guard lock(state_->mutex);
  for (const auto& [id, weak] : state_->sessions) {
    auto session = weak.lock();
    if (session && session->subscribed(topic)) return true;
  }
  return false;
}

std::size_t Server::broadcast(std::string_view method, const json& params) {
  std::vector<std::shared_ptr<detail::Session>> targets;
  {
    std::lock_guard lock(state_->mutex);
    for (const auto& [id, weak] : state_->sessions) {
      if (auto session = weak.lock()) targets.push_back(std::move(session));
    }
  }
  if (targets.empty()) return 0;
  auto line = std::make_shared<const std::string>(to_line(make_notification(method, params)));
  for (const auto& session : targets) session->deliver(line);
  return targets.size();
}

std::size_t Server::session_count() const {
  std::lock_guard lock(state_->mutex);
  return state_->sessions.size();
}

std::uint64_t Server::dropped_notifications() const noexcept { return state_->dropped; }

ServerStats Server::stats() const {
  ServerStats stats;
  stats.sessions = session_count();
  stats.requests_in_flight = state_->in_flight;
  stats.queued_bytes = state_->queued_bytes;
  stats.peak_queued_bytes = state_->peak_queued_bytes;
  stats.dropped_notifications = state_->dropped;
  stats.overflow_closes = state_->overflow_closes;
  stats.auth_timeouts = state_->auth_timeouts;
  return stats;
}

}  // namespace coil::protocol
