#include "server/signals.h"

#include <time.h>

#include <csignal>

namespace driftlab {
namespace {

std::atomic<bool> g_cancel{false};
std::atomic<long long> g_first_ns{0};

long long NowNs() {
  timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);  // Async-signal-safe.
  return static_cast<long long>(t.tv_sec) * 1000000000LL + t.tv_nsec;
}

// The first signal asks for a clean stop. A repeat within kSameRequestNs is the same request
// delivered twice (`timeout` signals its command and then the command's process group; a
// terminal's Ctrl-C reaches every process of the foreground group); a later one kills.
constexpr long long kSameRequestNs = 1000000000LL;

void OnSignal(int sig) {
  const long long now = NowNs();
  if (!g_cancel.exchange(true)) {
    g_first_ns.store(now);
    return;
  }
  const long long first = g_first_ns.load();
  // first == 0: the first handler (on another thread) has not stored its time yet: the same
  // request.
  if (first == 0 || now - first < kSameRequestNs) return;
  std::signal(sig, SIG_DFL);
  std::raise(sig);
}

}  // namespace

const std::atomic<bool>* InstallCancelOnSignal() {
  struct sigaction sa = {};
  sa.sa_handler = OnSignal;
  sigemptyset(&sa.sa_mask);
  sigaddset(&sa.sa_mask, SIGINT);  // Neither handler interrupts the other on one thread.
  sigaddset(&sa.sa_mask, SIGTERM);
  sigaction(SIGINT, &sa, nullptr);
  sigaction(SIGTERM, &sa, nullptr);
  return &g_cancel;
}

}  // namespace driftlab
