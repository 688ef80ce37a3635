// Tests of the Table 3 parametrizations and the named input forms (MATH.md §4).
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <set>
#include <string>

#include "coil/model/conventions.hpp"
#include "model_test_util.hpp"

namespace coil::model {
namespace {

using ::testing::HasSubstr;
using testing::kDeg;
using testing::mat_near;
using testing::vec_near;

std::vector<Triad> random_triads(unsigned seed, int count, double max_skew_rad) {
  std::mt19937_64 rng(seed);
  std::vector<Triad> out;
  for (int n = 0; n < count; ++n) {
    const Mat3 a = testing::random_axes(rng, max_skew_rad);
    out.push_back(Triad::from_unit_vectors(a.col(0), a.col(1), a.col(2)));
  }
  return out;
}

TEST(ConventionsTest, NamesAreStableAndParse) {
  const std::vector<std::string> expected{"merayo2000", "goedderz1999", "luehr1999a",
                                          "luehr1999b", "olsen1999",    "langel1994"};
  ASSERT_EQ(conventions().size(), expected.size());
  for (std::size_t i = 0; i < expected.size(); ++i) {
    const ConventionInfo& c = conventions()[i];
    EXPECT_EQ(c.name, expected[i]);
    EXPECT_EQ(parse_convention(c.name), c.convention);
    EXPECT_EQ(&info(c.convention), &c);
    EXPECT_EQ(form_parameters(c.name), c.parameters);
  }
  EXPECT_EQ(info(Convention::olsen1999).parameters[2], "u3");
  EXPECT_EQ(info(Convention::luehr1999b).parameters[0], "alpha");
  EXPECT_FALSE(info(Convention::merayo2000).angular);
  EXPECT_FALSE(info(Convention::goedderz1999).exact);
  EXPECT_FALSE(info(Convention::langel1994).exact);
  EXPECT_EQ(parse_convention("Olsen1999"), std::nullopt);
  EXPECT_EQ(parse_convention("deviations"), std::nullopt);
  EXPECT_EQ(form_parameters("deviations")->at(1), "d13");
  EXPECT_EQ(form_parameters("unit_vectors"), std::nullopt);
}

TEST(ConventionsTest, HandWrittenMatrices) {
  const Vec3 v(0.01, -0.02, 0.03);
  const double s1 = std::sin(v[0]), s2 = std::sin(v[1]), s3 = std::sin(v[2]);
  const double c1 = std::cos(v[0]), c2 = std::cos(v[1]), c3 = std::cos(v[2]);
  Mat3 n;
  n << 1, -s1, -s2, 0, 1, -s3, 0, 0, 1;
  EXPECT_TRUE(mat_near(convention_matrix(Convention::goedderz1999, v), n, 0.0));
  n << 1, s1, s2 * c3, 0, c1, s3, 0, 0, c2 * c3;
  EXPECT_TRUE(mat_near(convention_matrix(Convention::luehr1999a, v), n, 0.0));
  n << 1, s1, s2 * c3, 0, c1, s2 * s3, 0, 0, c2;
  EXPECT_TRUE(mat_near(convention_matrix(Convention::luehr1999b, v), n, 0.0));
  n << 1, -s1, s2, 0, c1, s3, 0, 0, std::sqrt(1 - s2 * s2 - s3 * s3);
  EXPECT_TRUE(mat_near(convention_matrix(Convention::olsen1999, v), n, 1e-16));
  const double g1 = v[0], g2 = v[1], g3 = v[2];
  n << 1, -g1, -g3, 0, 1 - g1 * g1 / 2, -(g2 + g1 * g3) / (1 - g1 * g1 / 2), 0, 0,
      std::sqrt((1 - g3 * g3 - (g2 + g1 * g3) * (g2 + g1 * g3)) / (1 - g1 * g1));
  EXPECT_TRUE(mat_near(convention_matrix(Convention::langel1994, v), n, 1e-16));
  const Triad t = Triad::from_skew({v[0], v[1], v[2]});
  EXPECT_TRUE(mat_near(convention_matrix(Convention::merayo2000, v), t.axes(), 0.0));
}

TEST(ConventionsTest, EveryConventionRoundTrips) {
  for (const Triad& t : random_triads(51, 300, 6.0 * kDeg)) {
    for (const ConventionInfo& c : conventions()) {
      const Vec3 params = convention_parameters(c.convention, t);
      const Triad back = triad_from_convention(c.convention, params);
      EXPECT_TRUE(mat_near(back.axes(), t.axes(), 1e-12)) << c.name;
      EXPECT_TRUE(mat_near(back.u_inverse(), t.u_inverse(), 1e-12)) << c.name;
      EXPECT_TRUE(vec_near(convention_parameters(c.convention, back), params, 1e-12)) << c.name;
    }
  }
}

TEST(ConventionsTest, ExactConventionsWriteUItself) {
  for (const Triad& t : random_triads(52, 200, 6.0 * kDeg)) {
    for (const ConventionInfo& c : conventions()) {
      const Vec3 params = convention_parameters(c.convention, t);
      const Mat3 n = convention_matrix(c.convention, params);
      // Off-diagonals are what every convention keeps.
      EXPECT_NEAR(n(0, 1), t.axes()(0, 1), 1e-15) << c.name;
      EXPECT_NEAR(n(0, 2), t.axes()(0, 2), 1e-15) << c.name;
      EXPECT_NEAR(n(1, 2), t.axes()(1, 2), 1e-15) << c.name;
      if (c.exact) {
        EXPECT_TRUE(mat_near(n, t.axes(), 1e-15)) << c.name;
        EXPECT_LT(column_norm_error(c.convention, params), 1e-15) << c.name;
      }
    }
  }
}

TEST(ConventionsTest, FirstOrderConventionsReportTheirColumnNormError) {
  for (const Triad& t : random_triads(53, 200, 6.0 * kDeg)) {
    const Vec3 g = convention_parameters(Convention::goedderz1999, t);
    // Gödderz's unit diagonal: column 2 has norm √(1 + sin²g12), column 3 √(1 + sin²g13 + sin²g23).
    const double col2 = std::sqrt(1 + std::pow(std::sin(g[0]), 2)) - 1;
    const double col3 =
        std::sqrt(1 + std::pow(std::sin(g[1]), 2) + std::pow(std::sin(g[2]), 2)) - 1;
    EXPECT_NEAR(column_norm_error(Convention::goedderz1999, g), std::max(col2, col3), 1e-15);
    EXPECT_GT(column_norm_error(Convention::goedderz1999, g), 0.0);
    // Second order in the skew: below the largest off-diagonal squared.
    const double eps2 = std::pow(
        t.axes().cwiseAbs().triangularView<Eigen::StrictlyUpper>().toDenseMatrix().maxCoeff(), 2);
    EXPECT_LE(column_norm_error(Convention::goedderz1999, g), eps2);
    const Vec3 l = convention_parameters(Convention::langel1994, t);
    EXPECT_LE(column_norm_error(Convention::langel1994, l), eps2);
    EXPECT_GT(column_norm_error(Convention::langel1994, l), 0.0);
  }
}

TEST(ConventionsTest, AllConventionsOfATriad) {
  const Triad t = Triad::from_deviations(0.001, -0.0005, 0.0003);
  const auto all = all_conventions(t);
  ASSERT_EQ(all.size(), 6u);
  for (std::size_t i = 0; i < all.size(); ++i) {
    EXPECT_EQ(all[i].convention, conventions()[i].convention);
    EXPECT_TRUE(vec_near(all[i].parameters, convention_parameters(all[i].convention, t), 0.0));
    EXPECT_TRUE(
        mat_near(all[i].matrix, convention_matrix(all[i].convention, all[i].parameters), 0.0));
    EXPECT_EQ(all[i].column_norm_error, column_norm_error(all[i].convention, all[i].parameters));
  }
  // Lühr 1999A's v12 is the deviation d12 itself (n12 = sin v12), Olsen's u2 is d13.
  EXPECT_NEAR(all[2].parameters[0], 0.001, 1e-16);
  EXPECT_NEAR(all[4].parameters[1], -0.0005, 1e-16);
}

TEST(ConventionsTest, LuehrBGammaIsZeroWhenDeltaIsZero) {
  const Vec3 p = convention_parameters(Convention::luehr1999b, Triad::from_deviations(0.01, 0, 0));
  EXPECT_NEAR(p[0], 0.01, 1e-16);
  EXPECT_EQ(p[1], 0.0);
  EXPECT_EQ(p[2], 0.0);
  // A negative delta comes back as the canonical (−delta, gamma + π).
  const Vec3 q = convention_parameters(
      Convention::luehr1999b, triad_from_convention(Convention::luehr1999b, {0, -0.01, 0.5}));
  EXPECT_NEAR(q[1], 0.01, 1e-15);
  EXPECT_NEAR(q[2], 0.5 - std::numbers::pi, 1e-13);
}

TEST(ConventionsTest, FormsWithUnits) {
  const double arcsec = std::numbers::pi / 648000.0;
  const Triad t = triad_from_form("deviations", Vec3(299.3, -98.2, -85.6), AngleUnit::arcsec);
  EXPECT_TRUE(mat_near(
      t.axes(), Triad::from_deviations(299.3 * arcsec, -98.2 * arcsec, -85.6 * arcsec).axes(),
      1e-16));
  const Triad o = triad_from_form("olsen1999", Vec3(0.1, -0.2, 0.3), AngleUnit::deg);
  EXPECT_TRUE(vec_near(convention_parameters(Convention::olsen1999, o), Vec3(0.1, -0.2, 0.3) * kDeg,
                       1e-15));
  const Triad m =
      triad_from_form("merayo2000", Vec3(-0.00145114, 0.00047535, 0.00041433), AngleUnit::rad);
  EXPECT_EQ(m.gamma1(), -0.00145114);
  EXPECT_THAT([] { triad_from_form("merayo2000", Vec3::Zero(), AngleUnit::arcsec); },
              ::testing::ThrowsMessage<ModelError>(HasSubstr("dimensionless")));
  EXPECT_THAT([] { triad_from_form("olsen2099", Vec3::Zero(), AngleUnit::rad); },
              ::testing::ThrowsMessage<ModelError>(
                  ::testing::AllOf(HasSubstr("olsen2099"), HasSubstr("olsen1999"))));
}

TEST(ConventionsTest, RejectsParametersOutsideTheDomain) {
  // sin²u2 + sin²u3 > 1: no real n33.
  EXPECT_THROW(triad_from_convention(Convention::olsen1999, {0.0, 1.0, 1.0}), ModelError);
  // cos v12 < 0: axis 2 would point backwards.
  EXPECT_THAT(
      [] {
        triad_from_convention(Convention::luehr1999a, {2.0, 0.0, 0.0});
      },
      ::testing::ThrowsMessage<ModelError>(HasSubstr("domain")));
  EXPECT_THROW(triad_from_convention(Convention::langel1994, {1.0, 0.0, 0.0}), ModelError);
  EXPECT_THROW(triad_from_convention(Convention::goedderz1999, {std::numbers::pi / 2, 0, 0}),
               ModelError);
  EXPECT_THROW(triad_from_convention(Convention::luehr1999b, {0.0, NAN, 0.0}), ModelError);
  EXPECT_THROW(convention_matrix(Convention::goedderz1999, {INFINITY, 0.0, 0.0}), ModelError);
}

}  // namespace
}  // namespace coil::model
