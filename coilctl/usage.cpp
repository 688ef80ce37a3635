#include "usage.hpp"

#include <algorithm>
#include <numeric>

namespace coil::coilctl {

std::size_t edit_distance(std::string_view a, std::string_view b) {
  // Three rows: the swap of two neighbours looks two rows back.
  std::vector<std::size_t> before(b.size() + 1), previous(b.size() + 1), row(b.size() + 1);
  std::iota(previous.begin(), previous.end(), std::size_t{0});
  for (std::size_t i = 1; i <= a.size(); ++i) {
    row[0] = i;
    for (std::size_t j = 1; j <= b.size(); ++j) {
      std::size_t cost = a[i - 1] == b[j - 1] ? 0 : 1;
      row[j] = std::min({previous[j] + 1, row[j - 1] + 1, previous[j - 1] + cost});
      if (i > 1 && j > 1 && a[i - 1] == b[j - 2] && a[i - 2] == b[j - 1]) {
        row[j] = std::min(row[j], before[j - 2] + 1);
      }
    }
    std::swap(before, previous);
    std::swap(previous, row);
  }
  return previous[b.size()];
}

std::optional<std::string> closest(std::string_view word,
                                   const std::vector<std::string>& candidates) {
  std::optional<std::string> best;
  std::size_t best_distance = 0;
  for (const auto& c : candidates) {
    std::size_t d = edit_distance(word, c);
    if (d <= 2 && 2 * d < word.size() && (!best || d < best_distance)) {
      best = c;
      best_distance = d;
    }
  }
  return best;
}

std::optional<std::string> unknown_command_message(const CLI::App& app,
                                                   const CLI::ParseError& error) {
  if (dynamic_cast<const CLI::RequiredError*>(&error) == nullptr &&
      dynamic_cast<const CLI::ExtrasError*>(&error) == nullptr) {
    return std::nullopt;
  }
  // The deepest subcommand parsed is the one whose subcommand the stray word should have been.
  const CLI::App* at = &app;
  for (auto parsed = at->get_subcommands(); !parsed.empty(); parsed = at->get_subcommands()) {
    at = parsed.front();
  }
  // Option groups are unnamed subcommands: not commands.
  auto all = at->get_subcommands([](const CLI::App* s) { return !s->get_name().empty(); });
  if (all.empty()) return std::nullopt;
  // Words no option or positional took (fallthrough hands them up to the top-level app).
  auto stray = app.remaining();
  auto word = std::find_if(stray.begin(), stray.end(),
                           [](const std::string& w) { return !w.empty() && w[0] != '-'; });
  if (word == stray.end()) return std::nullopt;
  std::vector<std::string> names;
  for (const auto* sub : all) names.push_back(sub->get_name());
  std::string where = at == &app ? "" : at->get_name() + " ";
  std::string message = "unknown command '" + where + *word + "'";
  if (auto guess = closest(*word, names)) {
    return message + "; did you mean '" + where + *guess + "'?";
  }
  std::string list;
  for (const auto& n : names) list += (list.empty() ? "" : ", ") + n;
  return message + "; " + (where.empty() ? "commands" : where + "commands") + ": " + list;
}

}  // namespace coil::coilctl
