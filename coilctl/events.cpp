// `coilctl events [--since ID] [--limit N] [--follow]` and `coilctl events ack ID`: the event
// list of coild (event.list, event.ack, the `event` notification).
#include <iostream>
#include <memory>
#include <string>

#include "commands.hpp"
#include "interrupt.hpp"

namespace coil::coilctl {

using nlohmann::json;

namespace {

void print_event(const json& e, bool as_json) {
  if (as_json) {
    std::cout << e.dump() << std::endl;
    return;
  }
  std::cout << "#" << e.value("id", 0) << "  " << e.value("time", "") << "  "
            << e.value("severity", "") << "  " << e.value("source", "");
  if (e.contains("code")) std::cout << " (" << e.value("code", "") << ")";
  std::cout << "  " << e.value("message", "");
  if (e.contains("acknowledged_by"))
    std::cout << "  [acknowledged by " << e.value("acknowledged_by", "") << "]";
  std::cout << std::endl;
}

}  // namespace

void add_event_commands(CLI::App& app, std::shared_ptr<const GlobalOptions> o) {
  auto since = std::make_shared<long long>(0);
  auto limit = std::make_shared<int>(100);
  auto follow = std::make_shared<bool>(false);
  auto* events =
      app.add_subcommand("events", "the event list: faults, leases, a full disk, state changes");
  events->add_option("--since", *since, "only events after this id")->check(CLI::NonNegativeNumber);
  events->add_option("--limit", *limit, "at most this many (1..500)")
      ->capture_default_str()
      ->check(CLI::Range(1, 500));
  events->add_flag("--follow", *follow, "then print each new event as it happens (Ctrl-C ends)");
  events->callback([o, events, since, limit, follow] {
    if (!events->get_subcommands().empty()) return;
    Client client(o->connect);
    // Subscribed before listing, so that nothing between the list and the first notification is
    // missed.
    if (*follow) client.call("subscribe", {{"topics", {"events"}}});
    json params{{"limit", *limit}};
    if (*since > 0) params["since"] = *since;
    long long last = *since;
    const json listed = client.call("event.list", params);
    for (const auto& e : listed.value("events", json::array())) {
      print_event(e, o->json);
      last = std::max(last, e.value("id", 0LL));
    }
    if (!*follow) return;
    InterruptCatcher ctrl_c;
    while (!ctrl_c.take()) {
      auto n = client.next_notification(std::chrono::milliseconds(200));
      if (!n || n->value("method", "") != "event") continue;
      const json& e = (*n)["params"];
      // An acknowledgement is sent as the event again; a new event has an id past the last.
      if (e.value("id", 0LL) <= last && !e.contains("acknowledged_by")) continue;
      last = std::max(last, e.value("id", 0LL));
      print_event(e, o->json);
    }
  });
  auto id = std::make_shared<long long>(0);
  auto* ack =
      events->add_subcommand("ack", "acknowledge an event (a write: takes control as --owner)");
  ack->add_option("ID", *id, "event id")->required()->check(CLI::PositiveNumber);
  ack->callback([o, id] {
    Client client(o->connect);
    client.take_control();
    print_event(client.call("event.ack", {{"id", *id}})["event"], o->json);
  });
}

}  // namespace coil::coilctl
