// Every shipped track converges from the default planner options (1 m grid, mesh continuation).
// The slowest test of the suite (~3.5 min of CPU); tracks are planned two at a time.
#include <gtest/gtest.h>

#include <atomic>
#include <mutex>
#include <thread>
#include <vector>

#include "planner/planner.h"
#include "sim/builtin_tracks.h"

namespace driftlab {
namespace {

TEST(PlannerAllTracksTest, EveryShippedTrackConvergesFromTheDefaults) {
  std::vector<std::string> names;
  for (const BuiltinTrackInfo& t : ListBuiltinTracks()) {
    if (t.kind == "file") names.push_back(t.name);
  }
  ASSERT_EQ(names.size(), 10u);
  std::vector<StatusOr<Plan>> plans(names.size(), Status::Internal("not run"));
  std::atomic<size_t> next{0};
  auto worker = [&] {
    for (size_t i = next++; i < names.size(); i = next++) {
      StatusOr<Track> track = LoadBuiltinTrack(names[i]);
      plans[i] = track.ok() ? PlanMinimumLapTime(*track, PlannerOptions()) : track.status();
    }
  };
  std::vector<std::thread> pool;
  for (int k = 0; k < 2; ++k) pool.emplace_back(worker);
  for (std::thread& t : pool) t.join();
  for (size_t i = 0; i < names.size(); ++i) {
    ASSERT_TRUE(plans[i].ok()) << names[i] << ": " << plans[i].status().ToString();
    const Plan& p = *plans[i];
    EXPECT_TRUE(p.summary.converged) << names[i] << ": " << p.summary.termination;
    EXPECT_LE(p.summary.max_scaled_defect, 1e-6) << names[i];
    EXPECT_LE(p.summary.max_boundary_violation_m, 1e-3) << names[i];
    // A lap is never faster than a point mass with the same friction on the same path.
    EXPECT_GE(p.lap_time_s, PointMassLapTime(p)) << names[i];
    RecordProperty(names[i] + "_lap_time_s", std::to_string(p.lap_time_s));
  }
}

}  // namespace
}  // namespace driftlab
