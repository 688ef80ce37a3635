// JSON-RPC 2.0 parsing and message construction.
#include "coil/protocol/jsonrpc.hpp"

#include <string>
#include <utility>

namespace coil::protocol {
namespace {

using nlohmann::json;

/// Deepest nesting of arrays/objects in `text`, counted outside strings. Run before parsing so
/// that a line of 60 000 '[' never reaches a recursive consumer; stops counting past `limit`.
int nesting_depth(std::string_view text, int limit) {
  int depth = 0;
  int deepest = 0;
  bool in_string = false;
  bool escaped = false;
  for (char c : text) {
    if (in_string) {
      if (escaped) {
        escaped = false;
      } else if (c == '\\') {
        escaped = true;
      } else if (c == '"') {
        in_string = false;
      }
      continue;
    }
    switch (c) {
      case '"':
        in_string = true;
        break;
      case '[':
      case '{':
        if (++depth > deepest) deepest = depth;
        if (deepest > limit) return deepest;
        break;
      case ']':
      case '}':
        --depth;
        break;
      default:
        break;
    }
  }
  return deepest;
}

json invalid(const json& id, std::string detail) {
  return make_error(id, RpcError::invalid_request("Invalid Request: " + std::move(detail)));
}

/// Validates one element of a line; on success fills `out` and returns null, else returns the
/// error response owed for it.
json validate(json& value, const ParseLimits& limits, Request& out) {
  if (!value.is_object()) return invalid(nullptr, "expected a JSON object");

  // The id is read first so that errors about the other members can echo it.
  json reply_id = nullptr;
  const auto id_it = value.find("id");
  const bool has_id = id_it != value.end();
  if (has_id) {
    const json& id = *id_it;
    if (id.is_string() && id.get_ref<const std::string&>().size() > limits.max_id_bytes) {
      return invalid(nullptr, "'id' longer than " + std::to_string(limits.max_id_bytes) + " bytes");
    }
    if (!id.is_string() && !id.is_number() && !id.is_null()) {
      return invalid(nullptr, "'id' must be a string, a number or null");
    }
    reply_id = id;
  }

  const auto version = value.find("jsonrpc");
  if (version == value.end()) return invalid(reply_id, "missing \"jsonrpc\": \"2.0\"");
  if (!version->is_string() || version->get_ref<const std::string&>() != "2.0") {
    return invalid(reply_id, "'jsonrpc' must be \"2.0\"");
  }

  const auto method = value.find("method");
  if (method == value.end()) return invalid(reply_id, "missing 'method'");
  if (!method->is_string()) return invalid(reply_id, "'method' must be a string");

  const auto params = value.find("params");
  if (params != value.end() && !params->is_object() && !params->is_array()) {
    return invalid(reply_id, "'params' must be an object or an array");
  }

  if (has_id) out.id = std::move(reply_id);
  out.method = std::move(method->get_ref<std::string&>());
  if (params != value.end()) out.params = std::move(*params);
  return nullptr;
}

Entry to_entry(json& value, const ParseLimits& limits) {
  Request request;
  json error = validate(value, limits, request);
  if (!error.is_null()) return error;
  return request;
}

}  // namespace

Message parse_message(std::string_view line, const ParseLimits& limits) {
  Message message;
  if (nesting_depth(line, limits.max_depth) > limits.max_depth) {
    message.entries.emplace_back(make_error(
        nullptr, RpcError(ErrorCode::parse_error,
                          "Parse error: nesting deeper than " + std::to_string(limits.max_depth))));
    return message;
  }

  json value;
  try {
    value = json::parse(line.begin(), line.end());
  } catch (const json::parse_error& e) {
    // e.what() quotes the offending input; only the byte offset goes back to the client.
    message.entries.emplace_back(make_error(
        nullptr, RpcError(ErrorCode::parse_error,
                          "Parse error: invalid JSON at byte " + std::to_string(e.byte))));
    return message;
  } catch (const json::exception&) {
    message.entries.emplace_back(
        make_error(nullptr, RpcError(ErrorCode::parse_error, "Parse error: number out of range")));
    return message;
  }

  if (!value.is_array()) {
    message.entries.push_back(to_entry(value, limits));
    return message;
  }
  if (value.empty()) {
    message.entries.emplace_back(invalid(nullptr, "empty batch"));
    return message;
  }
  if (value.size() > limits.max_batch) {
    message.entries.emplace_back(
        invalid(nullptr, "batch of more than " + std::to_string(limits.max_batch) + " requests"));
    return message;
  }
  message.batch = true;
  message.entries.reserve(value.size());
  for (json& element : value) message.entries.push_back(to_entry(element, limits));
  return message;
}

json make_result(const json& id, json result) {
  return json{{"jsonrpc", "2.0"}, {"id", id}, {"result", std::move(result)}};
}

json make_error(const json& id, const RpcError& error) {
  json body{{"code", error.code}, {"message", error.message}};
  if (!error.data.is_null()) body["data"] = error.data;
  return json{{"jsonrpc", "2.0"}, {"id", id}, {"error", std::move(body)}};
}

json make_notification(std::string_view method, json params) {
  json message{{"jsonrpc", "2.0"}, {"method", method}};
  if (!params.is_null()) message["params"] = std::move(params);
  return message;
}

std::string to_line(const json& message) {
  std::string line = message.dump(-1, ' ', false, json::error_handler_t::replace);
  line.push_back('\n');
  return line;
}

}  // namespace coil::protocol
