#include "interrupt.hpp"

#include <csignal>

namespace coil::coilctl {
namespace {

volatile std::sig_atomic_t g_interrupted = 0;

void on_sigint(int) { g_interrupted = 1; }

}  // namespace

InterruptCatcher::InterruptCatcher() {
  g_interrupted = 0;
  std::signal(SIGINT, on_sigint);
}

InterruptCatcher::~InterruptCatcher() { std::signal(SIGINT, SIG_DFL); }

bool InterruptCatcher::take() {
  if (!g_interrupted) return false;
  g_interrupted = 0;
  return true;
}

bool InterruptCatcher::pressed() const { return g_interrupted != 0; }

}  // namespace coil::coilctl
