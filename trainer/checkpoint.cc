#include "trainer/checkpoint.h"

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <system_error>

#include "trainer/trainer.h"

namespace driftlab {

namespace {

// Writes into DIR/name.tmp with `save`, then renames it over DIR/name.
Status ReplaceAtomically(const std::string& dir, const std::string& name,
                         const std::function<Status(const std::string&)>& save) {
  namespace fs = std::filesystem;
  const fs::path tmp = fs::path(dir) / (name + ".tmp"), final_dir = fs::path(dir) / name;
  const fs::path old = fs::path(dir) / (name + ".old");
  std::error_code ec;
  fs::remove_all(tmp, ec);
  fs::create_directories(tmp, ec);
  if (ec) return Status::Internal(tmp.string() + ": cannot create: " + ec.message());
  if (Status s = save(tmp.string()); !s.ok()) return s;
  fs::remove_all(old, ec);
  if (fs::exists(final_dir)) fs::rename(final_dir, old, ec);
  fs::rename(tmp, final_dir, ec);
  if (ec) return Status::Internal(final_dir.string() + ": cannot replace: " + ec.message());
  fs::remove_all(old, ec);
  return Status::Ok();
}

}  // namespace

Status SaveCheckpointAtomically(const Trainer& trainer, const std::string& dir,
                                const std::string& name) {
  return ReplaceAtomically(dir, name,
                           [&trainer](const std::string& d) { return trainer.SaveCheckpoint(d); });
}

Status SaveBestPolicyAtomically(const Trainer& trainer, const std::string& dir) {
  return ReplaceAtomically(dir, "best",
                           [&trainer](const std::string& d) { return trainer.SavePolicy(d); });
}

PolicyLocation LocatePolicy(const std::string& policy, PolicyChoice choice) {
  namespace fs = std::filesystem;
  PolicyLocation loc;
  std::string p = policy;
  if (choice == PolicyChoice::kBest &&
      fs::is_regular_file(fs::path(p) / "best" / "checkpoint.pt")) {
    p = (fs::path(p) / "best").string();
    loc.checkpoint = "best";
  } else if (fs::is_directory(fs::path(p) / "checkpoint")) {
    p = (fs::path(p) / "checkpoint").string();
  }
  if (fs::is_directory(p)) p = (fs::path(p) / "checkpoint.pt").string();
  loc.checkpoint_pt = p;
  std::ifstream meta(fs::path(p).parent_path() / "trainer.txt");
  std::string line;
  while (loc.preset.empty() && std::getline(meta, line)) {
    const auto at = line.find("preset=");
    if (at == std::string::npos) continue;
    loc.preset = line.substr(at + 7, line.find(' ', at) - at - 7);
    const auto surface = line.find(" surface=");
    if (surface != std::string::npos) {
      loc.surface = line.substr(surface + 9, line.find(' ', surface + 9) - surface - 9);
    }
    const auto settings = line.find(" settings=");
    if (settings != std::string::npos) {
      loc.settings = line.substr(settings + 10, line.find(' ', settings + 10) - settings - 10);
    }
  }
  return loc;
}

StatusOr<CheckpointCounters> ReadCheckpointCounters(const std::string& dir) {
  const std::string file = (std::filesystem::path(dir) / "trainer.txt").string();
  std::ifstream in(file);
  CheckpointCounters c;
  std::string k1, k2;
  if (!(in >> k1 >> c.episodes_done >> k2 >> c.env_steps) || k1 != "episodes_done" ||
      k2 != "env_steps") {
    return Status::InvalidArgument(file + ": missing or not a trainer checkpoint");
  }
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("train_time_s ", 0) == 0) {
      c.train_time_s = std::strtod(line.c_str() + 13, nullptr);
    }
  }
  return c;
}

}  // namespace driftlab
