// Ctrl-C while coilctl follows a stream (a sweep's progress, notifications).
#pragma once

namespace coil::coilctl {

/// For its lifetime, Ctrl-C sets a flag instead of ending the process, so the loop that follows
/// the stream (it waits at most 200 ms at a time) can ask, detach or stop cleanly. The default
/// handler is back once it is destroyed.
class InterruptCatcher {
 public:
  InterruptCatcher();
  ~InterruptCatcher();
  InterruptCatcher(const InterruptCatcher&) = delete;
  InterruptCatcher& operator=(const InterruptCatcher&) = delete;

  /// Whether Ctrl-C was pressed since the last call.
  bool take();
  /// Whether Ctrl-C was pressed (and not taken).
  bool pressed() const;
};

}  // namespace coil::coilctl
