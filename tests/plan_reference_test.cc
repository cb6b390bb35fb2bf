// Cross-component: a plan written by the planner is read back by the simulator as a reference
// (the data hand-over between planner and trainer), with its states and lap time intact.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>

#include "planner/planner.h"
#include "sim/builtin_tracks.h"
#include "sim/reference.h"

namespace driftlab {
namespace {

TEST(PlanReferenceTest, PlanCsvRoundTripsIntoAReference) {
  PlannerOptions o;
  o.ds_m = 4.0;
  const Plan plan = PlanMinimumLapTime(LoadBuiltinTrack("rounded_rectangle").value(), o).value();
  const std::string path = ::testing::TempDir() + "/rr_plan.csv";
  std::ofstream(path) << PlanToCsv(plan);
  StatusOr<Reference> ref = Reference::LoadPlanCsv(path);
  ASSERT_TRUE(ref.ok()) << ref.status().ToString();
  EXPECT_TRUE(ref->closed());
  EXPECT_NEAR(ref->total_time_s(), plan.lap_time_s, 1e-6);
  double hint = 0.0;
  for (const PlanNode& n : plan.nodes) {
    const FrenetPoint f = ref->path().Project({n.x_m, n.y_m}, hint);
    hint = f.s_m;
    // The reference's spline (re-sampled at uniform arc length) runs through every node.
    EXPECT_LT(std::abs(f.l_m), 0.05);
    const ReferenceSample s = ref->At(f.s_m);
    // Linear between the reference's own nodes (~4 m apart here).
    EXPECT_NEAR(s.speed_mps, n.speed_mps, 0.15);
    EXPECT_NEAR(s.sideslip_rad, n.sideslip_rad, 0.01);
    const double dt = std::abs(s.time_s - n.time_s);  // Node 0 may project onto s = L.
    EXPECT_LT(std::min(dt, std::abs(dt - plan.lap_time_s)), 0.02);
  }
}

TEST(PlanReferenceTest, BadPlanFilesAreNamed) {
  const std::string path = ::testing::TempDir() + "/bad_plan.csv";
  std::ofstream(path) << "# driftlab plan: track x, closed, lap time 10 s\n1,2,3\n";
  StatusOr<Reference> ref = Reference::LoadPlanCsv(path);
  ASSERT_FALSE(ref.ok());
  EXPECT_NE(ref.status().message().find(path + ":2: expected 12 fields"), std::string::npos)
      << ref.status().message();
  std::ofstream(path)
      << "# driftlab plan: track x, closed, lap time 10 s\n0,0,abc,0,0,0,0,0,0,0,0,0\n";
  EXPECT_NE(Reference::LoadPlanCsv(path).status().message().find(":2: field 3 is not a number"),
            std::string::npos);
  std::ofstream(path) << "0,0,5,5\n";  // A track file, not a plan.
  EXPECT_FALSE(Reference::LoadPlanCsv(path).ok());
  EXPECT_EQ(Reference::LoadPlanCsv("/nonexistent.csv").status().code(), StatusCode::kNotFound);
}

}  // namespace
}  // namespace driftlab
