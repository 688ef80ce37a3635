// coil-sim's protocol servers end to end: the real drivers (Modbus TCP, Modbus RTU over a socat
// pty pair, SCPI over TCP, the line-stream magnetometer), mbpoll and the backdoor against the
// servers running in-process on a real-time facility.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <memory>
#include <string>
#include <thread>

#include <gtest/gtest.h>

#include "coil/drivers/factory.hpp"
#include "coil/drivers/sim/facility.hpp"
#include "coil/sim_servers/servers.hpp"
#include "../peers.hpp"
#include "sim_test_support.hpp"

namespace coil::drivers::sim::test {
namespace {

using namespace std::chrono_literals;
using SteadyTime = std::chrono::steady_clock;

RegisterSpec reg(RegisterTable table, int address, RegisterType type, WordOrder order = WordOrder::big,
                 double scale = 1.0, double offset = 0.0) {
  RegisterSpec s;
  s.table = table;
  s.address = address;
  s.type = type;
  s.word_order = order;
  s.scale = scale;
  s.offset = offset;
  return s;
}

/// Two channels with every table, type and word order between them.
std::vector<ModbusChannel> mixed_channels() {
  ModbusChannel a;
  a.setpoint = reg(RegisterTable::holding, 0, RegisterType::int32, WordOrder::big, 1e-4);
  a.readback = a.setpoint;
  a.measured = reg(RegisterTable::input, 10, RegisterType::float32, WordOrder::little);
  a.output = reg(RegisterTable::coil, 0, RegisterType::uint16);
  a.status = reg(RegisterTable::holding, 20, RegisterType::uint16);
  ModbusChannel b;
  b.setpoint = reg(RegisterTable::holding, 2, RegisterType::float32, WordOrder::little);
  b.measured = reg(RegisterTable::input, 12, RegisterType::int16, WordOrder::big, 1e-3, 0.01);
  b.output = reg(RegisterTable::holding, 21, RegisterType::uint16);
  b.status = reg(RegisterTable::input, 14, RegisterType::uint32, WordOrder::little);
  return {a, b};
}

ModbusSettings modbus_settings(Link link) {
  ModbusSettings s;
  s.link = std::move(link);
  s.response_timeout_s = 0.1;
  s.retries = 0;
  s.reconnect_min_s = 0.05;
  s.reconnect_max_s = 0.2;
  s.channels = mixed_channels();
  return s;
}

/// A real-time facility (the servers serve real clients) with exact, noise-free physics.
std::unique_ptr<SimulatedFacility> realtime_facility() {
  SimulationSettings s = skewed_settings();
  SimMagnetometerSettings m;
  m.model = SensorModel::lower;
  m.p = Vec3(1.001, 0.999, 1.0005);
  m.gamma1 = -0.0014;
  m.xi1 = 0.0005;
  m.xi2 = 0.0004;
  m.offsets_nT = Vec3(-14.9, 1.3, -31.1);
  m.rotation_arcsec = Vec3(100.0, -50.0, 300.0);
  m.rate_hz = 200.0;
  m.range_nT = 150000.0;
  m.temperature_C = 23.5;
  s.magnetometers["fgm"] = m;
  return make_facility(s, nullptr);
}

template <class Pred>
bool eventually(Pred pred, std::chrono::milliseconds limit = 2000ms) {
  const auto deadline = SteadyTime::now() + limit;
  while (SteadyTime::now() < deadline) {
    if (pred()) return true;
    std::this_thread::sleep_for(10ms);
  }
  return pred();
}

std::string run_command(const std::string& command) {
  std::string out;
  if (FILE* p = ::popen(command.c_str(), "r")) {
    char buf[256];
    while (std::fgets(buf, sizeof buf, p)) out += buf;
    ::pclose(p);
  }
  return out;
}

// ---- Modbus TCP -------------------------------------------------------------------------------

class CoilSimModbusTcp : public ::testing::Test {
 protected:
  CoilSimModbusTcp()
      : facility_(realtime_facility()),
        server_(make_modbus_server("mb", modbus_settings(TcpEndpoint{"127.0.0.1", 0}), {1, 2},
                                   *facility_)),
        driver_(make_current_source({"mb",
                                     CurrentSourceDriver::modbus_tcp,
                                     {1, 2},
                                     modbus_settings(TcpEndpoint{"127.0.0.1", server_->port()})},
                                    nullptr)) {}

  std::unique_ptr<SimulatedFacility> facility_;
  std::unique_ptr<Server> server_;
  std::unique_ptr<CurrentSource> driver_;
};

TEST_F(CoilSimModbusTcp, DriverWritesReachTheFacilityAndReadsReflectIt) {
  EXPECT_NE(server_->describe().find("modbus-tcp on 127.0.0.1:"), std::string::npos);
  ASSERT_TRUE(driver_->connect());
  ASSERT_TRUE(driver_->set_current(0, 1.2345));
  ASSERT_TRUE(driver_->set_current(1, -2.5));
  EXPECT_NEAR(facility_->source_state(1).setpoint_A, 1.2345, 1e-12);
  EXPECT_DOUBLE_EQ(facility_->source_state(2).setpoint_A, -2.5);

  auto a = driver_->read_channel(0);
  ASSERT_TRUE(a) << a.error().message;
  EXPECT_NEAR(a.value().setpoint_A, 1.2345, 1e-12);
  EXPECT_NEAR(*a.value().measured_A, 1.2345, 1e-6);  // float32
  EXPECT_EQ(a.value().output_on, std::optional<bool>(true));
  auto b = driver_->read_channel(1);
  ASSERT_TRUE(b) << b.error().message;
  EXPECT_DOUBLE_EQ(b.value().setpoint_A, -2.5);
  EXPECT_NEAR(*b.value().measured_A, -2.5, 0.5e-3);  // int16 counts of 1 mA, 10 mA offset

  ASSERT_TRUE(driver_->set_output(0, false));
  ASSERT_TRUE(driver_->set_output(1, false));
  EXPECT_FALSE(facility_->source_state(1).output_on);
  EXPECT_FALSE(facility_->source_state(2).output_on);
  EXPECT_EQ(driver_->read_channel(1).value().output_on, std::optional<bool>(false));

  facility_->set_source_faults(1, InjectedFaults{.status_bits = 0x5});
  facility_->set_source_faults(2, InjectedFaults{.status_bits = 0x12345});
  EXPECT_EQ(driver_->read_channel(0).value().status, 0x5u);
  EXPECT_FALSE(driver_->read_channel(0).value().fault.empty());
  EXPECT_EQ(driver_->read_channel(1).value().status, 0x12345u);  // uint32, little word order
}

TEST_F(CoilSimModbusTcp, RefusedSetpointsAndInjectedExceptionsAreDeviceExceptions) {
  ASSERT_TRUE(driver_->connect());
  ASSERT_TRUE(driver_->set_current(0, 1.0));
  auto beyond = driver_->set_current(0, 7.0);  // the source range is 5 A
  ASSERT_FALSE(beyond);
  EXPECT_EQ(beyond.error().code, Errc::device_exception);
  EXPECT_DOUBLE_EQ(facility_->source_state(1).setpoint_A, 1.0);

  facility_->set_source_faults(2, InjectedFaults{.modbus_exception = 6});
  auto busy = driver_->read_channel(0);
  ASSERT_FALSE(busy);
  EXPECT_EQ(busy.error().code, Errc::device_exception);
  facility_->clear_faults();
  EXPECT_TRUE(driver_->read_channel(0));
}

TEST_F(CoilSimModbusTcp, FrozenReadbackReadsTheOldValue) {
  ASSERT_TRUE(driver_->connect());
  ASSERT_TRUE(driver_->set_current(0, 1.0));
  facility_->set_source_faults(1, InjectedFaults{.readback_frozen = true});
  ASSERT_TRUE(driver_->set_current(0, 2.0));
  EXPECT_NEAR(driver_->read_channel(0).value().setpoint_A, 1.0, 1e-12);
}

TEST_F(CoilSimModbusTcp, DisconnectIsReportedWithinTheTimeoutAndRecoversWithoutResending) {
  ASSERT_TRUE(driver_->connect());
  ASSERT_TRUE(driver_->set_current(0, 1.5));
  facility_->set_source_faults(1, InjectedFaults{.disconnected = true});
  std::this_thread::sleep_for(60ms);  // the server notices at its next poll (≤ 50 ms)
  const auto t0 = SteadyTime::now();
  auto lost = driver_->read_channel(0);
  EXPECT_LT(std::chrono::duration<double>(SteadyTime::now() - t0).count(), 0.5);
  ASSERT_FALSE(lost);
  EXPECT_FALSE(driver_->set_current(0, 3.0));

  facility_->clear_faults();
  ASSERT_TRUE(eventually([&] { return driver_->read_channel(0).ok(); }));
  EXPECT_GE(driver_->stats().reconnects, 1u);
  EXPECT_NEAR(facility_->source_state(1).setpoint_A, 1.5, 1e-12);  // nothing re-sent
}

// A reply that comes after its request timed out is not taken for a later request's: a pipelined
// exchange numbers its requests and skips the late replies. A stall holds the first exchange's
// replies past its timeout, so they come while the next exchange waits; they carry 1 A, and the
// next exchange wrote 2 A. With every request numbered 0 (libmodbus's raw send) it would read 1 A.
TEST(CoilSimModbusTcpPipelined, ALateReplyIsSkippedNotTakenForALaterRequests) {
  auto facility = realtime_facility();
  auto server = make_modbus_server("mb", modbus_settings(TcpEndpoint{"127.0.0.1", 0}), {1, 2},
                                   *facility);
  ModbusSettings client = modbus_settings(TcpEndpoint{"127.0.0.1", server->port()});
  client.pipeline = true;
  auto driver = make_current_source({"mb", CurrentSourceDriver::modbus_tcp, {1, 2}, client}, nullptr);
  ASSERT_TRUE(driver->connect());
  facility->set_source_faults(1, InjectedFaults{.stall_s = 0.15});
  const auto stalled_at = SteadyTime::now();
  auto late = driver->set_current_and_read(0, 1.0);
  ASSERT_FALSE(late);
  EXPECT_EQ(late.error().code, Errc::timeout);
  facility->clear_faults();
  auto own = driver->set_current_and_read(0, 2.0);
  // It ended after the stall (0.15 s, past the 0.1 s timeout): the late replies came during it.
  EXPECT_GE(SteadyTime::now() - stalled_at, 150ms);
  ASSERT_TRUE(own) << own.error().message;
  EXPECT_NEAR(own.value().setpoint_A, 2.0, 1e-12);
  EXPECT_NEAR(facility->source_state(1).setpoint_A, 2.0, 1e-12);
  for (int i = 0; i < 20; ++i) {
    auto again = driver->set_current_and_read(0, 0.1 * i);
    ASSERT_TRUE(again) << again.error().message;
    // Noise-free physics: the set-point comes back as exactly the int32 count written (1e-4 A).
    EXPECT_EQ(again.value().setpoint_A, std::round(0.1 * i / 1e-4) * 1e-4);
  }
}

TEST_F(CoilSimModbusTcp, MbpollReadsTheServedRegisters) {
  ASSERT_EQ(facility_->set_setpoint(1, 1.2345), SetpointOutcome::accepted);
  // Holding 0..1: the int32 big-endian set-point of channel 0, 12345 counts of 0.1 mA.
  const std::string out = run_command("mbpoll -m tcp -a 1 -r 1 -c 2 -t 4 -1 -o 1 -p " +
                                      std::to_string(server_->port()) + " 127.0.0.1 2>&1");
  EXPECT_NE(out.find("[1]: \t0"), std::string::npos) << out;
  EXPECT_NE(out.find("[2]: \t12345"), std::string::npos) << out;
  const std::string i32 = run_command("mbpoll -m tcp -a 1 -r 1 -c 1 -t 4:int -B -1 -o 1 -p " +
                                      std::to_string(server_->port()) + " 127.0.0.1 2>&1");
  EXPECT_NE(i32.find("[1]: \t12345"), std::string::npos) << i32;
}

// ---- Modbus RTU over a socat pty pair ---------------------------------------------------------

TEST(CoilSimModbusRtu, RealDriverOverAPtyPair) {
  coil::drivers::test::SocatPtyPair pty;
  auto facility = realtime_facility();
  auto server = make_modbus_server("rtu", modbus_settings(SerialLine{pty.a(), 38400, 'E', 8, 1}),
                                   {0, 1}, *facility);
  EXPECT_NE(server->describe().find("modbus-rtu on " + pty.a()), std::string::npos);
  ModbusSettings client = modbus_settings(SerialLine{pty.b(), 38400, 'E', 8, 1});
  client.response_timeout_s = 0.3;
  auto driver =
      make_current_source({"rtu", CurrentSourceDriver::modbus_rtu, {0, 1}, client}, nullptr);
  ASSERT_TRUE(driver->connect());
  ASSERT_TRUE(driver->set_current(0, -0.75));
  ASSERT_TRUE(driver->set_current(1, 3.25));
  EXPECT_NEAR(facility->source_state(0).setpoint_A, -0.75, 1e-12);
  EXPECT_DOUBLE_EQ(facility->source_state(1).setpoint_A, 3.25);
  auto a = driver->read_channel(0);
  ASSERT_TRUE(a) << a.error().message;
  EXPECT_NEAR(*a.value().measured_A, -0.75, 1e-6);

  facility->set_source_faults(0, InjectedFaults{.disconnected = true});
  auto silent = driver->read_channel(0);
  ASSERT_FALSE(silent);
  EXPECT_EQ(silent.error().code, Errc::timeout);
  facility->clear_faults();
  EXPECT_TRUE(eventually([&] { return driver->read_channel(1).ok(); }));
}

// ---- SCPI over TCP ----------------------------------------------------------------------------

ScpiSettings scpi_settings(std::uint16_t port) {
  ScpiSettings s;
  s.link = TcpEndpoint{"127.0.0.1", port};
  s.reply_timeout_s = 0.2;
  s.reconnect_min_s = 0.05;
  s.reconnect_max_s = 0.2;
  return s;
}

TEST(CoilSimScpi, KepcoLikeCommandsThroughTheRealDriver) {
  auto facility = realtime_facility();
  auto server = make_scpi_server("bop", scpi_settings(0), 2, *facility);
  auto driver = make_current_source(
      {"bop", CurrentSourceDriver::scpi_tcp, {2}, scpi_settings(server->port())}, nullptr);
  ASSERT_TRUE(driver->connect());
  ASSERT_TRUE(driver->set_current(0, 0.7512345));
  EXPECT_NEAR(facility->source_state(2).setpoint_A, 0.7512345, 1e-12);
  auto s = driver->read_channel(0);
  ASSERT_TRUE(s) << s.error().message;
  EXPECT_NEAR(s.value().setpoint_A, 0.7512345, 1e-9);
  EXPECT_NEAR(*s.value().measured_A, 0.7512345, 1e-9);
  EXPECT_EQ(s.value().output_on, std::optional<bool>(true));

  auto beyond = driver->set_current(0, 9.0);
  ASSERT_FALSE(beyond);
  EXPECT_EQ(beyond.error().code, Errc::device_exception);
  EXPECT_NE(beyond.error().message.find("-222"), std::string::npos) << beyond.error().message;

  ASSERT_TRUE(driver->set_output(0, false));
  EXPECT_FALSE(facility->source_state(2).output_on);

  facility->set_source_faults(2, InjectedFaults{.modbus_exception = 4});
  auto refused = driver->set_current(0, 1.0);
  ASSERT_FALSE(refused);
  EXPECT_NE(refused.error().message.find("-300"), std::string::npos) << refused.error().message;
  facility->clear_faults();

  facility->set_source_faults(2, InjectedFaults{.stall_s = 0.5});
  auto slow = driver->read_channel(0);
  ASSERT_FALSE(slow);
  EXPECT_EQ(slow.error().code, Errc::timeout);
  facility->clear_faults();
  EXPECT_TRUE(eventually([&] { return driver->read_channel(0).ok(); }));
}

TEST(CoilSimScpi, SerialInstrumentOverAPtyPair) {
  coil::drivers::test::SocatPtyPair pty;
  auto facility = realtime_facility();
  ScpiSettings s = scpi_settings(0);
  s.link = SerialLine{pty.a(), 19200, 'N', 8, 1};
  auto server = make_scpi_server("bop-serial", s, 1, *facility);
  EXPECT_NE(server->describe().find("scpi-serial on " + pty.a()), std::string::npos);
  s.link = SerialLine{pty.b(), 19200, 'N', 8, 1};
  auto driver =
      make_current_source({"bop-serial", CurrentSourceDriver::scpi_serial, {1}, s}, nullptr);
  ASSERT_TRUE(driver->connect());
  ASSERT_TRUE(driver->set_current(0, -1.125));
  EXPECT_DOUBLE_EQ(facility->source_state(1).setpoint_A, -1.125);
  EXPECT_NEAR(driver->read_channel(0).value().setpoint_A, -1.125, 1e-9);
  facility->set_source_faults(1, InjectedFaults{.disconnected = true});
  auto silent = driver->read_channel(0);
  ASSERT_FALSE(silent);
  EXPECT_EQ(silent.error().code, Errc::timeout);
}

// ---- Magnetometer line stream -----------------------------------------------------------------

LineMagnetometerSettings stream_settings(std::uint16_t port) {
  LineMagnetometerSettings s;
  s.link = TcpEndpoint{"127.0.0.1", port};
  s.separator = ";";
  s.columns.xyz = {1, 2, 3};
  s.columns.temperature = 4;
  s.columns.column_count = 6;
  s.columns.scale = {0.5, 1.0, 2.0};
  s.range_nT = 150000.0;
  s.reconnect_min_s = 0.05;
  s.reconnect_max_s = 0.2;
  return s;
}

TEST(CoilSimStream, LinesFollowTheSensorModelThroughTheRealDriver) {
  auto facility = realtime_facility();
  ASSERT_EQ(facility->set_setpoint(0, 0.5), SetpointOutcome::accepted);
  auto server = make_stream_server("fgm-dut", stream_settings(0), "fgm", *facility);
  auto driver = make_magnetometer(
      {"fgm-dut", MagnetometerDriver::stream_tcp, stream_settings(server->port())}, nullptr);
  ASSERT_TRUE(driver->connect());
  const Vec3 expected =
      facility->magnetometer_output_for_field("fgm", facility->field_at_centre_noise_free());
  for (int k = 0; k < 3; ++k) {
    auto s = driver->read_sample(500ms);
    ASSERT_TRUE(s) << s.error().message;
    EXPECT_EQ(s.value().quality, SampleQuality::valid);
    for (std::size_t i = 0; i < 3; ++i)
      EXPECT_NEAR(s.value().eu[i], expected[static_cast<int>(i)], 2e-6) << "axis " << i;
    ASSERT_TRUE(s.value().temperature_C);
    EXPECT_NEAR(*s.value().temperature_C, 23.5, 1e-9);
  }

  facility->set_magnetometer_faults("fgm", InjectedFaults{.overload = true});
  EXPECT_TRUE(eventually([&] {
    auto s = driver->read_sample(500ms);
    return s && s.value().quality == SampleQuality::overload;
  }));

  facility->set_magnetometer_faults("fgm", InjectedFaults{.disconnected = true});
  EXPECT_TRUE(eventually([&] { return !driver->read_sample(100ms).ok(); }));
  facility->clear_faults();
  EXPECT_TRUE(eventually([&] {
    auto s = driver->read_sample(200ms);
    return s && s.value().quality == SampleQuality::valid;
  }));
  EXPECT_GE(driver->stats().reconnects, 1u);
}

TEST(CoilSimStream, SerialStreamOverAPtyPair) {
  coil::drivers::test::SocatPtyPair pty;
  auto facility = realtime_facility();
  LineMagnetometerSettings s = stream_settings(0);
  s.link = SerialLine{pty.a(), 115200, 'N', 8, 1};
  auto server = make_stream_server("fgm-serial", s, "fgm", *facility);
  EXPECT_NE(server->describe().find("stream-serial magnetometer on " + pty.a()), std::string::npos);
  s.link = SerialLine{pty.b(), 115200, 'N', 8, 1};
  auto driver = make_magnetometer({"fgm-serial", MagnetometerDriver::stream_serial, s}, nullptr);
  ASSERT_TRUE(driver->connect());
  const Vec3 expected =
      facility->magnetometer_output_for_field("fgm", facility->field_at_centre_noise_free());
  auto sample = driver->read_sample(500ms);
  ASSERT_TRUE(sample) << sample.error().message;
  EXPECT_EQ(sample.value().quality, SampleQuality::valid);
  for (std::size_t i = 0; i < 3; ++i)
    EXPECT_NEAR(sample.value().eu[i], expected[static_cast<int>(i)], 2e-6);
}

TEST(CoilSimStream, ScpiQueryModeAnswersIdentifyAndQuery) {
  auto facility = realtime_facility();
  LineMagnetometerSettings s;
  s.link = TcpEndpoint{"127.0.0.1", 0};
  s.query = "MEAS:FIELD?";
  auto server = make_stream_server("ref", s, "fgm", *facility);
  EXPECT_NE(server->describe().find("scpi-tcp"), std::string::npos);
  s.link = TcpEndpoint{"127.0.0.1", server->port()};
  auto driver = make_magnetometer({"ref", MagnetometerDriver::scpi_tcp, s}, nullptr);
  ASSERT_TRUE(driver->connect());
  EXPECT_NE(driver->identity().find("MAG-SIM fgm"), std::string::npos) << driver->identity();
  const Vec3 expected =
      facility->magnetometer_output_for_field("fgm", facility->field_at_centre_noise_free());
  auto sample = driver->read_sample(500ms);
  ASSERT_TRUE(sample) << sample.error().message;
  for (std::size_t i = 0; i < 3; ++i)
    EXPECT_NEAR(sample.value().eu[i], expected[static_cast<int>(i)], 1e-6);
}

// ---- Backdoor and serve() ---------------------------------------------------------------------

TEST(CoilSimBackdoor, InjectsAndClearsFaultsAtRunTime) {
  auto facility = realtime_facility();
  auto door = make_backdoor({"127.0.0.1", 0}, *facility, {{"psu-yz", {1, 2}}}, {{"dut", "fgm"}});
  const auto port = door->port();
  EXPECT_EQ(drivers::test::exchange_line(port, R"({"source":0,"fault":{"disconnected":true}})"), R"({"ok":true})");
  EXPECT_TRUE(facility->source_faults(0).disconnected);
  EXPECT_EQ(drivers::test::exchange_line(port, R"({"source":"psu-yz","fault":{"stall_s":0.25,"status_bits":3}})"),
            R"({"ok":true})");
  EXPECT_DOUBLE_EQ(facility->source_faults(2).stall_s, 0.25);
  EXPECT_EQ(facility->source_faults(1).status_bits, 3u);
  EXPECT_EQ(drivers::test::exchange_line(port, R"({"magnetometer":"dut","fault":{"overload":true}})"), R"({"ok":true})");
  EXPECT_TRUE(facility->magnetometer_faults("fgm").overload);

  EXPECT_NE(drivers::test::exchange_line(port, R"({"source":7,"fault":{}})").find(R"("ok":false)"), std::string::npos);
  EXPECT_NE(drivers::test::exchange_line(port, R"({"source":0,"fault":{"melted":true}})").find("melted"),
            std::string::npos);
  EXPECT_NE(drivers::test::exchange_line(port, "not json").find(R"("ok":false)"), std::string::npos);

  ASSERT_EQ(facility->set_setpoint(1, 2.5), SetpointOutcome::accepted);
  const std::string state = drivers::test::exchange_line(port, R"({"get":"state"})");
  EXPECT_NE(state.find(R"("setpoint_A":2.5)"), std::string::npos) << state;
  EXPECT_NE(state.find("field_nT"), std::string::npos) << state;

  EXPECT_EQ(drivers::test::exchange_line(port, R"({"clear":true})"), R"({"ok":true})");
  EXPECT_FALSE(facility->source_faults(0).disconnected);
  EXPECT_FALSE(facility->magnetometer_faults("fgm").overload);
}

TEST(CoilSimScpi, CompoundMessagesAndTheErrorQueue) {
  auto facility = realtime_facility();
  auto server = make_scpi_server("bop", scpi_settings(0), 0, *facility);
  const auto port = server->port();
  EXPECT_EQ(drivers::test::exchange_line(port, "curr 1.5;:OUTP OFF;CURR?;OUTP?"), "+1.500000000E+00;0");
  EXPECT_FALSE(facility->source_state(0).output_on);
  EXPECT_EQ(drivers::test::exchange_line(port, "SYST:ERR?"), "0,\"No error\"");
  EXPECT_EQ(drivers::test::exchange_line(port, "CURR abc;BOGUS;SYST:ERR?;SYST:ERR?"),
            "-104,\"Data type error\";-113,\"Undefined header\"");
  EXPECT_EQ(drivers::test::exchange_line(port, "CURR 6;SYST:ERR?"), "-222,\"Data out of range\"");
  EXPECT_EQ(drivers::test::exchange_line(port, "*IDN?"), "COIL-SIM,BOP-SIM bop,0,1.0");
  ScpiSettings compound = scpi_settings(port);
  compound.commands.on_connect = "FUNC:MODE CURR;:VOLT 20";
  auto driver = make_current_source({"bop", CurrentSourceDriver::scpi_tcp, {0}, compound}, nullptr);
  EXPECT_TRUE(driver->connect());
}

TEST(CoilSimServe, ServesEveryNetworkedEntryAndSkipsTheRest) {
  auto facility = realtime_facility();
  const std::vector<CurrentSourceConfig> sources{
      {"mb", CurrentSourceDriver::modbus_tcp, {0, 1}, modbus_settings(TcpEndpoint{"127.0.0.1", 0})},
      {"bop", CurrentSourceDriver::scpi_tcp, {2}, scpi_settings(0)},
      {"sim", CurrentSourceDriver::simulated, {2}, SimulatedSourceSettings{}}};
  const std::vector<MagnetometerConfig> magnetometers{
      {"fgm", MagnetometerDriver::stream_tcp, stream_settings(0)},
      {"other", MagnetometerDriver::stream_tcp, stream_settings(0)},
      {"inproc", MagnetometerDriver::simulated, SimulatedMagnetometerSettings{"fgm"}}};
  ServedFacility served = serve(sources, magnetometers, *facility);
  ASSERT_EQ(served.servers.size(), 3u);
  EXPECT_EQ(served.skipped.size(), 3u);
  EXPECT_EQ(served.source_axes.at("mb"), (std::vector<int>{0, 1}));
  EXPECT_EQ(served.magnetometer_sensors.at("inproc"), "fgm");
  for (const auto& s : served.servers) EXPECT_NE(s->port(), 0);
}

}  // namespace
}  // namespace coil::drivers::sim::test
