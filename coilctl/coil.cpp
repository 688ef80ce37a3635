// `coilctl coil`: calibrate the facility's own coils (a sweep of a scalar, or a calibrated
// vector, magnetometer, then calibration.fit coil-scalar or coil-vector), and switch and list the
// coil models coild runs with (coil.apply, coil.revert, coil.history).
#include <CLI/CLI.hpp>
#include <algorithm>
#include <cstdio>
#include <iostream>
#include <memory>
#include <string>
#include <vector>

#include "certificate.hpp"
#include "client.hpp"
#include "coil/model/types.hpp"
#include "commands.hpp"
#include "output.hpp"
#include "sweep.hpp"

namespace coil::coilctl {
namespace {

using nlohmann::json;
using Options = std::shared_ptr<const GlobalOptions>;

double in_arcsec(const json& rad) {
  return model::from_rad(rad.get<double>(), model::AngleUnit::arcsec);
}

std::string daemon_address(const Options& o) {
  return o->connect.host + ":" + std::to_string(o->connect.port);
}

// The fit as a person reads it: scales against the model it started from, axes in arcsec,
// background, then how well it fitted and how to apply it.
void print_coil_fit(const json& fit) {
  const json& before = fit["coil_before"];
  std::cout << fit.value("method", "?") << " fit of sweep " << fit["sweep_id"].dump() << " ("
            << fit.value("magnetometer", "?") << ", " << fit["points"].dump() << " points)\n\n";
  json ppm = json::array(), ppm_sigma = json::array();
  for (int i = 0; i < 3; ++i) {
    const double configured = before["scale_nT_per_A"][i].get<double>();
    ppm.push_back((fit["scale_nT_per_A"][i].get<double>() / configured - 1.0) * 1e6);
    ppm_sigma.push_back(fit["scale_sigma_nT_per_A"][i].get<double>() / configured * 1e6);
  }
  print_vec3_header(std::cout);
  print_vec3(std::cout, "scale", fit["scale_nT_per_A"], "nT/A", "%.5f");
  print_vec3(std::cout, "  sigma", fit["scale_sigma_nT_per_A"], "nT/A", "%.3g");
  print_vec3(std::cout, "  configured", before["scale_nT_per_A"], "nT/A", "%.5f");
  print_vec3(std::cout, "  fit - config", ppm, "ppm", "%+.3f");
  print_vec3(std::cout, "  sigma", ppm_sigma, "ppm", "%.3g");
  print_vec3(std::cout, "background", fit["background_nT"], "nT", "%.4f");
  print_vec3(std::cout, "  sigma", fit["background_sigma_nT"], "nT", "%.3g");
  if (fit.contains("rotation_rad")) {
    json rotation = json::array();
    for (const auto& r : fit["rotation_rad"]) rotation.push_back(in_arcsec(r));
    print_vec3(std::cout, "rotation", rotation, "arcsec", "%.4f");
  }
  const json& axes = fit["axes"];
  std::cout << "\naxes (" << axes.value("convention", "?") << "):\n";
  const char* names[] = {"gamma1", "xi1", "xi2"};
  for (int i = 0; i < 3; ++i) {
    print_field(std::cout, std::string("  ") + names[i],
                num_with_sigma(axes[names[i]].get<double>(), axes["sigma"][i].get<double>()) +
                    " arcsec (configured " + num(in_arcsec(before["axes"][names[i]]), "%.3f") +
                    ")");
  }
  std::cout << '\n';
  if (fit["residual_rms_nT"].is_array()) {
    print_field(std::cout, "residual RMS",
                num(fit["residual_rms_nT"][0], "%.4f") + " " +
                    num(fit["residual_rms_nT"][1], "%.4f") + " " +
                    num(fit["residual_rms_nT"][2], "%.4f") + " nT (x y z)");
  } else {
    print_field(std::cout, "residual RMS",
                num(fit["residual_rms_nT"], "%.4f") + " nT (robust σ " +
                    num(fit.value("sigma_nT", json()), "%.4f") + " nT, " +
                    fit.value("iterations", json()).dump() + " iterations)");
  }
  print_field(std::cout, "down-weighted",
              fit["downweighted_points"].dump() + " of " + fit["points"].dump() + " points");
  const std::string id = fit.value("calibration_id", "?");
  print_field(std::cout, "calibration_id", id);
  std::cout << "\napply it with: coilctl coil apply " << id << '\n';
}

// A coil model (coil.history's shape: scales in nT/A, merayo2000 axes in rad) as table cells.
std::string model_columns(const json& model) {
  char buf[160];
  const json& s = model["scale_nT_per_A"];
  const json& a = model["axes"];
  std::snprintf(buf, sizeof buf, "%12.5f %12.5f %12.5f  %9.3f %9.3f %9.3f", s[0].get<double>(),
                s[1].get<double>(), s[2].get<double>(), in_arcsec(a["gamma1"]), in_arcsec(a["xi1"]),
                in_arcsec(a["xi2"]));
  return buf;
}

void print_history(const json& h) {
  std::printf("%-7s %-7s %-24s %-20s  %-38s  %s\n", "version", "action", "calibration_id",
              "at (UTC)", "scale x, y, z (nT/A)", "γ1, ξ1, ξ2 (arcsec)");
  for (const auto& c : h["changes"]) {
    // The time to the second: the history file has it to the microsecond.
    const std::string at = c.value("at", "").substr(0, 19) + "Z";
    std::printf("%-7s %-7s %-24s %-20s %s\n", c["version"].dump().c_str(),
                c.value("action", "").c_str(), c.value("calibration_id", "").c_str(), at.c_str(),
                model_columns(c["coil"]).c_str());
  }
  if (h["changes"].empty()) std::printf("(no change in this run: the configured model)\n");
  std::printf("%-7s %-7s %-24s %-20s %s\n", "now", "", "", "", model_columns(h["coil"]).c_str());
  std::fflush(stdout);
  print_field(std::cout, "history file", h.value("file", ""));
}

void print_switch(const json& r) {
  std::cout << r.value("action", "?") << " " << r.value("calibration_id", "")
            << ": coil model version " << r["version"].dump()
            << " (no current step: the target is the field the same currents make now)\n";
  print_vec3_header(std::cout);
  print_vec3(std::cout, "scale", r["coil"]["scale_nT_per_A"], "nT/A", "%.5f");
  print_vec3(std::cout, "  was", r["previous"]["scale_nT_per_A"], "nT/A", "%.5f");
  print_vec3(std::cout, "target", r["target_nT"], "nT");
  print_vec3(std::cout, "commanded", r["commanded_A"], "A", "%.6f");
}

void add_coil_calibrate(CLI::App& coil, const Options& o) {
  struct Args {
    std::string scalar;
    std::string vector;
    std::vector<double> shells_nT{50000.0};
    int fibonacci = 400;
    int samples = 4;
    std::string report;
    std::string method;
  };
  auto a = std::make_shared<Args>();
  auto* cmd = coil.add_subcommand(
      "calibrate",
      "sweep a magnetometer through the coil field and fit the coils to it (calibration.fit)");
  cmd->add_option("--scalar", a->scalar, "a scalar magnetometer: fit coil-scalar (|B|)");
  cmd->add_option("--vector", a->vector, "a calibrated vector magnetometer: fit coil-vector");
  cmd->add_option("--shells", a->shells_nT, "shell field magnitudes F1[,F2...] in nT")
      ->delimiter(',')
      ->capture_default_str();
  cmd->add_option("--fibonacci", a->fibonacci, "N directions on a Fibonacci sphere")
      ->capture_default_str()
      ->check(CLI::Range(1, 20000));
  cmd->add_option("--samples", a->samples, "samples averaged per point")
      ->capture_default_str()
      ->check(CLI::Range(1, 100000));
  cmd->add_option(
      "--report", a->report,
      "write the report here: FILE.html a calibration certificate, any other name the fit JSON");
  cmd->add_option("--method", a->method,
                  "coil-scalar or coil-vector (default: as the magnetometer option)")
      ->check(CLI::IsMember({"coil-scalar", "coil-vector"}));
  cmd->callback([o, a] {
    if (a->scalar.empty() == a->vector.empty()) {
      throw CLI::ValidationError("coil calibrate",
                                 "give exactly one of --scalar NAME, --vector NAME");
    }
    const std::string magnetometer = a->scalar.empty() ? a->vector : a->scalar;
    const std::string method = !a->method.empty()  ? a->method
                               : a->scalar.empty() ? "coil-vector"
                                                   : "coil-scalar";
    Client client(o->connect);
    // Subscribe first, so that no progress notification can be missed.
    client.call("subscribe", {{"topics", {"sweep"}}});
    client.take_control();
    const json started =
        client.call("sweep.start",
                    {{"shells_nT", a->shells_nT},
                     {"directions", {{"kind", "fibonacci"}, {"count", a->fibonacci}}},
                     {"samples", a->samples},
                     {"magnetometer", magnetometer}},
                    std::max(o->connect.timeout_s, 60.0));
    const json sweep_id = started["sweep_id"];
    if (!o->json) {
      std::cout << "sweep " << sweep_id.dump() << " started: " << started["total"].dump()
                << " points with " << magnetometer << '\n';
    }
    const auto final_status = follow_sweep(client, sweep_id, false, o->json);
    if (!final_status) {
      throw std::runtime_error("detached: sweep " + sweep_id.dump() +
                               " keeps running in coild, and no fit was made");
    }
    require_done(client, *final_status);
    const json fit = client.call("calibration.fit", {{"sweep_id", sweep_id}, {"method", method}},
                                 std::max(o->connect.timeout_s, 120.0));
    if (!a->report.empty()) {
      write_report(a->report, client, daemon_address(o), fit,
                   client.call("sweep.result", {{"sweep_id", sweep_id}}, 60.0));
    }
    if (o->json) {
      std::cout << fit.dump(2) << '\n';
      return;
    }
    std::cout << '\n';
    print_coil_fit(fit);
    if (!a->report.empty()) std::cout << "wrote " << a->report << '\n';
  });
}

// coil.apply / coil.revert {calibration_id}: writes, so made as this owner.
void add_switch(CLI::App& coil, const Options& o, const std::string& name,
                const std::string& description) {
  auto id = std::make_shared<std::string>();
  auto* cmd = coil.add_subcommand(name, description);
  cmd->add_option("ID", *id, "the calibration_id `coilctl coil calibrate` printed")->required();
  cmd->callback([o, id, name] {
    Client client(o->connect);
    client.take_control();
    const json r = client.call("coil." + name, {{"calibration_id", *id}});
    if (o->json)
      std::cout << r.dump(2) << '\n';
    else
      print_switch(r);
  });
}

}  // namespace

void add_coil_commands(CLI::App& app, std::shared_ptr<const GlobalOptions> options) {
  auto* coil = app.add_subcommand(
      "coil", "calibrate the facility's coils; apply, revert and list coil models");
  coil->require_subcommand(1);
  add_coil_calibrate(*coil, options);
  add_switch(*coil, options, "apply",
             "run with a calibration's coil model (coil.apply; no current step)");
  add_switch(*coil, options, "revert",
             "restore the coil model in effect before a calibration was applied (coil.revert)");
  coil->add_subcommand("history", "the coil models applied and reverted in this run (coil.history)")
      ->callback([options] {
        Client client(options->connect);
        const json h = client.call("coil.history");
        if (options->json)
          std::cout << h.dump(2) << '\n';
        else
          print_history(h);
      });
}

}  // namespace coil::coilctl
