// The exception the config loader throws: every problem found in one file, each at its JSON path.
#pragma once

#include <stdexcept>
#include <string>
#include <vector>

namespace coil::config {

/// One problem in a config file.
struct ConfigIssue {
  /// JSON pointer (RFC 6901) of the offending value, e.g. "/current_sources/1/baud"; "" for
  /// the whole document.
  std::string path;
  /// What is wrong: the offending value (truncated) and what is allowed.
  std::string message;
};

/// Thrown by parse() and load_file() when a config is not valid. Carries all problems found
/// in the document, in document order as far as the loader could tell; what() is one line per
/// problem, "SOURCE: PATH: MESSAGE".
class ConfigError : public std::runtime_error {
 public:
  /// `issues` must not be empty.
  ConfigError(std::string source_name, std::vector<ConfigIssue> issues);

  /// The name given for the document (a file name, "builtin sim.json").
  const std::string& source_name() const noexcept { return source_name_; }
  /// Every problem found.
  const std::vector<ConfigIssue>& issues() const noexcept { return issues_; }
  /// The path of the first problem (the one a caller reports when it reports only one).
  const std::string& path() const noexcept { return issues_.front().path; }

 private:
  std::string source_name_;
  std::vector<ConfigIssue> issues_;
};

}  // namespace coil::config
