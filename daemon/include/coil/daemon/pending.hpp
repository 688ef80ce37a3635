// Pending<T>: a one-shot result that one coroutine awaits and an event completes.
#pragma once

#include <functional>
#include <memory>
#include <optional>
#include <utility>

#include <boost/asio/any_io_executor.hpp>
#include <boost/asio/associated_cancellation_slot.hpp>
#include <boost/asio/associated_executor.hpp>
#include <boost/asio/async_result.hpp>
#include <boost/asio/post.hpp>

#include "coil/daemon/error.hpp"

namespace coil::daemon {

namespace asio = boost::asio;

/// The waiter side and the completing side of one Outcome<T>, both on one executor (the
/// controller's). The first complete() wins; a waiter that is cancelled through its
/// cancellation slot (its session closed, its sweep was cancelled) gets Reason::cancelled.
/// Copies share the state.
template <class T>
class Pending {
 public:
  explicit Pending(asio::any_io_executor executor) : state_(std::make_shared<State>(std::move(executor))) {}

  bool done() const { return state_->done; }

  void complete(Outcome<T> outcome) const {
    State& s = *state_;
    if (s.done) return;
    s.done = true;
    if (s.callback) {
      fire(s, std::move(outcome));
    } else {
      s.value.emplace(std::move(outcome));
    }
  }

  template <asio::completion_token_for<void(Outcome<T>)> Token>
  auto async_wait(Token&& token) const {
    return asio::async_initiate<Token, void(Outcome<T>)>(
        [](auto handler, std::shared_ptr<State> state) {
          using Handler = decltype(handler);
          auto slot = asio::get_associated_cancellation_slot(handler);
          state->waiter_executor = asio::get_associated_executor(handler, state->executor);
          auto shared = std::make_shared<Handler>(std::move(handler));
          state->callback = [shared](Outcome<T> o) { std::move(*shared)(std::move(o)); };
          if (state->value) {
            Outcome<T> v = std::move(*state->value);
            state->value.reset();
            fire(*state, std::move(v));
            return;
          }
          if (slot.is_connected()) {
            std::weak_ptr<State> weak = state;
            slot.assign([weak](asio::cancellation_type) {
              auto s = weak.lock();
              if (!s || !s->callback) return;
              s->done = true;
              fire(*s, make_error(Reason::cancelled, "cancelled"));
            });
          }
        },
        token, state_);
  }

 private:
  struct State {
    explicit State(asio::any_io_executor e) : executor(e), waiter_executor(std::move(e)) {}
    asio::any_io_executor executor;
    asio::any_io_executor waiter_executor;
    bool done = false;
    std::optional<Outcome<T>> value;
    std::function<void(Outcome<T>)> callback;
  };

  static void fire(State& s, Outcome<T> outcome) {
    auto callback = std::move(s.callback);
    s.callback = nullptr;
    asio::post(s.waiter_executor, [callback = std::move(callback), outcome = std::move(outcome)]() mutable {
      callback(std::move(outcome));
    });
  }

  std::shared_ptr<State> state_;
};

}  // namespace coil::daemon
