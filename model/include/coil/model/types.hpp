// Basic value types of the coil model: vectors, the model's exception, angle units.
#pragma once

#include <Eigen/Core>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>

namespace coil::model {

/// A 3-vector; the unit is stated where it is used (nT, A, rad, EU).
using Vec3 = Eigen::Vector3d;
/// A 3×3 matrix; the unit is stated where it is used.
using Mat3 = Eigen::Matrix3d;

/// Thrown when the model is given input it cannot represent: degenerate axes, non-finite
/// numbers, zero scale factors, unknown convention names. The message says what and why.
class ModelError : public std::invalid_argument {
 public:
  explicit ModelError(const std::string& what) : std::invalid_argument(what) {}
};

/// The unit of an angle as it appears in a config, a certificate or on the command line.
/// Inside the model every angle is in rad.
enum class AngleUnit { rad, deg, arcsec };

/// Converts an angle given in `unit` to rad.
double to_rad(double angle, AngleUnit unit);

/// Converts an angle in rad to `unit`.
double from_rad(double angle_rad, AngleUnit unit);

/// Parses "rad", "deg" or "arcsec"; nullopt for anything else.
std::optional<AngleUnit> parse_angle_unit(std::string_view name);

/// The name parse_angle_unit accepts: "rad", "deg" or "arcsec".
std::string_view to_string(AngleUnit unit);

}  // namespace coil::model
