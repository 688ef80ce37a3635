// `coilctl sweep` and `coilctl calibrate`: run a thin-shell sweep in coild and follow it, then
// fit the recorded points and show the calibration with a residual plot.
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "certificate.hpp"
#include "client.hpp"
#include "commands.hpp"
#include "interrupt.hpp"
#include "output.hpp"
#include "svg.hpp"
#include "sweep.hpp"

namespace coil::coilctl {
namespace {

using nlohmann::json;
using Options = std::shared_ptr<const GlobalOptions>;

// Progress notifications may be dropped for a slow reader; poll sweep.status when they pause.
constexpr auto kPollAfter = std::chrono::seconds(5);

std::string duration_text(const json& seconds) {
  if (!seconds.is_number()) return "?";
  long s = std::lround(std::max(0.0, seconds.get<double>()));
  char buf[32];
  if (s >= 3600)
    std::snprintf(buf, sizeof buf, "%ldh%02ldm", s / 3600, s / 60 % 60);
  else
    std::snprintf(buf, sizeof buf, "%ldm%02lds", s / 60, s % 60);
  return buf;
}

// One line of progress: a bar on a terminal (redrawn in place), a plain line otherwise.
class Progress {
 public:
  explicit Progress(bool quiet) : tty_(!quiet && isatty(STDOUT_FILENO)), quiet_(quiet) {}

  void update(const json& s) {
    if (quiet_) return;
    long point = s.value("point", 0L), total = s.value("total", 0L);
    std::string state = s.value("state", "");
    if (!tty_) {
      if (point == last_point_ && state == last_state_) return;
      std::cout << "sweep " << s["sweep_id"].dump() << ": " << state << " point " << point << "/"
                << total << " eta " << duration_text(s["eta_s"]) << std::endl;
    } else {
      constexpr int kWidth = 40;
      double frac = total > 0 ? static_cast<double>(point) / static_cast<double>(total) : 0.0;
      int filled = static_cast<int>(frac * kWidth);
      std::cout << "\r[" << std::string(static_cast<std::size_t>(filled), '#')
                << std::string(static_cast<std::size_t>(kWidth - filled), '.') << "] " << point
                << "/" << total << " " << static_cast<int>(frac * 100) << "%  eta "
                << duration_text(s["eta_s"]) << "  " << state << "   " << std::flush;
    }
    last_point_ = point;
    last_state_ = state;
  }

  void finish() {
    if (tty_ && last_point_ >= 0) std::cout << '\n';
  }

 private:
  bool tty_;
  bool quiet_;
  long last_point_ = -1;
  std::string last_state_;
};

bool finished(const std::string& state) {
  return state == "done" || state == "cancelled" || state == "failed";
}

// Ctrl-C during a sweep: the sweep belongs to the daemon, so ask before cancelling it.
enum class Interrupt { keep_watching, cancel, detach };

Interrupt ask_on_interrupt(const json& sweep_id) {
  if (!isatty(STDIN_FILENO)) return Interrupt::cancel;
  std::cout << "\nCancel sweep " << sweep_id.dump()
            << "? [y]es cancel, [d]etach (it keeps running), [N]o keep watching: " << std::flush;
  std::string answer;
  if (!std::getline(std::cin, answer)) return Interrupt::detach;
  if (!answer.empty() && (answer[0] == 'y' || answer[0] == 'Y')) return Interrupt::cancel;
  if (!answer.empty() && (answer[0] == 'd' || answer[0] == 'D')) return Interrupt::detach;
  return Interrupt::keep_watching;
}

/// Per point, what the coils made against what was asked: the field of the read-back currents
/// (eq. 8, coild's `field_nT`) − the target, nT, per axis; as the profile plot's residual panel,
/// it shows what the target and field curves, µT apart at most by nT, cannot.
std::string sweep_residual_svg(const json& result) {
  const char* axes[] = {"x", "y", "z"};
  const char* colors[] = {"#d62728", "#2ca02c", "#1f77b4"};
  Panel residuals{"B − target (nT)", {}};
  for (int a = 0; a < 3; ++a) {
    Series applied{std::string(axes[a]) + " applied", colors[a], {}, true, false};
    for (const auto& p : result.value("points", json::array())) {
      const json& field = p.value("field_nT", json());
      const json& target = p.value("target_nT", json());
      if (!field.is_array() || !target.is_array() || !field[a].is_number()) continue;
      applied.points.emplace_back(p["index"].get<double>(),
                                  field[a].get<double>() - target[a].get<double>());
    }
    residuals.series.push_back(std::move(applied));
  }
  std::vector<Panel> panels;
  panels.push_back(std::move(residuals));
  return line_chart(Chart{"sweep " + result.value("sweep_id", json(nullptr)).dump() + " (" +
                              result.value("state", "") + "): applied − target",
                          "point index", std::move(panels), true, true});
}

void save_result(Client& client, const json& sweep_id, std::string out, const std::string& plot,
                 bool quiet) {
  json result = client.call("sweep.result", {{"sweep_id", sweep_id}}, 60.0);
  if (out.empty()) {
    out =
        "sweep-" + (sweep_id.is_string() ? sweep_id.get<std::string>() : sweep_id.dump()) + ".json";
  }
  write_file(out, result.dump(2) + "\n");
  if (!quiet) {
    std::cout << "wrote " << out << " (" << result.value("points", json::array()).size()
              << " points)\n";
  }
  if (plot.empty()) return;
  write_file(plot, sweep_residual_svg(result));
  if (!quiet) std::cout << "wrote " << plot << '\n';
}

struct SweepArgs {
  std::vector<double> shells_nT;
  int fibonacci = 0;
  int gauss_legendre = 0;
  std::string points_file;
  double settle_s = 0.0;
  int samples = 10;
  std::string magnetometer;
  int zero_every = 0;
  std::string on_end = "hold";
  std::string out;
  std::string plot;
  bool detach = false;
};

json directions_json(const SweepArgs& a) {
  int given = (a.fibonacci > 0) + (a.gauss_legendre > 0) + !a.points_file.empty();
  if (given != 1) {
    throw CLI::ValidationError(
        "sweep", "give exactly one of --fibonacci N, --gauss-legendre L, --points FILE");
  }
  if (a.fibonacci > 0) return {{"kind", "fibonacci"}, {"count", a.fibonacci}};
  if (a.gauss_legendre > 0) return {{"kind", "gauss-legendre"}, {"degree", a.gauss_legendre}};
  json points = read_json_file(a.points_file);
  if (points.is_object() && points.contains("points")) points = points["points"];
  if (!points.is_array() || points.empty()) {
    throw std::runtime_error(a.points_file + ": expected a JSON array of [x, y, z] directions");
  }
  for (const auto& p : points) {
    if (!p.is_array() || p.size() != 3 ||
        !std::all_of(p.begin(), p.end(), [](const json& x) { return x.is_number(); })) {
      throw std::runtime_error(a.points_file + ": every direction must be [x, y, z] numbers");
    }
  }
  return {{"kind", "list"}, {"points", points}};
}

// What was measured before a cancel or a failure is still worth keeping, so the result is saved
// whatever the end, and the end is reported after.
void save_and_report(Client& client, const json& sweep_id, const json& final_status,
                     const std::string& out, const std::string& plot, bool quiet) {
  if (final_status.value("state", "") == "done") {
    save_result(client, sweep_id, out, plot, quiet);
    return;
  }
  try {
    save_result(client, sweep_id, out, plot, quiet);
  } catch (const RpcFailure&) {
  }
  require_done(client, final_status);
}

void add_sweep_control(CLI::App& sweep, const Options& o, const std::string& name,
                       const std::string& description) {
  auto id = std::make_shared<std::string>();
  auto* cmd = sweep.add_subcommand(name, description);
  cmd->add_option("ID", *id, "sweep id (default: the current or last sweep)");
  cmd->callback([o, id, name] {
    Client client(o->connect);
    if (name != "status") client.take_control();
    json params = json::object();
    if (!id->empty()) {
      json parsed = json::parse(*id, nullptr, false);
      params["sweep_id"] = parsed.is_number_integer() ? parsed : json(*id);
    }
    json r = client.call("sweep." + name, params);
    if (o->json)
      std::cout << r.dump(2) << '\n';
    else
      print_generic(std::cout, r);
  });
}

void add_sweep(CLI::App& app, const Options& o) {
  auto a = std::make_shared<SweepArgs>();
  auto* cmd =
      app.add_subcommand("sweep", "run a thin-shell sweep in coild, follow it and save its result");
  cmd->require_subcommand(0, 1);
  cmd->add_option("--shells", a->shells_nT, "shell field magnitudes F1[,F2...] in nT")
      ->delimiter(',');
  cmd->add_option("--fibonacci", a->fibonacci, "N directions on a Fibonacci sphere")
      ->check(CLI::PositiveNumber);
  cmd->add_option("--gauss-legendre", a->gauss_legendre, "Gauss-Legendre grid of degree L")
      ->check(CLI::PositiveNumber);
  cmd->add_option("--points", a->points_file, "JSON file: array of [x, y, z] directions")
      ->check(CLI::ExistingFile);
  cmd->add_option("--settle", a->settle_s, "seconds to wait after settling, per point")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  cmd->add_option("--samples", a->samples, "samples averaged per point")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  cmd->add_option("--magnetometer", a->magnetometer, "sensor (default: the first coild lists)");
  cmd->add_option("--zero-every", a->zero_every, "a zero-field point every K points")
      ->check(CLI::NonNegativeNumber);
  cmd->add_option("--out", a->out, "result file (default sweep-<id>.json)");
  cmd->add_option("--plot", a->plot, "also an SVG of applied − target per point (nT)");
  cmd->add_option("--on-end", a->on_end, "once done: hold the last point, or zero current / field")
      ->capture_default_str()
      ->check(CLI::IsMember({"hold", "zero_current", "zero_field"}));
  cmd->add_flag("--detach", a->detach, "on Ctrl-C leave the sweep running instead of asking");
  cmd->callback([o, a, cmd] {
    if (!cmd->get_subcommands().empty()) return;
    if (a->shells_nT.empty()) throw CLI::ValidationError("sweep", "--shells is required");
    json directions = directions_json(*a);
    Client client(o->connect);
    std::string magnetometer =
        a->magnetometer.empty() ? first_magnetometer(client) : a->magnetometer;
    json params{{"shells_nT", a->shells_nT},
                {"directions", directions},
                {"settle_s", a->settle_s},
                {"samples", a->samples},
                {"magnetometer", magnetometer}};
    if (a->zero_every > 0) params["zero_every"] = a->zero_every;
    params["on_end"] = a->on_end;
    // Subscribe first, so that no progress notification can be missed.
    client.call("subscribe", {{"topics", {"sweep"}}});
    client.take_control();
    json started = client.call("sweep.start", params, std::max(o->connect.timeout_s, 60.0));
    json sweep_id = started["sweep_id"];
    if (!o->json) std::cout << "sweep " << sweep_id.dump() << " started\n";
    if (auto final_status = follow_sweep(client, sweep_id, a->detach, o->json)) {
      save_and_report(client, sweep_id, *final_status, a->out, a->plot, o->json);
    } else {
      std::cerr << "detached: sweep " << sweep_id.dump() << " keeps running in coild; fetch it "
                << "with `coilctl sweep result " << sweep_id.dump() << "`\n";
    }
    if (o->json) std::cout << json{{"sweep_id", sweep_id}}.dump() << '\n';
  });
  add_sweep_control(*cmd, o, "status", "state, point/total and eta of a sweep");
  add_sweep_control(*cmd, o, "pause", "pause a running sweep");
  add_sweep_control(*cmd, o, "resume", "resume a paused sweep");
  add_sweep_control(*cmd, o, "cancel", "cancel a sweep");
  auto id = std::make_shared<std::string>();
  auto out = std::make_shared<std::string>();
  auto plot = std::make_shared<std::string>();
  auto* result = cmd->add_subcommand("result", "save a sweep's result file");
  result->add_option("ID", *id, "sweep id")->required();
  result->add_option("--out", *out, "result file (default sweep-<id>.json)");
  result->add_option("--plot", *plot, "also an SVG of applied − target per point (nT)");
  result->callback([o, id, out, plot] {
    Client client(o->connect);
    json parsed = json::parse(*id, nullptr, false);
    save_result(client, parsed.is_number_integer() ? parsed : json(*id), *out, *plot, false);
  });
}

// ---- calibrate ----

std::string join(const json& v, double scale, double offset, const char* format) {
  if (v.is_number()) return number((v.get<double>() - offset) * scale, format);
  if (!v.is_array()) return v.dump();
  std::string out;
  for (const auto& x : v) {
    out += (out.empty() ? "" : "  ") +
           (x.is_number() ? number((x.get<double>() - offset) * scale, format) : x.dump());
  }
  return out;
}

// The summary a person reads: scales as ppm from 1, angles in arcsec, offsets and residuals in
// nT; everything else the daemon reports follows, printed generically.
void print_calibration(const json& report) {
  json rest = report;
  auto take = [&](std::initializer_list<const char*> keys) -> std::pair<json, std::string> {
    for (const char* key : keys) {
      if (!rest.contains(key)) continue;
      json v = rest[key];
      rest.erase(key);
      return {v, unit_of(key)};
    }
    return {nullptr, ""};
  };
  print_field(std::cout, "method", report.value("method", "?"));
  rest.erase("method");
  if (auto [v, u] = take({"p"}); !v.is_null()) {
    print_field(std::cout, "scales p", join(v, 1e6, 1.0, "%+.3f") + " ppm from 1");
  }
  if (auto [v, u] = take({"offsets_nT", "offsets_EU", "offsets"}); !v.is_null()) {
    print_field(std::cout, "offsets", join(v, 1, 0, "%+.4f") + " " + (u.empty() ? "nT" : u));
  }
  // γ2 and ξ3 come as values near 1, not angles: shown as the daemon gives them.
  for (const char* skew : {"gamma", "xi"}) {
    if (auto [v, u] = take({skew}); !v.is_null())
      print_field(std::cout, skew, join(v, 1, 0, "%+.9f"));
  }
  if (auto [v, u] = take({"psi_arcsec"}); !v.is_null()) {
    print_field(std::cout, "psi", join(v, 1, 0, "%.3f") + " arcsec");
  }
  for (const char* rms : {"residual_rms_nT", "residual_rms_EU", "scalar_residual_rms_nT"}) {
    if (auto [v, u] = take({rms}); !v.is_null()) {
      print_field(std::cout, std::string(rms).rfind("scalar", 0) == 0 ? "|B| RMS" : "residual RMS",
                  join(v, 1, 0, "%.4f") + " " + u);
    }
  }
  if (auto [v, u] = take({"residuals"}); v.is_array()) {
    print_field(std::cout, "residuals", std::to_string(v.size()) + " points");
  }
  // `values` is {name: {values, unit}}: angles (arcsec) first, then the rest, one line each.
  // A value printed here is not printed again below, except a matrix (the covariance): one
  // line of 144 numbers is unreadable, so it goes below, row by row, and only there.
  json values = rest.contains("values") ? rest["values"] : json::object();
  rest.erase("values");
  constexpr std::size_t kLongestLine = 12;
  for (bool angles : {true, false}) {
    std::cout << '\n' << (angles ? "angles:" : "parameters:") << '\n';
    for (const auto& [name, entry] : values.items()) {
      if (!entry.is_object() || (entry.value("unit", "") == "arcsec") != angles) continue;
      const json& v = entry["values"];
      if (v.is_array() && v.size() > kLongestLine && rest.contains(name)) continue;
      rest.erase(name);
      std::string unit = entry.value("unit", "");
      std::printf("  %-36s %s%s%s\n", name.c_str(), join(v, 1, 0, "%.9g").c_str(),
                  unit.empty() || unit == "1" ? "" : (" " + unit).c_str(),
                  // Not a small angle, unlike its neighbours (README, "The config").
                  name == "conventions.luehr1999b" ? "  (gamma: direction of the tilt delta)" : "");
    }
    std::fflush(stdout);
  }
  if (!rest.empty()) {
    std::cout << '\n';
    print_generic(std::cout, rest, 0, 12);
  }
}

void add_calibrate(CLI::App& app, const Options& o) {
  struct Args {
    std::string file;
    std::string method = "vector";
    int degree = 0;
    std::string report;
    std::string plot;
  };
  auto a = std::make_shared<Args>();
  auto* cmd = app.add_subcommand("calibrate", "fit a sweep result file (calibration.fit)");
  cmd->add_option("FILE", a->file, "a sweep result written by `coilctl sweep`")
      ->required()
      ->check(CLI::ExistingFile);
  cmd->add_option("--method", a->method, "vector, thin-shell or scalar")
      ->capture_default_str()
      ->check(CLI::IsMember({"vector", "thin-shell", "scalar"}));
  cmd->add_option("--degree", a->degree, "spherical-harmonic degree L (thin-shell)")
      ->check(CLI::Range(1, 4));
  cmd->add_option("--report", a->report,
                  "write the report here: FILE.html a calibration certificate (a self-contained "
                  "page), any other name the fit JSON");
  cmd->add_option("--plot", a->plot, "write an SVG residual plot here");
  cmd->callback([o, a] {
    json sweep = read_json_file(a->file);
    json points = sweep.is_object() && sweep.contains("points") ? sweep["points"] : sweep;
    if (!points.is_array() || points.empty()) {
      throw std::runtime_error(a->file + ": no points (expected a sweep.result object)");
    }
    json params{{"points", points}, {"method", a->method}};
    if (a->degree > 0) params["degree"] = a->degree;
    Client client(o->connect);
    json report = client.call("calibration.fit", params, std::max(o->connect.timeout_s, 120.0));
    if (!a->report.empty()) {
      write_report(a->report, client, o->connect.host + ":" + std::to_string(o->connect.port), report,
                   sweep.is_object() ? sweep : json{{"points", points}});
    }
    if (!a->plot.empty()) {
      std::string title = "coilctl calibrate " + a->file + ": " + a->method + " fit residuals";
      // Vector and thin-shell residuals are in the sensor's output units; scalar ones in nT.
      std::string unit = a->method != "scalar" && report.contains("residual_rms_EU") ? "EU" : "nT";
      write_file(a->plot, residual_chart(report.value("residuals", json::array()), title, unit));
    }
    if (o->json) {
      std::cout << report.dump(2) << '\n';
      return;
    }
    print_calibration(report);
    if (!a->report.empty()) std::cout << "wrote " << a->report << '\n';
    if (!a->plot.empty()) std::cout << "wrote " << a->plot << '\n';
  });
}

}  // namespace

json read_json_file(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error("cannot read " + path);
  json j = json::parse(in, nullptr, false);
  if (j.is_discarded()) throw std::runtime_error(path + " is not valid JSON");
  return j;
}

void write_file(const std::string& path, const std::string& text) {
  std::ofstream out(path, std::ios::trunc);
  out << text;
  if (!out.flush()) throw std::runtime_error("cannot write " + path);
}

std::optional<json> follow_sweep(Client& client, const json& sweep_id, bool detach_on_interrupt,
                                 bool quiet) {
  Progress progress(quiet);
  InterruptCatcher ctrl_c;
  auto last_news = std::chrono::steady_clock::now();
  json status = client.call("sweep.status", {{"sweep_id", sweep_id}});
  progress.update(status);
  while (!finished(status.value("state", ""))) {
    if (ctrl_c.take()) {
      progress.finish();
      Interrupt what = detach_on_interrupt ? Interrupt::detach : ask_on_interrupt(sweep_id);
      if (what == Interrupt::detach) return std::nullopt;
      if (what == Interrupt::cancel) client.call("sweep.cancel", {{"sweep_id", sweep_id}});
    }
    client.keep_control();
    auto n = client.next_notification(std::chrono::milliseconds(200));
    if (n && n->value("method", "") == "sweep.progress" && n->contains("params") &&
        (*n)["params"].value("sweep_id", json(nullptr)) == sweep_id) {
      status = (*n)["params"];
      last_news = std::chrono::steady_clock::now();
    } else if (std::chrono::steady_clock::now() - last_news > kPollAfter) {
      status = client.call("sweep.status", {{"sweep_id", sweep_id}});
      last_news = std::chrono::steady_clock::now();
    } else {
      continue;
    }
    progress.update(status);
  }
  progress.finish();
  return status;
}

void require_done(Client& client, const json& final_status) {
  const std::string state = final_status.value("state", "");
  if (state == "done") return;
  const json sweep_id = final_status.value("sweep_id", json(nullptr));
  if (state == "failed") {
    json e = client.call("sweep.status", {{"sweep_id", sweep_id}}).value("error", json(nullptr));
    if (e.is_object()) {
      throw RpcFailure(e.value("code", 0), "sweep failed: " + e.value("message", ""),
                       e.value("data", json(nullptr)));
    }
    throw RpcFailure(0, "sweep failed: " + (e.is_string() ? e.get<std::string>() : e.dump()),
                     nullptr);
  }
  const std::string by = final_status.value("stopped_by", "");
  throw StoppedError("sweep " + sweep_id.dump() + " was cancelled at point " +
                     final_status.value("point", json(nullptr)).dump() + " of " +
                     final_status.value("total", json(nullptr)).dump() +
                     (by.empty() ? std::string() : ", by " + by));
}

void add_sweep_commands(CLI::App& app, std::shared_ptr<const GlobalOptions> options) {
  add_sweep(app, options);
  add_calibrate(app, options);
}

}  // namespace coil::coilctl
