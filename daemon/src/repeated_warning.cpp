#include "coil/daemon/repeated_warning.hpp"

#include <spdlog/spdlog.h>

namespace coil::daemon {

void RepeatedWarning::warn(std::string_view message) {
  if (!last_.empty() && message == last_) {
    ++repeats_;
    return;
  }
  report_repeats();
  spdlog::warn("{}", message);
  last_ = message;
}

void RepeatedWarning::clear() {
  report_repeats();
  last_.clear();
}

void RepeatedWarning::report_repeats() {
  if (repeats_ > 0) spdlog::info("{} (repeated {} more times)", last_, repeats_);
  repeats_ = 0;
}

}  // namespace coil::daemon
