// ModbusCurrentSource against real peers: a pymodbus server (TCP and RTU over a socat pty pair)
// read back from the server side, and an in-process libmodbus server for function codes,
// exceptions, stalls and thread isolation.
#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <functional>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>
#include <modbus.h>

#include "coil/drivers/modbus_codec.hpp"
#include "coil/drivers/modbus_current_source.hpp"
#include "peers.hpp"

namespace coil::drivers {
namespace {

using namespace std::chrono_literals;
using test::LibmodbusTcpServer;
using test::PymodbusServer;
using Clock = std::chrono::steady_clock;

RegisterSpec reg(int address, RegisterType type = RegisterType::int16,
                 WordOrder order = WordOrder::big, double scale = 0.001, double offset = 0.0,
                 RegisterTable table = RegisterTable::holding) {
  RegisterSpec s;
  s.table = table;
  s.address = address;
  s.type = type;
  s.word_order = order;
  s.scale = scale;
  s.offset = offset;
  return s;
}

ModbusSettings tcp_settings(std::uint16_t port, std::vector<ModbusChannel> channels) {
  ModbusSettings s;
  s.link = TcpEndpoint{"127.0.0.1", port};
  s.response_timeout_s = 0.1;
  s.retries = 1;
  s.reconnect_min_s = 0.2;
  s.reconnect_max_s = 1.0;
  s.channels = std::move(channels);
  return s;
}

ModbusSettings pipelined(ModbusSettings s) {
  s.pipeline = true;
  return s;
}

ModbusChannel channel(RegisterSpec setpoint) {
  ModbusChannel c;
  c.setpoint = setpoint;
  return c;
}

double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

// What the words of `value` must be, computed without the codec under test.
std::vector<std::uint16_t> expected_words(RegisterType type, WordOrder order, double counts) {
  std::uint32_t raw = 0;
  switch (type) {
    case RegisterType::int16: return {static_cast<std::uint16_t>(static_cast<std::int16_t>(counts))};
    case RegisterType::uint16: return {static_cast<std::uint16_t>(counts)};
    case RegisterType::int32: raw = static_cast<std::uint32_t>(static_cast<std::int32_t>(counts)); break;
    case RegisterType::uint32: raw = static_cast<std::uint32_t>(counts); break;
    case RegisterType::float32: {
      const float f = static_cast<float>(counts);
      std::memcpy(&raw, &f, 4);
      break;
    }
  }
  const auto hi = static_cast<std::uint16_t>(raw >> 16), lo = static_cast<std::uint16_t>(raw);
  return order == WordOrder::big ? std::vector<std::uint16_t>{hi, lo}
                                 : std::vector<std::uint16_t>{lo, hi};
}

// A peer that cannot start says which module is missing and which Debian package brings it, not
// just "is pymodbus installed?". With -S the interpreter sees only the modules linked into a
// directory of its own, so each import pymodbus' server makes is missing in turn, for real.
TEST(ModbusPymodbus, AMissingModuleIsNamedWithItsDebianPackage) {
  struct Case {
    std::vector<std::string> present;
    std::string missing, package;
  };
  const Case cases[] = {{{}, "pymodbus", "python3-pymodbus"},
                        {{"pymodbus"}, "serial", "python3-serial"},
                        {{"pymodbus", "serial"}, "serial_asyncio", "python3-serial-asyncio"}};
  const std::string dist_packages = "/usr/lib/python3/dist-packages/";
  for (const auto& c : cases) {
    SCOPED_TRACE("without " + c.missing);
    test::TempDir modules("coil-drivers-python-");
    for (const auto& m : c.present) {
      std::filesystem::create_directory_symlink(dist_packages + m, modules.path() + "/" + m);
    }
    std::string message;
    try {
      PymodbusServer::tcp(0, {"/usr/bin/env", "PYTHONPATH=" + modules.path(), "/usr/bin/python3",
                              "-S"});
    } catch (const std::runtime_error& e) {
      message = e.what();
    }
    EXPECT_NE(message.find("No module named '" + c.missing + "'"), std::string::npos) << message;
    EXPECT_NE(message.find("Debian package: " + c.package + ")"), std::string::npos) << message;
  }
}

TEST(ModbusPymodbus, EveryTypeAndWordOrderReadBackOnTheServer) {
  auto server = PymodbusServer::tcp();
  const RegisterType types[] = {RegisterType::int16, RegisterType::uint16, RegisterType::int32,
                                RegisterType::uint32, RegisterType::float32};
  std::vector<ModbusChannel> channels;
  int address = 100;
  for (auto t : types) {
    for (auto o : {WordOrder::big, WordOrder::little}) {
      channels.push_back(channel(reg(address, t, o, 0.001, 1.0)));
      address += 4;
    }
  }
  ModbusCurrentSource source("psu_all", tcp_settings(server.port(), channels));
  ASSERT_TRUE(source.connect());
  for (std::size_t c = 0; c < channels.size(); ++c) {
    const auto& sp = channels[c].setpoint;
    const double amps = 3.217;  // (3.217 − 1) / 0.001 = 2217 counts
    auto w = source.set_current(c, amps);
    ASSERT_TRUE(w) << w.error().message;
    const auto n = static_cast<int>(register_word_count(sp));
    EXPECT_EQ(server.get('h', sp.address, n), expected_words(sp.type, sp.word_order, 2217.0))
        << "channel " << c;
    auto st = source.read_channel(c);
    ASSERT_TRUE(st) << st.error().message;
    EXPECT_NEAR(st.value().setpoint_A, amps, 1e-9);
  }
  EXPECT_GE(source.stats().ok, 2 * channels.size());
  EXPECT_EQ(source.stats().errors, 0u);
}

// `setpoint` and a register of every other kind, at the addresses the pymodbus tests set: a
// float32 read-back (holding 2), an int32 measured current (input 10), an output coil (5) and
// status bits of `status` type (input 20).
ModbusChannel every_register(RegisterSpec setpoint, RegisterType status) {
  ModbusChannel ch = channel(setpoint);
  ch.readback = reg(2, RegisterType::float32, WordOrder::little, 1.0);
  ch.measured = reg(10, RegisterType::int32, WordOrder::big, 0.0001, 0.0, RegisterTable::input);
  ch.output = reg(5, RegisterType::uint16, WordOrder::big, 1.0, 0.0, RegisterTable::coil);
  ch.status = reg(20, status, WordOrder::big, 1.0, 0.0, RegisterTable::input);
  return ch;
}

TEST(ModbusPymodbus, ReadsWhatTheServerSetsAndNamesFaultBits) {
  auto server = PymodbusServer::tcp();
  ModbusChannel ch = every_register(reg(0, RegisterType::float32, WordOrder::little, 1.0),
                                    RegisterType::uint16);
  ch.status_fault_mask = 0x0005;
  ModbusCurrentSource source("psu_x", tcp_settings(server.port(), {ch}));
  ASSERT_TRUE(source.connect());

  server.set('h', 2, expected_words(RegisterType::float32, WordOrder::little, -1.25));
  server.set('i', 10, expected_words(RegisterType::int32, WordOrder::big, -12345.0));
  server.set('i', 20, {0x0006});
  auto st = source.read_channel(0);
  ASSERT_TRUE(st) << st.error().message;
  EXPECT_EQ(st.value().setpoint_A, -1.25);
  EXPECT_NEAR(*st.value().measured_A, -1.2345, 1e-12);
  EXPECT_FALSE(*st.value().output_on);
  EXPECT_EQ(st.value().status, 6u);
  EXPECT_EQ(st.value().fault, "status 0x0006: fault bit 2");

  ASSERT_TRUE(source.set_output(0, true));
  EXPECT_EQ(server.get('c', 5, 1), std::vector<std::uint16_t>{1});
  server.set('i', 20, {0x0002});  // not a fault bit under the mask
  st = source.read_channel(0);
  ASSERT_TRUE(st);
  EXPECT_TRUE(*st.value().output_on);
  EXPECT_TRUE(st.value().fault.empty());
}

// pymodbus (an asyncio server that reads requests as its buffer holds them) answers a pipelined
// exchange of every register kind in order.
TEST(ModbusPymodbus, APipelinedExchangeReadsEveryRegisterKind) {
  auto server = PymodbusServer::tcp();
  ModbusChannel ch = every_register(reg(0, RegisterType::int32, WordOrder::little, 0.0001),
                                    RegisterType::uint32);
  ModbusCurrentSource source("psu_x", pipelined(tcp_settings(server.port(), {ch})));
  ASSERT_TRUE(source.connect());
  server.set('h', 2, expected_words(RegisterType::float32, WordOrder::little, 3.5));
  server.set('i', 10, expected_words(RegisterType::int32, WordOrder::big, 34999.0));
  server.set('c', 5, {1});
  server.set('i', 20, {0x0001, 0x0004});
  auto st = source.set_current_and_read(0, -2.0);
  ASSERT_TRUE(st) << st.error().message;
  EXPECT_EQ(server.get('h', 0, 2), expected_words(RegisterType::int32, WordOrder::little, -20000.0));
  EXPECT_EQ(st.value().setpoint_A, 3.5);
  EXPECT_NEAR(*st.value().measured_A, 3.4999, 1e-12);
  EXPECT_TRUE(*st.value().output_on);
  EXPECT_EQ(st.value().status, 0x00010004u);
  for (int i = 0; i < 50; ++i) {
    auto again = source.read_channel(0);
    ASSERT_TRUE(again) << again.error().message;
    EXPECT_EQ(again.value().status, 0x00010004u);
  }
}

TEST(ModbusPymodbus, RtuOverSocatPtyPair) {
  test::SocatPtyPair pty;
  auto server = PymodbusServer::rtu(pty.a(), 115200);
  ModbusSettings s;
  s.link = SerialLine{pty.b(), 115200, 'N', 8, 1};
  s.response_timeout_s = 0.3;
  s.channels = {channel(reg(7, RegisterType::int32, WordOrder::little, 0.001))};
  ModbusCurrentSource source("psu_rtu", s);
  auto c = source.connect();
  ASSERT_TRUE(c) << c.error().message;
  ASSERT_TRUE(source.set_current(0, -2.5));
  EXPECT_EQ(server.get('h', 7, 2), expected_words(RegisterType::int32, WordOrder::little, -2500.0));
  auto st = source.read_channel(0);
  ASSERT_TRUE(st) << st.error().message;
  EXPECT_DOUBLE_EQ(st.value().setpoint_A, -2.5);
}

TEST(ModbusPymodbus, ServerKilledMidRunThenBackOffReconnectWithoutResend) {
  auto server = std::make_unique<PymodbusServer>(PymodbusServer::tcp());
  const std::uint16_t port = server->port();
  ModbusCurrentSource source("psu_k", tcp_settings(port, {channel(reg(0))}));
  ASSERT_TRUE(source.connect());
  ASSERT_TRUE(source.set_current(0, 1.5));
  EXPECT_EQ(server->get('h', 0, 1), std::vector<std::uint16_t>{1500});

  server->kill();
  auto t0 = Clock::now();
  auto r = source.read_channel(0);
  ASSERT_FALSE(r);
  EXPECT_LT(seconds_since(t0), 0.25) << "fault must be reported within the response timeout";
  EXPECT_TRUE(r.error().code == Errc::io_error || r.error().code == Errc::timeout)
      << r.error().message;
  EXPECT_FALSE(source.stats().connected);

  // Inside the back-off: fail fast, never block.
  t0 = Clock::now();
  r = source.read_channel(0);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::not_connected);
  EXPECT_LT(seconds_since(t0), 0.02);

  // The device comes back holding its own value; the driver must read it, not overwrite it.
  server = std::make_unique<PymodbusServer>(PymodbusServer::tcp(port));
  server->set('h', 0, {250});
  std::this_thread::sleep_for(250ms);
  r = source.read_channel(0);
  ASSERT_TRUE(r) << r.error().message;
  EXPECT_DOUBLE_EQ(r.value().setpoint_A, 0.25);
  EXPECT_EQ(source.stats().reconnects, 1u);
  EXPECT_TRUE(source.stats().connected);
  EXPECT_EQ(server->get('h', 0, 1), std::vector<std::uint16_t>{250}) << "stale set-point re-sent";
}

TEST(ModbusPymodbus, BackOffGrowsWhileTheServerStaysDown) {
  std::uint16_t port = 0;
  {
    auto server = PymodbusServer::tcp();
    port = server.port();
  }
  ModbusCurrentSource source("psu_down", tcp_settings(port, {channel(reg(0))}));
  auto c = source.connect();
  ASSERT_FALSE(c);
  // Attempts are due at 0.2 s, then +0.4 s, then +0.8 s: polling for 0.9 s makes 2 attempts.
  int attempts = 0;
  const auto t0 = Clock::now();
  while (seconds_since(t0) < 0.9) {
    auto r = source.read_channel(0);
    ASSERT_FALSE(r);
    ASSERT_EQ(r.error().code, Errc::not_connected);
    if (r.error().message.find("reconnect failed") != std::string::npos) ++attempts;
    std::this_thread::sleep_for(10ms);
  }
  EXPECT_EQ(attempts, 2);
  EXPECT_EQ(source.stats().reconnects, 0u);
}

TEST(ModbusLibmodbus, ThirtyTwoBitWritesAreOneFc16SixteenBitFc6CoilFc5) {
  LibmodbusTcpServer server;
  ModbusChannel a = channel(reg(10, RegisterType::float32, WordOrder::big, 1.0));
  ModbusChannel b = channel(reg(20, RegisterType::int32, WordOrder::little, 0.001));
  ModbusChannel c = channel(reg(30, RegisterType::int16));
  c.output = reg(3, RegisterType::uint16, WordOrder::big, 1.0, 0.0, RegisterTable::coil);
  ModbusCurrentSource source("psu_fc", tcp_settings(server.port(), {a, b, c}));
  ASSERT_TRUE(source.connect());
  server.reset_counts();
  ASSERT_TRUE(source.set_current(0, 2.5));
  ASSERT_TRUE(source.set_current(1, -1.0));
  EXPECT_EQ(server.function_count(MODBUS_FC_WRITE_MULTIPLE_REGISTERS), 2);
  EXPECT_EQ(server.function_count(MODBUS_FC_WRITE_SINGLE_REGISTER), 0);
  const std::uint16_t fw[2] = {server.holding(10), server.holding(11)};
  EXPECT_EQ(modbus_get_float_abcd(fw), 2.5f);
  EXPECT_EQ(server.holding(20), static_cast<std::uint16_t>(-1000));
  EXPECT_EQ(server.holding(21), 0xFFFF);
  ASSERT_TRUE(source.set_current(2, 0.5));
  EXPECT_EQ(server.function_count(MODBUS_FC_WRITE_SINGLE_REGISTER), 1);
  EXPECT_EQ(server.holding(30), 500);
  ASSERT_TRUE(source.set_output(2, true));
  EXPECT_EQ(server.function_count(MODBUS_FC_WRITE_SINGLE_COIL), 1);
  server.reset_counts();
  ASSERT_TRUE(source.read_channel(2));
  EXPECT_EQ(server.function_count(MODBUS_FC_READ_HOLDING_REGISTERS), 1);
  EXPECT_EQ(server.function_count(MODBUS_FC_READ_COILS), 1);
}

TEST(ModbusLibmodbus, ExceptionNamesDeviceRegisterAndCode) {
  LibmodbusTcpServer server;
  ModbusCurrentSource source("psu_exc", tcp_settings(server.port(), {channel(reg(40))}));
  ASSERT_TRUE(source.connect());
  server.set_exception(40, MODBUS_EXCEPTION_ILLEGAL_DATA_ADDRESS);
  auto r = source.set_current(0, 1.0);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::device_exception);
  const std::string& m = r.error().message;
  EXPECT_NE(m.find("psu_exc"), std::string::npos) << m;
  EXPECT_NE(m.find("register 40"), std::string::npos) << m;
  EXPECT_NE(m.find("exception 2"), std::string::npos) << m;
  EXPECT_NE(m.find("illegal data address"), std::string::npos) << m;
  // An exception is an answer: the link stays up and the next call works.
  server.set_exception(40, 0);
  EXPECT_TRUE(source.set_current(0, 1.0));
  EXPECT_EQ(source.stats().reconnects, 0u);
}

TEST(ModbusLibmodbus, TimeoutIsRetriedThenReported) {
  LibmodbusTcpServer server;
  ModbusCurrentSource source("psu_slow", tcp_settings(server.port(), {channel(reg(0))}));
  ASSERT_TRUE(source.connect());
  server.set_stall(true);
  const auto before = server.requests();
  const auto t0 = Clock::now();
  auto r = source.set_current(0, 1.0);
  const double took = seconds_since(t0);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::timeout);
  EXPECT_NE(r.error().message.find("psu_slow"), std::string::npos);
  EXPECT_EQ(server.requests() - before, 2u) << "one try plus retries=1";
  EXPECT_GT(took, 0.18);
  EXPECT_LT(took, 0.4);
  EXPECT_EQ(source.stats().errors, 2u);
  server.set_stall(false);
  EXPECT_TRUE(source.set_current(0, 1.0));
}

TEST(ModbusLibmodbus, ATimingOutDeviceDoesNotBlockAnother) {
  LibmodbusTcpServer slow_server, fast_server;
  ModbusCurrentSource slow("psu_slow", tcp_settings(slow_server.port(), {channel(reg(0))}));
  ModbusCurrentSource fast("psu_fast", tcp_settings(fast_server.port(), {channel(reg(0))}));
  ASSERT_TRUE(slow.connect());
  ASSERT_TRUE(fast.connect());
  slow_server.set_stall(true);
  std::atomic<bool> done{false};
  std::thread slow_thread([&] {
    for (int i = 0; i < 3; ++i) (void)slow.set_current(0, 1.0);
    done = true;
  });
  double worst = 0.0;
  int writes = 0;
  while (!done) {
    const auto t0 = Clock::now();
    ASSERT_TRUE(fast.set_current(0, 0.001 * (writes % 100)));
    worst = std::max(worst, seconds_since(t0));
    ++writes;
  }
  slow_thread.join();
  EXPECT_GT(writes, 50);
  EXPECT_LT(worst, 0.05) << "the fast device waited on the slow one";
  EXPECT_EQ(slow.stats().errors, 6u);
  EXPECT_EQ(fast.stats().errors, 0u);
}

// A set-point and its read-back as one pipelined exchange: a float32 set-point, its read-back, a
// status register and an output coil, against a libmodbus server (which leaves Nagle's algorithm
// on, so its second reply waits for our acknowledgement of the first).
ModbusChannel pipelined_channel() {
  ModbusChannel ch = channel(reg(10, RegisterType::float32, WordOrder::big, 1.0));
  ch.readback = reg(12, RegisterType::float32, WordOrder::big, 1.0);
  ch.output = reg(3, RegisterType::uint16, WordOrder::big, 1.0, 0.0, RegisterTable::coil);
  ch.status = reg(40, RegisterType::uint16, WordOrder::big, 1.0);
  ch.status_fault_mask = 0x0001;
  return ch;
}

TEST(ModbusLibmodbus, APipelinedSetPointAndItsReadBackAreOneExchange) {
  LibmodbusTcpServer server;
  ModbusCurrentSource source("psu_pipe", pipelined(tcp_settings(server.port(), {pipelined_channel()})));
  ASSERT_TRUE(source.connect());
  const std::vector<std::uint16_t> readback = expected_words(RegisterType::float32, WordOrder::big, -0.75);
  server.set_holding(12, readback[0]);
  server.set_holding(13, readback[1]);
  server.set_holding(40, 0x0003);
  server.reset_counts();
  const std::uint64_t ok_before = source.stats().ok;
  auto st = source.set_current_and_read(0, 2.5);
  ASSERT_TRUE(st) << st.error().message;
  const std::uint16_t written[2] = {server.holding(10), server.holding(11)};
  EXPECT_EQ(modbus_get_float_abcd(written), 2.5f);
  EXPECT_EQ(st.value().setpoint_A, -0.75);
  EXPECT_EQ(st.value().status, 3u);
  EXPECT_EQ(st.value().fault, "status 0x0003: fault bit 0");
  EXPECT_FALSE(*st.value().output_on);
  EXPECT_EQ(server.function_count(MODBUS_FC_WRITE_MULTIPLE_REGISTERS), 1);
  EXPECT_EQ(server.function_count(MODBUS_FC_READ_HOLDING_REGISTERS), 2);
  EXPECT_EQ(server.function_count(MODBUS_FC_READ_COILS), 1);
  // One exchange is one transaction in the statistics, as a single read or write is.
  EXPECT_EQ(source.stats().ok - ok_before, 1u);
  EXPECT_EQ(source.stats().errors, 0u);

  // Every request of the exchange is out before a reply comes: a server that reads requests but
  // answers none sees all four, per attempt (retries = 1), where one transaction at a time would
  // show it one.
  server.set_stall(true);
  const auto before = server.requests();
  auto stalled = source.set_current_and_read(0, 1.0);
  ASSERT_FALSE(stalled);
  EXPECT_EQ(stalled.error().code, Errc::timeout);
  EXPECT_NE(stalled.error().message.find("write holding register 10"), std::string::npos)
      << stalled.error().message;
  EXPECT_EQ(server.requests() - before, 8u);
  // Nothing of the stalled exchanges is taken for the next one.
  server.set_stall(false);
  st = source.set_current_and_read(0, 1.5);
  ASSERT_TRUE(st) << st.error().message;
  EXPECT_EQ(st.value().setpoint_A, -0.75);
  EXPECT_EQ(server.holding(10), expected_words(RegisterType::float32, WordOrder::big, 1.5)[0]);
}

TEST(ModbusLibmodbus, AWriteRefusedInAPipelineStillTakesTheRepliesBehindIt) {
  LibmodbusTcpServer server;
  ModbusCurrentSource source("psu_pipe", pipelined(tcp_settings(server.port(), {pipelined_channel()})));
  ASSERT_TRUE(source.connect());
  server.set_exception(10, MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE);
  auto r = source.set_current_and_read(0, 2.5);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::device_exception);
  EXPECT_NE(r.error().message.find("psu_pipe: write holding register 10: Modbus exception 3 "
                                   "(illegal data value)"),
            std::string::npos)
      << r.error().message;
  // The three read replies behind the refusal were taken: the next exchange reads its own.
  server.set_exception(10, 0);
  server.set_holding(40, 0x0000);
  auto st = source.set_current_and_read(0, 2.5);
  ASSERT_TRUE(st) << st.error().message;
  EXPECT_EQ(st.value().status, 0u);
  EXPECT_TRUE(st.value().fault.empty());
  EXPECT_EQ(source.stats().reconnects, 0u);
  // A refused read names its own register.
  server.set_exception(40, MODBUS_EXCEPTION_ILLEGAL_DATA_ADDRESS);
  r = source.set_current_and_read(0, 2.0);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("read holding register 40: Modbus exception 2"),
            std::string::npos)
      << r.error().message;
}

// What a conforming server does not send, from the libmodbus server with its replies reshaped:
// the replies of a pipelined exchange together behind a late one, a frame that is not Modbus TCP,
// and a frame cut short by a closed link.
TEST(ModbusReshaped, RepliesThatComeTogetherAreTakenInTurnAndALateOneAheadIsSkipped) {
  LibmodbusTcpServer server;
  const std::vector<std::uint16_t> readback = expected_words(RegisterType::float32, WordOrder::big, -0.75);
  server.set_holding(12, readback[0]);
  server.set_holding(13, readback[1]);
  server.set_holding(40, 0x0001);
  ModbusCurrentSource source("psu_pipe", pipelined(tcp_settings(server.port(), {pipelined_channel()})));
  ASSERT_TRUE(source.connect());
  server.set_reshape([](std::vector<std::uint8_t> replies) {
    // The first reply again, as the answer to the request before it: one write, five frames.
    const std::size_t first = 6u + ((replies[4] << 8) | replies[5]);
    std::vector<std::uint8_t> late(replies.begin(), replies.begin() + static_cast<std::ptrdiff_t>(first));
    const auto transaction = static_cast<std::uint16_t>(((late[0] << 8) | late[1]) - 1);
    late[0] = static_cast<std::uint8_t>(transaction >> 8);
    late[1] = static_cast<std::uint8_t>(transaction);
    late.insert(late.end(), replies.begin(), replies.end());
    return LibmodbusTcpServer::Reply{std::move(late)};
  });
  for (double amps : {2.5, -1.25}) {
    auto st = source.set_current_and_read(0, amps);
    ASSERT_TRUE(st) << st.error().message;
    EXPECT_EQ(st.value().setpoint_A, -0.75);
    EXPECT_EQ(st.value().fault, "status 0x0001: fault bit 0");
    EXPECT_FALSE(*st.value().output_on);
  }
  EXPECT_EQ(source.stats().errors, 0u);
}

TEST(ModbusReshaped, AFrameThatIsNotModbusTcpIsAProtocolErrorAndTheNextExchangeStartsClean) {
  LibmodbusTcpServer server;
  ModbusCurrentSource source("psu_pipe", pipelined(tcp_settings(server.port(), {pipelined_channel()})));
  ASSERT_TRUE(source.connect());
  server.set_reshape([](std::vector<std::uint8_t> replies) {
    replies[3] = 0x01;  // protocol id 1
    return LibmodbusTcpServer::Reply{std::move(replies)};
  });
  auto r = source.set_current_and_read(0, 2.5);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::protocol_error);
  EXPECT_NE(r.error().message.find("psu_pipe: write holding register 10: malformed reply"), std::string::npos)
      << r.error().message;
  server.set_reshape(nullptr);
  auto st = source.set_current_and_read(0, 1.5);
  ASSERT_TRUE(st) << st.error().message;
  EXPECT_EQ(st.value().setpoint_A, 0.0);
  EXPECT_EQ(source.stats().reconnects, 0u);
}

TEST(ModbusReshaped, AFrameCutShortByAClosedLinkIsAnIoErrorAndTheLinkIsLost) {
  LibmodbusTcpServer server;
  ModbusCurrentSource source("psu_pipe", pipelined(tcp_settings(server.port(), {pipelined_channel()})));
  ASSERT_TRUE(source.connect());
  server.set_reshape([](std::vector<std::uint8_t> replies) {
    replies.resize(9);  // the header and the first bytes of the write's reply
    return LibmodbusTcpServer::Reply{std::move(replies), true};
  });
  auto r = source.set_current_and_read(0, 2.5);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::io_error);
  EXPECT_NE(r.error().message.find("psu_pipe: write holding register 10: "), std::string::npos)
      << r.error().message;
  EXPECT_FALSE(source.stats().connected);
}

// The one-at-a-time link (pipeline off, the default) frames its own requests too: a reply is
// taken only by its transaction id, from the unit asked, in a Modbus TCP frame.
TEST(ModbusOneAtATime, RepliesToRequestsThatTimedOutAreSkippedWhenTheDeviceResumes) {
  LibmodbusTcpServer server;
  ModbusSettings settings = tcp_settings(server.port(), {channel(reg(40))});
  settings.retries = 3;  // 0.1 s each: the third try outlasts the 0.25 s stall
  ModbusCurrentSource source("psu_late", settings);
  ASSERT_TRUE(source.connect());
  server.delay_next(250ms);
  auto r = source.set_current(0, 1.234);
  ASSERT_TRUE(r) << r.error().message;
  // The replies to the tries that timed out came first, and were not taken for the last one's.
  EXPECT_EQ(server.holding(40), 1234);
  EXPECT_EQ(source.stats().errors, 2u) << source.stats().last_error;
  auto st = source.read_channel(0);
  ASSERT_TRUE(st) << st.error().message;
  EXPECT_DOUBLE_EQ(st.value().setpoint_A, 1.234);
}

// A late reply ahead of the right one, in the same read: skipped, on every exchange.
TEST(ModbusOneAtATime, ALateReplyAheadOfTheRightOneIsSkipped) {
  LibmodbusTcpServer server;
  server.set_holding(40, 777);
  ModbusCurrentSource source("psu_late", tcp_settings(server.port(), {channel(reg(40))}));
  ASSERT_TRUE(source.connect());
  server.set_reshape([](std::vector<std::uint8_t> reply) {
    std::vector<std::uint8_t> late = reply;
    const auto transaction = static_cast<std::uint16_t>(((late[0] << 8) | late[1]) - 1);
    late[0] = static_cast<std::uint8_t>(transaction >> 8);
    late[1] = static_cast<std::uint8_t>(transaction);
    late[late.size() - 1] ^= 0x55;  // another value: taking it would show
    late.insert(late.end(), reply.begin(), reply.end());
    return LibmodbusTcpServer::Reply{std::move(late)};
  });
  for (int i = 0; i < 3; ++i) {
    auto st = source.read_channel(0);
    ASSERT_TRUE(st) << st.error().message;
    EXPECT_DOUBLE_EQ(st.value().setpoint_A, 0.777);
  }
  EXPECT_EQ(source.stats().errors, 0u);
}

struct BadFrame {
  const char* what;
  std::function<void(std::vector<std::uint8_t>&)> spoil;
  const char* message;
};

class ModbusOneAtATimeBadFrame : public ::testing::TestWithParam<BadFrame> {};

TEST_P(ModbusOneAtATimeBadFrame, IsAProtocolErrorAndTheNextExchangeStartsClean) {
  LibmodbusTcpServer server;
  server.set_holding(40, 500);
  ModbusCurrentSource source("psu_bad", tcp_settings(server.port(), {channel(reg(40))}));
  ASSERT_TRUE(source.connect());
  server.set_reshape([&](std::vector<std::uint8_t> reply) {
    GetParam().spoil(reply);
    return LibmodbusTcpServer::Reply{std::move(reply)};
  });
  const auto t0 = Clock::now();
  auto r = source.read_channel(0);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::protocol_error) << r.error().message;
  EXPECT_NE(r.error().message.find(GetParam().message), std::string::npos) << r.error().message;
  // Judged on the frame itself, not after waiting out the response timeout for bytes that
  // a length of 65535 promises.
  EXPECT_LT(seconds_since(t0), 0.09);
  server.set_reshape(nullptr);
  auto st = source.read_channel(0);
  ASSERT_TRUE(st) << st.error().message;
  EXPECT_DOUBLE_EQ(st.value().setpoint_A, 0.5);
}

INSTANTIATE_TEST_SUITE_P(
    Replies, ModbusOneAtATimeBadFrame,
    ::testing::Values(
        BadFrame{"WrongUnit", [](std::vector<std::uint8_t>& f) { f[6] = 7; },
                 "psu_bad: read holding register 40: reply from the wrong unit"},
        BadFrame{"ProtocolId7", [](std::vector<std::uint8_t>& f) { f[3] = 7; },
                 "psu_bad: read holding register 40: malformed reply"},
        BadFrame{"Length65535OnAShortFrame",
                 [](std::vector<std::uint8_t>& f) { f[4] = 0xFF, f[5] = 0xFF; },
                 "psu_bad: read holding register 40: malformed reply"}),
    [](const ::testing::TestParamInfo<BadFrame>& info) { return std::string(info.param.what); });

TEST(ModbusCurrentSource, AFloatRegisterHoldingNanOrInfIsADeviceFaultNamingTheRegister) {
  LibmodbusTcpServer server;
  ModbusChannel ch = channel(reg(10, RegisterType::float32, WordOrder::big, 1.0));
  ch.measured = reg(100, RegisterType::float32, WordOrder::big, 1.0, 0.0, RegisterTable::holding);
  ModbusCurrentSource source("psu_nan", tcp_settings(server.port(), {ch}));
  ASSERT_TRUE(source.connect());
  for (double bad : {std::nan(""), HUGE_VAL}) {
    const std::vector<std::uint16_t> words = expected_words(RegisterType::float32, WordOrder::big, bad);
    server.set_holding(100, words[0]);
    server.set_holding(101, words[1]);
    auto r = source.read_channel(0);
    ASSERT_FALSE(r) << *r.value().measured_A;
    EXPECT_EQ(r.error().code, Errc::device_fault);
    EXPECT_NE(r.error().message.find("psu_nan: holding register 100: not a finite current ("),
              std::string::npos)
        << r.error().message;
  }
}

TEST(ModbusCurrentSource, QuantisesToWhatItsSetPointRegisterCarries) {
  ModbusChannel milli = channel(reg(10, RegisterType::int16, WordOrder::big, 0.001));
  ModbusChannel offset = channel(reg(20, RegisterType::uint16, WordOrder::big, 0.0005, -10.0));
  ModbusChannel single = channel(reg(30, RegisterType::float32, WordOrder::big, 1.0));
  ModbusCurrentSource source("psu_q", tcp_settings(1, {milli, offset, single}));
  EXPECT_DOUBLE_EQ(source.quantise(0, -0.248159), -0.248);
  EXPECT_DOUBLE_EQ(source.resolution_A(0), 0.001);
  // (x − offset)/scale = 19 503.4 counts → 19 503 → 19 503·0.0005 − 10
  EXPECT_DOUBLE_EQ(source.quantise(1, -0.2483), 19503 * 0.0005 - 10.0);
  EXPECT_DOUBLE_EQ(source.resolution_A(1), 0.0005);
  EXPECT_EQ(source.quantise(2, 0.1), static_cast<double>(0.1f));
  EXPECT_EQ(source.resolution_A(2), 0.0);
  EXPECT_EQ(source.quantise(0, 40.0), 40.0) << "beyond int16: the write refuses it";
}

TEST(ModbusCurrentSource, RejectsUnusableMapsAndChannels) {
  ModbusChannel bad = channel(reg(0));
  bad.setpoint.table = RegisterTable::input;
  EXPECT_THROW(ModbusCurrentSource("p", tcp_settings(1, {bad})), std::invalid_argument);
  EXPECT_THROW(ModbusCurrentSource("p", tcp_settings(1, {})), std::invalid_argument);
  ModbusCurrentSource source("p", tcp_settings(1, {channel(reg(0))}));
  auto r = source.set_current(0, 1.0);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, Errc::not_connected);  // connect() never called
  EXPECT_EQ(source.set_current(3, 1.0).error().code, Errc::invalid_argument);
}

}  // namespace
}  // namespace coil::drivers
