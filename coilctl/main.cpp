// coilctl: the operator's command-line tool for coild.
#include <CLI/CLI.hpp>
#include <cstdlib>
#include <exception>
#include <iostream>
#include <memory>

#include "client.hpp"
#include "commands.hpp"
#include "output.hpp"
#include "usage.hpp"

int main(int argc, char** argv) {
  using namespace coil::coilctl;
  CLI::App app{"coilctl: operator tool for the coild coil facility daemon"};
  app.require_subcommand(1);
  // Global options may also follow the subcommand: `coilctl status --json`.
  app.fallthrough();
  auto options = std::make_shared<GlobalOptions>();
  if (const char* token = std::getenv("COILD_TOKEN")) options->connect.token = token;
  app.add_option("--host", options->connect.host, "coild host")->capture_default_str();
  app.add_option("--port", options->connect.port, "coild TCP port")->capture_default_str();
  app.add_option("--token", options->connect.token,
                 "API token, sent with `auth` first (default: $COILD_TOKEN)");
  app.add_option("--owner", options->connect.owner,
                 "who holds control for writes; coilctl calls of one owner share it "
                 "(default: $COILD_OWNER, else user@host)")
      ->capture_default_str();
  app.add_option("--lease", options->connect.lease_s,
                 "seconds control lasts after this owner's last request (0: while connected; "
                 "default: coild's, 60)")
      ->check(CLI::Range(0.0, 86400.0));
  app.add_flag("--json", options->json, "print the raw result JSON (for scripts)");
  app.add_option("--timeout", options->connect.timeout_s,
                 "seconds to wait for the connection and for each reply")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  app.footer(
      "Exit codes: 0 ok; 1 usage or local error; 2 cannot connect to coild (or connection lost);\n"
      "3 coild answered with an error (code, reason and message are printed on stderr);\n"
      "4 timeout (no reply within --timeout, or coild's -32008 timeout);\n"
      "5 the sweep or profile followed was cancelled or stopped (here or by another client).");

  add_convert_command(app);
  add_remote_commands(app, options);
  add_sweep_commands(app, options);
  add_coil_commands(app, options);
  add_profile_commands(app, options);
  add_event_commands(app, options);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (auto message = unknown_command_message(app, e)) {
      std::cerr << "coilctl: " << *message << "\nRun with --help for more information.\n";
      return kExitLocal;
    }
    // app.exit prints the message (or the help); its own codes (104-114 for usage errors) are
    // not the documented ones: --help and --version are 0, every usage error is 1.
    return app.exit(e) == 0 ? kExitOk : kExitLocal;
  } catch (const RpcFailure& e) {
    print_rpc_error(std::cerr, e);
    return exit_code_for(e);
  } catch (const ConnectError& e) {
    std::cerr << "coilctl: " << e.what() << '\n';
    return kExitConnect;
  } catch (const StoppedError& e) {
    std::cerr << "coilctl: " << e.what() << '\n';
    return kExitStopped;
  } catch (const TimeoutError& e) {
    std::cerr << "coilctl: timeout: " << e.what() << '\n';
    return kExitTimeout;
  } catch (const std::exception& e) {
    // A command that cannot do its job says why on stderr; stdout stays clean for --json users.
    std::cerr << "coilctl: error: " << e.what() << '\n';
    return kExitLocal;
  }
  return kExitOk;
}
