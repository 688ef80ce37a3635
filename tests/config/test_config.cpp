// Tests of the facility config loader: every section, one defect per bad_*.json, the built-in
// simulated facility and the shipped examples.
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include "coil/config/load.hpp"
#include "coil/drivers/factory.hpp"
#include "coil/model/conventions.hpp"
#include "coil/model/sensor.hpp"

namespace coil::config {
namespace {

using nlohmann::json;
using ::testing::HasSubstr;
using ::testing::Not;

const std::filesystem::path kData = COIL_TEST_CONFIG_DATA;
const std::filesystem::path kConfigDir = COIL_CONFIG_SOURCE_DIR;

std::string read_text(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

/// The valid config every inline test starts from.
json minimal() { return json::parse(read_text(kData / "good_minimal.json")); }

FacilityConfig parse_json(const json& document) { return parse(document.dump(), "test.json"); }

/// The problems parse() reports for `text` (empty when it is valid).
std::vector<ConfigIssue> problems(const std::string& text) {
  try {
    parse(text, "test.json");
  } catch (const ConfigError& e) {
    return e.issues();
  }
  return {};
}

std::vector<ConfigIssue> problems(const json& document) { return problems(document.dump()); }

std::vector<std::string> paths(const std::vector<ConfigIssue>& issues) {
  std::vector<std::string> out;
  for (const auto& issue : issues) out.push_back(issue.path);
  return out;
}

void expect_near(const model::Mat3& actual, const model::Mat3& expected, double tolerance) {
  EXPECT_LE((actual - expected).cwiseAbs().maxCoeff(), tolerance) << "actual:\n"
                                                                  << actual << "\nexpected:\n"
                                                                  << expected;
}

// ---- one defect per file ----------------------------------------------------------------------

struct BadCase {
  const char* file;
  const char* path;
  const char* fragment;
};

void PrintTo(const BadCase& c, std::ostream* os) { *os << c.file; }

const BadCase kBadCases[] = {
    {"bad_syntax", "", "line"},
    {"bad_root_array", "", "is an array, not an object"},
    {"bad_duplicate_key", "/coil/background_nT", "duplicate key"},
    {"bad_unknown_top_key", "/contol",
     "unknown key; allowed: api, data_dir, coil, control, current_sources, magnetometers, policy, "
     "simulation"},
    {"bad_data_dir_empty", "/data_dir", "\"\" is empty"},
    {"bad_api_unknown_key", "/api/lisen",
     "unknown key; allowed: listen, http_listen, http_hosts, token, max_clients, max_line_bytes"},
    {"bad_api_listen_no_port", "/api/listen", "\"localhost\" is not HOST:PORT"},
    {"bad_api_public_without_token", "/api/listen", "is not a loopback address"},
    {"bad_api_token_type", "/api/token", "1234 is not a string"},
    {"bad_api_max_clients", "/api/max_clients", "0 is out of range; allowed: 1..1024"},
    {"bad_api_max_line_bytes", "/api/max_line_bytes",
     "100 is out of range; allowed: 256..16777216"},
    {"bad_coil_missing", "/coil", "missing; required"},
    {"bad_coil_scale_zero", "/coil/scale_nT_per_A/1",
     "0 is zero; allowed: a finite non-zero number"},
    {"bad_coil_scale_length", "/coil/scale_nT_per_A", "has 2 elements"},
    {"bad_coil_background_type", "/coil/background_nT/1", "\"1500\" is not a number"},
    {"bad_axes_convention", "/coil/axes/convention",
     "\"merayo\" unknown; allowed: merayo2000, deviations, unit_vectors, olsen1999, luehr1999a, "
     "luehr1999b, goedderz1999, langel1994"},
    {"bad_axes_missing_parameter", "/coil/axes/d23", "missing; required: a number"},
    {"bad_axes_unit", "/coil/axes/unit", "\"degrees\" unknown; allowed: rad, deg, arcsec"},
    {"bad_axes_missing_unit", "/coil/axes/unit", "missing; required: rad, deg, arcsec"},
    {"bad_axes_foreign_parameter", "/coil/axes/d12",
     "unknown key; allowed: convention, gamma1, xi1, xi2, unit"},
    {"bad_axes_coplanar", "/coil/axes", "is not a valid triad"},
    {"bad_limits_current_missing", "/coil/limits/current_A", "missing; required: > 0"},
    {"bad_limits_field_negative", "/coil/limits/field_nT", "-1 is out of range; allowed: > 0"},
    {"bad_limits_slew_element", "/coil/limits/slew_A_per_s/1", "-1 is out of range; allowed: >= 0"},
    {"bad_limits_compliance", "/coil/limits/compliance_V",
     "15 is below resistance_ohm·current_A + inductance_H·slew_A_per_s (x 20.1 V, y 20.1 V, "
     "z 20.1 V); allowed: >= 20.1"},
    {"bad_control_tick", "/control/tick_s", "0 is out of range; allowed: 0.001..1"},
    {"bad_control_unknown_key", "/control/tick",
     "unknown key; allowed: tick_s, readback_tolerance_nT, readback_tolerance_A, settle_time_s, "
     "readback_timeout_s"},
    {"bad_policy_on_fault", "/policy/on_fault", "\"off\" unknown; allowed: hold, ramp_to_zero"},
    {"bad_policy_on_start", "/policy/on_start", "\"hold\" unknown; allowed: adopt, ramp_to_zero"},
    {"bad_sources_missing", "/current_sources", "missing; required"},
    {"bad_sources_axis_undriven", "/current_sources", "no channel drives axis z"},
    {"bad_sources_axis_twice", "/current_sources/3/axis",
     "1 is already driven by /current_sources/1/axis"},
    {"bad_source_driver", "/current_sources/0/driver",
     "\"modbus\" unknown; allowed: simulated, modbus-tcp, modbus-rtu, scpi-serial, scpi-tcp"},
    {"bad_source_axis", "/current_sources/1/axis",
     "\"w\" is not a coil axis; allowed: 0, 1, 2, \"x\", \"y\", \"z\""},
    {"bad_source_duplicate_name", "/current_sources/1/name",
     "\"psu-x\" is already the name of /current_sources/0/name"},
    {"bad_source_unknown_key", "/current_sources/2/host",
     "unknown key; allowed: name, driver, channels, axis, calibration"},
    {"bad_source_calibration_gain", "/current_sources/0/calibration/gain", "0 is zero"},
    {"bad_source_baud_fraction", "/current_sources/1/baud",
     "96000.5 is not an integer; allowed: 50..4000000"},
    {"bad_source_parity", "/current_sources/1/parity", "\"X\" unknown; allowed: N, E, O"},
    {"bad_source_rtu_pipeline", "/current_sources/1/pipeline",
     "true is for modbus-tcp only; allowed: nothing (a serial line carries one request at a time)"},
    {"bad_source_rtu_unit", "/current_sources/1/unit", "0 is out of range; allowed: 1..247"},
    {"bad_source_rtu_host", "/current_sources/1/host", "unknown key"},
    {"bad_source_setpoint_missing", "/current_sources/1/setpoint", "missing; required"},
    {"bad_source_setpoint_table", "/current_sources/1/setpoint/table",
     "\"input\" cannot hold a setpoint register; allowed: holding"},
    {"bad_source_register_type", "/current_sources/1/readback/type",
     "\"float64\" unknown; allowed: int16, uint16, int32, uint32, float32"},
    {"bad_source_register_address", "/current_sources/1/readback/address",
     "70000 is out of range; allowed: 0..65535"},
    {"bad_source_register_scale_zero", "/current_sources/1/setpoint/scale", "0 is zero"},
    {"bad_source_coil_register_type", "/current_sources/1/output/type",
     "unknown key; allowed: table, address"},
    {"bad_source_register_32bit_end", "/current_sources/0/channels/1/setpoint/address",
     "65535 leaves no room for the second word of a 32-bit type; allowed: 0..65534"},
    {"bad_source_channel_axis", "/current_sources/0/channels/2/axis", "3 is not a coil axis"},
    {"bad_source_channels_and_axis", "/current_sources/0/axis",
     "is not allowed together with channels"},
    {"bad_source_channels_empty", "/current_sources/0/channels",
     "[] is empty; allowed: one or more channel objects"},
    {"bad_source_tcp_port", "/current_sources/0/port", "70000 is out of range; allowed: 1..65535"},
    {"bad_source_status_mask", "/current_sources/0/channels/0/status_fault_mask",
     "-1 is out of range; allowed: 0..4294967295"},
    {"bad_source_scpi_set_current", "/current_sources/0/commands/set_current",
     "\"CURR\" has no {A}"},
    {"bad_source_scpi_unknown_command", "/current_sources/0/commands/set_voltage",
     "unknown key; allowed: on_connect, identify, set_current, query_setpoint, query_measured, "
     "output_on, output_off, query_output, query_error"},
    {"bad_source_scpi_channels", "/current_sources/0/channels", "unknown key"},
    {"bad_source_reconnect_order", "/current_sources/0/reconnect_max_s",
     "1 is below reconnect_min_s 5; allowed: >= 5"},
    {"bad_simulated_without_simulation", "/simulation",
     "missing; required by /current_sources/0 (driver simulated)"},
    {"bad_magnetometer_role", "/magnetometers/0/role", "\"ref\" unknown; allowed: dut, reference"},
    {"bad_magnetometer_name_missing", "/magnetometers/0/name", "missing; required"},
    {"bad_magnetometer_duplicate_name", "/magnetometers/1/name",
     "\"dut\" is already the name of /magnetometers/0/name"},
    {"bad_magnetometer_driver", "/magnetometers/0/driver",
     "\"stream\" unknown; allowed: simulated, stream-serial, stream-tcp, scpi-serial, scpi-tcp"},
    {"bad_magnetometer_sim_model", "/magnetometers/0/model",
     "\"nope\" is not a model in /simulation/magnetometers; allowed: dut"},
    {"bad_magnetometer_sim_name_no_model", "/magnetometers/0/name",
     "\"dut2\" is not a model in /simulation/magnetometers"},
    {"bad_magnetometer_stream_port_missing", "/magnetometers/0/port",
     "missing; required: 1..65535"},
    {"bad_magnetometer_columns_clash", "/magnetometers/0/columns",
     "maps two quantities to one column"},
    {"bad_magnetometer_columns_count", "/magnetometers/0/columns/count",
     "2 leaves out mapped column 2; allowed: >= 3"},
    {"bad_magnetometer_scale", "/magnetometers/0/scale/1", "0 is zero"},
    {"bad_magnetometer_scpi_query_missing", "/magnetometers/0/query", "missing; required"},
    {"bad_magnetometer_stream_identify", "/magnetometers/0/identify", "unknown key"},
    {"bad_magnetometer_calibration_representation", "/magnetometers/0/calibration/representation",
     "\"triangular\" unknown; allowed: lower, upper, matrix"},
    {"bad_magnetometer_calibration_singular", "/magnetometers/0/calibration/matrix", "is singular"},
    {"bad_magnetometer_calibration_unit", "/magnetometers/0/calibration/unit",
     "missing; required: rad, deg, arcsec"},
    {"bad_magnetometer_calibration_p_zero", "/magnetometers/0/calibration/p/1", "0 is zero"},
    {"bad_simulation_unknown_key", "/simulation/sourcs", "unknown key; allowed: seed, coil"},
    {"bad_simulation_seed", "/simulation/seed",
     "-1 is out of range; allowed: 0..18446744073709551615"},
    {"bad_simulation_coil_axes", "/simulation/coil/axes/u3", "missing; required"},
    {"bad_simulation_sources_range", "/simulation/sources/range_A",
     "0 is out of range; allowed: > 0"},
    {"bad_simulation_source_faults", "/simulation/source_faults", "has 2 elements"},
    {"bad_simulation_time_constant", "/simulation/coil_time_constant_s",
     "-0.1 is out of range; allowed: 0..3600"},
    {"bad_simulation_magnetometer_model", "/simulation/magnetometers/dut/model",
     "\"lowr\" unknown; allowed: lower, upper, matrix"},
    {"bad_simulation_magnetometer_noise", "/simulation/magnetometers/dut/noise_nT",
     "-0.1 is out of range; allowed: >= 0"},
    {"bad_simulation_magnetometer_matrix_with_p", "/simulation/magnetometers/dut/p",
     "unknown key; allowed: model, matrix, offsets_nT"},
    {"bad_simulation_magnetometer_quadratic", "/simulation/magnetometers/dut/quadratic",
     "has 1 elements"},
    {"bad_simulation_magnetometer_rate", "/simulation/magnetometers/dut/rate_hz",
     "0 is out of range; allowed: > 0 and <= 100000"},
    {"bad_simulation_magnetometer_fault", "/simulation/magnetometers/dut/faults/overload",
     "\"yes\" is not a boolean"},
    {"bad_simulation_magnetometer_escaped_name", "/simulation/magnetometers/a~1b~0c/noise_nT",
     "-1 is out of range"},
};

class BadConfigTest : public ::testing::TestWithParam<BadCase> {};

TEST_P(BadConfigTest, ReportsExactlyItsOneDefectAtItsPath) {
  const BadCase& c = GetParam();
  const auto file = kData / (std::string(c.file) + ".json");
  try {
    load_file(file);
    FAIL() << file << " was accepted";
  } catch (const ConfigError& e) {
    ASSERT_EQ(e.issues().size(), 1u) << e.what();
    EXPECT_EQ(e.path(), c.path) << e.what();
    EXPECT_THAT(e.issues().front().message, HasSubstr(c.fragment));
    EXPECT_THAT(std::string(e.what()), HasSubstr(file.string() + ": "));
  }
}

INSTANTIATE_TEST_SUITE_P(Files, BadConfigTest, ::testing::ValuesIn(kBadCases),
                         [](const auto& info) { return std::string(info.param.file); });

TEST(BadConfigFiles, EveryFileInTheDataDirectoryHasACase) {
  std::set<std::string> listed;
  for (const auto& c : kBadCases) listed.insert(c.file);
  for (const auto& entry : std::filesystem::directory_iterator(kData)) {
    const std::string stem = entry.path().stem().string();
    if (stem.starts_with("bad_")) {
      EXPECT_TRUE(listed.contains(stem)) << stem << " has no case";
    }
  }
}

TEST(GoodMinimal, IsValid) { EXPECT_NO_THROW(load_file(kData / "good_minimal.json")); }

// ---- messages and collection ------------------------------------------------------------------

TEST(Errors, AllProblemsAreCollectedInOneThrow) {
  json doc = minimal();
  doc["api"] = {{"lisen", "x"}, {"max_clients", 0}};
  doc["coil"]["scale_nT_per_A"][2] = 0;
  doc["current_sources"][1]["driver"] = "modbus";
  doc["simulation"]["magnetometers"]["dut"]["noise_nT"] = -1;
  doc["policy"] = {{"on_stop", "drop"}};
  EXPECT_THAT(
      paths(problems(doc)),
      ::testing::UnorderedElementsAre("/api/lisen", "/api/max_clients", "/coil/scale_nT_per_A/2",
                                      "/current_sources/1/driver",
                                      "/simulation/magnetometers/dut/noise_nT", "/policy/on_stop"));
}

TEST(Errors, WhatNamesSourcePathValueAndAllowedRange) {
  json doc = minimal();
  doc["current_sources"][1] = {{"axis", "y"},
                               {"driver", "modbus-rtu"},
                               {"device", "/dev/ttyUSB0"},
                               {"baud", 96000.5},
                               {"setpoint", {{"address", 1}, {"type", "int16"}}}};
  try {
    parse(doc.dump(), "sim.json");
    FAIL();
  } catch (const ConfigError& e) {
    EXPECT_STREQ(e.what(),
                 "sim.json: /current_sources/1/baud: 96000.5 is not an integer; allowed: "
                 "50..4000000");
    EXPECT_EQ(e.source_name(), "sim.json");
  }
}

TEST(Errors, LongValuesAreTruncated) {
  json doc = minimal();
  doc["api"] = {{"max_clients", std::string(500, 'a')}};
  const auto issues = problems(doc);
  ASSERT_EQ(issues.size(), 1u);
  EXPECT_LT(issues[0].message.size(), 120u);
  EXPECT_THAT(issues[0].message, HasSubstr("…"));
}

TEST(Errors, AHugeUnknownKeyIsNotEchoedWhole) {
  json doc = minimal();
  doc["api"] = {{std::string(100'000, 'k'), 1}};
  const auto issues = problems(doc);
  ASSERT_EQ(issues.size(), 1u);
  EXPECT_EQ(issues[0].path, "/api/" + std::string(64, 'k') + "…");
  EXPECT_LT(issues[0].message.size(), 200u);
}

TEST(Limits, ACurrentLimitBeyondTheSourcesRangeIsRefused) {
  json doc = minimal();
  doc["coil"]["limits"]["current_A"] = 1000;
  doc["coil"]["limits"].erase("compliance_V");
  doc["simulation"]["sources"] = {{"range_A", 10.5}};
  const auto issues = problems(doc);
  ASSERT_EQ(issues.size(), 3u);  // one per axis
  EXPECT_EQ(issues[0].path, "/coil/limits/current_A");
  EXPECT_EQ(issues[0].message,
            "1000 A on axis x is beyond the range of current source \"psu-x\" (-10.5 .. 10.5 A, "
            "/simulation/sources/range_A); allowed: <= 10.5 A");
  doc["coil"]["limits"]["current_A"] = 10.5;
  EXPECT_TRUE(problems(doc).empty());
}

TEST(Limits, ACurrentLimitItsSetPointRegisterCannotCarryIsRefused) {
  json doc = json::parse(read_text(kConfigDir / "examples" / "modbus-tcp.json"), nullptr, true,
                         /*ignore_comments=*/true);
  ASSERT_TRUE(problems(doc).empty());
  for (auto& channel : doc["current_sources"][0]["channels"]) {
    channel["setpoint"] = {
        {"table", "holding"}, {"address", 100}, {"type", "int16"}, {"scale", 0.25}};
  }
  const auto issues = problems(doc);  // 5 A fits 32767 · 0.25 = 8191.75 A
  EXPECT_TRUE(issues.empty()) << issues[0].message;
  doc["coil"]["limits"]["current_A"] = {5.0, 10000.0, 5.0};
  doc["coil"]["limits"].erase("compliance_V");
  const auto refused = problems(doc);
  ASSERT_EQ(refused.size(), 1u);
  EXPECT_THAT(refused[0].message, HasSubstr("10000 A on axis y is beyond the range of current "
                                            "source \"bop-3ch\" (-8192 .. 8191.75 A, its set-point "
                                            "register); allowed: <= 8191.75 A"));
}

TEST(Api, HttpHostsAreHostNames) {
  json doc = minimal();
  doc["api"] = {{"http_hosts", {"lab.example", "10.0.0.7", "fe80::1"}}};
  EXPECT_EQ(parse_json(doc).api.http_hosts,
            (std::vector<std::string>{"lab.example", "10.0.0.7", "fe80::1"}));
  doc["api"] = {{"http_hosts", {"lab.example", "evil.example/x", ""}}};
  const auto issues = problems(doc);
  EXPECT_THAT(paths(issues),
              ::testing::UnorderedElementsAre("/api/http_hosts/1", "/api/http_hosts/2"));
}

TEST(Errors, SyntaxErrorsGiveLineAndColumn) {
  const auto issues = problems(std::string("{\n  \"data_dir\": \"x\",\n  \"coil\": {,}\n}"));
  ASSERT_EQ(issues.size(), 1u);
  EXPECT_EQ(issues[0].path, "");
  EXPECT_THAT(issues[0].message, HasSubstr("line 3, column"));
}

TEST(Errors, NumberBeyondDoubleRangeIsAConfigErrorAtItsPath) {
  // nlohmann throws out_of_range (not parse_error) for these; each must still be a ConfigError.
  auto issues = problems(std::string(R"({"data_dir": 1e400})"));
  ASSERT_EQ(issues.size(), 1u);
  EXPECT_EQ(issues[0].path, "/data_dir");
  EXPECT_THAT(issues[0].message, HasSubstr("number overflow parsing '1e400'"));

  issues = problems(std::string(R"({"coil": {"background_nT": [0, -2e999, 0]}})"));
  ASSERT_EQ(issues.size(), 1u);
  EXPECT_EQ(issues[0].path, "/coil/background_nT/1");
}

TEST(Errors, NestingIsBoundedBeforeTheParserGrowsWithIt) {
  // 20 000 levels took 478 MB before the bound; now the parse stops at the first level too many.
  const std::string deep = "{\"simulation\": " + std::string(20000, '[');
  auto issues = problems(deep);
  ASSERT_EQ(issues.size(), 1u);
  EXPECT_EQ(issues[0].path, "/simulation" + [] {
    std::string p;
    for (std::size_t i = 1; i < kMaxConfigDepth; ++i) p += "/0";
    return p;
  }());
  EXPECT_THAT(issues[0].message, HasSubstr("nesting deeper than 32 levels"));
  // The deepest allowed nesting is an ordinary (type) error, not a nesting one.
  std::string allowed = "{\"data_dir\": " + std::string(kMaxConfigDepth - 1, '[') +
                        std::string(kMaxConfigDepth - 1, ']') + "}";
  issues = problems(allowed);
  ASSERT_FALSE(issues.empty());
  EXPECT_THAT(issues[0].message, Not(HasSubstr("nesting")));
}

TEST(Errors, DuplicateKeysInArrayElementsNameTheElement) {
  std::string text = minimal().dump(2);
  const std::string needle = "\"name\": \"psu-z\"";
  text.replace(text.find(needle), needle.size(), needle + ", \"axis\": \"z\"");
  EXPECT_THAT(paths(problems(text)), ::testing::ElementsAre("/current_sources/2/axis"));
}

TEST(Errors, MissingFileIsAConfigError) {
  try {
    load_file(kData / "does-not-exist.json");
    FAIL();
  } catch (const ConfigError& e) {
    EXPECT_EQ(e.path(), "");
    EXPECT_THAT(e.what(), HasSubstr("cannot open"));
  }
}

TEST(Errors, CommentsAreAllowed) {
  const std::string text = "// a facility\n/* block */" + minimal().dump(2);
  EXPECT_TRUE(problems(text).empty());
}

// ---- sections ---------------------------------------------------------------------------------

TEST(Defaults, MinimalConfigGetsTheDocumentedDefaults) {
  const FacilityConfig c = parse_json(minimal());
  EXPECT_EQ(c.api.listen, "127.0.0.1:7700");
  EXPECT_FALSE(c.api.token);
  EXPECT_EQ(c.api.max_clients, 16);
  EXPECT_EQ(c.api.max_line_bytes, 65536u);
  EXPECT_EQ(c.data_dir, "coild-data");
  EXPECT_DOUBLE_EQ(c.control.tick_s, 0.02);
  EXPECT_DOUBLE_EQ(c.control.readback_tolerance_nT, 1.0);
  EXPECT_FALSE(c.control.readback_tolerance_A);
  EXPECT_DOUBLE_EQ(c.control.settle_time_s, 0.0);
  EXPECT_DOUBLE_EQ(c.control.readback_timeout_s, 2.0);
  EXPECT_EQ(c.policy.on_start, StartPolicy::adopt);
  EXPECT_EQ(c.policy.on_stop, SafePolicy::hold);
  EXPECT_EQ(c.policy.on_fault, SafePolicy::hold);
  EXPECT_EQ(c.policy.on_client_loss, SafePolicy::hold);
  EXPECT_EQ(c.coil.background_nT, model::Vec3::Zero());
  EXPECT_EQ(c.source_name, "test.json");
  EXPECT_EQ(c.hash.size(), 16u);
  EXPECT_EQ(c.hash.find_first_not_of("0123456789abcdef"), std::string::npos);
  ASSERT_EQ(c.magnetometers.size(), 1u);
  EXPECT_EQ(c.magnetometers[0].role, MagnetometerRole::dut);
  EXPECT_FALSE(c.magnetometers[0].calibration);
}

TEST(Api, ExplicitValuesAndPublicListenWithToken) {
  json doc = minimal();
  doc["api"] = {{"listen", "[::]:7701"},
                {"token", "s3cret"},
                {"max_clients", 1024},
                {"max_line_bytes", 16 << 20}};
  const auto c = parse_json(doc);
  EXPECT_EQ(c.api.listen, "[::]:7701");
  EXPECT_EQ(c.api.token, "s3cret");
  EXPECT_EQ(c.api.max_clients, 1024);
  EXPECT_EQ(c.api.max_line_bytes, 16u << 20);
}

TEST(Api, HttpListenIsOffByDefaultAndFollowsTheListenRules) {
  EXPECT_FALSE(parse_json(minimal()).api.http_listen);

  json doc = minimal();
  doc["api"] = {{"http_listen", "127.0.0.1:8080"}};
  EXPECT_EQ(parse_json(doc).api.http_listen, "127.0.0.1:8080");

  doc["api"] = {{"http_listen", "8080"}};
  auto issues = problems(doc);
  ASSERT_EQ(issues.size(), 1u);
  EXPECT_EQ(issues[0].path, "/api/http_listen");
  EXPECT_THAT(issues[0].message, HasSubstr("is not HOST:PORT"));

  doc["api"] = {{"http_listen", "0.0.0.0:8080"}};
  issues = problems(doc);
  ASSERT_EQ(issues.size(), 1u);
  EXPECT_EQ(issues[0].path, "/api/http_listen");
  EXPECT_THAT(issues[0].message, HasSubstr("is not a loopback address and /api/token is not set"));

  doc["api"]["token"] = "s3cret";
  EXPECT_EQ(parse_json(doc).api.http_listen, "0.0.0.0:8080");
}

TEST(Api, HostPortParsing) {
  auto hp = parse_host_port("127.0.0.1:7700");
  ASSERT_TRUE(hp);
  EXPECT_EQ(hp->host, "127.0.0.1");
  EXPECT_EQ(hp->port, 7700);
  hp = parse_host_port("[::1]:0");
  ASSERT_TRUE(hp);
  EXPECT_EQ(hp->host, "::1");
  EXPECT_EQ(hp->port, 0);
  for (const char* bad :
       {"localhost", ":7700", "host:", "host:65536", "::1:7700", "h:7x", "a b:1", "[::1]:123456"}) {
    EXPECT_FALSE(parse_host_port(bad)) << bad;
  }
  EXPECT_TRUE(is_loopback_host("localhost"));
  EXPECT_TRUE(is_loopback_host("127.0.0.1"));
  EXPECT_TRUE(is_loopback_host("127.1.2.3"));
  EXPECT_TRUE(is_loopback_host("::1"));
  EXPECT_FALSE(is_loopback_host("0.0.0.0"));
  EXPECT_FALSE(is_loopback_host("127.evil.example"));
  EXPECT_FALSE(is_loopback_host("::"));
  EXPECT_FALSE(is_loopback_host("128.0.0.1"));
}

TEST(Coil, LimitsTakeANumberOrThreeValues) {
  json doc = minimal();
  doc["coil"]["limits"] = {{"current_A", {1, 2, 3}}, {"field_nT", 5e4}};
  const auto c = parse_json(doc);
  EXPECT_EQ(c.coil.limits.current_A, model::Vec3(1, 2, 3));
  EXPECT_EQ(c.coil.limits.field_nT, model::Vec3::Constant(5e4));
  EXPECT_EQ(c.coil.limits.slew_A_per_s, model::Vec3::Zero());
  EXPECT_FALSE(c.coil.limits.compliance_V);
  EXPECT_EQ(c.coil.limits.inductance_H, model::Vec3::Zero());
}

TEST(Coil, NegativeScaleIsReversedPolarity) {
  json doc = minimal();
  doc["coil"]["scale_nT_per_A"] = {10000, -9000, 11000};
  doc["coil"]["background_nT"] = {1, 2, 3};
  const auto c = parse_json(doc);
  EXPECT_EQ(c.coil.scale_nT_per_A, model::Vec3(10000, -9000, 11000));
  EXPECT_EQ(c.coil.system().background_nT(), model::Vec3(1, 2, 3));
}

/// A convention, its parameters as written in the file, the unit, and the values in rad.
struct ConventionCase {
  const char* convention;
  std::array<const char*, 3> names;
  model::Vec3 values;
  const char* unit;
};

TEST(Axes, EveryConventionParsesToTheModelsTriad) {
  const ConventionCase cases[] = {
      {"merayo2000", {"gamma1", "xi1", "xi2"}, {25, -12, 18}, "arcsec"},
      {"deviations", {"d12", "d13", "d23"}, {31.5, -12.2, 8.9}, "arcsec"},
      {"olsen1999", {"u1", "u2", "u3"}, {-25, 10, -15}, "arcsec"},
      {"luehr1999a", {"v12", "v13", "v23"}, {0.01, -0.004, 0.007}, "deg"},
      {"luehr1999b", {"alpha", "delta", "gamma"}, {1.2e-4, 5e-5, 0.7}, "rad"},
      {"goedderz1999", {"g12", "g13", "g23"}, {-20, 15, 9}, "arcsec"},
      {"langel1994", {"g1", "g2", "g3"}, {12, -7, 4}, "arcsec"},
  };
  for (const auto& c : cases) {
    SCOPED_TRACE(c.convention);
    json doc = minimal();
    json axes{{"convention", c.convention}, {"unit", c.unit}};
    for (int i = 0; i < 3; ++i) axes[c.names[static_cast<std::size_t>(i)]] = c.values[i];
    doc["coil"]["axes"] = axes;
    const auto config = parse_json(doc);
    const auto unit = *model::parse_angle_unit(c.unit);
    const model::Vec3 rad(model::to_rad(c.values[0], unit), model::to_rad(c.values[1], unit),
                          model::to_rad(c.values[2], unit));
    const auto expected = model::triad_from_form(c.convention, rad, model::AngleUnit::rad);
    EXPECT_EQ(config.coil.convention, c.convention);
    expect_near(config.coil.triad.u_inverse(), expected.u_inverse(), 1e-15);
    expect_near(config.coil.triad.axes(), expected.axes(), 1e-15);
  }
}

TEST(Axes, Merayo2000TermsAreTheSkewOfUInverse) {
  json doc = minimal();
  doc["coil"]["axes"] = {
      {"convention", "merayo2000"}, {"gamma1", 25}, {"xi1", -12}, {"xi2", 18}, {"unit", "arcsec"}};
  const auto triad = parse_json(doc).coil.triad;
  const double arcsec = M_PI / (180.0 * 3600.0);
  EXPECT_NEAR(triad.gamma1(), 25 * arcsec, 1e-18);
  EXPECT_NEAR(triad.xi1(), -12 * arcsec, 1e-18);
  EXPECT_NEAR(triad.xi2(), 18 * arcsec, 1e-18);
  EXPECT_NEAR(triad.gamma2(), std::sqrt(1 + triad.gamma1() * triad.gamma1()), 1e-15);
}

TEST(Axes, DeviationsRoundTripAndUnitsAgree) {
  json doc = minimal();
  doc["coil"]["axes"] = {
      {"convention", "deviations"}, {"d12", 36}, {"d13", -18}, {"d23", 72}, {"unit", "arcsec"}};
  const auto in_arcsec = parse_json(doc).coil.triad;
  const model::Vec3 d = in_arcsec.deviations() * (180.0 * 3600.0 / M_PI);
  EXPECT_NEAR(d[0], 36, 1e-9);
  EXPECT_NEAR(d[1], -18, 1e-9);
  EXPECT_NEAR(d[2], 72, 1e-9);
  doc["coil"]["axes"] = {
      {"convention", "deviations"}, {"d12", 0.01}, {"d13", -0.005}, {"d23", 0.02}, {"unit", "deg"}};
  expect_near(parse_json(doc).coil.triad.u_inverse(), in_arcsec.u_inverse(), 1e-15);
}

TEST(Axes, UnitVectorsGiveTheModelsTriad) {
  json doc = minimal();
  const model::Vec3 c1(1, 0, 0), c2(1e-4, 1, 0), c3(-2e-4, 3e-4, 1);
  doc["coil"]["axes"] = {{"convention", "unit_vectors"},
                         {"c1", {c1[0], c1[1], c1[2]}},
                         {"c2", {c2[0], c2[1], c2[2]}},
                         {"c3", {c3[0], c3[1], c3[2]}}};
  expect_near(parse_json(doc).coil.triad.u_inverse(),
              model::Triad::from_unit_vectors(c1, c2, c3).u_inverse(), 1e-15);
  doc["coil"]["axes"]["unit"] = "rad";
  EXPECT_THAT(paths(problems(doc)), ::testing::ElementsAre("/coil/axes/unit"));
}

TEST(Control, ValuesAreRead) {
  json doc = minimal();
  doc["control"] = {{"tick_s", 0.05}, {"readback_tolerance_A", 0.002}, {"readback_timeout_s", 5}};
  const auto c = parse_json(doc);
  EXPECT_DOUBLE_EQ(c.control.tick_s, 0.05);
  EXPECT_DOUBLE_EQ(*c.control.readback_tolerance_A, 0.002);
  EXPECT_DOUBLE_EQ(c.control.readback_timeout_s, 5);
}

TEST(Magnetometers, ScalarKindHasNoCalibrationAndNeedsAScalarModel) {
  json doc = json::parse(read_text(kConfigDir / "sim.json"), nullptr, true, /*ignore_comments=*/true);
  doc["simulation"]["magnetometers"]["overhauser"] = {{"model", "scalar"}, {"noise_nT", 0.05}, {"dead_zone_deg", 10}};
  doc["magnetometers"].push_back({{"name", "overhauser"}, {"driver", "simulated"}, {"kind", "scalar"}});
  const auto c = parse_json(doc);
  ASSERT_EQ(c.magnetometers.size(), 3u);
  EXPECT_EQ(c.magnetometers[2].kind, MagnetometerKind::scalar);
  EXPECT_EQ(c.magnetometers[0].kind, MagnetometerKind::vector);
  EXPECT_DOUBLE_EQ(c.simulation->magnetometers.at("overhauser").dead_zone_deg, 10.0);

  json with_calibration = doc;
  with_calibration["magnetometers"][2]["calibration"] = {{"representation", "lower"}, {"p", {1, 1, 1}}};
  auto issues = problems(with_calibration);
  ASSERT_EQ(issues.size(), 1u);
  EXPECT_EQ(issues[0].path, "/magnetometers/2/calibration");
  EXPECT_THAT(issues[0].message, HasSubstr("vector calibration of a scalar magnetometer"));

  json vector_model = doc;
  vector_model["magnetometers"][2]["model"] = "dut";
  issues = problems(vector_model);
  ASSERT_EQ(issues.size(), 1u);
  EXPECT_EQ(issues[0].path, "/magnetometers/2/model");
  EXPECT_THAT(issues[0].message, HasSubstr("is a vector model for a scalar magnetometer"));

  json line = doc;
  line["magnetometers"].push_back({{"name", "gsm19"}, {"driver", "stream-tcp"}, {"kind", "scalar"},
                                   {"host", "127.0.0.1"}, {"port", 4001}, {"separator", " "},
                                   {"columns", {{"total", 1}, {"quality", 2}, {"min_quality", 50}}},
                                   {"scale", 0.001}});
  const auto with_line = parse_json(line);
  const auto& gsm = std::get<drivers::LineMagnetometerSettings>(with_line.magnetometers[3].device.settings);
  EXPECT_EQ(gsm.columns.total, 1);
  EXPECT_EQ(gsm.columns.quality, 2);
  EXPECT_DOUBLE_EQ(gsm.columns.min_quality, 50.0);
  EXPECT_DOUBLE_EQ(gsm.columns.scale[0], 0.001);
  line["magnetometers"][3]["columns"] = {{"x", 1}};
  issues = problems(line);
  ASSERT_EQ(issues.size(), 2u);
  EXPECT_EQ(issues[0].path, "/magnetometers/3/columns/total");
  EXPECT_EQ(issues[1].path, "/magnetometers/3/columns/x");

  json scalar_model_keys = doc;
  scalar_model_keys["simulation"]["magnetometers"]["overhauser"]["p"] = {1, 1, 1};
  issues = problems(scalar_model_keys);
  ASSERT_EQ(issues.size(), 1u);
  EXPECT_EQ(issues[0].path, "/simulation/magnetometers/overhauser/p");
}

TEST(Control, LoopNeedsAReferenceMagnetometerWithACalibration) {
  json doc = json::parse(read_text(kConfigDir / "sim.json"), nullptr, true, /*ignore_comments=*/true);
  const auto c = parse_json(doc);
  ASSERT_TRUE(c.control.loop);
  EXPECT_EQ(c.control.loop->magnetometer, "reference");
  EXPECT_DOUBLE_EQ(c.control.loop->ki, 20.0);

  doc["control"]["loop"]["magnetometer"] = "dut";  // a DUT without calibration
  auto issues = problems(doc);
  ASSERT_EQ(issues.size(), 1u);
  EXPECT_EQ(issues[0].path, "/control/loop/magnetometer");
  EXPECT_THAT(issues[0].message, HasSubstr("not a reference with a calibration"));
  doc["control"]["loop"]["magnetometer"] = "nope";
  EXPECT_THAT(problems(doc)[0].message, HasSubstr("is not in /magnetometers"));
  doc["control"]["loop"] = {{"magnetometer", "reference"}, {"kp", 1.5}};
  issues = problems(doc);
  ASSERT_EQ(issues.size(), 1u);
  EXPECT_EQ(issues[0].path, "/control/loop/kp");
}

TEST(Control, ToleranceInNanoteslaOrAmperesAndASettleTimeBelowTheTimeout) {
  json doc = minimal();
  doc["control"] = {{"readback_tolerance_nT", 0.5}, {"settle_time_s", 0.2}};
  auto c = parse_json(doc);
  EXPECT_DOUBLE_EQ(c.control.readback_tolerance_nT, 0.5);
  EXPECT_DOUBLE_EQ(c.control.settle_time_s, 0.2);

  doc["control"] = {{"readback_tolerance_nT", 0.5}, {"readback_tolerance_A", 0.001}};
  auto issues = problems(doc);
  ASSERT_EQ(issues.size(), 1u);
  EXPECT_EQ(issues[0].path, "/control/readback_tolerance_A");
  EXPECT_THAT(issues[0].message, HasSubstr("not allowed together with readback_tolerance_nT"));

  doc["control"] = {{"settle_time_s", 3.0}, {"readback_timeout_s", 2.0}};
  issues = problems(doc);
  ASSERT_EQ(issues.size(), 1u);
  EXPECT_EQ(issues[0].path, "/control/settle_time_s");
}

TEST(Policy, ValuesAreRead) {
  json doc = minimal();
  doc["policy"] = {{"on_start", "ramp_to_zero"},
                   {"on_stop", "ramp_to_zero"},
                   {"on_fault", "ramp_to_zero"},
                   {"on_client_loss", "hold"}};
  const auto c = parse_json(doc);
  EXPECT_EQ(c.policy.on_start, StartPolicy::ramp_to_zero);
  EXPECT_EQ(c.policy.on_stop, SafePolicy::ramp_to_zero);
  EXPECT_EQ(c.policy.on_fault, SafePolicy::ramp_to_zero);
  EXPECT_EQ(c.policy.on_client_loss, SafePolicy::hold);
}

TEST(CurrentSources, AxesByNumberOrLetterWithCalibration) {
  json doc = minimal();
  doc["current_sources"] = json::array({{{"axis", 2}, {"driver", "simulated"}},
                                        {{"axis", "x"},
                                         {"driver", "simulated"},
                                         {"calibration", {{"gain", 1.001}, {"offset_A", -2e-4}}}},
                                        {{"axis", 1}, {"driver", "simulated"}}});
  const auto c = parse_json(doc);
  ASSERT_EQ(c.current_sources.size(), 3u);
  EXPECT_EQ(c.current_sources[0].name, "source0");
  EXPECT_EQ(c.current_sources[0].axes, std::vector<int>{2});
  EXPECT_EQ(std::get<drivers::SimulatedSourceSettings>(c.current_sources[0].settings).axes,
            std::vector<int>{2});
  EXPECT_EQ(c.axis_channels[0].source, 1u);
  EXPECT_EQ(c.axis_channels[1].source, 2u);
  EXPECT_EQ(c.axis_channels[2].source, 0u);
  EXPECT_DOUBLE_EQ(c.axis_channels[0].calibration.gain, 1.001);
  EXPECT_DOUBLE_EQ(c.axis_channels[0].calibration.offset_A, -2e-4);
  EXPECT_DOUBLE_EQ(c.axis_channels[1].calibration.gain, 1.0);
}

TEST(CurrentSources, FaultBudgetDefaultsToThreeAndIsBounded) {
  json doc = minimal();
  EXPECT_EQ(parse_json(doc).current_sources[0].fault_budget, 3);
  doc["current_sources"][1]["fault_budget"] = 5;
  EXPECT_EQ(parse_json(doc).current_sources[1].fault_budget, 5);
  doc["current_sources"][1]["fault_budget"] = 0;
  const auto issues = problems(doc);
  ASSERT_EQ(issues.size(), 1u);
  EXPECT_EQ(issues[0].path, "/current_sources/1/fault_budget");
  EXPECT_THAT(issues[0].message, HasSubstr("allowed: 1..100"));
}

TEST(Magnetometers, QueryRateIsBoundedAndDefaultsToTen) {
  json doc = minimal();
  doc["magnetometers"] = json::array({{{"name", "fgm"},
                                       {"driver", "scpi-tcp"},
                                       {"host", "192.0.2.7"},
                                       {"query", "FETC?"}}});
  auto settings = [](const FacilityConfig& c) {
    return std::get<drivers::LineMagnetometerSettings>(c.magnetometers[0].device.settings);
  };
  EXPECT_DOUBLE_EQ(settings(parse_json(doc)).rate_hz, 10.0);
  doc["magnetometers"][0]["rate_hz"] = 2.5;
  EXPECT_DOUBLE_EQ(settings(parse_json(doc)).rate_hz, 2.5);
  doc["magnetometers"][0]["rate_hz"] = 0;
  const auto issues = problems(doc);
  ASSERT_EQ(issues.size(), 1u);
  EXPECT_EQ(issues[0].path, "/magnetometers/0/rate_hz");
}

TEST(CurrentSources, SimulatedDeviceWithChannels) {
  json doc = minimal();
  doc["current_sources"] = json::array({{{"name", "sim3"},
                                         {"driver", "simulated"},
                                         {"channels",
                                          {{{"axis", "z"}},
                                           {{"axis", "x"}, {"calibration", {{"gain", 0.999}}}},
                                           {{"axis", "y"}}}}}});
  const auto c = parse_json(doc);
  ASSERT_EQ(c.current_sources.size(), 1u);
  EXPECT_EQ(c.current_sources[0].axes, (std::vector<int>{2, 0, 1}));
  EXPECT_EQ(c.axis_channels[0].channel, 1u);
  EXPECT_DOUBLE_EQ(c.axis_channels[0].calibration.gain, 0.999);
  EXPECT_EQ(c.axis_channels[2].channel, 0u);
}

TEST(CurrentSources, ModbusTcpMultiChannelExample) {
  const auto c = load_file(kConfigDir / "examples" / "modbus-tcp.json");
  ASSERT_EQ(c.current_sources.size(), 1u);
  const auto& src = c.current_sources[0];
  EXPECT_EQ(src.driver, drivers::CurrentSourceDriver::modbus_tcp);
  EXPECT_EQ(src.axes, (std::vector<int>{0, 1, 2}));
  const auto& m = std::get<drivers::ModbusSettings>(src.settings);
  const auto& tcp = std::get<drivers::TcpEndpoint>(m.link);
  EXPECT_EQ(tcp.host, "192.168.10.20");
  EXPECT_EQ(tcp.port, 502);
  EXPECT_EQ(m.unit, 1);
  EXPECT_DOUBLE_EQ(m.response_timeout_s, 0.3);
  EXPECT_EQ(m.retries, 1);
  EXPECT_TRUE(m.pipeline);
  ASSERT_EQ(m.channels.size(), 3u);
  const auto& ch = m.channels[1];
  EXPECT_EQ(ch.setpoint.table, drivers::RegisterTable::holding);
  EXPECT_EQ(ch.setpoint.address, 102);
  EXPECT_EQ(ch.setpoint.type, drivers::RegisterType::float32);
  EXPECT_EQ(ch.setpoint.word_order, drivers::WordOrder::big);
  ASSERT_TRUE(ch.measured);
  EXPECT_EQ(ch.measured->table, drivers::RegisterTable::input);
  ASSERT_TRUE(ch.output);
  EXPECT_EQ(ch.output->table, drivers::RegisterTable::coil);
  EXPECT_EQ(ch.output->address, 1);
  EXPECT_EQ(ch.status_fault_mask, 7u);
  EXPECT_EQ(c.axis_channels[1].source, 0u);
  EXPECT_EQ(c.axis_channels[1].channel, 1u);
  EXPECT_DOUBLE_EQ(c.axis_channels[1].calibration.gain, 0.99987);
  EXPECT_DOUBLE_EQ(c.axis_channels[2].calibration.gain, 1.0);
  EXPECT_EQ(c.policy.on_fault, SafePolicy::ramp_to_zero);
}

TEST(CurrentSources, ModbusRtuExample) {
  const auto c = load_file(kConfigDir / "examples" / "modbus-rtu.json");
  ASSERT_EQ(c.current_sources.size(), 3u);
  const auto& m = std::get<drivers::ModbusSettings>(c.current_sources[0].settings);
  const auto& line = std::get<drivers::SerialLine>(m.link);
  EXPECT_EQ(line.device, "/dev/serial/by-id/usb-FTDI_FT232R_A1-if00-port0");
  EXPECT_EQ(line.baud, 19200u);
  EXPECT_EQ(line.parity, 'E');
  EXPECT_EQ(line.data_bits, 8);
  EXPECT_EQ(line.stop_bits, 1);
  EXPECT_EQ(m.retries, 2);
  EXPECT_FALSE(m.pipeline);
  ASSERT_EQ(m.channels.size(), 1u);
  EXPECT_EQ(m.channels[0].setpoint.type, drivers::RegisterType::int16);
  EXPECT_DOUBLE_EQ(m.channels[0].setpoint.scale, 0.001);
  EXPECT_FALSE(m.channels[0].readback->table == drivers::RegisterTable::coil);
  EXPECT_DOUBLE_EQ(c.axis_channels[2].calibration.offset_A, 0.0015);
}

TEST(CurrentSources, ScpiExampleOverridesOnlyTheGivenCommands) {
  const auto c = load_file(kConfigDir / "examples" / "scpi.json");
  const auto& x = std::get<drivers::ScpiSettings>(c.current_sources[0].settings);
  EXPECT_EQ(std::get<drivers::SerialLine>(x.link).device, "/dev/ttyUSB0");
  EXPECT_EQ(x.terminator, "\n");
  EXPECT_EQ(x.commands.set_current, drivers::ScpiCommands{}.set_current);
  const auto& y = std::get<drivers::ScpiSettings>(c.current_sources[1].settings);
  EXPECT_EQ(y.commands.on_connect, "FUNC:MODE CURR;:VOLT 20");
  EXPECT_EQ(y.commands.query_error, "");
  EXPECT_EQ(y.commands.query_setpoint, "CURR?");
  const auto& z = std::get<drivers::ScpiSettings>(c.current_sources[2].settings);
  EXPECT_EQ(std::get<drivers::TcpEndpoint>(z.link).port, 5025);
  EXPECT_EQ(c.api.token, "change-me-to-a-long-random-string");
}

TEST(CurrentSources, ScpiTcpPortDefaultsTo5025) {
  json doc = minimal();
  doc["current_sources"][0] = {{"axis", "x"}, {"driver", "scpi-tcp"}, {"host", "10.0.0.3"}};
  const auto c = parse_json(doc);
  const auto& s = std::get<drivers::ScpiSettings>(c.current_sources[0].settings);
  EXPECT_EQ(std::get<drivers::TcpEndpoint>(s.link).port, 5025);
  EXPECT_DOUBLE_EQ(s.reply_timeout_s, 1.0);
}

/// The names listed after "allowed: " in the one problem `doc` has.
std::set<std::string> allowed_names(const json& doc) {
  const auto issues = problems(doc);
  EXPECT_EQ(issues.size(), 1u);
  std::set<std::string> names;
  if (issues.empty()) return names;
  const auto& message = issues[0].message;
  std::stringstream list(message.substr(message.find("allowed: ") + 9));
  for (std::string name; std::getline(list, name, ',');) {
    names.insert(name.substr(name.find_first_not_of(' ')));
  }
  return names;
}

TEST(Drivers, TheConfigAcceptsExactlyTheFactorysDriverNames) {
  json doc = minimal();
  doc["current_sources"][0]["driver"] = "nope";
  const auto factory_sources = drivers::current_source_driver_names();
  EXPECT_EQ(allowed_names(doc),
            std::set<std::string>(factory_sources.begin(), factory_sources.end()));
  doc = minimal();
  doc["magnetometers"][0]["driver"] = "nope";
  const auto factory_magnetometers = drivers::magnetometer_driver_names();
  EXPECT_EQ(allowed_names(doc),
            std::set<std::string>(factory_magnetometers.begin(), factory_magnetometers.end()));
}

// ---- magnetometers ----------------------------------------------------------------------------

TEST(Magnetometers, StreamSettings) {
  const auto c = load_file(kConfigDir / "examples" / "modbus-tcp.json");
  ASSERT_EQ(c.magnetometers.size(), 2u);
  const auto& dut = c.magnetometers[0];
  EXPECT_EQ(dut.device.name, "fgm-dut");
  EXPECT_EQ(dut.device.driver, drivers::MagnetometerDriver::stream_tcp);
  const auto& s = std::get<drivers::LineMagnetometerSettings>(dut.device.settings);
  EXPECT_EQ(s.columns.xyz, (std::array<int, 3>{1, 2, 3}));
  EXPECT_EQ(s.columns.temperature, 4);
  EXPECT_EQ(s.columns.column_count, 5);
  EXPECT_EQ(s.range_nT, 100000.0);
  EXPECT_TRUE(s.query.empty());
  const auto& ref = c.magnetometers[1];
  EXPECT_EQ(ref.role, MagnetometerRole::reference);
  const auto& q = std::get<drivers::LineMagnetometerSettings>(ref.device.settings);
  EXPECT_EQ(q.query, "MEAS:FIELD?");
  EXPECT_EQ(std::get<drivers::TcpEndpoint>(q.link).port, 5025);
}

TEST(Magnetometers, CalibrationRepresentationsMatchTheModel) {
  json doc = minimal();
  const double arcsec = M_PI / (180.0 * 3600.0);
  const model::Vec3 p(1.001, 0.999, 1.0005), offsets(1, -2, 3);
  const model::SkewAngles skew{2 * arcsec, -1 * arcsec, 0.5 * arcsec};
  for (const char* rep : {"lower", "upper"}) {
    SCOPED_TRACE(rep);
    doc["magnetometers"][0]["calibration"] = {{"representation", rep},
                                              {"p", {p[0], p[1], p[2]}},
                                              {"gamma1", 2},
                                              {"xi1", -1},
                                              {"xi2", 0.5},
                                              {"unit", "arcsec"},
                                              {"offsets", {1, -2, 3}}};
    const auto cal = parse_json(doc).magnetometers[0].calibration;
    ASSERT_TRUE(cal);
    const auto expected = std::string(rep) == "lower" ? model::lower_sensor(p, skew, offsets)
                                                      : model::upper_sensor(p, skew, offsets);
    expect_near(cal->matrix, expected.matrix, 1e-15);
    EXPECT_EQ(cal->offset, offsets);
  }
  doc["magnetometers"][0]["calibration"] = {{"representation", "matrix"},
                                            {"matrix", {{1, 0.01, 0}, {0, 1, 0}, {0, 0, 2}}}};
  const auto cal = parse_json(doc).magnetometers[0].calibration;
  ASSERT_TRUE(cal);
  EXPECT_DOUBLE_EQ(cal->matrix(0, 1), 0.01);
  EXPECT_DOUBLE_EQ(cal->matrix(2, 2), 2);
  EXPECT_EQ(cal->offset, model::Vec3::Zero());
}

TEST(Magnetometers, SimulatedModelDefaultsToItsName) {
  json doc = minimal();
  doc["simulation"]["magnetometers"]["other"] = json::object();
  doc["magnetometers"].push_back(
      {{"name", "ref"}, {"driver", "simulated"}, {"model", "other"}, {"role", "reference"}});
  const auto c = parse_json(doc);
  EXPECT_EQ(
      std::get<drivers::SimulatedMagnetometerSettings>(c.magnetometers[0].device.settings).model,
      "dut");
  EXPECT_EQ(
      std::get<drivers::SimulatedMagnetometerSettings>(c.magnetometers[1].device.settings).model,
      "other");
}

// ---- simulation -------------------------------------------------------------------------------

TEST(Simulation, BackgroundDisturbancesAreReadAndChecked) {
  json doc = minimal();
  doc["simulation"]["background_disturbances"] = json::array(
      {{{"kind", "sine"}, {"amplitude_nT", {20, 0, -5}}, {"period_s", 20}},
       {{"kind", "step"}, {"at_s", 5}, {"delta_nT", {0, 100, 0}}}});
  const auto c = parse_json(doc);
  const auto& d = c.simulation->background_disturbances;
  ASSERT_EQ(d.size(), 2u);
  EXPECT_EQ(d[0].kind, drivers::sim::BackgroundDisturbance::Kind::sine);
  EXPECT_DOUBLE_EQ(d[0].amplitude_nT[2], -5.0);
  EXPECT_DOUBLE_EQ(d[0].period_s, 20.0);
  EXPECT_EQ(d[1].kind, drivers::sim::BackgroundDisturbance::Kind::step);
  EXPECT_DOUBLE_EQ(d[1].at_s, 5.0);
  EXPECT_DOUBLE_EQ(d[1].delta_nT[1], 100.0);

  doc["simulation"]["background_disturbances"] = json::array(
      {{{"kind", "ramp"}}, {{"kind", "sine"}, {"amplitude_nT", {1, 2, 3}}, {"period_s", 0}},
       {{"kind", "step"}, {"delta_nT", {1, 2, 3}}, {"period_s", 1}}});
  EXPECT_THAT(paths(problems(doc)),
              ::testing::ElementsAre("/simulation/background_disturbances/0/kind",
                                     "/simulation/background_disturbances/1/period_s",
                                     "/simulation/background_disturbances/2/at_s",
                                     "/simulation/background_disturbances/2/period_s"));
}

TEST(Simulation, TruthDefaultsToTheCalibratedCoil) {
  json doc = minimal();
  doc["coil"]["background_nT"] = {1, 2, 3};
  const auto c = parse_json(doc);
  ASSERT_TRUE(c.simulation);
  ASSERT_TRUE(c.simulation->coil);
  EXPECT_EQ(c.simulation->coil->scale_nT_per_A, c.coil.scale_nT_per_A);
  EXPECT_DOUBLE_EQ(c.simulation->coil->gamma1, c.coil.triad.gamma1());
  EXPECT_DOUBLE_EQ(c.simulation->coil->xi2, c.coil.triad.xi2());
  EXPECT_EQ(c.simulation->background_nT, model::Vec3(1, 2, 3));
  EXPECT_EQ(c.simulation->seed, 1u);
}

TEST(Simulation, EveryFieldIsReadWithAnglesInRad) {
  json doc = minimal();
  json q = json::array();
  for (int k = 0; k < 3; ++k) q.push_back({{1e-9 * k, 0, 0}, {0, 0, 0}, {0, 0, 0}});
  doc["simulation"] = {
      {"seed", 18446744073709551615ull},
      {"coil",
       {{"scale_nT_per_A", {9990, 10010, 10000}},
        {"axes",
         {{"convention", "merayo2000"},
          {"gamma1", 30},
          {"xi1", 0},
          {"xi2", 0},
          {"unit", "arcsec"}}}}},
      {"background_nT", {10, 20, 30}},
      {"background_drift_nT_per_s", {0.1, 0, -0.1}},
      {"background_noise_nT", 0.5},
      {"coil_time_constant_s", 0.025},
      {"sources",
       {{"range_A", 12},
        {"resolution_A", 1e-4},
        {"noise_A", 1e-5},
        {"compliance_V", 30},
        {"response_timeout_s", 0.2}}},
      {"source_faults", {json::object(), {{"readback_frozen", true}}, {{"status_bits", 4}}}},
      {"magnetometers",
       {{"dut",
         {{"model", "upper"},
          {"p", {1.1, 1, 0.9}},
          {"gamma1", 1},
          {"xi1", 2},
          {"xi2", 3},
          {"unit", "deg"},
          {"offsets_nT", {5, 6, 7}},
          {"rotation_arcsec", {1, 2, 3}},
          {"noise_nT", 0.1},
          {"rate_hz", 50},
          {"range_nT", 65000},
          {"quadratic", q},
          {"temperature_C", 25},
          {"temperature_coeff_ppm_per_C", 10},
          {"faults", {{"overload", true}, {"stall_s", 0.5}}}}},
        {"mx", {{"model", "matrix"}, {"matrix", {{1, 0.01, 0}, {0, 1, 0}, {0, 0, 1}}}}}}}};
  const auto c = parse_json(doc);
  const auto& s = *c.simulation;
  EXPECT_EQ(s.seed, 18446744073709551615ull);
  EXPECT_NEAR(s.coil->gamma1, 30 * M_PI / 648000, 1e-18);
  EXPECT_EQ(s.coil->scale_nT_per_A, model::Vec3(9990, 10010, 10000));
  EXPECT_EQ(s.background_nT, model::Vec3(10, 20, 30));
  EXPECT_EQ(s.background_drift_nT_per_s, model::Vec3(0.1, 0, -0.1));
  EXPECT_DOUBLE_EQ(s.background_noise_nT, 0.5);
  EXPECT_DOUBLE_EQ(s.coil_time_constant_s, 0.025);
  EXPECT_DOUBLE_EQ(s.sources.range_A, 12);
  EXPECT_DOUBLE_EQ(s.sources.response_timeout_s, 0.2);
  EXPECT_TRUE(s.source_faults[1].readback_frozen);
  EXPECT_EQ(s.source_faults[2].status_bits, 4u);
  const auto& dut = s.magnetometers.at("dut");
  EXPECT_EQ(dut.model, drivers::sim::SensorModel::upper);
  EXPECT_NEAR(dut.gamma1, M_PI / 180, 1e-15);
  EXPECT_NEAR(dut.xi2, 3 * M_PI / 180, 1e-15);
  EXPECT_EQ(dut.p, model::Vec3(1.1, 1, 0.9));
  EXPECT_EQ(dut.rotation_arcsec, model::Vec3(1, 2, 3));
  EXPECT_DOUBLE_EQ(dut.rate_hz, 50);
  ASSERT_TRUE(dut.quadratic);
  EXPECT_DOUBLE_EQ((*dut.quadratic)[2](0, 0), 2e-9);
  EXPECT_TRUE(dut.faults.overload);
  EXPECT_DOUBLE_EQ(dut.faults.stall_s, 0.5);
  EXPECT_DOUBLE_EQ(s.magnetometers.at("mx").matrix(0, 1), 0.01);
}

// ---- the built-in facility, the examples, describe, the hash ----------------------------------

TEST(BuiltinSim, ParsesAndEqualsTheShippedFile) {
  const FacilityConfig builtin = builtin_sim();
  const FacilityConfig file = load_file(kConfigDir / "sim.json");
  EXPECT_EQ(builtin_sim_json(), read_text(kConfigDir / "sim.json"));
  EXPECT_EQ(builtin.hash, file.hash);
  json a = describe(builtin), b = describe(file);
  a.erase("source");
  b.erase("source");
  EXPECT_EQ(a, b);
  EXPECT_EQ(builtin.source_name, "builtin sim.json");
}

TEST(BuiltinSim, IsTheDocumentedFacility) {
  const auto c = builtin_sim();
  EXPECT_EQ(c.api.listen, "127.0.0.1:7700");
  EXPECT_EQ(c.data_dir, "coild-data");
  EXPECT_EQ(c.coil.scale_nT_per_A, model::Vec3::Constant(10000));
  EXPECT_EQ(c.coil.limits.current_A, model::Vec3::Constant(10));
  EXPECT_EQ(c.coil.limits.field_nT, model::Vec3::Constant(100000));
  EXPECT_EQ(c.coil.limits.slew_A_per_s, model::Vec3::Constant(2));
  EXPECT_EQ(c.coil.limits.compliance_V, model::Vec3::Constant(30));
  EXPECT_GT(std::abs(c.coil.triad.gamma1()), 1e-5);  // some tens of arcsec of skew
  ASSERT_EQ(c.current_sources.size(), 3u);
  for (std::size_t axis = 0; axis < 3; ++axis) {
    EXPECT_EQ(c.current_sources[axis].driver, drivers::CurrentSourceDriver::simulated);
    EXPECT_EQ(c.axis_channels[axis].source, axis);
  }
  ASSERT_EQ(c.magnetometers.size(), 2u);
  EXPECT_EQ(c.magnetometers[0].role, MagnetometerRole::dut);
  EXPECT_FALSE(c.magnetometers[0].calibration);
  EXPECT_EQ(c.magnetometers[1].role, MagnetometerRole::reference);
  EXPECT_TRUE(c.magnetometers[1].calibration);
  ASSERT_TRUE(c.simulation);
  const auto& dut = c.simulation->magnetometers.at("dut");
  EXPECT_EQ(dut.model, drivers::sim::SensorModel::lower);
  EXPECT_DOUBLE_EQ(dut.noise_nT, 0.1);
  EXPECT_DOUBLE_EQ(dut.rate_hz, 100);
  EXPECT_DOUBLE_EQ(dut.range_nT, 100000);
  EXPECT_NE(c.simulation->coil->scale_nT_per_A, c.coil.scale_nT_per_A);
}

TEST(Examples, EveryExampleParses) {
  int count = 0;
  for (const auto& entry : std::filesystem::directory_iterator(kConfigDir / "examples")) {
    if (entry.path().extension() != ".json") continue;
    ++count;
    try {
      load_file(entry.path());
    } catch (const ConfigError& e) {
      ADD_FAILURE() << e.what();
    }
  }
  EXPECT_GE(count, 3);
}

TEST(Describe, CarriesTheDerivedCoil) {
  const auto c = builtin_sim();
  const json d = describe(c);
  EXPECT_EQ(d["hash"], c.hash);
  EXPECT_EQ(d["coil"]["convention"], "merayo2000");
  model::Mat3 u, u_inv;
  for (int r = 0; r < 3; ++r) {
    for (int k = 0; k < 3; ++k) {
      u(r, k) = d["coil"]["U"][r][k].get<double>();
      u_inv(r, k) = d["coil"]["U_inv"][r][k].get<double>();
    }
  }
  expect_near(u * u_inv, model::Mat3::Identity(), 1e-15);
  EXPECT_NEAR(d["coil"]["skew_arcsec"][0].get<double>(), 25.0, 1e-9);
  EXPECT_TRUE(d["coil"]["deviations_arcsec"].contains("d12"));
  EXPECT_EQ(d["coil"]["conventions"].size(), 6u);
  EXPECT_EQ(d["axes"]["y"]["source"], "psu-y");
  EXPECT_EQ(d["magnetometers"][1]["role"], "reference");
  EXPECT_EQ(d["coil"]["limits"]["compliance_V"][2], 30.0);
  EXPECT_EQ(d["policy"]["on_stop"], "hold");
  EXPECT_EQ(d["simulation"]["magnetometers"], json::array({"dut", "reference"}));
}

TEST(Hash, DependsOnContentNotLayout) {
  const json doc = minimal();
  const auto a = parse(doc.dump(), "a").hash;
  const auto b = parse("// comment\n" + doc.dump(4), "b").hash;
  EXPECT_EQ(a, b);
  json changed = doc;
  changed["coil"]["limits"]["current_A"] = 9;
  EXPECT_NE(parse_json(changed).hash, a);
}

}  // namespace
}  // namespace coil::config
