// event.list, event.ack.
#include <cstdint>
#include <limits>
#include <optional>

#include "api/errors.hpp"
#include "coil/daemon/api.hpp"
#include "coil/daemon/json.hpp"
#include "coil/protocol/params.hpp"

namespace coil::daemon {

using nlohmann::json;
using protocol::Params;
using protocol::SessionContext;

void Api::add_event_methods(protocol::Dispatcher& d) {
  d.add("event.list", [this](SessionContext&, const json& params) {
    Params p(params);
    const auto since = p.optional_int("since", 0, std::numeric_limits<std::int64_t>::max());
    const auto limit = p.optional_int("limit", 1, EventLog::kMaxListed).value_or(100);
    p.finish();
    json events = json::array();
    for (const auto& e :
         facility_.events.list(since ? std::optional<std::uint64_t>(*since) : std::nullopt,
                               static_cast<std::size_t>(limit))) {
      events.push_back(to_json(e));
    }
    return json{{"events", std::move(events)}};
  });

  d.add("event.ack", [this](SessionContext& session, const json& params) {
    Params p(params);
    const auto id = p.require_int("id", 1, std::numeric_limits<std::int64_t>::max());
    p.finish();
    auto claim = require_control(session);
    const Event acknowledged =
        unwrap(facility_.events.ack(static_cast<std::uint64_t>(id), who(session)));
    claim.commit();
    return json{{"event", to_json(acknowledged)}};
  });
}

}  // namespace coil::daemon
