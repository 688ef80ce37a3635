/// JSON-RPC 2.0 codec: parse one NDJSON line into requests, build responses and notifications.
#pragma once

#include <cstddef>
#include <optional>
#include <string>
#include <string_view>
#include <variant>
#include <vector>

#include <nlohmann/json.hpp>

#include "coil/protocol/errors.hpp"

namespace coil::protocol {

/// One well-formed JSON-RPC 2.0 request.
struct Request {
  /// The id (string, number or null) to echo; empty for a notification, which gets no reply.
  std::optional<nlohmann::json> id;
  std::string method;
  /// An object or an array; null when the request had no `params`.
  nlohmann::json params;

  bool is_notification() const noexcept { return !id.has_value(); }
};

/// One element of a line: a request to dispatch, or the error response already owed for an
/// invalid element (built by `make_error`, id null unless a valid id could be read).
using Entry = std::variant<Request, nlohmann::json>;

/// A parsed line. A parse error, an empty batch or an oversized batch is a single entry holding
/// the error response with `batch` false, because JSON-RPC answers those with one object.
struct Message {
  bool batch = false;
  std::vector<Entry> entries;
};

/// Limits applied while parsing, so hostile input stays cheap.
struct ParseLimits {
  /// Arrays/objects nested deeper than this are a parse error (protects recursive consumers).
  int max_depth = 32;
  /// More batch elements than this are one -32600 (bounds the reply to a small line).
  std::size_t max_batch = 256;
  /// Longer string ids are invalid (ids are echoed back verbatim).
  std::size_t max_id_bytes = 256;
};

/// Parses and validates one line (without its '\n'). Never throws for bad input: malformed JSON
/// (including invalid UTF-8 and binary garbage) gives -32700; valid JSON that is not a request
/// (missing/wrong `jsonrpc`, non-string `method`, bad id type, non-structured `params`, empty
/// batch) gives -32600 for that element.
Message parse_message(std::string_view line, const ParseLimits& limits = {});

/// `{"jsonrpc":"2.0","id":id,"result":result}`.
nlohmann::json make_result(const nlohmann::json& id, nlohmann::json result);

/// `{"jsonrpc":"2.0","id":id,"error":{"code","message"[,"data"]}}`.
nlohmann::json make_error(const nlohmann::json& id, const RpcError& error);

/// `{"jsonrpc":"2.0","method":method[,"params":params]}`; params omitted when null.
nlohmann::json make_notification(std::string_view method, nlohmann::json params = nullptr);

/// Compact single-line serialisation with the trailing '\n'. Invalid UTF-8 in strings is
/// replaced (U+FFFD) rather than throwing, so any value can be sent.
std::string to_line(const nlohmann::json& message);

}  // namespace coil::protocol
