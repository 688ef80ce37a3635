// Api: the control lock, the status document and the helpers every method group uses.
#include "coil/daemon/api.hpp"

#include <boost/asio/use_awaitable.hpp>
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include "api/errors.hpp"
#include "coil/daemon/json.hpp"
#include "coil/protocol/errors.hpp"

namespace coil::daemon {

namespace asio = boost::asio;
using nlohmann::json;
using protocol::ErrorCode;
using protocol::RpcError;

Api::Api(Facility facility, protocol::Dispatcher& dispatcher, asio::any_io_executor control)
    : facility_(facility),
      lease_(facility.clock, std::move(control),
             [this](const ControlLease::Holder& former, std::string_view why) {
               // A run nobody controls any more ends before the policy acts: else a sweep or a
               // profile would go on setting fields that the policy's ramp to zero never catches up
               // with.
               const std::string by =
                   fmt::format("coild: control of {} ended ({})", former.owner, why);
               facility_.sweeps.stop(by);
               (void)facility_.controller.set_program(Origin::sweep, false);
               (void)facility_.profiles.stop(by);
               const auto policy =
                   facility_.config.policy.on_client_loss == config::SafePolicy::ramp_to_zero
                       ? Policy::ramp_to_zero
                       : Policy::hold;
               const bool ran_out = why.find("ran out") != std::string_view::npos;
               facility_.events.post(
                   ran_out ? Severity::major : Severity::minor, "control",
                   ran_out ? "lease_expired" : "client_lost",
                   fmt::format("control of {} ended ({}); policy.on_client_loss {}", former.owner,
                               why, policy == Policy::ramp_to_zero ? "ramp_to_zero" : "hold"));
               facility_.controller.apply(policy, fmt::format("controlling client lost ({})", why));
             }) {
  // Any request of the holder's owner renews its lease, once it succeeded: a refused one not.
  dispatcher.after_each([this](protocol::SessionContext& session, const protocol::Request&) {
    lease_.touch(session_of(session));
  });
  add_field_methods(dispatcher);
  add_device_methods(dispatcher);
  add_log_methods(dispatcher);
  add_control_methods(dispatcher);
  add_sweep_methods(dispatcher);
  add_profile_methods(dispatcher);
  add_coil_methods(dispatcher);
  add_event_methods(dispatcher);
}

ControlLease::Session Api::session_of(const protocol::SessionContext& session) {
  return {session.info().id, session.info().peer};
}

json Api::holder_json() const {
  const auto& h = lease_.holder();
  if (!h) return nullptr;
  return {{"owner", h->owner},
          {"session", h->session},
          {"peer", h->peer},
          {"lease_s", h->lease_s},
          {"expires", h->lease_s > 0.0 ? json(iso_time(h->expires_utc)) : json(nullptr)}};
}

void Api::refuse(const Error& error) const {
  RpcError e = to_rpc(error);
  if (error.reason == Reason::locked) e.data["holder"] = holder_json();
  throw e;
}

ControlClaim Api::require_control(const protocol::SessionContext& session) {
  auto r = lease_.require(session_of(session));
  if (!r) refuse(r.error());
  return ControlClaim(lease_, session_of(session), r.value());
}

std::string Api::who(const protocol::SessionContext& session) const {
  return lease_.describe(session_of(session));
}

void Api::session_closed(const protocol::SessionInfo& session) { lease_.closed(session.id); }

const config::MagnetometerEntry& Api::magnetometer_entry(const std::string& name, const std::string& path) const {
  for (const auto& m : facility_.config.magnetometers) {
    if (m.device.name == name) return m;
  }
  std::string names;
  for (const auto& m : facility_.config.magnetometers) names += (names.empty() ? "" : ", ") + m.device.name;
  throw RpcError::invalid_params(
      fmt::format("no magnetometer {}; configured: {}", protocol::quote_bounded(name), names), path);
}

MagnetometerWorker& Api::magnetometer(const std::string& name) const {
  for (auto& m : facility_.magnetometers) {
    if (m->name() == name) return *m;
  }
  throw RpcError(ErrorCode::internal_error, "a configured magnetometer has no worker");
}

asio::awaitable<std::vector<drivers::Sample>> Api::collect(const std::string& name, std::size_t count,
                                                           double timeout_s) {
  auto got = co_await magnetometer(name).async_collect(count, drivers::seconds(timeout_s), asio::use_awaitable);
  co_return unwrap(std::move(got));
}

asio::awaitable<json> Api::respond(const SetResult& r, bool wait, double timeout_s) {
  if (!wait) co_return to_json(r, false);
  Outcome<> settled =
      co_await facility_.controller.async_wait_settled(r.generation, drivers::seconds(timeout_s), asio::use_awaitable);
  if (!settled) {
    RpcError e = to_rpc(settled.error());
    // A client that timed out still learns what was commanded.
    if (settled.error().reason == Reason::timeout) e.data["result"] = to_json(r, false);
    throw e;
  }
  // The loop selected but suspended holds the last currents: the read-back settling says
  // nothing about the field, so do not call it settled.
  if (facility_.loop) {
    const LoopStatus ls = facility_.loop->status();
    if (ls.mode == LoopMode::closed && ls.state == LoopState::suspended) {
      RpcError e(protocol::ErrorCode::invalid_state,
                 fmt::format("the closed loop is selected but suspended ({}): the field is not "
                             "held on the target; loop.set {{\"mode\": \"closed\"}} resumes it",
                             ls.reason));
      e.data["result"] = to_json(r, false);
      e.data["loop_reason"] = ls.reason;
      throw e;
    }
  }
  // With the loop closed, settled means the field the reference measures, not the read-back.
  if (facility_.loop && facility_.loop->governs()) {
    Outcome<> field = co_await facility_.loop->async_wait_settled(drivers::seconds(timeout_s), asio::use_awaitable);
    if (!field) {
      RpcError e = to_rpc(field.error());
      e.data["result"] = to_json(r, false);
      throw e;
    }
  }
  co_return to_json(r, true);
}

json Api::status_json() const {
  Status s = facility_.controller.status();
  json axes = json::array(), commanded = json::array(), readback = json::array(), measured = json::array();
  for (int a = 0; a < 3; ++a) {
    const auto& ax = s.axes[a];
    commanded.push_back(ax.commanded_A);
    readback.push_back(ax.setpoint_readback_A ? json(*ax.setpoint_readback_A) : json(nullptr));
    measured.push_back(ax.measured_A ? json(*ax.measured_A) : json(nullptr));
    axes.push_back({{"axis", kAxisNames[a]},
                    {"output_on", ax.output_on ? json(*ax.output_on) : json(nullptr)},
                    {"faulted", ax.faulted}});
  }
  json faults = json::array();
  for (const auto& f : s.faults) faults.push_back(to_json(f));
  json devices = json::array();
  for (const auto& d : s.devices) {
    devices.push_back({{"name", d.name}, {"kind", "current_source"}, {"connected", d.connected},
                       {"stats", to_json(d.stats)}});
  }
  for (const auto& m : facility_.magnetometers) {
    MagnetometerStatus ms = m->status();
    devices.push_back({{"name", ms.name},
                       {"kind", "magnetometer"},
                       {"connected", ms.connected},
                       {"identity", ms.identity},
                       {"samples", ms.samples},
                       {"invalid", ms.invalid},
                       {"overload", ms.overload},
                       {"lost", ms.lost},
                       {"missed_deadlines", ms.missed_deadlines},
                       {"stats", to_json(ms.stats)}});
  }
  LogStatus log = facility_.log.status();
  const auto events = facility_.events.totals();
  return json{{"state", to_string(s.state)},
              {"target_nT", optional_vec(s.target_nT)},
              {"commanded_A", commanded},
              {"readback_A", readback},
              {"measured_A", measured},
              {"field_nT", optional_vec(s.field_nT)},
              {"settled", s.settled},
              {"background_nT", vec_json(s.background_nT)},
              {"axes", axes},
              {"faults", faults},
              {"control", holder_json()},
              {"loop", facility_.loop ? to_json(facility_.loop->status(), facility_.loop->latency())
                                      : json(nullptr)},
              {"profile", to_json(facility_.profiles.status())},
              {"devices", devices},
              {"log",
               {{"active", log.active},
                {"file", log.active ? json(log.path.filename().string()) : json(nullptr)},
                {"rows", log.rows},
                {"dropped", log.dropped},
                {"error", log.error.empty() ? json(nullptr) : json(log.error)}}},
              {"events", {{"info", events[0]}, {"minor", events[1]}, {"major", events[2]}}}};
}

}  // namespace coil::daemon
