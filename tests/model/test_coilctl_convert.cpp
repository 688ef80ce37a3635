// Runs the real `coilctl convert` binary and checks the numbers in its JSON output.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <array>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <string>

namespace {

struct CoilctlRun {
  int exit_code;
  std::string out;
};

// COILCTL_PATH comes from CMake ($<TARGET_FILE:coilctl>); stderr goes to the test log.
CoilctlRun run_coilctl(const std::string& args) {
  const std::string cmd = std::string(COILCTL_PATH) + " " + args;
  FILE* pipe = popen(cmd.c_str(), "r");
  if (pipe == nullptr) return {-1, ""};
  std::string out;
  std::array<char, 4096> buf{};
  while (std::fgets(buf.data(), buf.size(), pipe) != nullptr) out += buf.data();
  const int status = pclose(pipe);
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, out};
}

nlohmann::json convert_json(const std::string& args) {
  const CoilctlRun r = run_coilctl("convert " + args + " --json");
  EXPECT_EQ(r.exit_code, 0) << r.out;
  return nlohmann::json::parse(r.out);
}

constexpr const char* kTable1 = "merayo2000 --gamma1 -0.00145114 --xi1 0.00047535 --xi2 0.00041433";

TEST(CoilctlConvertTest, PaperTable1) {
  const nlohmann::json j = convert_json(kTable1);
  EXPECT_EQ(j["angle_unit"], "arcsec");
  EXPECT_EQ(j["input"]["form"], "merayo2000");
  EXPECT_NEAR(j["skew"]["gamma2"].get<double>(), 1.0000010529, 5e-11);
  EXPECT_NEAR(j["skew"]["xi3"].get<double>(), 1.0000001991, 5e-11);
  EXPECT_NEAR(j["deviations"]["d12"].get<double>(), 299.3, 0.05);
  EXPECT_NEAR(j["deviations"]["d13"].get<double>(), -98.2, 0.05);
  EXPECT_NEAR(j["deviations"]["d23"].get<double>(), -85.6, 0.05);
  EXPECT_NEAR(j["reciprocal"]["psi"].get<double>(), 326.4, 0.05);
  EXPECT_NEAR(j["reciprocal"]["volume"].get<double>() * j["volume"].get<double>(), 1.0, 1e-15);
  // U is upper triangular with unit columns and U·U⁻¹ = I, read straight from the JSON.
  const auto& u = j["U"];
  const auto& ui = j["U_inverse"];
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) {
      double sum = 0.0;
      for (int k = 0; k < 3; ++k) sum += u[r][k].get<double>() * ui[k][c].get<double>();
      EXPECT_NEAR(sum, r == c ? 1.0 : 0.0, 1e-15) << r << c;
    }
  }
  EXPECT_EQ(u[2][0].get<double>(), 0.0);
  EXPECT_EQ(j["U_inverse"][0][1].get<double>(), -0.00145114);
  // Every Table 3 convention is there; Olsen's u1 = atan γ1 (model/MATH.md §7.1).
  ASSERT_EQ(j["conventions"].size(), 6u);
  EXPECT_NEAR(j["conventions"]["olsen1999"]["parameters"]["u1"].get<double>(), -299.32, 0.005);
  EXPECT_NEAR(j["conventions"]["olsen1999"]["parameters"]["u3"].get<double>(), -85.46, 0.005);
  EXPECT_EQ(j["conventions"]["goedderz1999"]["exact"], false);
  EXPECT_LT(j["conventions"]["goedderz1999"]["column_norm_error"].get<double>(), 2.1e-6);
  EXPECT_GT(j["conventions"]["goedderz1999"]["column_norm_error"].get<double>(), 1e-6);
}

TEST(CoilctlConvertTest, ValuesWithoutTheirNamesAreTakenInOrder) {
  // The case: positional values failed with "--gamma1 is required".
  const nlohmann::json named = convert_json(kTable1);
  const nlohmann::json positional = convert_json("merayo2000 -0.00145114 0.00047535 0.00041433");
  EXPECT_EQ(positional["U"], named["U"]);
  EXPECT_NEAR(positional["deviations"]["d12"].get<double>(), 299.3, 0.05);
  const nlohmann::json olsen = convert_json("olsen1999 -299.32 -98.2 -85.46 --unit arcsec");
  EXPECT_NEAR(olsen["conventions"]["olsen1999"]["parameters"]["u2"].get<double>(), -98.2, 1e-6);
}

TEST(CoilctlConvertTest, OtherFormsGiveTheSameAxes) {
  const nlohmann::json table1 = convert_json(kTable1);
  const auto& d = table1["deviations"];
  const nlohmann::json from_dev =
      convert_json("deviations --d12 " + d["d12"].dump() + " --d13 " + d["d13"].dump() + " --d23 " +
                   d["d23"].dump() + " --unit arcsec");
  EXPECT_NEAR(from_dev["skew"]["gamma1"].get<double>(), -0.00145114, 1e-15);
  EXPECT_NEAR(from_dev["skew"]["xi2"].get<double>(), 0.00041433, 1e-15);
  // Columns of U as unit vectors, in degrees out.
  const auto& u = table1["U"];
  std::string vectors;
  for (int c = 0; c < 3; ++c) {
    vectors += " --c" + std::to_string(c + 1) + " " + u[0][c].dump() + "," + u[1][c].dump() + "," +
               u[2][c].dump();
  }
  const nlohmann::json from_vec = convert_json("unit_vectors" + vectors + " --output-unit deg");
  EXPECT_EQ(from_vec["angle_unit"], "deg");
  EXPECT_NEAR(from_vec["deviations"]["d12"].get<double>(), 299.3 / 3600.0, 0.05 / 3600.0);
  EXPECT_NEAR(from_vec["skew"]["xi1"].get<double>(), 0.00047535, 1e-15);
}

TEST(CoilctlConvertTest, TableOutputAndErrors) {
  const CoilctlRun table = run_coilctl(std::string("convert ") + kTable1);
  EXPECT_EQ(table.exit_code, 0);
  EXPECT_THAT(table.out, ::testing::HasSubstr("d12 +299.319"));
  EXPECT_THAT(table.out, ::testing::HasSubstr("langel1994"));
  // luehr1999b's gamma (a direction, here −139°) is said to be one, beside small angles.
  EXPECT_THAT(table.out, ::testing::HasSubstr("(exact; gamma: the direction of the tilt delta"));
  // Coplanar axes, an unknown form and a missing parameter are refused with exit code 1.
  EXPECT_EQ(
      run_coilctl("convert unit_vectors --c1 1,0,0 --c2 0,1,0 --c3 1,1,0 2>/dev/null").exit_code,
      1);
  EXPECT_EQ(run_coilctl("convert olsen2099 --u1 0 --u2 0 --u3 0 2>/dev/null").exit_code, 1);
  EXPECT_EQ(run_coilctl("convert olsen1999 --u1 0 --u2 0 2>/dev/null").exit_code, 1);
}

// merayo2000 with an angle unit, as facility.json accepts it (config/README.md): the terms are
// read as the small angles they equal to first order, value × π/648000 for arcsec, π/180 for deg.
TEST(CoilctlConvertTest, Merayo2000TermsInArcsecAndDeg) {
  const nlohmann::json rad = convert_json(kTable1);
  const double pi = 3.14159265358979323846;
  const double arcsec = 648000.0 / pi, deg = 180.0 / pi;
  const auto args = [](double g1, double x1, double x2, const char* unit) {
    char buf[200];
    std::snprintf(buf, sizeof buf, "merayo2000 --gamma1 %.17g --xi1 %.17g --xi2 %.17g --unit %s",
                  g1, x1, x2, unit);
    return std::string(buf);
  };
  // −299.319…″, 98.048…″, 85.462…″: the Table 1 terms written in arcsec.
  const nlohmann::json in_arcsec =
      convert_json(args(-0.00145114 * arcsec, 0.00047535 * arcsec, 0.00041433 * arcsec, "arcsec"));
  const nlohmann::json in_deg =
      convert_json(args(-0.00145114 * deg, 0.00047535 * deg, 0.00041433 * deg, "deg"));
  for (const nlohmann::json* j : {&in_arcsec, &in_deg}) {
    EXPECT_EQ((*j)["input"]["form"], "merayo2000");
    for (const char* term : {"gamma1", "gamma2", "xi1", "xi2", "xi3"}) {
      EXPECT_NEAR((*j)["skew"][term].get<double>(), rad["skew"][term].get<double>(), 1e-15)
          << term << " from " << (*j)["input"]["unit"];
    }
    EXPECT_NEAR((*j)["deviations"]["d12"].get<double>(), 299.3, 0.05);
    EXPECT_NEAR((*j)["reciprocal"]["psi"].get<double>(), 326.4, 0.05);
  }
  EXPECT_EQ(in_arcsec["input"]["unit"], "arcsec");
  EXPECT_NEAR(in_arcsec["input"]["values"]["gamma1"].get<double>(), -299.3195, 5e-4);
  // The unit does scale the terms: 1 arcsec is 1 arcsec, not 1.
  const nlohmann::json one = convert_json("merayo2000 --gamma1 1 --xi1 0 --xi2 0 --unit arcsec");
  EXPECT_NEAR(one["skew"]["gamma1"].get<double>(), pi / 648000.0, 1e-18);
}

}  // namespace
