// The escaping log formatter (see log_format.hpp).
#include "coil/daemon/log_format.hpp"

#include <memory>
#include <string_view>

#include <fmt/format.h>
#include <spdlog/pattern_formatter.h>

namespace coil::daemon {

namespace {

class EscapedMessage final : public spdlog::custom_flag_formatter {
 public:
  void format(const spdlog::details::log_msg& msg, const std::tm&,
              spdlog::memory_buf_t& dest) override {
    const std::string_view text(msg.payload.data(), msg.payload.size());
    for (std::size_t i = 0; i < text.size(); ++i) {
      const auto c = static_cast<unsigned char>(text[i]);
      if (c == 0xC2 && i + 1 < text.size() && static_cast<unsigned char>(text[i + 1]) < 0xA0 &&
          static_cast<unsigned char>(text[i + 1]) >= 0x80) {
        fmt::format_to(std::back_inserter(dest), "\\u{:04X}",
                       static_cast<unsigned char>(text[++i]));
      } else if (c == '\n') {
        dest.append(std::string_view("\\n"));
      } else if (c == '\r') {
        dest.append(std::string_view("\\r"));
      } else if (c == '\t') {
        dest.append(std::string_view("\\t"));
      } else if (c < 0x20 || c == 0x7F) {
        fmt::format_to(std::back_inserter(dest), "\\x{:02X}", c);
      } else {
        dest.push_back(static_cast<char>(c));
      }
    }
  }
  std::unique_ptr<custom_flag_formatter> clone() const override {
    return std::make_unique<EscapedMessage>();
  }
};

}  // namespace

void use_escaped_messages(spdlog::logger& logger) {
  auto formatter = std::make_unique<spdlog::pattern_formatter>();
  // spdlog's default pattern ("%+"), spelled out so that the message is ours.
  formatter->add_flag<EscapedMessage>('*').set_pattern("[%Y-%m-%d %H:%M:%S.%e] [%n] [%^%l%$] %*");
  logger.set_formatter(std::move(formatter));
}

}  // namespace coil::daemon
