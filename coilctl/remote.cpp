// The coilctl subcommands that talk to coild. Each invocation opens its own connection, so the
// control lock (per connection, taken implicitly by the first write) lasts only for that command.
#include <CLI/CLI.hpp>
#include <algorithm>
#include <array>
#include <ctime>
#include <iostream>
#include <memory>
#include <set>
#include <string>

#include "client.hpp"
#include "commands.hpp"
#include "interrupt.hpp"
#include "output.hpp"

namespace coil::coilctl {
namespace {

using nlohmann::json;
using Options = std::shared_ptr<const GlobalOptions>;

// Extra reply time beyond a daemon-side timeout, so that the daemon's own timeout error wins.
constexpr double kReplyMargin_s = 5.0;

void print_json(const json& j) { std::cout << j.dump(2) << '\n'; }

void print_set_result(const json& r) {
  print_vec3_header(std::cout);
  print_vec3(std::cout, "target", r["target_nT"], "nT");
  print_vec3(std::cout, "field (eq. 8)", r["field_nT"], "nT");
  print_vec3(std::cout, "currents", r["currents_A"], "A", "%.6f");
  print_field(std::cout, "ramp", num(r["ramp_s"], "%.3f") + " s");
  print_field(std::cout, "settled", r.value("settled", false) ? "yes" : "no");
}

void print_faults(const json& faults) {
  if (!faults.is_array() || faults.empty()) {
    std::cout << "no latched faults\n";
    return;
  }
  for (const auto& f : faults) {
    std::cout << "#" << f.value("id", 0) << "  " << f.value("time", "") << "  "
              << f.value("device", "") << "  " << f.value("code", 0) << " ("
              << f.value("reason", "") << ")  " << f.value("message", "") << '\n';
  }
}

void print_status(const json& s) {
  print_field(std::cout, "state", s.value("state", "?"));
  print_field(std::cout, "settled", s.value("settled", false) ? "yes" : "no");
  const json& holder = s["control"];
  std::string control = "nobody";
  if (holder.is_object()) {
    control = holder.value("owner", std::string("?")) + " (session " + holder["session"].dump() +
              ", " + holder.value("peer", "") + "), ";
    const json expires = holder.value("expires", json(nullptr));
    control += expires.is_string() ? "lease ends " + expires.get<std::string>()
                                   : std::string("while connected");
  }
  print_field(std::cout, "control", control);
  std::cout << '\n';
  print_vec3_header(std::cout);
  print_vec3(std::cout, "target", s["target_nT"], "nT");
  print_vec3(std::cout, "field (eq. 8)", s["field_nT"], "nT");
  print_vec3(std::cout, "background", s["background_nT"], "nT");
  print_vec3(std::cout, "commanded", s["commanded_A"], "A", "%.6f");
  print_vec3(std::cout, "readback", s["readback_A"], "A", "%.6f");
  print_vec3(std::cout, "measured", s["measured_A"], "A", "%.6f");
  std::cout << "\ndevices:\n";
  std::printf("  %-14s %-15s %-9s %10s %8s %8s\n", "name", "kind", "connected", "ok", "errors",
              "lost");
  std::cout << std::flush;
  for (const auto& d : s["devices"]) {
    const json& st = d["stats"];
    std::printf("  %-14s %-15s %-9s %10s %8s %8s\n", d.value("name", "").c_str(),
                d.value("kind", "").c_str(), d.value("connected", false) ? "yes" : "NO",
                st.value("ok", json(0)).dump().c_str(), st.value("errors", json(0)).dump().c_str(),
                d.contains("lost") ? d["lost"].dump().c_str() : "-");
  }
  std::fflush(stdout);
  const json& log = s["log"];
  std::cout << '\n';
  print_field(std::cout, "log",
              log.value("active", false)
                  ? log["file"].get<std::string>() + ", " + log["rows"].dump() + " rows, " +
                        log["dropped"].dump() + " dropped"
                  : "off");
  std::cout << "faults:\n";
  print_faults(s["faults"]);
}

void print_reading(const json& r) {
  print_field(std::cout, "magnetometer", r.value("name", "") + " (" + r.value("role", "") + ")");
  print_field(std::cout, "samples",
              r["count"].dump() + " valid, " + r["invalid"].dump() + " invalid, " +
                  r["overload"].dump() + " overload");
  if (r.contains("t_first")) {
    print_field(std::cout, "time", r.value("t_first", "") + " .. " + r.value("t_last", ""));
  }
  print_field(std::cout, "temperature", num(r["temperature_C"], "%.2f") + " °C");
  print_vec3_header(std::cout);
  print_vec3(std::cout, "EU mean", r["eu_mean"], "EU");
  print_vec3(std::cout, "EU std", r["eu_std"], "EU", "%.4f");
  print_vec3(std::cout, "field", r["field_nT"], "nT");
  print_vec3(std::cout, "field std", r["field_std_nT"], "nT", "%.4f");
}

std::string vec_text(const json& v, const char* format) {
  if (!v.is_array()) return "-";
  std::string out;
  for (const auto& x : v) out += (out.empty() ? "" : " ") + num(x, format);
  return out;
}

std::string now_text() {
  std::time_t t = std::time(nullptr);
  char buf[32];
  std::strftime(buf, sizeof buf, "%H:%M:%S", std::localtime(&t));
  return buf;
}

void print_notification(const json& n) {
  const std::string method = n.value("method", "");
  const json& p = n.contains("params") ? n["params"] : json::object();
  std::cout << now_text() << "  ";
  if (method == "readings") {
    std::cout << "reading  " << p.value("name", "") << "  #" << p.value("sequence", json(0)).dump()
              << "  EU " << vec_text(p["eu"], "%.3f");
    if (p.contains("field_nT")) std::cout << "  field " << vec_text(p["field_nT"], "%.3f") << " nT";
    std::cout << "  " << p.value("quality", "") << '\n';
  } else if (method == "status") {
    std::cout << "status   " << p.value("state", "?")
              << (p.value("settled", false) ? " settled" : "") << "  field "
              << vec_text(p["field_nT"], "%.1f") << " nT  I " << vec_text(p["commanded_A"], "%.5f")
              << " A  faults " << (p["faults"].is_array() ? p["faults"].size() : 0) << '\n';
  } else if (method == "fault") {
    std::cout << "FAULT    #" << p.value("id", 0) << " " << p.value("device", "") << " "
              << p.value("reason", "") << ": " << p.value("message", "") << '\n';
  } else {
    std::cout << method << "  " << p.dump() << '\n';
  }
}

json vec_json(const std::array<double, 3>& v) { return json::array({v[0], v[1], v[2]}); }

enum class Access { read, write };

// Runs one command: connect, call, print the result as a table or, with --json, verbatim. A
// write is made as this coilctl's owner, which takes (or renews) control first.
template <class Call, class Print>
void run(const Options& o, Call call, Print print, Access access = Access::read) {
  Client client(o->connect);
  if (access == Access::write) client.take_control();
  json result = call(client);
  if (o->json)
    print_json(result);
  else
    print(result);
}

void add_simple(CLI::App& parent, const Options& o, const std::string& name,
                const std::string& description, const std::string& method,
                void (*print)(const json&), Access access = Access::read) {
  parent.add_subcommand(name, description)->callback([o, method, print, access] {
    run(
        o, [&](Client& c) { return c.call(method); }, print, access);
  });
}

void print_generic_result(const json& r) { print_generic(std::cout, r); }

void add_set_command(CLI::App& parent, const Options& o, const std::string& name,
                     const std::string& description, const std::string& method,
                     const std::string& key, const std::string& unit) {
  struct Args {
    std::array<double, 3> v{};
    bool wait = false;
    double timeout_s = 60.0;
  };
  auto a = std::make_shared<Args>();
  auto* cmd = parent.add_subcommand(name, description);
  cmd->add_option("X", a->v[0], "x component, " + unit)->required();
  cmd->add_option("Y", a->v[1], "y component, " + unit)->required();
  cmd->add_option("Z", a->v[2], "z component, " + unit)->required();
  cmd->add_flag("--wait", a->wait, "return only once the readback has settled");
  // Not --timeout: that is the global reply wait, one meaning per option name.
  cmd->add_option("--wait-timeout", a->timeout_s, "seconds coild waits for settling with --wait")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  cmd->callback([o, a, method, key] {
    json params{{key, vec_json(a->v)}};
    if (a->wait) {
      params["wait"] = true;
      params["timeout_s"] = a->timeout_s;
    }
    double reply_s = std::max(o->connect.timeout_s, a->wait ? a->timeout_s + kReplyMargin_s : 0.0);
    run(
        o, [&](Client& c) { return c.call(method, params, reply_s); }, print_set_result, Access::write);
  });
}

void add_field(CLI::App& app, const Options& o) {
  auto* field = app.add_subcommand("field", "the coil field (coil-orthogonal frame, nT)");
  field->require_subcommand(1);
  add_set_command(*field, o, "set", "ramp to the field BX BY BZ (nT), background included",
                  "field.set", "B_nT", "nT");
  add_simple(*field, o, "get", "the target and the field the read-back currents make (eq. 8)",
             "field.get", [](const json& r) {
               print_field(std::cout, "state", r.value("state", "?"));
               print_field(std::cout, "settled", r.value("settled", false) ? "yes" : "no");
               print_vec3_header(std::cout);
               print_vec3(std::cout, "target", r["target_nT"], "nT");
               print_vec3(std::cout, "field (eq. 8)", r["field_nT"], "nT");
             });

  struct ZeroArgs {
    bool wait = false;
    double timeout_s = 60.0;
  };
  auto z = std::make_shared<ZeroArgs>();
  auto* zero = app.add_subcommand("zero", "ramp to zero field (method field.zero)");
  zero->add_flag("--wait", z->wait, "return only once the readback has settled");
  // Not --timeout: that is the global reply wait, one meaning per option name.
  zero->add_option("--wait-timeout", z->timeout_s, "seconds coild waits for settling with --wait")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  zero->callback([o, z] {
    json params = json::object();
    if (z->wait) params = {{"wait", true}, {"timeout_s", z->timeout_s}};
    double reply_s = std::max(o->connect.timeout_s, z->wait ? z->timeout_s + kReplyMargin_s : 0.0);
    run(
        o, [&](Client& c) { return c.call("field.zero", params, reply_s); }, print_set_result,
        Access::write);
  });

  auto* currents = app.add_subcommand("currents", "the coil currents directly (A)");
  currents->require_subcommand(1);
  add_set_command(*currents, o, "set", "ramp to the currents IX IY IZ (A)", "currents.set", "I_A",
                  "A");
}

void add_read(CLI::App& app, const Options& o) {
  struct Args {
    std::string name;
    int samples = 1;
  };
  auto a = std::make_shared<Args>();
  auto* cmd = app.add_subcommand("read", "average N magnetometer samples (magnetometer.read)");
  cmd->add_option("--name", a->name, "magnetometer (default: the first one coild lists)");
  cmd->add_option("--samples", a->samples, "number of samples to average")
      ->capture_default_str()
      ->check(CLI::Range(1, 1'000'000));
  cmd->callback([o, a] {
    run(
        o,
        [&](Client& c) {
          std::string name = a->name.empty() ? first_magnetometer(c) : a->name;
          // The daemon's own default read timeout is 10 s + samples / 10 Hz.
          double reply_s =
              std::max(o->connect.timeout_s, 10.0 + a->samples / 10.0 + kReplyMargin_s);
          return c.call("magnetometer.read", {{"name", name}, {"samples", a->samples}}, reply_s);
        },
        print_reading);
  });
}

void add_watch(CLI::App& app, const Options& o) {
  struct Args {
    std::vector<std::string> topics{"status", "faults", "readings"};
    long count = 0;
  };
  auto a = std::make_shared<Args>();
  auto* cmd = app.add_subcommand("watch", "print live notifications until Ctrl-C");
  cmd->add_option("--topics", a->topics, "topics: status, faults, readings, sweep")
      ->delimiter(',')
      ->capture_default_str();
  cmd->add_option("--count", a->count, "stop after N notifications (0: until Ctrl-C)")
      ->check(CLI::NonNegativeNumber);
  cmd->callback([o, a] {
    Client client(o->connect);
    client.call("subscribe", {{"topics", a->topics}});
    const InterruptCatcher ctrl_c;
    long seen = 0;
    while (!ctrl_c.pressed() && (a->count == 0 || seen < a->count)) {
      auto n = client.next_notification(std::chrono::milliseconds(200));
      if (!n) continue;
      ++seen;
      if (o->json)
        std::cout << n->dump() << '\n';
      else
        print_notification(*n);
      std::cout.flush();
    }
  });
}

void add_log(CLI::App& app, const Options& o) {
  auto* log = app.add_subcommand("log", "the daemon's CSV data log");
  log->require_subcommand(1);
  auto name = std::make_shared<std::string>();
  auto* start = log->add_subcommand("start", "open a new log file under coild's data_dir");
  start->add_option("NAME", *name, "file name (default: chosen by coild)");
  start->callback([o, name] {
    json params = json::object();
    if (!name->empty()) params["name"] = *name;
    run(
        o, [&](Client& c) { return c.call("log.start", params); },
        [](const json& r) {
          std::cout << "logging to " << r.value("path", r.value("file", "")) << '\n';
        },
        Access::write);
  });
  add_simple(*log, o, "stop", "close the log file", "log.stop", [](const json& r) {
    std::cout << "closed " << r.value("file", "") << ": " << r["rows"].dump() << " rows, "
              << r["dropped"].dump() << " dropped\n";
  }, Access::write);
}

void add_faults(CLI::App& app, const Options& o) {
  auto* faults = app.add_subcommand("faults", "list the latched faults (fault.list)");
  faults->callback([o, faults] {
    if (!faults->get_subcommands().empty()) return;
    run(
        o, [](Client& c) { return c.call("fault.list"); },
        [](const json& r) { print_faults(r["faults"]); });
  });
  add_simple(
      *faults, o, "clear", "clear the latched faults (fault.clear)", "fault.clear",
      [](const json& r) { std::cout << "cleared " << r["cleared"].dump() << " fault(s)\n"; },
      Access::write);
}

/// The methods that need control (daemon/API.md, "The control lock"): raw makes them as this
/// coilctl's owner, as every other coilctl write is made.
bool is_write(const json& request) {
  static const std::set<std::string> kWrites{
      "field.set",      "field.zero",   "currents.set",   "background.set", "background.measure",
      "log.start",      "log.stop",     "fault.clear",    "sweep.start",    "sweep.pause",
      "sweep.resume",   "sweep.cancel", "loop.set",       "profile.play",   "profile.pause",
      "profile.resume", "profile.stop", "profile.delete", "coil.apply",     "coil.revert",
      "event.ack"};
  if (request.is_array()) return std::any_of(request.begin(), request.end(), is_write);
  return request.is_object() && request.contains("method") && request["method"].is_string() &&
         kWrites.contains(request["method"].get<std::string>());
}

void add_raw(CLI::App& app, const Options& o) {
  auto text = std::make_shared<std::string>();
  auto* cmd = app.add_subcommand(
      "raw", "send one request object, e.g. '{\"method\":\"field.get\"}', print the reply");
  cmd->add_option("JSON", *text, "the request; jsonrpc and id are added when missing")->required();
  cmd->callback([o, text] {
    json request = json::parse(*text, nullptr, false);
    if (request.is_discarded()) throw std::invalid_argument("raw: the argument is not JSON");
    if (!request.is_object() && !request.is_array()) {
      throw std::invalid_argument("raw: give a request object (or a batch array)");
    }
    Client client(o->connect);
    if (is_write(request)) {
      try {
        client.take_control();
      } catch (const RpcFailure& e) {
        if (e.reason() != "locked") throw;  // the request itself then says who holds control
      }
    }
    json reply = client.call_raw(std::move(request));
    std::cout << (o->json ? reply.dump() : reply.dump(2)) << '\n';
    if (reply.is_object() && reply.contains("error")) {
      const json& e = reply["error"];
      throw RpcFailure(e.value("code", 0), e.value("message", ""), e.value("data", json(nullptr)));
    }
  });
}

void add_background(CLI::App& app, const Options& o) {
  auto* bg = app.add_subcommand("background", "the ambient field the coils compensate (nT)");
  bg->require_subcommand(1);
  auto v = std::make_shared<std::array<double, 3>>();
  auto* set = bg->add_subcommand("set", "set the background BX BY BZ (nT)");
  set->add_option("X", (*v)[0], "x, nT")->required();
  set->add_option("Y", (*v)[1], "y, nT")->required();
  set->add_option("Z", (*v)[2], "z, nT")->required();
  set->callback([o, v] {
    run(
        o,
        [&](Client& c) {
          return c.call("background.set", {{"B_nT", vec_json(*v)}});
        },
        [](const json& r) {
          print_vec3_header(std::cout);
          print_vec3(std::cout, "background", r["background_nT"], "nT");
        },
        Access::write);
  });
  struct Args {
    std::string magnetometer;
    int samples = 100;
  };
  auto a = std::make_shared<Args>();
  auto* measure =
      bg->add_subcommand("measure", "take the background from a calibrated magnetometer");
  measure->add_option("--magnetometer", a->magnetometer, "a magnetometer with a calibration")
      ->required();
  measure->add_option("--samples", a->samples, "samples to average")
      ->capture_default_str()
      ->check(CLI::Range(1, 1'000'000));
  measure->callback([o, a] {
    run(
        o,
        [&](Client& c) {
          double reply_s = std::max(o->connect.timeout_s, 30.0 + kReplyMargin_s);
          return c.call("background.measure",
                        {{"magnetometer", a->magnetometer}, {"samples", a->samples}}, reply_s);
        },
        [](const json& r) {
          print_vec3_header(std::cout);
          print_vec3(std::cout, "measured", r["measured_nT"], "nT");
          print_vec3(std::cout, "coil field", r["coil_field_nT"], "nT");
          print_vec3(std::cout, "background", r["background_nT"], "nT");
          print_field(std::cout, "samples", r["samples"]["count"].dump());
        },
        Access::write);
  });
}

void print_loop(const json& s) {
  print_field(std::cout, "mode", s.value("mode", "?"));
  print_field(std::cout, "state", s.value("state", "?") +
                                      (s["reason"].is_string() ? " (" + s["reason"].get<std::string>() + ")" : ""));
  print_field(std::cout, "settled", s.value("settled", false) ? "yes" : "no");
  if (s.contains("limit") && s["limit"].is_string()) print_field(std::cout, "clamped by", s["limit"].get<std::string>());
  print_field(std::cout, "samples", s["samples"].dump());
  print_vec3_header(std::cout);
  print_vec3(std::cout, "error", s["error_nT"], "nT");
  print_vec3(std::cout, "correction", s["correction_nT"], "nT");
}

void add_loop(CLI::App& app, const Options& o) {
  auto* loop = app.add_subcommand("loop", "closed-loop field control on the reference magnetometer");
  loop->require_subcommand(1);
  for (const char* mode : {"open", "closed"}) {
    loop->add_subcommand(mode, std::string("switch the loop ") + mode + " (bumpless)")->callback([o, mode] {
      run(
          o, [&](Client& c) { return c.call("loop.set", {{"mode", mode}}); },
          [](const json& r) { std::cout << "loop " << r.value("mode", "?") << '\n'; }, Access::write);
    });
  }
  add_simple(*loop, o, "status", "mode, state, error and correction of the loop", "loop.status", print_loop);
}

void print_holder(const json& r) {
  const json& h = r["holder"];
  std::cout << "control held by " << h.value("owner", "?") << " (session " << h["session"].dump()
            << ", " << h.value("peer", "") << ")";
  if (h.value("lease_s", 0.0) > 0.0) {
    std::cout << ", lease " << h["lease_s"].dump() << " s, until " << h.value("expires", "?")
              << " unless renewed (any request of this owner renews it)\n";
  } else {
    std::cout << " while its connection is open\n";
  }
}

void add_control(CLI::App& app, const Options& o) {
  auto* control = app.add_subcommand(
      "control", "the control lease (held by --owner, default $COILD_OWNER or user@host)");
  control->require_subcommand(1);
  auto force = std::make_shared<bool>(false);
  auto* acquire = control->add_subcommand("acquire", "take control (--force: from its holder)");
  acquire->add_flag("--force", *force, "take control even if another owner holds it");
  acquire->callback([o, force] {
    run(
        o, [&](Client& c) { return c.take_control(*force); }, print_holder);
  });
  control->add_subcommand("renew", "renew this owner's lease")->callback([o] {
    run(
        o, [](Client& c) {
          c.take_control();
          return c.call("control.renew");
        },
        print_holder);
  });
  control->add_subcommand("release", "give control back")->callback([o] {
    run(
        o, [](Client& c) {
          c.take_control();
          return c.call("control.release");
        },
        [](const json&) { std::cout << "released\n"; });
  });
}

}  // namespace

void add_remote_commands(CLI::App& app, std::shared_ptr<const GlobalOptions> options) {
  const Options& o = options;
  add_simple(app, o, "status", "the facility: state, field, currents, devices, faults",
             "facility.status", print_status);
  add_field(app, o);
  add_read(app, o);
  add_watch(app, o);
  add_log(app, o);
  add_faults(app, o);
  add_simple(app, o, "describe", "the coil calibration: U, U⁻¹, γ, ξ, every convention",
             "coil.describe", print_generic_result);
  add_raw(app, o);
  add_background(app, o);
  add_control(app, o);
  add_loop(app, o);
}

}  // namespace coil::coilctl
