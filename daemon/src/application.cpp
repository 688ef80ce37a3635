// Application: builds the facility from the config and serves it until told to stop.
#include "coil/daemon/application.hpp"

#include <cmath>
#include <csignal>
#include <map>
#include <set>
#include <stdexcept>

#include <boost/asio/io_context.hpp>
#include <boost/asio/signal_set.hpp>
#include <boost/asio/executor_work_guard.hpp>
#include <boost/asio/post.hpp>
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include "coil/config/load.hpp"
#include "coil/daemon/api.hpp"
#include "coil/daemon/controller.hpp"
#include "coil/daemon/datalog.hpp"
#include "coil/daemon/events.hpp"
#include "coil/daemon/history.hpp"
#include "coil/daemon/instance_lock.hpp"
#include "coil/daemon/json.hpp"
#include "coil/daemon/magnetometer_worker.hpp"
#include "coil/daemon/notify.hpp"
#include "coil/daemon/profile.hpp"
#include "coil/daemon/source_worker.hpp"
#include "coil/daemon/sweep.hpp"
#include "coil/daemon/version.hpp"
#include "coil/drivers/clock.hpp"
#include "coil/drivers/factory.hpp"
#include "coil/drivers/sim/facility.hpp"
#include "coil/protocol/http_server.hpp"
#include "coil/protocol/server.hpp"
#include "metrics.hpp"
#include "web_assets.hpp"

namespace coil::daemon {

namespace asio = boost::asio;
using nlohmann::json;

namespace {

Policy to_policy(config::SafePolicy p) {
  return p == config::SafePolicy::ramp_to_zero ? Policy::ramp_to_zero : Policy::hold;
}

ControllerSettings controller_settings(const config::FacilityConfig& c) {
  // The per-axis arrays are filled below.
  ControllerSettings s{.coil = c.coil.system(),
                       .limits = {},
                       .field_limit_nT = c.coil.limits.field_nT,
                       .calibration = {},
                       .channels = {},
                       .tick_s = c.control.tick_s,
                       .readback_tolerance_A = c.control.tolerance_A(c.coil.scale_nT_per_A),
                       .readback_timeout_s = c.control.readback_timeout_s,
                       .on_fault = to_policy(c.policy.on_fault),
                       .settle_time_s = c.control.settle_time_s,
                       .hold_tolerance_time_s = c.control.hold_tolerance_time_s};
  for (int a = 0; a < 3; ++a) {
    const auto& l = c.coil.limits;
    s.limits[a] = AxisLimits{l.current_A[a], l.slew_A_per_s[a],
                             l.compliance_V ? (*l.compliance_V)[a] : 0.0, l.inductance_H[a],
                             l.resistance_ohm[a]};
    s.calibration[a] = c.axis_channels[a].calibration;
    s.channels[a] = ChannelRef{c.axis_channels[a].source, c.axis_channels[a].channel};
  }
  return s;
}

std::array<double, 3> to_array(const model::Vec3& v) { return {v[0], v[1], v[2]}; }

std::optional<std::array<double, 3>> to_array(const std::optional<model::Vec3>& v) {
  return v ? std::optional(to_array(*v)) : std::nullopt;
}

std::string log_metadata(const config::FacilityConfig& c) {
  const auto& t = c.coil.triad;
  const auto& s = c.coil.scale_nT_per_A;
  std::string m = fmt::format(
      "# coild data log\n# coild_version: {}\n# config: {}\n# config_hash: {}\n"
      "# coil: merayo2000 gamma1={:.10g} xi1={:.10g} xi2={:.10g} (rad), gamma2={:.12g} "
      "xi3={:.12g}\n# coil: scale_nT_per_A=[{:.10g}, {:.10g}, {:.10g}]\n",
      kVersion, c.source_name, c.hash, t.gamma1(), t.xi1(), t.xi2(), t.gamma2(), t.xi3(), s[0],
      s[1], s[2]);
  for (const auto& mag : c.magnetometers) {
    if (!mag.calibration) continue;
    const auto& M = mag.calibration->matrix;
    const auto& o = mag.calibration->offset;
    m += fmt::format(
        "# calibration {}: B = M (EU - O), M = [[{:.10g}, {:.10g}, {:.10g}], [{:.10g}, {:.10g}, "
        "{:.10g}], [{:.10g}, {:.10g}, {:.10g}]] nT/EU, O = [{:.10g}, {:.10g}, {:.10g}] EU\n",
        mag.device.name, M(0, 0), M(0, 1), M(0, 2), M(1, 0), M(1, 1), M(1, 2), M(2, 0), M(2, 1),
        M(2, 2), o[0], o[1], o[2]);
  }
  m += "# units: utc_us = microseconds since 1970-01-01T00:00:00Z; mono_s = seconds of the "
       "monotonic clock; fields in nT in the coil frame; currents in A; temperature in degC; "
       "eu in the magnetometer's engineering units\n";
  return m;
}

}  // namespace

struct Application::Impl {
  config::FacilityConfig config;
  ApplicationOptions options;
  /// First taken, last released: nothing below runs without them.
  std::unique_ptr<InstanceLocks> locks;
  asio::io_context io{1};
  std::shared_ptr<drivers::SteadyClock> clock = std::make_shared<drivers::SteadyClock>();
  std::unique_ptr<drivers::sim::SimulatedFacility> sim;
  std::vector<std::unique_ptr<DeviceThread>> device_threads;
  std::vector<std::unique_ptr<SourceWorker>> sources;
  std::unique_ptr<Controller> controller;
  // Before the data log, which posts to it from its writer thread until it is destroyed.
  std::unique_ptr<EventLog> events;
  std::unique_ptr<DataLog> log;
  std::vector<std::unique_ptr<MagnetometerWorker>> magnetometers;
  std::unique_ptr<SweepManager> sweeps;
  std::unique_ptr<ProfileManager> profiles;
  std::unique_ptr<CoilCalibrations> coil_calibrations;
  /// The reference magnetometer (the loop's, else the first with role reference) and its latest
  /// calibrated reading, for the profile records.
  std::string reference_name;
  std::optional<model::Vec3> reference_nT;
  protocol::Dispatcher dispatcher;
  std::unique_ptr<FieldLoop> loop;
  std::unique_ptr<Api> api;
  std::unique_ptr<protocol::Server> server;
  std::unique_ptr<protocol::HttpServer> http;
  RequestMetrics requests;
  /// The latest calibrated reading of each magnetometer that has a calibration, for /metrics.
  std::map<std::string, model::Vec3> measured_nT;
  /// The magnetometers of kind scalar: |B| in EU[0].
  std::set<std::string> scalar_names;
  /// The latest valid output of every magnetometer, for /metrics.
  std::map<std::string, MagnetometerEu> eu;
  double started_s = 0.0;  ///< Unix time of start(), for /metrics
  std::unique_ptr<History> history;  ///< with the HTTP listener: the dashboard's /history
  SystemdNotifier notifier;
  asio::signal_set signals{io, SIGINT, SIGTERM};
  drivers::Timer watchdog_timer{*clock, io.get_executor()};
  drivers::Timer status_timer{*clock, io.get_executor()};
  drivers::Timer stop_timer{*clock, io.get_executor()};
  bool stopping = false;
  /// The sweep whose unstable points have been posted as events, and how many.
  std::uint64_t unstable_sweep = 0;
  std::size_t unstable_posted = 0;

  Impl(config::FacilityConfig c, ApplicationOptions o) : config(std::move(c)), options(std::move(o)) {}
  ~Impl();

  void build();
  void start();
  void on_sample(const std::string& name, const drivers::Sample& sample);
  void on_sweep_progress(const SweepProgress& p);
  History::Sample history_sample() const;
  void arm_watchdog();
  void arm_status();
  void publish_status();
  void build_http();
  void shutdown();
  void finish_shutdown();
};

void Application::Impl::build() {
  // Before a port is bound or a device opened: a second coild on this data_dir or these
  // devices would fight the first over the hardware.
  locks = std::make_unique<InstanceLocks>(config);
  if (config.simulation) {
    sim = std::make_unique<drivers::sim::SimulatedFacility>(
        *config.simulation, drivers::sim::SimulatedFacility::true_coil(*config.simulation, config.coil.system()),
        clock);
  }
  const auto poll = drivers::seconds(config.control.tick_s);
  std::vector<SourceWorker*> workers;
  for (const auto& sc : config.current_sources) {
    auto source = drivers::make_current_source(sc, sim.get());
    asio::any_io_executor device = io.get_executor();
    if (source->blocks()) {
      device_threads.push_back(std::make_unique<DeviceThread>());
      device = device_threads.back()->executor();
    }
    sources.push_back(std::make_unique<SourceWorker>(std::move(source), sources.size(), device, *clock, poll,
                                                     sc.fault_budget));
    workers.push_back(sources.back().get());
  }
  coil_calibrations = std::make_unique<CoilCalibrations>(config.data_dir);
  ControllerSettings settings = controller_settings(config);
  if (config.coil.load_applied) {
    if (auto applied = coil_calibrations->last_applied()) {
      settings.coil = *applied;
      spdlog::warn("coil.load_applied: starting with the coil model last applied ({}), not the config's",
                   coil_calibrations->history_file().string());
    } else {
      spdlog::info("coil.load_applied: nothing applied yet; the config's coil model");
    }
  }
  controller = std::make_unique<Controller>(io, *clock, settings, workers);
  log = std::make_unique<DataLog>(config.data_dir, log_metadata(config), *clock);
  events =
      std::make_unique<EventLog>(std::filesystem::path(config.data_dir) / "events.jsonl", *clock);
  log->on_error([this](const std::string& message) {
    events->post(Severity::major, "datalog", "write_failed", message);
  });
  for (const auto& m : config.magnetometers) {
    if (m.kind == config::MagnetometerKind::scalar) scalar_names.insert(m.device.name);
    magnetometers.push_back(std::make_unique<MagnetometerWorker>(
        drivers::make_magnetometer(m.device, sim.get()), io.get_executor(), *clock,
        [this](const std::string& name, const drivers::Sample& s) { on_sample(name, s); }));
  }
  if (const auto& l = config.control.loop) {
    loop = std::make_unique<FieldLoop>(
        *controller, *clock, io.get_executor(),
        LoopSettings{l->kp, l->ki, l->max_correction_nT, l->tolerance_nT, l->settle_time_s, l->stale_after_s});
  }
  sweeps = std::make_unique<SweepManager>(io, *clock, *controller, magnetometers, loop.get(), config.data_dir,
                                          [this](const SweepProgress& p) { on_sweep_progress(p); });
  if (config.control.loop) {
    reference_name = config.control.loop->magnetometer;
  } else {
    for (const auto& m : config.magnetometers) {
      if (m.role == config::MagnetometerRole::reference && m.calibration && reference_name.empty()) {
        reference_name = m.device.name;
      }
    }
  }
  profiles = std::make_unique<ProfileManager>(
      io, *clock, *controller, config.control.tick_s, config.data_dir, [this] { return reference_nT; },
      [this](const ProfileStatus& s) {
        if (server) server->publish("profile", "profile.progress", to_json(s));
      });
  profiles->on_record([this](std::uint64_t id, const ProfileRecord& r, drivers::Clock::time_point applied) {
    if (!log->status().active) return;
    LogRow row;
    row.sample.monotonic = applied;
    row.sample.utc = clock->utc() - std::chrono::duration_cast<std::chrono::system_clock::duration>(clock->now() - applied);
    row.calibrated_nT = to_array(r.reference_nT);
    row.target_nT = to_array(r.B_nT);
    if (r.I_A) row.commanded_A = to_array(*r.I_A);
    row.readback_A = to_array(r.readback_A);
    row.profile_point = std::pair{id, r.index};
    row.profile_record = LogRow::ProfileTimes{r.t_scheduled_s, r.t_applied_s.value_or(NAN)};
    log->push(std::move(row));
  });
  api = std::make_unique<Api>(Facility{config, *clock, *controller, magnetometers, *log, *sweeps,
                                       *profiles, *coil_calibrations, *events, loop.get()},
                              dispatcher, io.get_executor());

  protocol::ServerConfig sc;
  std::string listen = options.listen.value_or(config.api.listen);
  auto hp = config::parse_host_port(listen);
  if (!hp) throw std::invalid_argument(fmt::format("listen address '{}' is not HOST:PORT", listen));
  sc.host = hp->host;
  sc.port = hp->port;
  sc.max_clients = static_cast<std::size_t>(config.api.max_clients);
  sc.max_line_bytes = config.api.max_line_bytes;
  sc.token = config.api.token.value_or("");
  if (sc.token.empty() && !config::is_loopback_host(sc.host)) {
    throw std::invalid_argument(
        fmt::format("refusing to listen on non-loopback address {} without api.token", sc.host));
  }
  sc.hello = json{{"api_version", kApiVersion}, {"server", "coild"}, {"version", kVersion}};
  dispatcher.on_complete(
      [this](std::string_view method, std::chrono::steady_clock::duration d) { requests.observe(method, d); });
  server = std::make_unique<protocol::Server>(io, sc, dispatcher);
  build_http();
  server->on_session_close([this](const protocol::SessionInfo& s) { api->session_closed(s); });
  events->on_event([this](const Event& e) {
    if (server) server->publish("events", "event", to_json(e));
  });
  controller->on_state_change([this, last = State::idle](State s) mutable {
    // Entering or leaving a fault, a stop, a sweep or a profile is an event; a write is not.
    if (!routine(last) || !routine(s)) {
      events->post(Severity::info, "controller", "state", fmt::format("state: {}", to_string(s)));
    }
    last = s;
    notifier.status(fmt::format("state: {}", to_string(s)));
    publish_status();
  });
  api->on_control_change([this] { publish_status(); });
  if (loop) {
    // A degraded loop is an event once per episode: suspended, or clamped at a limit for longer
    // than the loop warns at (field_loop.cpp's kClampWarning_s, 1 s).
    loop->on_change([this, suspended = false, clamped = false]() mutable {
      const LoopStatus l = loop->status();
      const bool now_suspended = l.state == LoopState::suspended;
      if (now_suspended && !suspended) {
        events->post(Severity::minor, "loop", "loop_suspended",
                     fmt::format("the closed loop suspended ({}), holding the present currents",
                                 l.reason));
      }
      suspended = now_suspended;
      const bool now_clamped = l.clamped_s > 1.0;
      if (now_clamped && !clamped) {
        events->post(Severity::minor, "loop", "loop_clamped",
                     fmt::format("the closed loop's correction has been clamped by {} for {:.3g} s",
                                 l.limit, l.clamped_s));
      }
      clamped = now_clamped;
      publish_status();
    });
  }
  controller->on_fault([this](const Fault& f) {
    events->post(Severity::major, f.device.empty() ? "controller" : f.device, "fault_latched",
                 f.message);
    if (server) server->publish("faults", "fault", to_json(f));
  });
}

void Application::Impl::build_http() {
  const auto listen = options.http_listen ? options.http_listen : config.api.http_listen;
  if (!listen) return;
  auto hp = config::parse_host_port(*listen);
  if (!hp) throw std::invalid_argument(fmt::format("HTTP listen address '{}' is not HOST:PORT", *listen));
  protocol::HttpConfig hc;
  hc.host = hp->host;
  hc.port = hp->port;
  hc.token = config.api.token.value_or("");
  hc.allowed_hosts = config.api.http_hosts;
  http = std::make_unique<protocol::HttpServer>(io, hc, *server);
  http->add_static("/", "text/html; charset=utf-8", web::index_html());
  http->add_static("/index.html", "text/html; charset=utf-8", web::index_html());
  http->add_static("/dashboard.js", "text/javascript; charset=utf-8", web::dashboard_js());
  http->add_static("/dashboard.css", "text/css; charset=utf-8", web::dashboard_css());
  http->add_file("/vendor/chart.min.js", "text/javascript; charset=utf-8", COIL_CHARTJS);
  // 10 minutes at 10 Hz (6000 samples): what the dashboard plots before it was loaded.
  std::vector<History::Magnetometer> mags;
  for (const auto& m : config.magnetometers) mags.push_back({m.device.name, m.calibration.has_value()});
  history = std::make_unique<History>(*clock, io.get_executor(), std::move(mags), 0.1, 600.0,
                                      [this] { return history_sample(); });
  http->add_dynamic(
      "/history",
      [this] { return protocol::HttpResponse{200, "application/json", history->to_json().dump()}; },
      true);
  http->add_dynamic(
      "/metrics",
      [this] {
        const json status = api->status_json();
        const auto stats = server->stats();
        return protocol::HttpResponse{
            200, "text/plain; version=0.0.4; charset=utf-8",
            render_metrics({status, measured_nT, config.coil.limits.current_A, stats.dropped_notifications,
                            stats.sessions, requests, eu, sweep_progress_ratio(*sweeps),
                            profile_progress_ratio(*profiles), started_s})};
      },
      true);
}

void Application::Impl::start() {
  // The ports first: a coild that cannot serve fails here, before it has touched a device.
  server->listen();
  if (http) http->listen();
  // Nothing else runs yet: drive the control thread here until every source has been read
  // (or the adoption timeout), so that the API opens on a facility whose currents are known.
  auto guard = asio::make_work_guard(io);
  std::optional<bool> all;
  controller->async_start(drivers::seconds(options.adopt_timeout_s),
                          [&all](Outcome<bool> r) { all = r ? r.value() : false; });
  for (auto& m : magnetometers) m->start();
  while (!all) io.run_one();
  if (!*all) spdlog::error("not every current source answered at start-up; see fault.list");
  if (config.policy.on_start == config::StartPolicy::ramp_to_zero) {
    controller->apply(Policy::ramp_to_zero, "policy.on_start");
  }
  started_s = std::chrono::duration<double>(clock->utc().time_since_epoch()).count();
  server->start();
  if (http) http->start();
  if (history) history->start();
}

History::Sample Application::Impl::history_sample() const {
  const Status s = controller->status();
  History::Sample out{s.target_nT, s.field_nT, s.readback_A, {}};
  for (const auto& m : config.magnetometers) {
    const std::string& name = m.device.name;
    std::optional<model::Vec3> v;
    if (auto b = measured_nT.find(name); m.calibration && b != measured_nT.end()) v = b->second;
    if (auto e = eu.find(name); !m.calibration && e != eu.end()) {
      v = model::Vec3(e->second.eu[0], e->second.eu[1], e->second.eu[2]);
    }
    out.magnetometers.push_back(v);
  }
  return out;
}

void Application::Impl::on_sweep_progress(const SweepProgress& p) {
  // Each point whose stability check ran out is an event of its own.
  if (p.id != unstable_sweep) unstable_sweep = p.id, unstable_posted = 0;
  for (; unstable_posted < p.unstable; ++unstable_posted) {
    events->post(Severity::minor, "sweep", "point_unstable",
                 fmt::format("sweep {}: a point's stability check ran out ({} of {} measured so "
                             "far); it is marked unstable and left out of fits",
                             p.id, unstable_posted + 1, p.point));
  }
  if (server) server->publish("sweep", "sweep.progress", to_json(p));
}

void Application::Impl::on_sample(const std::string& name, const drivers::Sample& sample) {
  std::optional<model::Vec3> calibrated;
  for (const auto& m : config.magnetometers) {
    if (m.device.name == name && m.calibration && sample.quality == drivers::SampleQuality::valid) {
      calibrated = m.calibration->field_from_output({sample.eu[0], sample.eu[1], sample.eu[2]});
    }
  }
  if (name == reference_name) reference_nT = calibrated;
  if (calibrated) measured_nT[name] = *calibrated;
  if (sample.quality == drivers::SampleQuality::valid) {
    eu[name] = {sample.eu, scalar_names.contains(name)};
  }
  if (loop && name == config.control.loop->magnetometer) loop->on_sample(sample, calibrated);
  if (log->status().active) {
    const Status s = controller->status();
    LogRow row;
    row.magnetometer = name;
    row.sample = sample;
    if (calibrated) {
      row.calibrated_nT = to_array(*calibrated);
      row.total_nT = calibrated->norm();
    } else if (scalar_names.contains(name) && sample.quality == drivers::SampleQuality::valid) {
      row.total_nT = sample.eu[0];
    }
    row.target_nT = to_array(s.target_nT);
    for (int a = 0; a < 3; ++a) row.commanded_A[a] = s.axes[a].commanded_A;
    row.readback_A = to_array(s.readback_A);
    row.field_nT = to_array(s.field_nT);
    row.sweep_point = sweeps->current_point();
    row.profile_point = profiles->current_point();
    if (loop) {
      const LoopStatus l = loop->status();
      row.loop_mode = to_string(l.mode);
      row.loop_state = to_string(l.state);
      row.correction_nT = to_array(l.correction_nT);
    }
    log->push(std::move(row));
  }
  if (server && !stopping && server->has_subscribers("readings")) {
    server->publish("readings", "readings", reading_json(name, sample, calibrated));
  }
}

void Application::Impl::arm_watchdog() {
  auto interval = notifier.watchdog_interval();
  if (!interval) return;
  watchdog_timer.expires_after(*interval);
  watchdog_timer.async_wait([this](boost::system::error_code ec) {
    if (ec) return;
    // The timer proves the control thread runs; the reports prove every device thread does.
    const auto limit = std::max<drivers::Clock::duration>(std::chrono::seconds(2), drivers::seconds(3 * config.control.tick_s));
    const auto age = controller->report_age();
    if (age < limit) notifier.watchdog();
    else spdlog::error("a device thread has not reported for {:.1f} s: no watchdog ping",
                       std::chrono::duration<double>(age).count());
    arm_watchdog();
  });
}

void Application::Impl::publish_status() {
  // The status document costs tens of µs: build it only for someone who will get it.
  if (server && server->has_subscribers("status")) server->publish("status", "status", api->status_json());
}

void Application::Impl::arm_status() {
  status_timer.expires_after(std::chrono::seconds(1));
  status_timer.async_wait([this](boost::system::error_code ec) {
    if (ec) return;
    publish_status();
    arm_status();
  });
}

void Application::Impl::shutdown() {
  if (stopping) return;
  stopping = true;
  notifier.stopping();
  spdlog::info("stopping (on_stop: {})", config::to_string(config.policy.on_stop));
  server->stop();
  if (http) http->stop();
  watchdog_timer.cancel();
  status_timer.cancel();
  if (history) history->stop();
  sweeps->stop("coild is stopping");
  profiles->shutdown();
  stop_timer.expires_after(std::chrono::seconds(120));
  stop_timer.async_wait([this](boost::system::error_code ec) {
    if (ec) return;
    spdlog::error("the stop ramp did not finish in time; currents left as they are");
    finish_shutdown();
  });
  controller->async_stop(to_policy(config.policy.on_stop), [this](Outcome<> r) {
    if (!r) spdlog::error("stop: {}", r.error().message);
    finish_shutdown();
  });
}

void Application::Impl::finish_shutdown() {
  stop_timer.cancel();
  for (auto& m : magnetometers) m->stop();
  if (log->status().active) (void)log->stop();
  io.stop();
}

Application::Application(config::FacilityConfig config, ApplicationOptions options)
    : impl_(std::make_unique<Impl>(std::move(config), std::move(options))) {
  impl_->build();
  impl_->start();
  spdlog::info("coild {} listening on port {} ({})", kVersion, impl_->server->port(), impl_->config.source_name);
}

// Also when build() or start() threw, from whatever was built by then: the device threads are
// joined before the workers whose handlers they run are destroyed.
Application::Impl::~Impl() {
  if (server) server->stop();
  if (http) http->stop();
  if (sweeps) sweeps->stop("coild is stopping");
  if (profiles) profiles->shutdown();
  for (auto& m : magnetometers) m->stop();
  for (auto& s : sources) s->stop();
  for (auto& t : device_threads) t->stop();
}

Application::~Application() = default;

std::uint16_t Application::port() const { return impl_->server->port(); }

std::uint16_t Application::http_port() const { return impl_->http ? impl_->http->port() : 0; }

void Application::stop() {
  asio::post(impl_->io, [this] { impl_->shutdown(); });
}

int Application::run() {
  impl_->signals.async_wait([this](boost::system::error_code ec, int signal) {
    if (ec) return;
    spdlog::info("signal {} received", signal);
    impl_->shutdown();
  });
  impl_->arm_watchdog();
  impl_->arm_status();
  impl_->notifier.ready();
  impl_->notifier.status("state: ready");
  impl_->io.run();
  return 0;
}

}  // namespace coil::daemon
