// coild's log line format: spdlog's default, with the message escaped.
#pragma once

#include <spdlog/logger.h>

namespace coil::daemon {

/// Gives `logger` spdlog's default pattern with the message written escaped: a line feed,
/// carriage return, tab, any other control byte (C0, DEL) and a C1 control (U+0080..U+009F)
/// appear as `\n`, `\r`, `\t`, `\xNN`, `\u00NN`. Whatever string from a client or a device a
/// message carries (a name, a device's reply, a path), every log entry stays one line of text:
/// none can forge a line of its own or drive the terminal that shows the log.
void use_escaped_messages(spdlog::logger& logger);

}  // namespace coil::daemon
