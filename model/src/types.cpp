// Angle unit conversions.
#include "coil/model/types.hpp"

#include <numbers>

namespace coil::model {
namespace {

double rad_per(AngleUnit unit) {
  switch (unit) {
    case AngleUnit::rad:
      return 1.0;
    case AngleUnit::deg:
      return std::numbers::pi / 180.0;
    case AngleUnit::arcsec:
      return std::numbers::pi / 648000.0;
  }
  throw ModelError("unknown AngleUnit value");
}

}  // namespace

double to_rad(double angle, AngleUnit unit) { return angle * rad_per(unit); }

double from_rad(double angle_rad, AngleUnit unit) { return angle_rad / rad_per(unit); }

std::optional<AngleUnit> parse_angle_unit(std::string_view name) {
  if (name == "rad") return AngleUnit::rad;
  if (name == "deg") return AngleUnit::deg;
  if (name == "arcsec") return AngleUnit::arcsec;
  return std::nullopt;
}

std::string_view to_string(AngleUnit unit) {
  switch (unit) {
    case AngleUnit::rad:
      return "rad";
    case AngleUnit::deg:
      return "deg";
    case AngleUnit::arcsec:
      return "arcsec";
  }
  throw ModelError("unknown AngleUnit value");
}

}  // namespace coil::model
