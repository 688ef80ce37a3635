// The dashboard's files (daemon/web), embedded at build time (daemon/CMakeLists.txt).
#pragma once

#include <string_view>

namespace coil::daemon::web {

std::string_view index_html() noexcept;
std::string_view dashboard_js() noexcept;
std::string_view dashboard_css() noexcept;

}  // namespace coil::daemon::web
