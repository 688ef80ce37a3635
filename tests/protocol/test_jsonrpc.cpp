// JSON-RPC 2.0 codec conformance: parsing, validation, error codes and message construction.
#include <gtest/gtest.h>

#include <string>

#include <nlohmann/json.hpp>

#include "coil/protocol/errors.hpp"
#include "coil/protocol/jsonrpc.hpp"

namespace coil::protocol {
namespace {

using nlohmann::json;

/// The single entry of a non-batch line.
const Entry& only(const Message& m) {
  EXPECT_FALSE(m.batch);
  EXPECT_EQ(m.entries.size(), 1u);
  return m.entries.front();
}

/// The error response of a line that must fail as a whole.
json error_of(std::string_view line) {
  const Message m = parse_message(line);
  const auto* e = std::get_if<json>(&only(m));
  if (e == nullptr) {
    ADD_FAILURE() << "expected an error for: " << line;
    return {};
  }
  return *e;
}

TEST(JsonRpcParse, RequestWithObjectParams) {
  const Message m =
      parse_message(R"({"jsonrpc":"2.0","id":7,"method":"field.set","params":{"B_nT":[1,2,3]}})");
  const auto& r = std::get<Request>(only(m));
  EXPECT_EQ(r.method, "field.set");
  ASSERT_TRUE(r.id.has_value());
  EXPECT_EQ(*r.id, 7);
  EXPECT_EQ(r.params, json::parse(R"({"B_nT":[1,2,3]})"));
  EXPECT_FALSE(r.is_notification());
}

TEST(JsonRpcParse, ArrayParamsAndAbsentParams) {
  const Message ma = parse_message(R"({"jsonrpc":"2.0","id":1,"method":"m","params":[1,2]})");
  const auto& a = std::get<Request>(only(ma));
  EXPECT_EQ(a.params, json::array({1, 2}));
  const Message mb = parse_message(R"({"jsonrpc":"2.0","id":1,"method":"m"})");
  const auto& b = std::get<Request>(only(mb));
  EXPECT_TRUE(b.params.is_null());
}

TEST(JsonRpcParse, IdIsEchoedForStringNumberAndNull) {
  for (const char* id : {R"("abc-1")", "42", "-3", "null", "1.5"}) {
    const std::string line = std::string(R"({"jsonrpc":"2.0","method":"m","id":)") + id + "}";
    const Message m = parse_message(line);
    const auto& r = std::get<Request>(only(m));
    ASSERT_TRUE(r.id.has_value()) << id;
    const json reply = make_result(*r.id, "ok");
    EXPECT_EQ(reply["id"], json::parse(id));
    EXPECT_EQ(reply["result"], "ok");
    EXPECT_EQ(reply["jsonrpc"], "2.0");
  }
}

TEST(JsonRpcParse, NoIdIsNotification) {
  const Message m = parse_message(R"({"jsonrpc":"2.0","method":"log.stop"})");
  const auto& r = std::get<Request>(only(m));
  EXPECT_TRUE(r.is_notification());
}

TEST(JsonRpcParse, MalformedJsonIsParseError) {
  const json e = error_of(R"({"jsonrpc":"2.0","method":)");
  EXPECT_EQ(e["error"]["code"], -32700);
  EXPECT_TRUE(e["id"].is_null());
  EXPECT_EQ(e["error"]["message"].get<std::string>().rfind("Parse error: invalid JSON at byte", 0),
            0u);
}

TEST(JsonRpcParse, BinaryGarbageIsParseError) {
  const std::string garbage("\x00\xff\xfe\x01\x80 {]\x1b[31m", 13);
  const json e = error_of(garbage);
  EXPECT_EQ(e["error"]["code"], -32700);
  // The reply must be serialisable although the input was not UTF-8.
  EXPECT_NO_THROW(to_line(e));
}

TEST(JsonRpcParse, InvalidUtf8InStringIsParseError) {
  EXPECT_EQ(error_of("{\"jsonrpc\":\"2.0\",\"id\":1,\"method\":\"a\xff\xfe\"}")["error"]["code"],
            -32700);
}

TEST(JsonRpcParse, ParseErrorDoesNotEchoInput) {
  const std::string secret(5000, 'Q');
  const json e = error_of("{\"" + secret);
  EXPECT_EQ(e.dump().find("QQQQ"), std::string::npos);
}

TEST(JsonRpcParse, NumberOverflowIsParseError) {
  const json e = error_of(R"({"jsonrpc":"2.0","id":1,"method":"m","params":{"x":1e400}})");
  EXPECT_EQ(e["error"]["code"], -32700);
  EXPECT_EQ(e["error"]["message"], "Parse error: number out of range");
}

TEST(JsonRpcParse, DeepNestingIsParseError) {
  const std::string deep = std::string(10000, '[') + std::string(10000, ']');
  const json e = error_of(deep);
  EXPECT_EQ(e["error"]["code"], -32700);
  EXPECT_EQ(e["error"]["message"], "Parse error: nesting deeper than 32");
}

TEST(JsonRpcValidate, MissingJsonrpcIsInvalidRequestWithIdEchoed) {
  const json e = error_of(R"({"id":5,"method":"m"})");
  EXPECT_EQ(e["error"]["code"], -32600);
  EXPECT_EQ(e["error"]["message"], R"(Invalid Request: missing "jsonrpc": "2.0")");
  EXPECT_EQ(e["id"], 5);
}

TEST(JsonRpcValidate, WrongVersionIsInvalidRequest) {
  for (const char* v : {R"("1.0")", "2.0", "null", R"("2.0 ")"}) {
    const json e = error_of(std::string(R"({"jsonrpc":)") + v + R"(,"id":"x","method":"m"})");
    EXPECT_EQ(e["error"]["code"], -32600) << v;
    EXPECT_EQ(e["error"]["message"], R"(Invalid Request: 'jsonrpc' must be "2.0")");
    EXPECT_EQ(e["id"], "x");
  }
}

TEST(JsonRpcValidate, MethodMustBeAString) {
  EXPECT_EQ(error_of(R"({"jsonrpc":"2.0","id":1,"method":5})")["error"]["message"],
            "Invalid Request: 'method' must be a string");
  EXPECT_EQ(error_of(R"({"jsonrpc":"2.0","id":1})")["error"]["message"],
            "Invalid Request: missing 'method'");
}

TEST(JsonRpcValidate, BadIdTypeIsInvalidRequestWithNullId) {
  for (const char* id : {"{}", "[1]", "true"}) {
    const json e = error_of(std::string(R"({"jsonrpc":"2.0","method":"m","id":)") + id + "}");
    EXPECT_EQ(e["error"]["code"], -32600) << id;
    EXPECT_EQ(e["error"]["message"], "Invalid Request: 'id' must be a string, a number or null");
    EXPECT_TRUE(e["id"].is_null());
  }
}

TEST(JsonRpcValidate, OverlongStringIdIsRejected) {
  const json e =
      error_of(R"({"jsonrpc":"2.0","method":"m","id":")" + std::string(300, 'i') + "\"}");
  EXPECT_EQ(e["error"]["code"], -32600);
  EXPECT_EQ(e["error"]["message"], "Invalid Request: 'id' longer than 256 bytes");
}

TEST(JsonRpcValidate, NonStructuredParamsAreInvalidRequest) {
  for (const char* p : {"3", R"("x")", "null", "true"}) {
    const json e =
        error_of(std::string(R"({"jsonrpc":"2.0","id":1,"method":"m","params":)") + p + "}");
    EXPECT_EQ(e["error"]["code"], -32600) << p;
    EXPECT_EQ(e["error"]["message"], "Invalid Request: 'params' must be an object or an array");
  }
}

TEST(JsonRpcValidate, NonObjectIsInvalidRequest) {
  for (const char* v : {"42", R"("hello")", "null"}) {
    const json e = error_of(v);
    EXPECT_EQ(e["error"]["code"], -32600) << v;
    EXPECT_EQ(e["error"]["message"], "Invalid Request: expected a JSON object");
  }
}

TEST(JsonRpcBatch, EmptyBatchIsOneInvalidRequest) {
  const json e = error_of("[]");
  EXPECT_EQ(e["error"]["code"], -32600);
  EXPECT_EQ(e["error"]["message"], "Invalid Request: empty batch");
  EXPECT_TRUE(e["id"].is_null());
}

TEST(JsonRpcBatch, MixedBatchKeepsOrder) {
  const Message m = parse_message(
      R"([{"jsonrpc":"2.0","id":1,"method":"a"}, 1, {"jsonrpc":"2.0","method":"n"}, {"jsonrpc":"1.0","id":4,"method":"b"}])");
  ASSERT_TRUE(m.batch);
  ASSERT_EQ(m.entries.size(), 4u);
  EXPECT_EQ(std::get<Request>(m.entries[0]).method, "a");
  EXPECT_EQ(std::get<json>(m.entries[1])["error"]["code"], -32600);
  EXPECT_TRUE(std::get<Request>(m.entries[2]).is_notification());
  EXPECT_EQ(std::get<json>(m.entries[3])["id"], 4);
}

TEST(JsonRpcBatch, OversizedBatchIsOneInvalidRequest) {
  std::string line = "[";
  for (int i = 0; i < 300; ++i) line += (i ? ",1" : "1");
  line += "]";
  const json e = error_of(line);
  EXPECT_EQ(e["error"]["code"], -32600);
  EXPECT_EQ(e["error"]["message"], "Invalid Request: batch of more than 256 requests");
}

TEST(JsonRpcBuild, ErrorResponseShape) {
  const json e = make_error("k", RpcError(ErrorCode::limit, "|I| 12 A exceeds limit 10 A",
                                          json{{"limit", "current_A"}, {"requested", 12.0}}));
  EXPECT_EQ(e, json::parse(R"({"jsonrpc":"2.0","id":"k","error":{"code":-32004,
      "message":"|I| 12 A exceeds limit 10 A",
      "data":{"limit":"current_A","requested":12.0,"reason":"limit"}}})"));
  const json m = make_error(1, RpcError::method_not_found(std::string(500, 'm')));
  EXPECT_EQ(m["error"]["code"], -32601);
  EXPECT_EQ(m["error"]["message"], "Method not found: '" + std::string(64, 'm') + "...'");
  EXPECT_FALSE(m["error"].contains("data"));
}

TEST(JsonRpcBuild, NotificationAndLine) {
  EXPECT_EQ(to_line(make_notification("hello", json{{"api_version", "1.0"}})),
            "{\"jsonrpc\":\"2.0\",\"method\":\"hello\",\"params\":{\"api_version\":\"1.0\"}}\n");
  EXPECT_EQ(to_line(make_notification("ping")), "{\"jsonrpc\":\"2.0\",\"method\":\"ping\"}\n");
  const std::string line = to_line(json{{"s", "a\nb\xff"}});
  EXPECT_EQ(line.find('\n'), line.size() - 1);
}

TEST(ErrorCodes, TableIsStable) {
  const std::pair<ErrorCode, std::pair<int, const char*>> table[] = {
      {ErrorCode::parse_error, {-32700, "Parse error"}},
      {ErrorCode::invalid_request, {-32600, "Invalid Request"}},
      {ErrorCode::method_not_found, {-32601, "Method not found"}},
      {ErrorCode::invalid_params, {-32602, "Invalid params"}},
      {ErrorCode::internal_error, {-32603, "Internal error"}},
      {ErrorCode::unauthorized, {-32001, "unauthorized"}},
      {ErrorCode::locked, {-32003, "locked"}},
      {ErrorCode::limit, {-32004, "limit"}},
      {ErrorCode::device_fault, {-32006, "device fault"}},
      {ErrorCode::device_unavailable, {-32007, "device unavailable"}},
      {ErrorCode::timeout, {-32008, "timeout"}},
      {ErrorCode::readback_mismatch, {-32009, "readback mismatch"}},
      {ErrorCode::busy, {-32011, "busy"}},
      {ErrorCode::invalid_state, {-32012, "invalid state"}},
  };
  for (const auto& [code, expected] : table) {
    EXPECT_EQ(to_int(code), expected.first);
    EXPECT_EQ(to_string(code), expected.second);
    if (is_application_code(code)) {
      EXPECT_EQ(code_from_reason(expected.second), code);
      EXPECT_EQ(RpcError(code, "x").data["reason"], expected.second);
    } else {
      EXPECT_FALSE(code_from_reason(expected.second).has_value());
      EXPECT_TRUE(RpcError(code, "x").data.is_null());
    }
  }
  EXPECT_FALSE(code_from_reason("nonsense").has_value());
}

TEST(ErrorCodes, QuoteBoundedCutsOnUtf8Boundary) {
  EXPECT_EQ(quote_bounded("abc"), "'abc'");
  // 'é' is two bytes; a cut after 3 bytes would split the second one.
  EXPECT_EQ(quote_bounded("a\xc3\xa9\xc3\xa9", 4), "'a\xc3\xa9...'");
}

TEST(ErrorCodes, QuoteBoundedEscapesWhatCouldForgeALogLine) {
  // A newline would start a log line of the client's own; ESC and C1 CSI drive a terminal.
  EXPECT_EQ(quote_bounded("x\n[warning] audit: forged"), "'x\\n[warning] audit: forged'");
  EXPECT_EQ(quote_bounded(std::string("a\0b\r\t\x1b[2J\x7f", 10)), "'a\\x00b\\r\\t\\x1B[2J\\x7F'");
  EXPECT_EQ(quote_bounded("\xc2\x9b"
                          "31m"),
            "'\\u009B31m'");
  EXPECT_EQ(quote_bounded("\xff\xc3"), "'\\xFF\\xC3'");  // not UTF-8: each byte escaped
  EXPECT_EQ(quote_bounded("J\xc3\xbcrgen"), "'J\xc3\xbcrgen'");
  const std::string huge(100'000, 'k');
  EXPECT_EQ(quote_bounded(huge).size(), 64u + 5u);  // 64 bytes, the quotes and "..."
}

}  // namespace
}  // namespace coil::protocol
