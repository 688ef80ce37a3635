// What coilctl says about a command line it cannot run, beyond CLI11's own messages.
#pragma once

#include <CLI/CLI.hpp>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

namespace coil::coilctl {

/// The optimal-string-alignment distance: insertions, deletions, substitutions and swaps of two
/// neighbours ("stauts" → "status" is 1) each count one.
std::size_t edit_distance(std::string_view a, std::string_view b);

/// The candidate closest to `word` by edit_distance, if it is close enough to be a slip of the
/// keyboard (at most 2 edits, and fewer than half of the word's letters); the first on a tie.
std::optional<std::string> closest(std::string_view word,
                                   const std::vector<std::string>& candidates);

/// After `app.parse` failed with `error`: "unknown command 'stauts'; did you mean 'status'?"
/// (or "unknown command 'x'; commands: a, b, ...") when the failure is a word where a
/// subcommand was expected (CLI11 says only "A subcommand is required" or lists extras), for
/// the deepest subcommand the line reached; nullopt for any other error.
std::optional<std::string> unknown_command_message(const CLI::App& app,
                                                   const CLI::ParseError& error);

}  // namespace coil::coilctl
