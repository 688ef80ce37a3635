// libFuzzer harness: a facility config through the whole loader (syntax, every section's
// validation, the cross-checks). Every problem must come out as a ConfigError naming a path;
// any other exception, a crash or a sanitizer report is a defect.
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <string_view>

#include "coil/config/load.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  try {
    const auto config = coil::config::parse(text, "fuzz.json");
    (void)coil::config::describe(config);
  } catch (const coil::config::ConfigError& e) {
    if (e.issues().empty()) std::abort();  // an error must say what and where
  }
  return 0;
}
