// Text helpers the line-based drivers (SCPI sources, line magnetometers) share.
#pragma once

#include <cctype>
#include <string_view>

namespace coil::drivers::detail {

/// `s` without leading and trailing whitespace (instruments pad and terminate with it).
inline std::string_view trim(std::string_view s) {
  while (!s.empty() && std::isspace(static_cast<unsigned char>(s.front()))) s.remove_prefix(1);
  while (!s.empty() && std::isspace(static_cast<unsigned char>(s.back()))) s.remove_suffix(1);
  return s;
}

}  // namespace coil::drivers::detail
