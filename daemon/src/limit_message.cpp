#include "coil/daemon/limit_message.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>

namespace coil::daemon {

namespace {

std::string digits_above(double value, double limit) {
  // Two significant digits of the excess, at least six in all: 10.000000055 A over 10 A shows
  // as 10.000000055, not as 10 or as 10.0000001 (which doubles the excess).
  int precision = 6;
  const double excess = value - limit;
  if (excess > 0 && std::isfinite(value) && value != 0) {
    const double digits = std::ceil(std::log10(std::abs(value) / excess)) + 2;
    precision = static_cast<int>(std::clamp(digits, 6.0, 17.0));
  }
  for (; precision < 17; ++precision) {
    std::string text = fmt::format("{:.{}g}", value, precision);
    if (std::strtod(text.c_str(), nullptr) > limit) return text;
  }
  return fmt::format("{}", value);  // shortest exact: nothing shorter differs from the limit
}

}  // namespace

std::string limit_message(std::string_view quantity, double value, std::string_view limit_name,
                          double limit, std::string_view unit) {
  return fmt::format("{} = {} {} exceeds {} {} {} by {:.2g} {}", quantity,
                     digits_above(value, limit), unit, limit_name, limit, unit, value - limit,
                     unit);
}

}  // namespace coil::daemon
