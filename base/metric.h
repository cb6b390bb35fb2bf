// A metric point: one value of a named quantity at a step, as jobs report them and the store
// keeps them. Metric keys are stable names (docs/server.md lists them per job kind).
#ifndef DRIFTLAB_BASE_METRIC_H_
#define DRIFTLAB_BASE_METRIC_H_

#include <cstdint>
#include <string>

namespace driftlab {

struct MetricPoint {
  std::string key;           // e.g. "episode_return", "critic_loss", "lap_time_s".
  int64_t step = 0;          // Episode, update, lap or solver iteration, by key.
  double value = 0.0;        // NaN survives the store's round trip.
  double wall_time_s = 0.0;  // Since the job started.
};

}  // namespace driftlab

#endif  // DRIFTLAB_BASE_METRIC_H_
