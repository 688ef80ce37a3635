// log.start, log.stop.
#include "api/errors.hpp"
#include "coil/daemon/api.hpp"
#include "coil/protocol/params.hpp"

namespace coil::daemon {

using nlohmann::json;
using protocol::Params;
using protocol::SessionContext;

void Api::add_log_methods(protocol::Dispatcher& d) {
  d.add("log.start", [this](SessionContext& session, const json& params) {
    Params p(params);
    auto name = p.optional_string("name", 128);
    p.finish();
    auto claim = require_control(session);
    auto path = unwrap(facility_.log.start(name));
    claim.commit();
    return json{{"file", path.filename().string()}, {"path", path.string()}};
  });

  d.add("log.stop", [this](SessionContext& session, const json& params) {
    Params(params).finish();
    auto claim = require_control(session);
    LogStatus s = unwrap(facility_.log.stop());
    claim.commit();
    // A log that lost rows says so here, in the reply the operator reads, not only in coild's log.
    return json{{"file", s.path.filename().string()},
                {"rows", s.rows},
                {"dropped", s.dropped},
                {"complete", s.dropped == 0},
                {"error", s.error.empty() ? json(nullptr) : json(s.error)}};
  });
}

}  // namespace coil::daemon
