// Dispatcher: method table.
#include "coil/protocol/dispatcher.hpp"

#include <utility>

#include "coil/protocol/errors.hpp"

namespace coil::protocol {

namespace detail {

/// Reports from its destructor, so that a handler that throws or is cancelled counts too.
struct RequestTiming {
  const Dispatcher::Observer& observer;
  std::string_view method;
  std::chrono::steady_clock::time_point started = std::chrono::steady_clock::now();
  ~RequestTiming() {
    if (observer) observer(method, std::chrono::steady_clock::now() - started);
  }
};

}  // namespace detail

void Dispatcher::add(std::string method, SyncHandler handler) {
  // The coroutine lambda lives in handlers_, so its capture outlives every call it starts.
  handlers_.insert_or_assign(
      std::move(method),
      [h = std::move(handler)](SessionContext& session, const nlohmann::json& params)
          -> asio::awaitable<nlohmann::json> { co_return h(session, params); });
}

void Dispatcher::add_async(std::string method, AsyncHandler handler) {
  handlers_.insert_or_assign(std::move(method), std::move(handler));
}

bool Dispatcher::has(std::string_view method) const { return handlers_.contains(method); }

std::vector<std::string> Dispatcher::methods() const {
  std::vector<std::string> names;
  names.reserve(handlers_.size());
  for (const auto& [name, handler] : handlers_) names.push_back(name);
  return names;
}

asio::awaitable<nlohmann::json> Dispatcher::call(SessionContext& session,
                                                 const Request& request) const {
  const auto it = handlers_.find(request.method);
  if (it == handlers_.end()) throw RpcError::method_not_found(request.method);
  const detail::RequestTiming timing{observer_, it->first};
  if (before_) before_(session, request);
  nlohmann::json result = co_await it->second(session, request.params);
  if (after_) after_(session, request);
  co_return result;
}

}  // namespace coil::protocol
