// fault.list, fault.clear, control.acquire, control.renew, control.release, subscribe,
// unsubscribe.
#include <algorithm>

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include "api/errors.hpp"
#include "coil/daemon/api.hpp"
#include "coil/daemon/json.hpp"
#include "coil/protocol/params.hpp"

namespace coil::daemon {

using nlohmann::json;
using protocol::ErrorCode;
using protocol::Params;
using protocol::RpcError;
using protocol::SessionContext;

namespace {

const char* const kTopics[] = {"status", "readings", "faults", "sweep", "profile"};

std::vector<std::string> topics_of(const json& params) {
  Params p(params);
  auto topics = p.require_string_array("topics", 8, 32);
  p.finish();
  for (std::size_t i = 0; i < topics.size(); ++i) {
    if (std::find(std::begin(kTopics), std::end(kTopics), topics[i]) == std::end(kTopics)) {
      throw RpcError::invalid_params(fmt::format("unknown topic {}; allowed: status, readings, faults, sweep",
                                                 protocol::quote_bounded(topics[i])),
                                     fmt::format("/params/topics/{}", i));
    }
  }
  return topics;
}

}  // namespace

void Api::add_control_methods(protocol::Dispatcher& d) {
  Controller& controller = facility_.controller;

  d.add("fault.list", [&controller](SessionContext&, const json& params) {
    Params(params).finish();
    json faults = json::array();
    for (const auto& f : controller.faults()) faults.push_back(to_json(f));
    return json{{"faults", faults}};
  });

  d.add("fault.clear", [this, &controller](SessionContext& session, const json& params) {
    Params(params).finish();
    require_control(session);
    return json{{"cleared", unwrap(controller.clear_faults())}};
  });

  d.add("control.acquire", [this](SessionContext& session, const json& params) {
    Params p(params);
    auto owner = p.optional_string("owner", 64);
    auto lease_s = p.optional_number("lease_s", 0.0, ControlLease::kMaxLease_s);
    const bool force = p.optional_bool("force").value_or(false);
    p.finish();
    if (auto r = lease_.acquire(session_of(session), std::move(owner), lease_s, force); !r) refuse(r.error());
    return json{{"holder", holder_json()}};
  });

  d.add("control.renew", [this](SessionContext& session, const json& params) {
    Params(params).finish();
    if (auto r = lease_.renew(session_of(session)); !r) refuse(r.error());
    return json{{"holder", holder_json()}};
  });

  d.add("control.release", [this](SessionContext& session, const json& params) {
    Params(params).finish();
    if (auto r = lease_.release(session_of(session)); !r) refuse(r.error());
    return json{{"released", true}};
  });

  d.add("subscribe", [](SessionContext& session, const json& params) {
    for (auto& t : topics_of(params)) session.subscribe(t);
    return json{{"topics", session.topics()}};
  });
  d.add("unsubscribe", [](SessionContext& session, const json& params) {
    for (auto& t : topics_of(params)) session.unsubscribe(t);
    return json{{"topics", session.topics()}};
  });
}

}  // namespace coil::daemon
