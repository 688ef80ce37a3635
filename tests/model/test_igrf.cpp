// Tests of the IGRF synthesis: the published IGRF-14 test values, the decimal year, the table
// parser and the field conventions on hand-made tables.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <string>
#include <vector>

#include "coil/model/igrf.hpp"
#include "model_test_util.hpp"

namespace coil::model {
namespace {

using ::testing::HasSubstr;
using testing::kDeg;
using testing::kInf;
using testing::kNaN;
using testing::model_error_message;
using testing::vec_near;

// The rows of /work/shared/data/igrf14-test-values.md (geodetic WGS84, X north, Y east,
// Z down, nT): "expected" from the NOAA NCEI calculator via the named test files, "computed"
// from an independent numpy synthesis of igrf14coeffs.txt.
struct IgrfTestRow {
  const char* name;
  double decimal_year;
  double lat_deg, lon_deg, height_km;
  Vec3 expected, computed;
  bool expected_has_source;
};

// UTC midnights of the rows' dates, s since 1970.
constexpr double k20240101_s = 1704067200.0;
constexpr double k20210201_s = 1612137600.0;
constexpr double k20260601_s = 1780272000.0;
constexpr double k20100101_s = 1262304000.0;

std::vector<IgrfTestRow> igrf_test_rows() {
  return {
      {"1 Sao Paulo 2024-01-01", decimal_year(k20240101_s), -23.5, -43.7, 0.700,
       Vec3(15700.2, -6573.2, -15568.5), Vec3(15700.19, -6573.19, -15568.46), true},
      {"2 Addis Ababa 2021-02-01", decimal_year(k20210201_s), 9.0, 38.7, 2.355,
       Vec3(35605.6, 1421.6, 1788.7), Vec3(35605.61, 1421.63, 1788.69), true},
      {"3 Ulaanbaatar 2026-06-01", decimal_year(k20260601_s), 47.9, 106.9, 1.300,
       Vec3(21568.1, -2104.8, 55327.5), Vec3(21568.05, -2104.83, 55327.49), true},
      // Row 4's "expected" names no source and is 0.2 nT off an independent synthesis.
      {"4 pyIGRF ref0 2025.03288", 2025.03288, 0.0, 0.0, 500.0, Vec3(21550.0, -1684.8, -10816.4),
       Vec3(21550.20, -1684.76, -10816.51), false},
      {"5 ppigrf DGRF 2010-01-01", decimal_year(k20100101_s), 45.0, 10.0, 5.0,
       Vec3(22667.0, 663.6, 41121.2), Vec3(22666.96, 663.58, 41121.18), true},
  };
}

TEST(IgrfTest, Igrf14MatchesThePublishedTestValues) {
  const Igrf& igrf = Igrf::igrf14();
  for (const IgrfTestRow& row : igrf_test_rows()) {
    SCOPED_TRACE(row.name);
    const Vec3 b = igrf.field_geodetic(row.decimal_year, row.lat_deg, row.lon_deg, row.height_km);
    // "Computed" is given to 0.01 nT; "expected" is the calculators' 0.1 nT rounding.
    EXPECT_TRUE(vec_near(b, row.computed, 0.01));
    if (row.expected_has_source) {
      EXPECT_TRUE(vec_near(b, row.expected, 0.1));
    }
  }
}

TEST(IgrfTest, Igrf14Span) {
  const Igrf& igrf = Igrf::igrf14();
  EXPECT_EQ(igrf.first_year(), 1900.0);
  EXPECT_EQ(igrf.last_year(), 2030.0);
  EXPECT_EQ(igrf.max_degree(), 13);
  EXPECT_EQ(&igrf, &Igrf::igrf14());
}

TEST(IgrfTest, DecimalYearOfTheRowsDates) {
  EXPECT_DOUBLE_EQ(decimal_year(k20240101_s), 2024.0);
  EXPECT_DOUBLE_EQ(decimal_year(k20210201_s), 2021.0 + 31.0 / 365.0);
  EXPECT_NEAR(decimal_year(k20210201_s), 2021.0849, 5e-5);
  EXPECT_DOUBLE_EQ(decimal_year(k20260601_s), 2026.0 + 151.0 / 365.0);
  EXPECT_NEAR(decimal_year(k20260601_s), 2026.4137, 5e-5);
  EXPECT_DOUBLE_EQ(decimal_year(k20100101_s), 2010.0);
  EXPECT_DOUBLE_EQ(decimal_year(0.0), 1970.0);
}

TEST(IgrfTest, DecimalYearCountsTheFractionOfTheDayAndLeapYears) {
  // 2024-07-02T12:00:00Z: day 184 of the 366 of 2024, half gone.
  EXPECT_DOUBLE_EQ(decimal_year(1719921600.0), 2024.0 + 183.5 / 366.0);
  // The last second of 2023 and of 1969 (before the Unix epoch).
  EXPECT_DOUBLE_EQ(decimal_year(k20240101_s - 1.0), 2023.0 + (365.0 - 1.0 / 86400.0) / 365.0);
  EXPECT_DOUBLE_EQ(decimal_year(-1.0), 1969.0 + (365.0 - 1.0 / 86400.0) / 365.0);
  for (double bad : {kNaN, kInf, -kInf, 1e300}) {
    EXPECT_THROW(decimal_year(bad), ModelError) << bad;
  }
}

TEST(IgrfTest, RefusesYearsOutsideTheModel) {
  const Igrf& igrf = Igrf::igrf14();
  EXPECT_NO_THROW(igrf.field_geodetic(1900.0, 10.0, 20.0, 0.0));
  EXPECT_NO_THROW(igrf.field_geodetic(2030.0, 10.0, 20.0, 0.0));
  EXPECT_THAT(model_error_message([&] { igrf.field_geodetic(2030.01, 10.0, 20.0, 0.0); }),
              HasSubstr("year 2030.01 is outside the model's span [1900, 2030]"));
  EXPECT_THROW(igrf.field_geodetic(1899.99, 10.0, 20.0, 0.0), ModelError);
  EXPECT_THROW(igrf.field_ecef(kNaN, Vec3(7000.0, 0.0, 0.0)), ModelError);
  EXPECT_THROW(igrf.field_spherical(2050.0, 7000.0, 1.0, 1.0), ModelError);
}

TEST(IgrfTest, RefusesPositionsItCannotEvaluate) {
  const Igrf& igrf = Igrf::igrf14();
  EXPECT_THROW(igrf.field_ecef(2025.0, Vec3::Zero()), ModelError);
  EXPECT_THROW(igrf.field_ecef(2025.0, Vec3(kNaN, 0.0, 7000.0)), ModelError);
  EXPECT_THROW(igrf.field_spherical(2025.0, 0.0, 1.0, 1.0), ModelError);
  EXPECT_THROW(igrf.field_spherical(2025.0, 7000.0, -0.1, 1.0), ModelError);
  EXPECT_THROW(igrf.field_spherical(2025.0, 7000.0, 1.0, kInf), ModelError);
  EXPECT_THROW(igrf.field_geodetic(2025.0, 90.5, 0.0, 0.0), ModelError);
  EXPECT_THROW(igrf.field_geodetic(2025.0, 0.0, 0.0, kNaN), ModelError);
}

// A degree-1 table: epochs 2000 and 2005 and the SV, in the IAGA layout.
constexpr const char* kDipoleTable =
    "# a test table\n"
    "c/s deg ord IGRF IGRF SV\n"
    "g/h n m 2000.0 2005.0 2005-10\n"
    "g  1  0 -30000 -29000 100\n"
    "g  1  1      0      0   0\n"
    "h  1  1      0      0   0\n";

TEST(IgrfTest, AxialDipoleFollowsTheSignAndScalingConventions) {
  // V = a (a/r)² g10 cos θ, B = −∇V: B_r = 2 (a/r)³ g10 cos θ, B_θ = (a/r)³ g10 sin θ.
  const Igrf dipole = Igrf::parse(kDipoleTable);
  EXPECT_EQ(dipole.first_year(), 2000.0);
  EXPECT_EQ(dipole.last_year(), 2010.0);
  EXPECT_EQ(dipole.max_degree(), 1);
  const double a = 6371.2;
  const double r = 2.0 * a;
  const double theta = 60.0 * kDeg;
  const double g10 = -30000.0;
  const double k = std::pow(a / r, 3);
  EXPECT_TRUE(vec_near(dipole.field_spherical(2000.0, r, theta, 0.7),
                       Vec3(2.0 * k * g10 * std::cos(theta), k * g10 * std::sin(theta), 0.0),
                       1e-9));
  // At the equator on the reference sphere the field is g10 pointing north (B_θ < 0).
  EXPECT_TRUE(vec_near(dipole.field_spherical(2000.0, a, std::numbers::pi / 2, 0.0),
                       Vec3(0.0, g10, 0.0), 1e-9));
}

TEST(IgrfTest, InterpolatesBetweenEpochsAndExtrapolatesWithTheSv) {
  const Igrf dipole = Igrf::parse(kDipoleTable);
  const double a = 6371.2;
  const auto b_theta_equator = [&](double year) {
    return dipole.field_spherical(year, a, std::numbers::pi / 2, 0.0).y();
  };
  EXPECT_NEAR(b_theta_equator(2000.0), -30000.0, 1e-9);
  EXPECT_NEAR(b_theta_equator(2002.5), -29500.0, 1e-9);
  EXPECT_NEAR(b_theta_equator(2005.0), -29000.0, 1e-9);
  EXPECT_NEAR(b_theta_equator(2008.0), -29000.0 + 3.0 * 100.0, 1e-9);
  EXPECT_NEAR(b_theta_equator(2010.0), -28500.0, 1e-9);
}

TEST(IgrfTest, EcefAndSphericalComponentsAgree) {
  const Igrf& igrf = Igrf::igrf14();
  const double r = 6871.0;
  const double theta = 1.1;
  const double phi = -2.3;
  const Vec3 unit_r(std::sin(theta) * std::cos(phi), std::sin(theta) * std::sin(phi),
                    std::cos(theta));
  const Vec3 unit_theta(std::cos(theta) * std::cos(phi), std::cos(theta) * std::sin(phi),
                        -std::sin(theta));
  const Vec3 unit_phi(-std::sin(phi), std::cos(phi), 0.0);
  const Vec3 sph = igrf.field_spherical(2025.5, r, theta, phi);
  const Vec3 ecef = igrf.field_ecef(2025.5, r * unit_r);
  EXPECT_TRUE(vec_near(ecef, sph.x() * unit_r + sph.y() * unit_theta + sph.z() * unit_phi, 1e-8));
}

TEST(IgrfTest, ParseErrorsNameTheLine) {
  const std::string header = "c/s deg ord IGRF IGRF SV\ng/h n m 2000.0 2005.0 2005-10\n";
  const auto message = [](const std::string& table) {
    return model_error_message([&] { Igrf::parse(table); });
  };
  EXPECT_THAT(message(header + "g 1 0 -30000 -29000\n"),
              HasSubstr("line 3: expected 3 values (2 epochs and the SV), got 2"));
  EXPECT_THAT(message(header + "g 1 0 -30000 -29000 1\ng 1 1 0 x 0\n"),
              HasSubstr("line 4: value 'x' is not a number"));
  EXPECT_THAT(message(header + "h 1 0 1 2 3\n"), HasSubstr("line 3: no coefficient h 1 0"));
  EXPECT_THAT(message(header + "g 2 3 1 2 3\n"), HasSubstr("line 3: no coefficient g 2 3"));
  EXPECT_THAT(message(header + "g 1 0 1 2 3\ng 1 0 1 2 3\n"),
              HasSubstr("line 4: a second g 1 0 line"));
  EXPECT_THAT(message(header + "q 1 0 1 2 3\n"),
              HasSubstr("line 3: expected a 'g' or 'h' coefficient line, got 'q'"));
  EXPECT_THAT(message("# comment\ng 1 0 1 2 3\n"),
              HasSubstr("line 2: coefficient line before the 'g/h n m' epoch header"));
  EXPECT_THAT(message("g/h n m 2005.0 2000.0 SV\n"),
              HasSubstr("line 1: epoch 2000 does not follow 2005"));
  EXPECT_THAT(message(header + "g 1 0 1 2 3\ng 1 1 1 2 3\n"),
              HasSubstr("no 'h 1 1' line; degree 1 needs every g_nm and h_nm"));
  EXPECT_THAT(message(header), HasSubstr("no coefficient lines"));
  EXPECT_THAT(message(""), HasSubstr("no 'g/h n m' epoch header"));
}

TEST(IgrfTest, ParsesCrlfLineEnds) {
  std::string table = kDipoleTable;
  for (std::size_t at = table.find('\n'); at != std::string::npos; at = table.find('\n', at + 2)) {
    table.insert(at, "\r");
  }
  const Igrf dipole = Igrf::parse(table);
  EXPECT_TRUE(vec_near(dipole.field_spherical(2000.0, 6371.2, std::numbers::pi / 2, 0.0),
                       Vec3(0.0, -30000.0, 0.0), 1e-9));
}

}  // namespace
}  // namespace coil::model
