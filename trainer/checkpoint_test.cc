#include "trainer/checkpoint.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <memory>
#include <string>

#include "sim/builtin_tracks.h"
#include "trainer/trainer.h"

namespace driftlab {
namespace {

namespace fs = std::filesystem;

// A fresh, empty directory under the test's temporary directory.
std::string FreshDir(const std::string& name) {
  const fs::path dir = fs::path(::testing::TempDir()) / ("driftlab_checkpoint_test_" + name);
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir.string();
}

std::unique_ptr<Trainer> TinyTrainer() {
  auto track = std::make_shared<Track>(LoadBuiltinTrack("senato").value());
  auto ref = std::make_shared<Reference>(Reference::Centreline(*track, {}).value());
  Curriculum curriculum;
  curriculum.circuit = {track, ref};
  TrainerConfig c;
  c.sac.hidden_units = 16;
  c.sac.batch_size = 16;
  c.sac.buffer_capacity = 1000;
  return Trainer::Create(curriculum, TrainerConfig::ForPreset(TrainingPreset::kClRl, c), nullptr)
      .value();
}

TEST(CheckpointTest, SaveAtomicallyReplacesTheCheckpointAndLeavesNoTemporaries) {
  const std::string dir = FreshDir("save");
  std::unique_ptr<Trainer> trainer = TinyTrainer();
  ASSERT_TRUE(SaveCheckpointAtomically(*trainer, dir).ok());
  // A stale temporary from a killed save is discarded; a second save replaces the first.
  fs::create_directories(fs::path(dir) / "checkpoint.tmp" / "junk");
  ASSERT_TRUE(SaveCheckpointAtomically(*trainer, dir).ok());
  EXPECT_TRUE(fs::exists(fs::path(dir) / "checkpoint" / "checkpoint.pt"));
  EXPECT_TRUE(fs::exists(fs::path(dir) / "checkpoint" / "trainer.txt"));
  EXPECT_FALSE(fs::exists(fs::path(dir) / "checkpoint.tmp"));
  EXPECT_FALSE(fs::exists(fs::path(dir) / "checkpoint.old"));
  // The saved checkpoint loads into a trainer of the same config.
  EXPECT_TRUE(TinyTrainer()->LoadCheckpoint((fs::path(dir) / "checkpoint").string()).ok());
}

TEST(CheckpointTest, LocatePolicyAcceptsTheRunTheCheckpointDirectoryOrThePtFile) {
  const std::string dir = FreshDir("locate");
  ASSERT_TRUE(SaveCheckpointAtomically(*TinyTrainer(), dir).ok());
  const std::string pt = (fs::path(dir) / "checkpoint" / "checkpoint.pt").string();
  for (const std::string& given : {dir, (fs::path(dir) / "checkpoint").string(), pt}) {
    const PolicyLocation loc = LocatePolicy(given);
    EXPECT_EQ(loc.checkpoint_pt, pt) << given;
    EXPECT_EQ(loc.preset, "cl-rl") << given;
  }
  // Without a trainer.txt beside it the preset is unknown.
  const std::string bare = FreshDir("bare");
  std::ofstream(fs::path(bare) / "policy.pt") << "x";
  const PolicyLocation loc = LocatePolicy((fs::path(bare) / "policy.pt").string());
  EXPECT_EQ(loc.checkpoint_pt, (fs::path(bare) / "policy.pt").string());
  EXPECT_EQ(loc.preset, "");
}

}  // namespace
}  // namespace driftlab
