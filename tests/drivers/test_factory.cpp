// The driver factory: names, the implementation each name selects, and refused configs.
#include <stdexcept>

#include <gtest/gtest.h>

#include "coil/drivers/factory.hpp"

namespace coil::drivers {
namespace {

TEST(DriverFactory, PublicDriverNames) {
  const auto cs = current_source_driver_names();
  EXPECT_EQ(std::vector<std::string_view>(cs.begin(), cs.end()),
            (std::vector<std::string_view>{"simulated", "modbus-tcp", "modbus-rtu", "scpi-serial",
                                           "scpi-tcp"}));
  const auto mg = magnetometer_driver_names();
  EXPECT_EQ(std::vector<std::string_view>(mg.begin(), mg.end()),
            (std::vector<std::string_view>{"simulated", "stream-serial", "stream-tcp",
                                           "scpi-serial", "scpi-tcp"}));
}

TEST(DriverFactory, BuildsRealDriversWithoutIo) {
  ModbusSettings m;
  m.link = TcpEndpoint{"127.0.0.1", 1502};
  m.channels.resize(3);
  auto modbus = make_current_source({"psu", "modbus-tcp", {0, 1, 2}, m}, nullptr);
  ASSERT_TRUE(modbus);
  EXPECT_EQ(modbus->name(), "psu");
  EXPECT_EQ(modbus->channel_count(), 3u);
  m.link = SerialLine{"/dev/ttyUSB7"};
  EXPECT_TRUE(make_current_source({"psu", "modbus-rtu", {0}, m}, nullptr));

  ScpiSettings s;
  s.link = SerialLine{"/dev/ttyS9"};
  EXPECT_EQ(make_current_source({"bop", "scpi-serial", {0}, s}, nullptr)->channel_count(), 1u);

  LineMagnetometerSettings l;
  l.link = TcpEndpoint{"127.0.0.1", 4001};
  EXPECT_TRUE(make_magnetometer({"mag", "stream-tcp", l}, nullptr));
  l.query = "FETC?";
  EXPECT_TRUE(make_magnetometer({"mag", "scpi-tcp", l}, nullptr));
}

TEST(DriverFactory, RefusesMismatchedOrUnknownConfigs) {
  ModbusSettings m;
  m.link = SerialLine{"/dev/ttyUSB0"};
  m.channels.resize(1);
  EXPECT_THROW(make_current_source({"psu", "modbus-tcp", {0}, m}, nullptr), std::invalid_argument);
  EXPECT_THROW(make_current_source({"psu", "scpi-serial", {0}, m}, nullptr), std::invalid_argument);
  EXPECT_THROW(make_current_source({"psu", "modbus", {0}, m}, nullptr), std::invalid_argument);
  EXPECT_THROW(make_current_source({"psu", "simulated", {0}, SimulatedSourceSettings{{0}}}, nullptr),
               std::invalid_argument);
  LineMagnetometerSettings l;
  l.link = TcpEndpoint{"127.0.0.1", 4001};
  EXPECT_THROW(make_magnetometer({"mag", "scpi-tcp", l}, nullptr), std::invalid_argument);
  EXPECT_THROW(make_magnetometer({"mag", "stream-serial", l}, nullptr), std::invalid_argument);
  EXPECT_THROW(make_magnetometer({"mag", "simulated", SimulatedMagnetometerSettings{"x"}}, nullptr),
               std::invalid_argument);
  EXPECT_THROW(make_magnetometer({"mag", "fluxgate", l}, nullptr), std::invalid_argument);
}

TEST(DriverFactory, ErrorAndQualityNames) {
  EXPECT_EQ(to_string(Errc::timeout), "timeout");
  EXPECT_EQ(to_string(Errc::not_connected), "not_connected");
  EXPECT_EQ(to_string(Errc::device_exception), "device_exception");
  EXPECT_EQ(to_string(Errc::out_of_range), "out_of_range");
  EXPECT_EQ(to_string(SampleQuality::valid), "valid");
  EXPECT_EQ(to_string(SampleQuality::invalid), "invalid");
  EXPECT_EQ(to_string(SampleQuality::overload), "overload");
}

}  // namespace
}  // namespace coil::drivers
