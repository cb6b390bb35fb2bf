// Cooperative cancellation for the one-shot commands: the first SIGINT/SIGTERM sets a flag that
// the planner or trainer polls; the second takes the default action (kill).
#ifndef DRIFTLAB_SERVER_SIGNALS_H_
#define DRIFTLAB_SERVER_SIGNALS_H_

#include <atomic>

namespace driftlab {

// Installs the handlers and returns the flag they set.
const std::atomic<bool>* InstallCancelOnSignal();

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_SIGNALS_H_
