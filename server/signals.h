// Cooperative cancellation for the one-shot commands: the first SIGINT/SIGTERM sets a flag that
// the planner or trainer polls; another one a second or more later takes the default action
// (kill). Repeats within that second are taken as the same request: `timeout` delivers its
// signal to the command and again to its process group, and a clean stop must survive that.
#ifndef DRIFTLAB_SERVER_SIGNALS_H_
#define DRIFTLAB_SERVER_SIGNALS_H_

#include <atomic>

namespace driftlab {

// Installs the handlers and returns the flag they set.
const std::atomic<bool>* InstallCancelOnSignal();

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_SIGNALS_H_
