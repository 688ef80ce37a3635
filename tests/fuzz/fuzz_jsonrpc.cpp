// libFuzzer harness: one request line through the JSON-RPC codec, the dispatcher and the params
// reader, as the server handles it. Any exception other than RpcError, and any reply that is
// not one JSON line, is a defect; so is anything the sanitizers find.
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <string_view>
#include <variant>

#include <boost/asio/co_spawn.hpp>
#include <boost/asio/detached.hpp>
#include <boost/asio/io_context.hpp>
#include <nlohmann/json.hpp>

#include "coil/protocol/dispatcher.hpp"
#include "coil/protocol/errors.hpp"
#include "coil/protocol/jsonrpc.hpp"
#include "coil/protocol/params.hpp"

namespace {

using nlohmann::json;
using namespace coil::protocol;
namespace asio = boost::asio;

class Session final : public SessionContext {
 public:
  const SessionInfo& info() const noexcept override { return info_; }
  bool authenticated() const noexcept override { return true; }
  bool open() const noexcept override { return true; }
  void subscribe(std::string) override {}
  void unsubscribe(std::string_view) override {}
  bool subscribed(std::string_view) const override { return false; }
  std::vector<std::string> topics() const override { return {}; }
  void notify(std::string_view, json) override {}
  std::uint64_t dropped_notifications() const noexcept override { return 0; }

 private:
  SessionInfo info_{1, "fuzz"};
};

/// Methods that read params the way coild's do: every reader and its bounds.
Dispatcher make_dispatcher() {
  Dispatcher d;
  d.add("field.set", [](SessionContext&, const json& params) {
    Params p(params);
    auto b = p.require_vec3("B_nT");
    bool wait = p.optional_bool("wait").value_or(false);
    double timeout = p.optional_number("timeout_s", 0.0, 3600.0).value_or(30.0);
    p.finish();
    return json{{"B_nT", b}, {"wait", wait}, {"timeout_s", timeout}};
  });
  d.add("sweep.start", [](SessionContext&, const json& params) {
    Params p(params);
    auto samples = p.optional_int("samples", 1, 100000).value_or(10);
    auto name = p.require_string("magnetometer", 64);
    auto shells = p.optional_raw("shells_nT");
    auto background = p.optional_vec3("background_nT");
    p.finish();
    return json{{"samples", samples}, {"magnetometer", name}, {"shells", shells ? *shells : json()},
                {"background", background ? json(*background) : json()}};
  });
  d.add("subscribe", [](SessionContext&, const json& params) {
    Params p(params);
    auto topics = p.require_string_array("topics", 8, 32);
    p.finish();
    return json{{"topics", topics}};
  });
  d.add("control.acquire", [](SessionContext&, const json& params) {
    Params p(params);
    auto owner = p.optional_string("owner", 64);
    auto lease = p.optional_number("lease_s", 0.0, 86400.0);
    bool force = p.require_bool("force");
    p.finish();
    return json{{"owner", owner.value_or("")}, {"lease_s", lease.value_or(60.0)}, {"force", force}};
  });
  return d;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  static const Dispatcher dispatcher = make_dispatcher();
  const std::string_view line(reinterpret_cast<const char*>(data), size);
  const Message message = parse_message(line);
  asio::io_context io;
  Session session;
  json replies = json::array();
  for (const Entry& entry : message.entries) {
    if (const auto* error = std::get_if<json>(&entry)) {
      replies.push_back(*error);
      continue;
    }
    const Request& request = std::get<Request>(entry);
    asio::co_spawn(
        io,
        [&]() -> asio::awaitable<void> {
          try {
            json result = co_await dispatcher.call(session, request);
            if (request.id) replies.push_back(make_result(*request.id, std::move(result)));
          } catch (const RpcError& e) {
            if (request.id) replies.push_back(make_error(*request.id, e));
          }
        },
        [](std::exception_ptr e) {
          if (e) std::abort();  // anything but RpcError escaped a handler
        });
  }
  io.run();
  const std::string out = to_line(message.batch ? replies : (replies.empty() ? json() : replies[0]));
  if (out.empty() || out.back() != '\n' || out.find('\n') != out.size() - 1) std::abort();
  return 0;
}
