// fault.list, fault.clear, control.acquire, control.renew, control.release, subscribe,
// unsubscribe.
#include <algorithm>
#include <cstdint>
#include <string_view>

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

const char* const kTopics[] = {"status", "readings", "faults", "sweep", "profile", "events"};

std::vector<std::string> topics_of(const json& params) {
  Params p(params);
  auto topics = p.require_string_array("topics", 8, 32);
  p.finish();
  for (std::size_t i = 0; i < topics.size(); ++i) {
    if (std::find(std::begin(kTopics), std::end(kTopics), topics[i]) == std::end(kTopics)) {
      throw RpcError::invalid_params(
          fmt::format("unknown topic {}; allowed: status, readings, faults, sweep, profile, events",
                      protocol::quote_bounded(topics[i])),
          fmt::format("/params/topics/{}", i));
    }
  }
  return topics;
}

/// The code point of the UTF-8 sequence at `i` (JSON strings are valid UTF-8), advancing `i`.
char32_t next_code_point(std::string_view text, std::size_t& i) {
  const auto c = static_cast<unsigned char>(text[i++]);
  const int extra = c < 0x80 ? 0 : c < 0xE0 ? 1 : c < 0xF0 ? 2 : 3;
  char32_t cp = extra == 0 ? c : c & (0x3F >> extra);
  for (int k = 0; k < extra && i < text.size(); ++k)
    cp = (cp << 6) | (static_cast<unsigned char>(text[i++]) & 0x3F);
  return cp;
}

/// An owner name appears in log lines, audits and every client's status: it must be one line
/// of visible text, so no control character (C0, DEL, C1), no line or paragraph separator and
/// no bidirectional override that would make it read as something else.
void require_printable_name(const std::string& name, const std::string& path) {
  for (std::size_t i = 0; i < name.size();) {
    const std::size_t at = i;
    const char32_t cp = next_code_point(name, i);
    const bool control = cp < 0x20 || (cp >= 0x7F && cp < 0xA0) || cp == 0x2028 || cp == 0x2029 ||
                         (cp >= 0x202A && cp <= 0x202E) || (cp >= 0x2066 && cp <= 0x2069) ||
                         cp == 0xFEFF;
    if (control) {
      throw RpcError::invalid_params(
          fmt::format("owner {} holds a control character (U+{:04X}) at byte {}; allowed: "
                      "printable UTF-8 text",
                      protocol::quote_bounded(name), static_cast<std::uint32_t>(cp), at),
          path);
    }
  }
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
    auto claim = require_control(session);
    const auto cleared = unwrap(controller.clear_faults());
    claim.commit();
    return json{{"cleared", cleared}};
  });

  d.add("control.acquire", [this](SessionContext& session, const json& params) {
    Params p(params);
    auto owner = p.optional_string("owner", 64);
    if (owner) require_printable_name(*owner, p.path("owner"));
    auto lease_s = p.optional_number("lease_s", 0.0, ControlLease::kMaxLease_s);
    const bool force = p.optional_bool("force").value_or(false);
    p.finish();
    const auto before = lease_.holder();
    if (auto r = lease_.acquire(session_of(session), std::move(owner), lease_s, force); !r) refuse(r.error());
    if (force && before && before->owner != lease_.holder()->owner) {
      facility_.events.post(
          Severity::minor, "control", "forced_takeover",
          fmt::format("control taken by force from {} by {}", before->owner, who(session)));
    }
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
