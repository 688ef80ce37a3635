// The driver factory: the name table, the implementation each driver selects, refused configs.
#include <stdexcept>
#include <string_view>
#include <vector>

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

TEST(DriverFactory, EveryNameSelectsTheDriverThatCarriesIt) {
  for (std::string_view name : current_source_driver_names()) {
    const auto driver = find_current_source_driver(name);
    ASSERT_TRUE(driver) << name;
    EXPECT_EQ(to_string(*driver), name);
    EXPECT_EQ(kind_of(*driver).driver, *driver);
  }
  for (std::string_view name : magnetometer_driver_names()) {
    const auto driver = find_magnetometer_driver(name);
    ASSERT_TRUE(driver) << name;
    EXPECT_EQ(to_string(*driver), name);
    EXPECT_EQ(kind_of(*driver).driver, *driver);
  }
  EXPECT_FALSE(find_current_source_driver("modbus"));
  EXPECT_FALSE(find_current_source_driver("Modbus-TCP"));
  EXPECT_FALSE(find_magnetometer_driver("fluxgate"));
  EXPECT_FALSE(find_magnetometer_driver("modbus-tcp"));
}

TEST(DriverFactory, KindsNameProtocolAndLink) {
  const auto& rtu = kind_of(CurrentSourceDriver::modbus_rtu);
  EXPECT_EQ(rtu.protocol, SourceProtocol::modbus);
  EXPECT_EQ(rtu.transport, Transport::serial);
  const auto& scpi = kind_of(CurrentSourceDriver::scpi_tcp);
  EXPECT_EQ(scpi.protocol, SourceProtocol::scpi);
  EXPECT_EQ(scpi.transport, Transport::tcp);
  EXPECT_EQ(kind_of(CurrentSourceDriver::simulated).transport, Transport::in_process);
  const auto& stream = kind_of(MagnetometerDriver::stream_serial);
  EXPECT_EQ(stream.protocol, MagnetometerProtocol::line_stream);
  EXPECT_EQ(stream.transport, Transport::serial);
  EXPECT_EQ(kind_of(MagnetometerDriver::scpi_tcp).protocol, MagnetometerProtocol::scpi);
}

TEST(DriverFactory, BuildsRealDriversWithoutIo) {
  ModbusSettings m;
  m.link = TcpEndpoint{"127.0.0.1", 1502};
  m.channels.resize(3);
  auto modbus =
      make_current_source({"psu", CurrentSourceDriver::modbus_tcp, {0, 1, 2}, m}, nullptr);
  ASSERT_TRUE(modbus);
  EXPECT_EQ(modbus->name(), "psu");
  EXPECT_EQ(modbus->channel_count(), 3u);
  m.link = SerialLine{"/dev/ttyUSB7"};
  EXPECT_TRUE(make_current_source({"psu", CurrentSourceDriver::modbus_rtu, {0}, m}, nullptr));

  ScpiSettings s;
  s.link = SerialLine{"/dev/ttyS9"};
  EXPECT_EQ(make_current_source({"bop", CurrentSourceDriver::scpi_serial, {0}, s}, nullptr)
                ->channel_count(),
            1u);

  LineMagnetometerSettings l;
  l.link = TcpEndpoint{"127.0.0.1", 4001};
  EXPECT_TRUE(make_magnetometer({"mag", MagnetometerDriver::stream_tcp, l}, nullptr));
  l.query = "FETC?";
  EXPECT_TRUE(make_magnetometer({"mag", MagnetometerDriver::scpi_tcp, l}, nullptr));
}

TEST(DriverFactory, RefusesSettingsOrLinksThatDoNotMatchTheDriver) {
  ModbusSettings m;
  m.link = SerialLine{"/dev/ttyUSB0"};
  m.channels.resize(1);
  EXPECT_THROW(make_current_source({"psu", CurrentSourceDriver::modbus_tcp, {0}, m}, nullptr),
               std::invalid_argument);
  EXPECT_THROW(make_current_source({"psu", CurrentSourceDriver::scpi_serial, {0}, m}, nullptr),
               std::invalid_argument);
  EXPECT_THROW(
      make_current_source(
          {"psu", CurrentSourceDriver::simulated, {0}, SimulatedSourceSettings{{0}}}, nullptr),
      std::invalid_argument);
  LineMagnetometerSettings l;
  l.link = TcpEndpoint{"127.0.0.1", 4001};
  EXPECT_THROW(make_magnetometer({"mag", MagnetometerDriver::scpi_tcp, l}, nullptr),
               std::invalid_argument);
  EXPECT_THROW(make_magnetometer({"mag", MagnetometerDriver::stream_serial, l}, nullptr),
               std::invalid_argument);
  EXPECT_THROW(
      make_magnetometer({"mag", MagnetometerDriver::simulated, SimulatedMagnetometerSettings{"x"}},
                        nullptr),
      std::invalid_argument);
  EXPECT_THROW(make_magnetometer({"mag", MagnetometerDriver::simulated, l}, nullptr),
               std::invalid_argument);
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
