// magnetometer.read.
#include <boost/asio/use_awaitable.hpp>

#include "coil/config/load.hpp"
#include "coil/daemon/api.hpp"
#include "coil/daemon/json.hpp"
#include "coil/daemon/readings.hpp"
#include "coil/protocol/params.hpp"

namespace coil::daemon {

namespace asio = boost::asio;
using nlohmann::json;
using protocol::Params;
using protocol::SessionContext;

void Api::add_device_methods(protocol::Dispatcher& d) {
  d.add_async("magnetometer.read", [this](SessionContext&, const json& params) -> asio::awaitable<json> {
    Params p(params);
    std::string name = p.require_string("name", 64);
    auto samples = p.optional_int("samples", 1, 1'000'000).value_or(1);
    std::optional<double> timeout = p.optional_number("timeout_s", 0.0, 3600.0);
    p.finish();
    const auto& entry = magnetometer_entry(name, "/params/name");
    double timeout_s = timeout.value_or(10.0 + static_cast<double>(samples) / 10.0);
    auto got = co_await collect(name, static_cast<std::size_t>(samples), timeout_s);
    json j = to_json(average(got, entry.calibration, entry.kind == config::MagnetometerKind::scalar));
    j["name"] = name;
    j["role"] = config::to_string(entry.role);
    co_return j;
  });
}

}  // namespace coil::daemon
