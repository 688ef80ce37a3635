// Params reader: every bad input is -32602 with a precise message and data.path.
#include <gtest/gtest.h>

#include <functional>
#include <string>

#include <nlohmann/json.hpp>

#include "coil/protocol/errors.hpp"
#include "coil/protocol/params.hpp"

namespace coil::protocol {
namespace {

using nlohmann::json;

struct Failure {
  int code = 0;
  std::string message;
  std::string path;
};

/// Runs `read` on `params` and returns the RpcError it must throw.
Failure failure(const char* params, const std::function<void(Params&)>& read) {
  const json p = json::parse(params);
  try {
    Params reader(p);
    read(reader);
    reader.finish();
  } catch (const RpcError& e) {
    return {e.code, e.message, e.data.value("path", "")};
  }
  ADD_FAILURE() << "no error for " << params;
  return {};
}

void read_field_set(Params& p) {
  p.require_vec3("B_nT");
  p.optional_bool("wait");
  p.optional_number("timeout_s", 0.0, 3600.0);
}

TEST(Params, ReadsAValidFieldSet) {
  const json params = json::parse(R"({"B_nT":[1000, -2.5, 3e4], "wait":true, "timeout_s":5})");
  Params p(params);
  const auto b = p.require_vec3("B_nT");
  EXPECT_EQ(b[0], 1000.0);
  EXPECT_EQ(b[1], -2.5);
  EXPECT_EQ(b[2], 3e4);
  EXPECT_EQ(p.optional_bool("wait"), true);
  EXPECT_EQ(p.optional_number("timeout_s", 0.0, 3600.0), 5.0);
  EXPECT_FALSE(p.optional_string("name").has_value());
  EXPECT_NO_THROW(p.finish());
}

TEST(Params, AbsentParamsReadAsEmpty) {
  const json params;  // null: the request had no params
  Params p(params);
  EXPECT_FALSE(p.optional_bool("force").has_value());
  EXPECT_NO_THROW(p.finish());
}

TEST(Params, MissingRequired) {
  const auto f = failure("{}", read_field_set);
  EXPECT_EQ(f.code, -32602);
  EXPECT_EQ(f.message, "missing required parameter 'B_nT'");
  EXPECT_EQ(f.path, "/params/B_nT");
}

TEST(Params, Vec3WrongLength) {
  const auto f = failure(R"({"B_nT":[1,2]})", read_field_set);
  EXPECT_EQ(f.message, "'B_nT' must have exactly 3 elements, got 2");
  EXPECT_EQ(f.path, "/params/B_nT");
}

TEST(Params, Vec3NotAnArray) {
  const auto f = failure(R"({"B_nT":{"x":1}})", read_field_set);
  EXPECT_EQ(f.message, "'B_nT' must be an array of 3 numbers, got object");
}

TEST(Params, Vec3RejectsNanLikeStringsBoolsNullAndNesting) {
  const std::pair<const char*, const char*> cases[] = {
      {R"({"B_nT":[1,"NaN",3]})", "'B_nT[1]' must be a number, got string"},
      {R"({"B_nT":[1,2,"inf"]})", "'B_nT[2]' must be a number, got string"},
      {R"({"B_nT":[true,2,3]})", "'B_nT[0]' must be a number, got boolean"},
      {R"({"B_nT":[1,null,3]})", "'B_nT[1]' must be a number, got null"},
      {R"({"B_nT":[1,[2],3]})", "'B_nT[1]' must be a number, got array"},
  };
  for (const auto& [params, message] : cases) {
    const auto f = failure(params, read_field_set);
    EXPECT_EQ(f.code, -32602) << params;
    EXPECT_EQ(f.message, message);
  }
  EXPECT_EQ(failure(R"({"B_nT":[1,"NaN",3]})", read_field_set).path, "/params/B_nT/1");
}

TEST(Params, Vec3RejectsHugeNumbers) {
  const auto f = failure(R"({"B_nT":[0,0,1e13]})", read_field_set);
  EXPECT_EQ(f.message, "'B_nT[2]' = 1e+13 is outside [-1e+12, 1e+12]");
  EXPECT_EQ(f.path, "/params/B_nT/2");
  EXPECT_EQ(failure(R"({"B_nT":[-1e300,0,0]})", read_field_set).path, "/params/B_nT/0");
}

TEST(Params, UnknownParameterNamesTheAllowedOnes) {
  const auto f = failure(R"({"B_nT":[0,0,0],"wiat":true})", read_field_set);
  EXPECT_EQ(f.code, -32602);
  EXPECT_EQ(f.message, "unknown parameter 'wiat'; allowed: B_nT, timeout_s, wait");
  EXPECT_EQ(f.path, "/params/wiat");
}

TEST(Params, UnknownParameterForMethodWithoutParams) {
  const auto f = failure(R"({"x":1})", [](Params&) {});
  EXPECT_EQ(f.message, "unknown parameter 'x'; allowed: none");
}

TEST(Params, PositionalParamsAreRejected) {
  const auto f = failure("[1,2,3]", [](Params&) {});
  EXPECT_EQ(f.message, "params must be an object of named parameters, got array");
  EXPECT_EQ(f.path, "/params");
}

TEST(Params, OptionalBoolIsStrict) {
  EXPECT_EQ(failure(R"({"B_nT":[0,0,0],"wait":1})", read_field_set).message,
            "'wait' must be a boolean, got number");
  EXPECT_EQ(failure(R"({"B_nT":[0,0,0],"wait":"true"})", read_field_set).message,
            "'wait' must be a boolean, got string");
  // null is not "absent": it is a type error.
  EXPECT_EQ(failure(R"({"B_nT":[0,0,0],"wait":null})", read_field_set).path, "/params/wait");
}

TEST(Params, OptionalNumberRange) {
  const auto f = failure(R"({"B_nT":[0,0,0],"timeout_s":-1})", read_field_set);
  EXPECT_EQ(f.message, "'timeout_s' = -1 is outside [0, 3600]");
  EXPECT_EQ(f.path, "/params/timeout_s");
}

TEST(Params, IntegerChecks) {
  auto read = [](Params& p) { p.require_int("samples", 1, 10000); };
  EXPECT_EQ(failure(R"({"samples":1.5})", read).message, "'samples' must be an integer, got 1.5");
  EXPECT_EQ(failure(R"({"samples":0})", read).message, "'samples' = 0 is outside [1, 10000]");
  EXPECT_EQ(failure(R"({"samples":18446744073709551615})", read).message,
            "'samples' = 18446744073709551615 is outside [1, 10000]");
  EXPECT_EQ(failure(R"({"samples":"10"})", read).message,
            "'samples' must be an integer, got string");
  const json ok = json::parse(R"({"samples":100.0})");
  Params p(ok);
  EXPECT_EQ(p.require_int("samples", 1, 10000), 100);
}

TEST(Params, StringChecks) {
  auto read = [](Params& p) { p.require_string("magnetometer", 8); };
  EXPECT_EQ(failure(R"({"magnetometer":""})", read).message, "'magnetometer' must not be empty");
  EXPECT_EQ(failure(R"({"magnetometer":"123456789"})", read).message,
            "'magnetometer' is longer than 8 bytes");
  EXPECT_EQ(failure(R"({"magnetometer":7})", read).message,
            "'magnetometer' must be a string, got number");
}

TEST(Params, StringArray) {
  auto read = [](Params& p) { p.require_string_array("topics", 2); };
  EXPECT_EQ(failure(R"({"topics":["a",1]})", read).path, "/params/topics/1");
  EXPECT_EQ(failure(R"({"topics":["a","b","c"]})", read).message,
            "'topics' has more than 2 elements");
  const json ok = json::parse(R"({"topics":["status","readings"]})");
  Params p(ok);
  EXPECT_EQ(p.require_string_array("topics"), (std::vector<std::string>{"status", "readings"}));
}

TEST(Params, LongUnknownNameIsBounded) {
  const std::string name(1000, 'z');
  const auto f = failure(("{\"" + name + "\":1}").c_str(), [](Params&) {});
  EXPECT_LT(f.message.size(), 120u);
  EXPECT_LT(f.path.size(), 80u);
}

}  // namespace
}  // namespace coil::protocol
