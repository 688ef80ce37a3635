// The current_sources and magnetometers sections.
#include <algorithm>
#include <array>
#include <span>
#include <string>
#include <vector>

#include "coil/drivers/factory.hpp"
#include "coil/model/sensor.hpp"
#include "sections.hpp"

namespace coil::config::detail {

namespace {

using drivers::RegisterTable;
using drivers::RegisterType;

constexpr std::array<std::string_view, 3> kAxisNames{"x", "y", "z"};
constexpr std::string_view kAxisAllowed = "0, 1, 2, \"x\", \"y\", \"z\"";
constexpr double kMaxTimeout_s = 3600.0;

std::optional<int> read_axis(const Node& node) {
  const json& v = node.value();
  if (v.is_number_integer() && v.get<long long>() >= 0 && v.get<long long>() <= 2) {
    return static_cast<int>(v.get<long long>());
  }
  if (v.is_string()) {
    const auto& text = v.get_ref<const std::string&>();
    for (std::size_t i = 0; i < kAxisNames.size(); ++i) {
      if (text == kAxisNames[i]) return static_cast<int>(i);
    }
  }
  node.fail("is not a coil axis", kAxisAllowed);
  return std::nullopt;
}

/// host/port for a TCP link (`default_port` empty: port required), else the serial keys.
std::optional<drivers::Link> read_link(Object& obj, bool tcp, std::optional<int> default_port) {
  if (tcp) {
    auto host = require_string(obj, "host");
    int port = default_port.value_or(0);
    const auto port_rule = NumberRule::integer_between(1, 65535);
    if (default_port) {
      read(obj, "port", port, port_rule);
    } else if (auto v = require_number(obj, "port", port_rule)) {
      port = static_cast<int>(*v);
    }
    if (!host || port == 0) return std::nullopt;
    return drivers::TcpEndpoint{*host, static_cast<std::uint16_t>(port)};
  }
  drivers::SerialLine line;
  auto device = require_string(obj, "device");
  int baud = static_cast<int>(line.baud);
  read(obj, "baud", baud, NumberRule::integer_between(50, 4000000));
  line.baud = static_cast<unsigned>(baud);
  read_enum(obj, "parity", line.parity,
            {std::pair{std::string_view("N"), 'N'}, std::pair{std::string_view("E"), 'E'},
             std::pair{std::string_view("O"), 'O'}});
  read(obj, "data_bits", line.data_bits, NumberRule::integer_between(5, 8));
  read(obj, "stop_bits", line.stop_bits, NumberRule::integer_between(1, 2));
  if (!device) return std::nullopt;
  line.device = *device;
  return line;
}

void read_reconnect(Object& obj, double& min_s, double& max_s) {
  read(obj, "reconnect_min_s", min_s, NumberRule::positive_up_to(kMaxTimeout_s));
  read(obj, "reconnect_max_s", max_s, NumberRule::positive_up_to(kMaxTimeout_s));
  if (min_s > max_s) {
    if (auto node = obj.get("reconnect_max_s")) {
      node->fail("is below reconnect_min_s " + show(min_s), ">= " + show(min_s));
    } else if (auto min_node = obj.get("reconnect_min_s")) {
      min_node->fail("is above reconnect_max_s " + show(max_s), "<= " + show(max_s));
    }
  }
}

std::optional<model::SourceCalibration> read_source_calibration(const Node& node) {
  Object obj(node, "an object { gain, offset_A }");
  if (!obj.valid()) return std::nullopt;
  model::SourceCalibration calibration;
  const std::size_t before = node.issues().size();
  read(obj, "gain", calibration.gain, NumberRule::nonzero_finite());
  read(obj, "offset_A", calibration.offset_A, NumberRule::finite());
  obj.finish();
  if (node.issues().size() != before) return std::nullopt;
  return calibration;
}

bool is_32_bit(RegisterType type) {
  return type == RegisterType::int32 || type == RegisterType::uint32 ||
         type == RegisterType::float32;
}

/// A register object; `tables` are the tables this role may use, `role` names it in messages.
std::optional<drivers::RegisterSpec> read_register(
    const Node& node, std::string_view role,
    std::initializer_list<std::pair<std::string_view, RegisterTable>> tables) {
  Object obj(node, "an object { table, address, type, word_order, scale, offset }");
  if (!obj.valid()) return std::nullopt;
  const std::size_t before = node.issues().size();
  drivers::RegisterSpec spec;
  std::vector<std::string> allowed_tables;
  for (const auto& [name, table] : tables) allowed_tables.emplace_back(name);
  if (auto table_node = obj.get("table")) {
    if (auto table =
            choose(*table_node, {std::pair{std::string_view("holding"), RegisterTable::holding},
                                 std::pair{std::string_view("input"), RegisterTable::input},
                                 std::pair{std::string_view("coil"), RegisterTable::coil}})) {
      const bool usable = std::any_of(tables.begin(), tables.end(),
                                      [&](const auto& entry) { return entry.second == *table; });
      if (usable) {
        spec.table = *table;
      } else {
        table_node->fail("cannot hold a " + std::string(role) + " register", join(allowed_tables));
      }
    }
  }
  auto address = obj.require("address", "0..65535");
  std::optional<double> address_value;
  if (address) address_value = address->number(NumberRule::integer_between(0, 65535));
  if (spec.table != RegisterTable::coil) {
    if (auto type_node = obj.require("type", "int16, uint16, int32, uint32, float32")) {
      if (auto type =
              choose(*type_node, {std::pair{std::string_view("int16"), RegisterType::int16},
                                  std::pair{std::string_view("uint16"), RegisterType::uint16},
                                  std::pair{std::string_view("int32"), RegisterType::int32},
                                  std::pair{std::string_view("uint32"), RegisterType::uint32},
                                  std::pair{std::string_view("float32"), RegisterType::float32}})) {
        spec.type = *type;
      }
    }
    read_enum(obj, "word_order", spec.word_order,
              {std::pair{std::string_view("big"), drivers::WordOrder::big},
               std::pair{std::string_view("little"), drivers::WordOrder::little}});
    read(obj, "scale", spec.scale, NumberRule::nonzero_finite());
    read(obj, "offset", spec.offset, NumberRule::finite());
  }
  obj.finish();
  if (address_value) {
    spec.address = static_cast<int>(*address_value);
    if (is_32_bit(spec.type) && spec.table != RegisterTable::coil && spec.address == 65535) {
      address->fail("leaves no room for the second word of a 32-bit type", "0..65534");
    }
  }
  if (node.issues().size() != before || !address_value) return std::nullopt;
  return spec;
}

/// setpoint, readback, measured, output, status, status_fault_mask of one Modbus channel.
void read_modbus_registers(Object& obj, drivers::ModbusChannel& channel) {
  constexpr auto holding = std::pair{std::string_view("holding"), RegisterTable::holding};
  constexpr auto input = std::pair{std::string_view("input"), RegisterTable::input};
  constexpr auto coil = std::pair{std::string_view("coil"), RegisterTable::coil};
  if (auto n = obj.require("setpoint", "a register object { table, address, type, … }")) {
    if (auto spec = read_register(*n, "setpoint", {holding})) channel.setpoint = *spec;
  }
  if (auto n = obj.get("readback"))
    channel.readback = read_register(*n, "readback", {holding, input});
  if (auto n = obj.get("measured"))
    channel.measured = read_register(*n, "measured", {holding, input});
  if (auto n = obj.get("output")) channel.output = read_register(*n, "output", {holding, coil});
  if (auto n = obj.get("status")) {
    channel.status = read_register(*n, "status", {holding, input, coil});
  }
  if (auto n = obj.get("status_fault_mask")) {
    if (auto v = n->unsigned_integer(0xFFFFFFFFu)) {
      channel.status_fault_mask = static_cast<std::uint32_t>(*v);
    }
  }
}

void read_scpi_commands(const Node& node, drivers::ScpiCommands& commands) {
  Object obj(node);
  read(obj, "on_connect", commands.on_connect, true);
  read(obj, "identify", commands.identify, true);
  if (auto n = obj.get("set_current")) {
    if (auto text = n->string()) {
      if (text->find("{A}") == std::string::npos) {
        n->fail("has no {A}", "a command template containing {A}, e.g. \"CURR {A}\"");
      } else {
        commands.set_current = *text;
      }
    }
  }
  read(obj, "query_setpoint", commands.query_setpoint);
  read(obj, "query_measured", commands.query_measured, true);
  read(obj, "output_on", commands.output_on);
  read(obj, "output_off", commands.output_off);
  read(obj, "query_output", commands.query_output, true);
  read(obj, "query_error", commands.query_error, true);
  obj.finish();
}

/// One channel of a source being read: its axis (with the node, for messages) and calibration.
struct ChannelDraft {
  std::optional<int> axis;
  std::optional<Node> axis_node;
  model::SourceCalibration calibration;
};

ChannelDraft read_channel_common(Object& obj) {
  ChannelDraft draft;
  draft.axis_node = obj.require("axis", kAxisAllowed);
  if (draft.axis_node) draft.axis = read_axis(*draft.axis_node);
  if (auto n = obj.get("calibration")) {
    if (auto calibration = read_source_calibration(*n)) draft.calibration = *calibration;
  }
  return draft;
}

/// `driver`: a name from the factory's table (`names`), mapped to its driver by `find`.
template <class Find>
auto read_driver(Object& obj, std::span<const std::string_view> names, Find find)
    -> decltype(find(std::string_view())) {
  std::vector<std::string> allowed(names.begin(), names.end());
  auto node = obj.require("driver", join(allowed));
  if (!node) return std::nullopt;
  if (!node->value().is_string()) {
    node->fail("is not a string", join(allowed));
    return std::nullopt;
  }
  auto driver = find(node->value().get_ref<const std::string&>());
  if (!driver) node->fail("unknown", join(allowed));
  return driver;
}

/// Who drives each axis, for the exactly-one check.
struct Coverage {
  std::array<std::vector<std::pair<Node, AxisChannel>>, 3> drivers;
  /// Some entry could not be read far enough to know its axes.
  bool incomplete = false;
};

void read_source(const Node& node, std::size_t index, FacilityConfig& config, DeviceRefs& refs,
                 Coverage& coverage, std::vector<std::pair<std::string, Node>>& names) {
  Object obj(node, "an object { name, axis, driver, … }");
  if (!obj.valid()) {
    coverage.incomplete = true;
    return;
  }
  drivers::CurrentSourceConfig source;
  source.name = "source" + std::to_string(index);
  if (auto n = obj.get("name")) {
    if (auto text = n->string()) {
      source.name = *text;
      names.emplace_back(*text, *n);
    }
  }
  auto driver =
      read_driver(obj, drivers::current_source_driver_names(), drivers::find_current_source_driver);
  if (!driver) {
    obj.accept_rest();
    coverage.incomplete = true;
    return;
  }
  source.driver = *driver;
  const auto& kind = drivers::kind_of(*driver);
  const bool modbus = kind.protocol == drivers::SourceProtocol::modbus;
  const bool scpi = kind.protocol == drivers::SourceProtocol::scpi;
  const bool tcp = kind.transport == drivers::Transport::tcp;
  // An SCPI source is one instrument with one output, so it has no channels list.
  const auto channels = scpi ? std::nullopt : obj.get("channels");
  const bool multi = channels.has_value();
  if (multi && obj.has("axis")) {
    obj.get("axis")->fail("is not allowed together with channels",
                          "an axis in each channels[] entry");
  }

  std::vector<ChannelDraft> drafts;
  std::vector<drivers::ModbusChannel> modbus_channels;
  if (multi) {
    auto list = channels->elements(std::nullopt, "an array of channel objects");
    if (list && list->empty()) {
      channels->fail("is empty", "one or more channel objects { axis, … }");
    }
    if (!list || list->empty()) coverage.incomplete = true;
    for (const auto& element : list.value_or(std::vector<Node>{})) {
      Object channel(element, "an object { axis, … }");
      if (!channel.valid()) {
        coverage.incomplete = true;
        continue;
      }
      drafts.push_back(read_channel_common(channel));
      if (modbus) read_modbus_registers(channel, modbus_channels.emplace_back());
      channel.finish();
    }
  } else {
    drafts.push_back(read_channel_common(obj));
    if (modbus) read_modbus_registers(obj, modbus_channels.emplace_back());
  }

  if (modbus) {
    drivers::ModbusSettings settings;
    auto link = read_link(obj, tcp, 502);
    read(obj, "unit", settings.unit,
         tcp ? NumberRule::integer_between(0, 255) : NumberRule::integer_between(1, 247));
    read(obj, "response_timeout_s", settings.response_timeout_s, NumberRule::positive_up_to(60));
    read(obj, "retries", settings.retries, NumberRule::integer_between(0, 10));
    if (tcp) {
      read(obj, "pipeline", settings.pipeline);
    } else if (auto n = obj.get("pipeline")) {
      n->fail("is for modbus-tcp only", "nothing (a serial line carries one request at a time)");
    }
    read_reconnect(obj, settings.reconnect_min_s, settings.reconnect_max_s);
    if (link) settings.link = *link;
    settings.channels = std::move(modbus_channels);
    source.settings = std::move(settings);
  } else if (scpi) {
    drivers::ScpiSettings settings;
    auto link = read_link(obj, tcp, 5025);
    read(obj, "terminator", settings.terminator);
    read(obj, "reply_timeout_s", settings.reply_timeout_s, NumberRule::positive_up_to(60));
    read(obj, "resolution_A", settings.resolution_A, NumberRule::between(0.0, 1.0));
    if (auto n = obj.get("commands")) read_scpi_commands(*n, settings.commands);
    read_reconnect(obj, settings.reconnect_min_s, settings.reconnect_max_s);
    if (link) settings.link = *link;
    source.settings = std::move(settings);
  } else {
    if (!refs.first_simulated) refs.first_simulated = node.path();
    source.settings = drivers::SimulatedSourceSettings{};
  }
  read(obj, "fault_budget", source.fault_budget, NumberRule::integer_between(1, 100));
  obj.finish();

  const std::size_t source_index = config.current_sources.size();
  for (std::size_t c = 0; c < drafts.size(); ++c) {
    const auto& draft = drafts[c];
    source.axes.push_back(draft.axis.value_or(-1));
    if (!draft.axis) {
      coverage.incomplete = true;
      continue;
    }
    coverage.drivers[static_cast<std::size_t>(*draft.axis)].emplace_back(
        *draft.axis_node, AxisChannel{source_index, c, draft.calibration});
  }
  if (auto* simulated = std::get_if<drivers::SimulatedSourceSettings>(&source.settings)) {
    simulated->axes = source.axes;
  }
  config.current_sources.push_back(std::move(source));
}

/// Reports every later use of a name already used by an earlier entry.
void check_unique(const std::vector<std::pair<std::string, Node>>& names, std::string_view what) {
  for (std::size_t i = 0; i < names.size(); ++i) {
    for (std::size_t j = 0; j < i; ++j) {
      if (names[i].first == names[j].first) {
        names[i].second.fail("is already the name of " + names[j].second.path(),
                             std::string("a name no other ") + std::string(what) + " uses");
        break;
      }
    }
  }
}

std::optional<model::SensorResponse> read_sensor_calibration(const Node& node) {
  Object obj(node,
             "an object { representation, p, gamma1, xi1, xi2, unit, offsets } or "
             "{ representation: \"matrix\", matrix, offsets }");
  if (!obj.valid()) return std::nullopt;
  const std::size_t before = node.issues().size();
  auto rep_node = obj.require("representation", "lower, upper, matrix");
  std::optional<std::string> rep;
  if (rep_node) {
    rep = choose(*rep_node, {std::pair{std::string_view("lower"), std::string("lower")},
                             std::pair{std::string_view("upper"), std::string("upper")},
                             std::pair{std::string_view("matrix"), std::string("matrix")}});
  }
  if (!rep) {
    obj.accept_rest();
    return std::nullopt;
  }
  model::Vec3 offsets = model::Vec3::Zero();
  if (*rep == "matrix") {
    auto matrix_node = obj.require("matrix", "[[3 numbers] × 3], nT/EU, row by row");
    std::optional<model::Mat3> matrix;
    if (matrix_node) matrix = matrix_node->mat3(NumberRule::finite());
    read(obj, "offsets", offsets, NumberRule::finite());
    obj.finish();
    if (!matrix || node.issues().size() != before) return std::nullopt;
    if (!invertible(*matrix)) {
      matrix_node->fail("is singular", "an invertible 3×3 matrix");
      return std::nullopt;
    }
    return model::SensorResponse{*matrix, offsets};
  }
  auto p = require_vec3(obj, "p", NumberRule::nonzero_finite());
  model::SkewAngles skew;
  const bool angles = obj.has("gamma1") || obj.has("xi1") || obj.has("xi2");
  read(obj, "gamma1", skew.gamma1, NumberRule::finite());
  read(obj, "xi1", skew.xi1, NumberRule::finite());
  read(obj, "xi2", skew.xi2, NumberRule::finite());
  auto unit = read_angle_unit(obj, angles);
  read(obj, "offsets", offsets, NumberRule::finite());
  obj.finish();
  if (!p || !unit || node.issues().size() != before) return std::nullopt;
  skew = {model::to_rad(skew.gamma1, *unit), model::to_rad(skew.xi1, *unit),
          model::to_rad(skew.xi2, *unit)};
  try {
    return *rep == "lower" ? model::lower_sensor(*p, skew, offsets)
                           : model::upper_sensor(*p, skew, offsets);
  } catch (const model::ModelError& e) {
    node.fail(std::string("is not a valid sensor response (") + e.what() + ")",
              "finite p ≠ 0, finite skew and offsets");
    return std::nullopt;
  }
}

/// `columns` of a total-field instrument: { total, quality, min_quality, temperature, count }.
void read_scalar_columns(const Node& n, drivers::StreamColumns& c) {
  Object columns(n, "an object { total, quality, min_quality, temperature, count }");
  const auto rule = NumberRule::integer_between(0, 255);
  if (auto t = columns.require("total", "the column of |B| (0..255)")) {
    if (auto v = t->number(rule)) c.total = static_cast<int>(*v);
  }
  if (auto q = columns.get("quality")) {
    if (auto v = q->number(rule)) c.quality = static_cast<int>(*v);
  }
  read(columns, "min_quality", c.min_quality, NumberRule::finite());
  if (auto t = columns.get("temperature")) {
    if (auto v = t->number(rule)) c.temperature = static_cast<int>(*v);
  }
  if (auto count = columns.get("count")) {
    if (auto v = count->number(NumberRule::integer_between(1, 256))) c.column_count = static_cast<int>(*v);
  }
  columns.finish();
  std::vector<int> used;
  for (const auto& column : {c.total, c.quality, c.temperature}) {
    if (column) used.push_back(*column);
  }
  std::sort(used.begin(), used.end());
  if (std::adjacent_find(used.begin(), used.end()) != used.end()) {
    n.fail("maps two quantities to one column", "distinct column numbers");
  }
  if (!used.empty() && c.column_count && *c.column_count <= used.back()) {
    columns.get("count")->fail("leaves out mapped column " + std::to_string(used.back()),
                               ">= " + std::to_string(used.back() + 1));
  }
}

void read_stream_settings(Object& obj, const drivers::MagnetometerDriverKind& kind, bool scalar,
                          drivers::LineMagnetometerSettings& settings) {
  const bool tcp = kind.transport == drivers::Transport::tcp;
  const bool scpi = kind.protocol == drivers::MagnetometerProtocol::scpi;
  auto link = read_link(obj, tcp, scpi ? std::optional(5025) : std::nullopt);
  if (link) settings.link = *link;
  read(obj, "separator", settings.separator);
  if (auto n = scalar ? std::nullopt : obj.get("columns")) {
    Object columns(*n, "an object { x, y, z, temperature, count }");
    const auto rule = NumberRule::integer_between(0, 255);
    read(columns, "x", settings.columns.xyz[0], rule);
    read(columns, "y", settings.columns.xyz[1], rule);
    read(columns, "z", settings.columns.xyz[2], rule);
    if (auto t = columns.get("temperature")) {
      if (auto v = t->number(rule)) settings.columns.temperature = static_cast<int>(*v);
    }
    if (auto count = columns.get("count")) {
      if (auto v = count->number(NumberRule::integer_between(1, 256))) {
        settings.columns.column_count = static_cast<int>(*v);
      }
    }
    columns.finish();
    const auto& xyz = settings.columns.xyz;
    const int highest =
        std::max({xyz[0], xyz[1], xyz[2], settings.columns.temperature.value_or(0)});
    if (settings.columns.column_count && *settings.columns.column_count <= highest) {
      columns.get("count")->fail("leaves out mapped column " + std::to_string(highest),
                                 ">= " + std::to_string(highest + 1));
    }
    if (xyz[0] == xyz[1] || xyz[0] == xyz[2] || xyz[1] == xyz[2] ||
        (settings.columns.temperature &&
         std::find(xyz.begin(), xyz.end(), *settings.columns.temperature) != xyz.end())) {
      n->fail("maps two quantities to one column", "distinct column numbers");
    }
  }
  if (scalar) {
    if (auto n = obj.require("columns", "an object { total, quality, min_quality, temperature, count }")) {
      read_scalar_columns(*n, settings.columns);
    }
    read(obj, "scale", settings.columns.scale[0], NumberRule::nonzero_finite());
  } else if (auto n = obj.get("scale")) {
    if (auto v = n->vec3(NumberRule::nonzero_finite())) {
      settings.columns.scale = {(*v)[0], (*v)[1], (*v)[2]};
    }
  }
  read(obj, "temperature_scale", settings.columns.temperature_scale, NumberRule::nonzero_finite());
  read(obj, "terminator", settings.terminator);
  if (scpi) {
    if (auto q = require_string(obj, "query")) settings.query = *q;
    read(obj, "identify", settings.identify, true);
  } else {
    read(obj, "query", settings.query, true);
  }
  read(obj, "rate_hz", settings.rate_hz, NumberRule::positive_up_to(1000));
  if (auto n = obj.get("range_nT")) {
    if (auto v = n->number(NumberRule::positive())) settings.range_nT = *v;
  }
  read_reconnect(obj, settings.reconnect_min_s, settings.reconnect_max_s);
}

void read_magnetometer(const Node& node, FacilityConfig& config, DeviceRefs& refs,
                       std::vector<std::pair<std::string, Node>>& names) {
  Object obj(node, "an object { name, driver, role, … }");
  if (!obj.valid()) return;
  MagnetometerEntry entry;
  std::optional<Node> name_node = obj.require("name", "a non-empty string");
  if (name_node) {
    if (auto text = name_node->string()) {
      entry.device.name = *text;
      names.emplace_back(*text, *name_node);
    } else {
      name_node.reset();
    }
  }
  auto driver =
      read_driver(obj, drivers::magnetometer_driver_names(), drivers::find_magnetometer_driver);
  read_enum(obj, "role", entry.role,
            {std::pair{std::string_view("dut"), MagnetometerRole::dut},
             std::pair{std::string_view("reference"), MagnetometerRole::reference}});
  read_enum(obj, "kind", entry.kind,
            {std::pair{std::string_view("vector"), MagnetometerKind::vector},
             std::pair{std::string_view("scalar"), MagnetometerKind::scalar}});
  if (auto n = obj.get("calibration")) {
    if (entry.kind == MagnetometerKind::scalar) {
      n->fail("is a vector calibration of a scalar magnetometer", "no calibration with kind scalar");
    } else {
      entry.calibration = read_sensor_calibration(*n);
    }
  }
  if (!driver) {
    obj.accept_rest();
    return;
  }
  entry.device.driver = *driver;
  const auto& kind = drivers::kind_of(*driver);
  if (kind.protocol == drivers::MagnetometerProtocol::simulated) {
    if (!refs.first_simulated) refs.first_simulated = node.path();
    drivers::SimulatedMagnetometerSettings settings{entry.device.name};
    if (auto n = obj.get("model")) {
      if (auto text = n->string()) {
        settings.model = *text;
        refs.simulated_models.push_back({n->path(), *text, entry.kind});
      }
    } else if (name_node) {
      refs.simulated_models.push_back({name_node->path(), entry.device.name, entry.kind});
    }
    entry.device.settings = std::move(settings);
  } else {
    drivers::LineMagnetometerSettings settings;
    read_stream_settings(obj, kind, entry.kind == MagnetometerKind::scalar, settings);
    entry.device.settings = std::move(settings);
  }
  obj.finish();
  config.magnetometers.push_back(std::move(entry));
}

}  // namespace

void read_current_sources(const Node& node, FacilityConfig& config, DeviceRefs& refs) {
  auto list = node.elements(std::nullopt, "an array of current sources driving axes x, y, z");
  if (!list) return;
  Coverage coverage;
  std::vector<std::pair<std::string, Node>> names;
  for (std::size_t i = 0; i < list->size(); ++i) {
    read_source((*list)[i], i, config, refs, coverage, names);
  }
  check_unique(names, "current source");
  std::vector<std::string> undriven;
  for (std::size_t axis = 0; axis < 3; ++axis) {
    const auto& users = coverage.drivers[axis];
    if (users.empty()) {
      undriven.emplace_back(kAxisNames[axis]);
      continue;
    }
    config.axis_channels[axis] = users.front().second;
    for (std::size_t k = 1; k < users.size(); ++k) {
      users[k].first.fail("is already driven by " + users.front().first.path(),
                          "each axis x, y, z driven by exactly one channel");
    }
  }
  if (!undriven.empty() && !coverage.incomplete) {
    node.note("no channel drives axis " + join(undriven) +
              "; allowed: each axis x, y, z driven by exactly one channel");
  }
}

void read_magnetometers(const Node& node, FacilityConfig& config, DeviceRefs& refs) {
  auto list = node.elements(std::nullopt, "an array of magnetometers");
  if (!list) return;
  std::vector<std::pair<std::string, Node>> names;
  for (const auto& element : *list) read_magnetometer(element, config, refs, names);
  check_unique(names, "magnetometer");
}

}  // namespace coil::config::detail
