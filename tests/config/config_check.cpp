// Validates config files and prints their derived description: exit 0 when all are valid, 2 when
// one is not (with every problem on stderr), 64 on a usage error.
#include <iostream>

#include "coil/config/load.hpp"

int main(int argc, char** argv) {
  if (argc < 2) {
    std::cerr << "usage: config_check FILE...\n";
    return 64;
  }
  int status = 0;
  for (int i = 1; i < argc; ++i) {
    try {
      std::cout << coil::config::describe(coil::config::load_file(argv[i])).dump(2) << '\n';
    } catch (const coil::config::ConfigError& e) {
      std::cerr << e.what() << '\n';
      status = 2;
    }
  }
  return status;
}
