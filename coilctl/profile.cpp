// `coilctl profile`: load (a CSV file, sent in chunks), generate (sine, rotation, orbit), list,
// play (following its progress), pause, resume, stop, status, result and plot.
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <array>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "client.hpp"
#include "commands.hpp"
#include "interrupt.hpp"
#include "output.hpp"
#include "svg.hpp"

namespace coil::coilctl {
namespace {

using nlohmann::json;
using Options = std::shared_ptr<const GlobalOptions>;

// Well inside coild's default max_line_bytes (64 KiB) with the request around it.
constexpr std::size_t kChunkBytes = 48 * 1024;

void print(const Options& o, const json& r) {
  if (o->json)
    std::cout << r.dump(2) << '\n';
  else
    print_generic(std::cout, r);
}

json id_param(const std::string& id) { return json{{"profile_id", std::stoll(id)}}; }

/// The CSV in pieces of whole lines, each at most kChunkBytes (a longer line is one piece).
std::vector<std::string> chunks(const std::string& csv) {
  std::vector<std::string> out;
  std::size_t start = 0;
  while (start < csv.size()) {
    std::size_t end = std::min(csv.size(), start + kChunkBytes);
    if (end < csv.size()) {
      std::size_t nl = csv.rfind('\n', end - 1);
      end = nl == std::string::npos || nl < start ? csv.find('\n', end) : nl + 1;
      if (end == std::string::npos) end = csv.size();
    }
    out.push_back(csv.substr(start, end - start));
    start = end;
  }
  return out;
}

struct StoreArgs {
  std::string name;
  std::string interpolation = "hold";
  bool loop = false;
};

void add_store_options(CLI::App* cmd, StoreArgs& a) {
  cmd->add_option("--name", a.name, "a name for the profile");
  cmd->add_option("--interpolation", a.interpolation, "between points: hold or linear")
      ->capture_default_str()
      ->check(CLI::IsMember({"hold", "linear"}));
  cmd->add_flag("--loop", a.loop, "repeat until stopped (the duration is the period)");
}

json store_params(const StoreArgs& a) {
  json p{{"interpolation", a.interpolation}, {"loop", a.loop}};
  if (!a.name.empty()) p["name"] = a.name;
  return p;
}

void print_loaded(const Options& o, const json& r) {
  if (o->json) {
    std::cout << r.dump(2) << '\n';
    return;
  }
  std::cout << "profile " << r["profile_id"].dump() << " (" << r.value("name", "") << "): "
            << r["points"].dump() << " points, " << r["duration_s"].dump() << " s, sha256 "
            << r.value("sha256", "") << '\n';
}

void add_load(CLI::App& profile, const Options& o) {
  auto a = std::make_shared<StoreArgs>();
  auto file = std::make_shared<std::string>();
  auto* cmd = profile.add_subcommand("load", "store a profile from a CSV file of t_s,Bx_nT,By_nT,Bz_nT lines");
  cmd->add_option("FILE", *file, "the CSV file")->required()->check(CLI::ExistingFile);
  add_store_options(cmd, *a);
  cmd->callback([o, a, file] {
    std::ifstream in(*file);
    std::stringstream text;
    text << in.rdbuf();
    if (!in) throw std::runtime_error("cannot read " + *file);
    const auto pieces = chunks(text.str());
    if (pieces.empty()) throw std::runtime_error(*file + " has no points");
    Client client(o->connect);
    json params = store_params(*a);
    params["csv"] = pieces.front();
    params["sealed"] = pieces.size() == 1;
    json r = client.call("profile.load", params, 60.0);
    for (std::size_t i = 1; i < pieces.size(); ++i) {
      r = client.call("profile.append", {{"profile_id", r["profile_id"]}, {"csv", pieces[i]}}, 60.0);
    }
    if (pieces.size() > 1) r = client.call("profile.seal", {{"profile_id", r["profile_id"]}}, 60.0);
    print_loaded(o, r);
  });
}

void add_generate(CLI::App& profile, const Options& o) {
  auto a = std::make_shared<StoreArgs>();
  auto kind = std::make_shared<std::string>();
  auto params = std::make_shared<std::vector<std::string>>();
  auto orbit = std::make_shared<json>(json::object());
  auto* cmd = profile.add_subcommand(
      "generate", "generate and store a profile: sine, rotation or orbit (IGRF-14 along a Kepler orbit)");
  cmd->add_option("KIND", *kind, "sine, rotation or orbit")->required()->check(CLI::IsMember({"sine", "rotation", "orbit"}));
  cmd->add_option("--param", *params,
                  "KEY=VALUE, VALUE as JSON (e.g. amplitude_nT=[1000,0,0] period_s=10); see API.md");
  auto* duration = cmd->add_option("--duration", "seconds")->required();
  auto* step = cmd->add_option("--step", "seconds between points")->required();
  struct Named {
    const char* flag;
    const char* key;
    const char* help;
  };
  static const Named kOrbit[] = {
      {"--altitude-km", "altitude_km", "circular orbit altitude"},
      {"--a-km", "a_km", "semi-major axis (with --e)"},
      {"--e", "e", "eccentricity"},
      {"--inclination-deg", "inclination_deg", "inclination"},
      {"--raan-deg", "raan_deg", "right ascension of the ascending node"},
      {"--arg-perigee-deg", "arg_perigee_deg", "argument of perigee"},
      {"--mean-anomaly-deg", "mean_anomaly_deg", "mean anomaly at the epoch"},
      {"--scale", "scale", "field scale factor"},
  };
  auto numbers = std::make_shared<std::vector<std::pair<const char*, CLI::Option*>>>();
  for (const auto& n : kOrbit) numbers->emplace_back(n.key, cmd->add_option(n.flag, n.help));
  auto* epoch = cmd->add_option("--epoch", "ISO 8601 UTC, e.g. 2026-12-16T00:00:00Z");
  auto* frame = cmd->add_option("--frame", "ned (geocentric), ned-geodetic (WGS84), lvlh or eci");
  auto j2 = std::make_shared<bool>(false);
  cmd->add_flag("--j2", *j2, "J2 secular perturbation");
  add_store_options(cmd, *a);
  cmd->callback([o, a, kind, params, numbers, duration, step, epoch, frame, j2] {
    json p = store_params(*a);
    p["kind"] = *kind;
    p["duration_s"] = duration->as<double>();
    p["step_s"] = step->as<double>();
    for (const auto& [key, option] : *numbers) {
      if (option->count()) p[key] = option->as<double>();
    }
    if (epoch->count()) p["epoch"] = epoch->as<std::string>();
    if (frame->count()) p["frame"] = frame->as<std::string>();
    if (*j2) p["j2"] = true;
    for (const auto& kv : *params) {
      const auto eq = kv.find('=');
      if (eq == std::string::npos) throw CLI::ValidationError("--param", kv + ": expected KEY=VALUE");
      json value = json::parse(kv.substr(eq + 1), nullptr, false);
      p[kv.substr(0, eq)] = value.is_discarded() ? json(kv.substr(eq + 1)) : value;
    }
    Client client(o->connect);
    print_loaded(o, client.call("profile.generate", p, 120.0));
  });
}

// One line of progress: a bar on a terminal, a plain line per change otherwise.
class PlayProgress {
 public:
  PlayProgress(bool quiet, double points) : tty_(!quiet && isatty(STDOUT_FILENO)), quiet_(quiet), points_(points) {}

  void update(const json& s) {
    if (quiet_) return;
    const std::string state = s.value("state", "");
    const double index = s.value("index", 0.0);
    const double lag_ms = 1e3 * s.value("lag_s", 0.0);
    const long loops = s.value("loops_done", 0L);
    char tail[96];
    std::snprintf(tail, sizeof tail, " %.0f/%.0f  t %.1f s  lag %.3f ms  loops %ld  %s", index + 1, points_,
                  s.value("t_s", 0.0), lag_ms, loops, state.c_str());
    if (!tty_) {
      if (state == last_state_ && index == last_index_) return;
      std::cout << "profile " << s["profile_id"].dump() << ':' << tail << std::endl;
    } else {
      constexpr int kWidth = 40;
      const double frac = points_ > 1 ? std::clamp(index / (points_ - 1), 0.0, 1.0) : 1.0;
      const int filled = static_cast<int>(frac * kWidth);
      std::cout << "\r[" << std::string(static_cast<std::size_t>(filled), '#')
                << std::string(static_cast<std::size_t>(kWidth - filled), '.') << "]" << tail << "   " << std::flush;
    }
    last_state_ = state;
    last_index_ = index;
  }
  void finish() {
    if (tty_ && !last_state_.empty()) std::cout << '\n';
  }

 private:
  bool tty_;
  bool quiet_;
  double points_;
  std::string last_state_;
  double last_index_ = -1;
};

bool ended(const std::string& state) { return state == "done" || state == "stopped"; }

void add_play(CLI::App& profile, const Options& o) {
  auto id = std::make_shared<std::string>();
  auto speed = std::make_shared<double>(1.0);
  auto on_end = std::make_shared<std::string>("hold");
  auto detach = std::make_shared<bool>(false);
  auto* cmd = profile.add_subcommand("play", "play a stored profile and follow it (Ctrl-C: stop it, or detach)");
  cmd->add_option("ID", *id, "profile id")->required();
  cmd->add_option("--speed", *speed, "0.1 to 10 times real time")->capture_default_str()->check(CLI::Range(0.1, 10.0));
  cmd->add_option("--on-end", *on_end, "hold the last point, or zero the currents")
      ->capture_default_str()
      ->check(CLI::IsMember({"hold", "zero"}));
  cmd->add_flag("--detach", *detach, "return at once; the profile plays on in coild");
  cmd->callback([o, id, speed, on_end, detach] {
    Client client(o->connect);
    const json list = client.call("profile.list");
    json info = json::object();
    for (const auto& p : list["profiles"]) {
      if (p["profile_id"] == std::stoll(*id)) info = p;
    }
    client.call("subscribe", {{"topics", {"profile"}}});
    client.take_control();
    json status = client.call("profile.play", {{"profile_id", std::stoll(*id)}, {"speed", *speed}, {"on_end", *on_end}},
                              60.0);
    if (*detach) return print(o, status);
    PlayProgress progress(o->json, info.value("points", 0.0));
    InterruptCatcher ctrl_c;
    progress.update(status);
    auto last_news = std::chrono::steady_clock::now();
    bool stopped_here = false;
    while (!ended(status.value("state", ""))) {
      if (ctrl_c.take()) {
        progress.finish();
        std::cerr << "stopping profile " << *id << '\n';
        status = client.call("profile.stop");
        stopped_here = true;
        break;
      }
      client.keep_control();
      auto n = client.next_notification(std::chrono::milliseconds(200));
      if (n && n->value("method", "") == "profile.progress") {
        status = (*n)["params"];
        last_news = std::chrono::steady_clock::now();
      } else if (std::chrono::steady_clock::now() - last_news > std::chrono::seconds(2)) {
        status = client.call("profile.status");  // a notification may have been dropped
        last_news = std::chrono::steady_clock::now();
      } else {
        continue;
      }
      progress.update(status);
    }
    progress.finish();
    if (o->json) std::cout << status.dump(2) << '\n';
    if (status.contains("error")) throw std::runtime_error("profile stopped: " + status["error"].get<std::string>());
    // Stopped by Ctrl-C here, by anyone's profile.stop or by coild (a lease that ran out): not
    // the end the profile was played to; who stopped it is named.
    if (status.value("state", "") == "stopped") {
      const std::string by = stopped_here ? std::string("Ctrl-C")
                                          : status.value("stopped_by", std::string("someone else"));
      throw StoppedError("profile " + *id + " was stopped at point " +
                         status.value("index", json(nullptr)).dump() + " (t_s " +
                         status.value("t_s", json(nullptr)).dump() + "), by " + by);
    }
  });
}

/// The whole profile.result: every record of the playback (or the points, if not played).
json all_records(Client& client, const std::string& id) { return client.call("profile.result", id_param(id), 120.0); }

void add_result(CLI::App& profile, const Options& o) {
  auto id = std::make_shared<std::string>();
  auto out = std::make_shared<std::string>();
  auto* cmd = profile.add_subcommand("result", "the records of a playback (or the points of a profile not played)");
  cmd->add_option("ID", *id, "profile id")->required();
  cmd->add_option("--out", *out, "write the JSON here instead of printing it");
  cmd->callback([o, id, out] {
    Client client(o->connect);
    json r = all_records(client, *id);
    if (out->empty()) return print(o, r);
    std::ofstream f(*out, std::ios::trunc);
    f << r.dump(1) << '\n';
    if (!f.flush()) throw std::runtime_error("cannot write " + *out);
    std::cout << "wrote " << *out << " (" << r["records"].size() << " records)\n";
  });
}

/// The field the read-back currents make, eq. 8: B = U (s ∘ I) + B_background, nT.
std::array<double, 3> eq8_field_nT(const json& describe, const json& background_nT,
                                   const json& current_A) {
  std::array<double, 3> b{};
  for (int i = 0; i < 3; ++i) {
    b[i] = background_nT[i].get<double>();
    for (int j = 0; j < 3; ++j) {
      b[i] += describe["U"][i][j].get<double>() * describe["scale_nT_per_A"][j].get<double>() *
              current_A[j].get<double>();
    }
  }
  return b;
}

/// Against profile time (so a playback at any speed lines up with its profile): per axis the
/// target, the field applied (eq. 8 of the read-back currents, with the coil model and
/// background coild runs with now) and the reference magnetometer's reading; then, as these
/// three lie within nT of each other at a scale of µT, one panel of what differs: reference −
/// target and applied − target, nT, per axis.
std::string profile_svg(const json& result, const json& describe, const json& background_nT) {
  const char* axes[] = {"x", "y", "z"};
  const char* colors[] = {"#d62728", "#2ca02c", "#1f77b4"};
  std::vector<Panel> panels;
  Panel residuals{"B − target (nT)", {}};
  for (int a = 0; a < 3; ++a) {
    Series target{"target", "#1f77b4", {}, false, false};
    Series applied{"applied (eq. 8)", "#ff7f0e", {}, false, true};
    Series measured{"reference", "#2ca02c", {}, false, false};
    Series reference_error{std::string(axes[a]) + " reference", colors[a], {}, false, false};
    Series applied_error{std::string(axes[a]) + " applied", colors[a], {}, false, true};
    for (const auto& r : result["records"]) {
      const double t = r["t_s"].get<double>();
      const double b = r["B_nT"][a].get<double>();
      target.points.emplace_back(t, b);
      if (r.contains("readback_A") && r["readback_A"].is_array()) {
        const double f = eq8_field_nT(describe, background_nT, r["readback_A"])[a];
        applied.points.emplace_back(t, f);
        applied_error.points.emplace_back(t, f - b);
      }
      if (r.contains("reference_nT") && r["reference_nT"].is_array()) {
        const double m = r["reference_nT"][a].get<double>();
        measured.points.emplace_back(t, m);
        reference_error.points.emplace_back(t, m - b);
      }
    }
    Panel panel{std::string("B_") + axes[a] + " (nT)", {std::move(target)}};
    if (!applied.points.empty()) panel.series.push_back(std::move(applied));
    if (!measured.points.empty()) panel.series.push_back(std::move(measured));
    panels.push_back(std::move(panel));
    if (!reference_error.points.empty()) residuals.series.push_back(std::move(reference_error));
    if (!applied_error.points.empty()) residuals.series.push_back(std::move(applied_error));
  }
  if (!residuals.series.empty()) panels.push_back(std::move(residuals));
  return line_chart(
      Chart{"profile " + result["profile_id"].dump() + " (" + result.value("state", "") + ")",
            "profile time (s)", std::move(panels), false, false});
}

void add_plot(CLI::App& profile, const Options& o) {
  auto id = std::make_shared<std::string>();
  auto out = std::make_shared<std::string>();
  auto* cmd = profile.add_subcommand(
      "plot", "target, applied and measured field and their residuals against profile time (SVG)");
  cmd->add_option("ID", *id, "profile id")->required();
  cmd->add_option("--out", *out, "the SVG file")->required();
  cmd->callback([o, id, out] {
    Client client(o->connect);
    json r = all_records(client, *id);
    const json describe = client.call("coil.describe");
    const json background = client.call("facility.status")["background_nT"];
    std::ofstream f(*out, std::ios::trunc);
    f << profile_svg(r, describe, background);
    if (!f.flush()) throw std::runtime_error("cannot write " + *out);
    if (!o->json) std::cout << "wrote " << *out << " (" << r["records"].size() << " records)\n";
  });
}

void add_simple(CLI::App& profile, const Options& o, const std::string& name, const std::string& description,
                bool write) {
  auto* cmd = profile.add_subcommand(name, description);
  cmd->callback([o, name, write] {
    Client client(o->connect);
    if (write) client.take_control();
    print(o, client.call("profile." + name));
  });
}

void add_delete(CLI::App& profile, const Options& o) {
  auto id = std::make_shared<std::string>();
  auto* cmd = profile.add_subcommand("delete", "forget a stored profile");
  cmd->add_option("ID", *id, "profile id")->required();
  cmd->callback([o, id] {
    Client client(o->connect);
    client.take_control();
    print(o, client.call("profile.delete", id_param(*id)));
  });
}

}  // namespace

void add_profile_commands(CLI::App& app, std::shared_ptr<const GlobalOptions> options) {
  auto* profile = app.add_subcommand("profile", "field profiles: load, generate, play, follow and plot");
  profile->require_subcommand(1);
  add_load(*profile, options);
  add_generate(*profile, options);
  add_play(*profile, options);
  add_simple(*profile, options, "status", "the profile playing, or the last one played", false);
  add_simple(*profile, options, "list", "the stored profiles", false);
  add_simple(*profile, options, "pause", "pause the profile playing", true);
  add_simple(*profile, options, "resume", "resume the paused profile", true);
  add_simple(*profile, options, "stop", "stop the profile playing (the field holds)", true);
  add_delete(*profile, options);
  add_result(*profile, options);
  add_plot(*profile, options);
}

}  // namespace coil::coilctl
