// Input checks shared by the model's sources (private).
#pragma once

#include <cmath>
#include <string>
#include <string_view>

#include "coil/model/types.hpp"

namespace coil::model::detail {

inline void require_finite(double value, std::string_view what) {
  if (!std::isfinite(value)) {
    throw ModelError(std::string(what) + " is not finite (" + std::to_string(value) + ")");
  }
}

inline void require_finite(const Vec3& v, std::string_view what) {
  if (!v.allFinite()) {
    throw ModelError(std::string(what) + " is not finite (" + std::to_string(v.x()) + ", " +
                     std::to_string(v.y()) + ", " + std::to_string(v.z()) + ")");
  }
}

inline void require_finite(const Mat3& m, std::string_view what) {
  if (!m.allFinite()) {
    throw ModelError(std::string(what) + " has a non-finite element");
  }
}

}  // namespace coil::model::detail
