// Input checks shared by the model's sources (private).
#pragma once

#include <cmath>
#include <cstdio>
#include <string>
#include <string_view>

#include "coil/model/types.hpp"

namespace coil::model::detail {

/// A number for an error message: 9 significant digits, so tiny volumes do not print as 0.
inline std::string str(double value) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.9g", value);
  return buf;
}

inline void require_finite(double value, std::string_view what) {
  if (!std::isfinite(value)) {
    throw ModelError(std::string(what) + " is not finite (" + str(value) + ")");
  }
}

inline void require_finite(const Vec3& v, std::string_view what) {
  if (!v.allFinite()) {
    throw ModelError(std::string(what) + " is not finite (" + str(v.x()) + ", " + str(v.y()) +
                     ", " + str(v.z()) + ")");
  }
}

inline void require_finite(const Mat3& m, std::string_view what) {
  if (!m.allFinite()) {
    throw ModelError(std::string(what) + " has a non-finite element");
  }
}

}  // namespace coil::model::detail
