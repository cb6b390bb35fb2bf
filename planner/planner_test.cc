#include "planner/planner.h"

#include <gtest/gtest.h>

#include "sim/builtin_tracks.h"

namespace driftlab {
namespace {

TEST(PlannerTest, Smoke) {
  const Track track = LoadBuiltinTrack("senato").value();
  PlannerOptions o;
  o.ds_m = 2.0;
  o.coarse_levels = 1;
  StatusOr<Plan> plan = PlanMinimumLapTime(track, o, {nullptr, [](const PlannerProgress& p) {
    printf("level %d/%d outer %d lap %.4f defect %.3g\n", p.level, p.levels, p.outer_iteration, p.lap_time_s, p.max_scaled_defect);
  }});
  ASSERT_TRUE(plan.ok()) << plan.status().ToString();
  printf("%s\n", PlanSummaryJson(*plan).c_str());
}

}  // namespace
}  // namespace driftlab
