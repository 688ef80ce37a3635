// coilctl: the operator's command-line tool for coild.
#include <CLI/CLI.hpp>
#include <exception>
#include <iostream>

#include "commands.hpp"

int main(int argc, char** argv) {
  CLI::App app{"coilctl: operator tool for the coild coil facility daemon"};
  app.require_subcommand(1);
  coil::coilctl::add_convert_command(app);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  } catch (const std::exception& e) {
    // A command that cannot do its job says why on stderr; stdout stays clean for --json users.
    std::cerr << "coilctl: error: " << e.what() << '\n';
    return 1;
  }
  return 0;
}
