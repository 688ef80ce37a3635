// The text of a limit refusal (-32004), shared by every limit check.
#pragma once

#include <string>
#include <string_view>

namespace coil::daemon {

/// "|I_z| = 10.000000055 A exceeds the current limit 10 A by 5.5e-08 A": `value` with the
/// significant digits (at least 6) that show the excess to two digits and that read as above
/// `limit`, so a refusal by a hair never reads "10 A exceeds 10 A"; `limit` in its shortest
/// exact form (as the config wrote it); the excess to 2 digits.
std::string limit_message(std::string_view quantity, double value, std::string_view limit_name,
                          double limit, std::string_view unit);

}  // namespace coil::daemon
