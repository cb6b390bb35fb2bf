// Cross-component: the classical controller is the floor of every results table, so it finishes
// every shipped track (`driftlabd track list`) on every surface, on the reference `driftlabd
// evaluate --classical` gives it (the centreline with the conservative profile), at the speed
// scale ChooseClassicalController finds for the evaluation's default seed (1). Each cell runs the
// search and nothing else: the search's last completing trial lap is the lap that evaluation
// repeats. Cells run on two threads (each has its own env).
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <cstdio>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "server/workflows.h"
#include "sim/builtin_tracks.h"
#include "trainer/evaluation.h"

namespace driftlab {
namespace {

struct Cell {
  std::string track, surface;
  Status status;
  ClassicalControllerChoice choice;
  double reference_lap_time_s = 0.0;
};

void RunCell(Cell* cell) {
  StatusOr<Track> loaded = LoadBuiltinTrack(cell->track);
  if (!loaded.ok()) {
    cell->status = loaded.status();
    return;
  }
  auto track = std::make_shared<Track>(std::move(loaded).value());
  const Surface surface = SurfaceByName(cell->surface).value();
  StatusOr<std::shared_ptr<const Reference>> ref =
      CentrelineReference(*track, surface, /*classical=*/true);
  if (!ref.ok()) {
    cell->status = ref.status();
    return;
  }
  cell->reference_lap_time_s = (*ref)->total_time_s();
  EnvConfig config = EvaluationEnvConfig("", /*classical=*/true).value();
  config.plant.vehicle.surface = surface;
  StatusOr<std::unique_ptr<DriftEnv>> env = DriftEnv::Create(track, *ref, config);
  if (!env.ok()) {
    cell->status = env.status();
    return;
  }
  StatusOr<ClassicalControllerChoice> choice = ChooseClassicalController(**env, /*seed=*/1);
  if (!choice.ok()) {
    cell->status = choice.status();
    return;
  }
  cell->choice = std::move(choice).value();
}

TEST(ClassicalFloorTest, EveryShippedTrackOnEverySurfaceCompletesALap) {
  std::vector<Cell> cells;
  for (const char* surface : {"tarmac", "gravel", "snow"}) {
    for (const BuiltinTrackInfo& t : ListBuiltinTracks()) {
      cells.emplace_back();
      cells.back().track = t.name;
      cells.back().surface = surface;
    }
  }
  ASSERT_GE(cells.size(), 3u * 18u);  // 10 files and 8 generated tracks.
  std::atomic<size_t> next{0};
  std::vector<std::thread> workers;
  for (int w = 0; w < 2; ++w) {
    workers.emplace_back([&] {
      for (size_t i = next++; i < cells.size(); i = next++) RunCell(&cells[i]);
    });
  }
  for (std::thread& w : workers) w.join();
  std::printf("| track | surface | scale | trials | end | lap s | x reference |\n");
  for (const Cell& c : cells) {
    ASSERT_TRUE(c.status.ok()) << c.track << " on " << c.surface << ": " << c.status.message();
    const LapTrace& lap = c.choice.lap;
    EXPECT_TRUE(c.choice.completed) << c.track << " on " << c.surface << ": " << c.choice.note;
    EXPECT_EQ(lap.end_reason, EndReason::kGoal) << c.track << " on " << c.surface;
    // The search ends on a completing scale no lower than its floor.
    EXPECT_GE(c.choice.config.speed_scale, SpeedScaleSearchOptions().min_scale - 1e-9);
    std::printf("| %s | %s | %.2f | %zu | %s at %.0f m | %.2f | %.2f |\n", c.track.c_str(),
                c.surface.c_str(), c.choice.config.speed_scale, c.choice.search.trials.size(),
                EndReasonName(lap.end_reason), lap.steps.back().progress_m, lap.lap_time_s,
                lap.lap_time_s / c.reference_lap_time_s);
  }
}

}  // namespace
}  // namespace driftlab
