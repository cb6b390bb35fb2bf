// `driftlabd train` and `driftlabd evaluate`. The server binary is where the planner and the
// trainer meet: plans are computed (or read) here and handed to the trainer as references.
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <memory>
#include <ostream>
#include <sstream>

#include "base/angles.h"
#include "base/json.h"
#include "planner/nmpc_controller.h"
#include "planner/planner.h"
#include "server/commands.h"
#include "server/signals.h"
#include "server/workflows.h"
#include "sim/builtin_tracks.h"
#include "trainer/blas.h"
#include "trainer/checkpoint.h"
#include "trainer/evaluation.h"
#include "trainer/train_metrics.h"
#include "trainer/trainer.h"

namespace driftlab {
namespace {

constexpr const char* kTrainUsage =
    "usage: driftlabd train --preset P --track <file|name>\n"
    "       [--plan plan.csv] [--episodes N] [--stages M,P] [--seed S] [--out DIR] [--resume]\n"
    "       [--quiet] [--until-lap] [--surface tarmac|gravel|snow] [--allow-surface-mismatch]\n"
    "       [--checkpoint-every N] [--overlap] [--update-threads 1|2]\n"
    "       [--max-env-steps N] [--max-train-time S] [--settings name=value,...]\n"
    "presets: mlt-tgrl, mlt-rl, cl-tgrl, cl-rl, cai2020, mlt-tgrl-no-end-reward, mlt-tgrl-no-aas,\n"
    "         mlt-tgrl-tuned (tuned beside the paper: docs/trainer.md)\n"
    "--settings: named settings on top of the preset, applied in order (docs/trainer.md); known:\n"
    "  throttle_min, observe_vehicle_state, observe_reference_ahead, lookahead_points,\n"
    "  lookahead_spacing_m, start_in_reference_state, steer_feedforward, steer_feedforward_s,\n"
    "  spin_heading_error_deg, train_randomisation, failure_penalty, failure_penalty_decay_per_s,\n"
    "  initial_alpha, alpha_lr, reward_scale, eval_laps, eval_randomisation\n"
    "every 10 circuit episodes 5 deterministic laps on a plant randomised by +-10 % are driven;\n"
    "the best of them so far is kept as DIR/best (what evaluate uses by default)\n"
    "writes DIR/metrics.jsonl (episode, update, stage and evaluation records), DIR/checkpoint/ "
    "(agent,\n"
    "replay buffer, counters: everything --resume needs to continue the same run; replaced\n"
    "atomically every N episodes, default 50, and at the end), DIR/summary.json (with the\n"
    "plan's lap time and the first deterministic evaluation lap, run every 10 circuit episodes)\n"
    "--until-lap stops at the first evaluation lap without collision\n"
    "--overlap collects on one thread while another updates (same update ratio, not\n"
    "bit-reproducible; default: the sequential loop, bit-identical for a seed)\n"
    "--update-threads: threads one SAC update runs on (default 2; results are the same)\n"
    "--max-env-steps, --max-train-time: a budget, the run's total (a resumed run counts its\n"
    "earlier steps and time): stop after N env steps (evaluation laps excluded), the episode in\n"
    "progress abandoned, or S seconds of training; with either, --episodes defaults to no\n"
    "limit (10000000)\n"
    "exit codes: 0 done, 1 bad input or failure, 2 usage, 130 cancelled (checkpoint written)\n";
constexpr const char* kEvaluateUsage =
    "usage: driftlabd evaluate (--policy RUN_DIR|CKPT | --classical | --nmpc) --track <file|name>\n"
    "       [--plan plan.csv | --centreline] [--preset P] [--laps K] [--seed S] [--json]\n"
    "       [--surface tarmac|gravel|snow] [--allow-surface-mismatch]\n"
    "       [--randomisation F] [--checkpoint best|final] [--trace-out laps.csv]\n"
    "--trace-out: every step of every lap as CSV (where and how each lap ended)\n"
    "--randomisation: each lap's friction and mass ~ U[1 - F, 1 + F] x nominal, F in [0, 0.5]\n"
    "(default 0: the nominal plant; studies evaluate at 0.1)\n"
    "--checkpoint: a run directory's best evaluated policy (default, when it has one) or its\n"
    "final one\n"
    "the env is configured for the run's preset and surface (from its checkpoint, or --preset\n"
    "and --surface); a plan or policy from another surface is refused unless allowed; --nmpc\n"
    "plans the track and tracks that plan (docs/nmpc.md); --nmpc --preset P drives it in P's\n"
    "action space and action smoothing (is P's reference drivable there?)\n"
    "exit codes: 0 done, 1 bad input, 2 usage\n";

bool ParseInt(const std::string& s, long long lo, long long hi, long long* v) {
  char* end = nullptr;
  *v = std::strtoll(s.c_str(), &end, 10);
  return !s.empty() && *end == '\0' && *v >= lo && *v <= hi;
}

// The circuit's task by name or file (the one-shot commands may read files).
StatusOr<TrainingTask> MakeNamedTask(const std::string& name, bool use_plan, const Surface& surface,
                                     const NoteFn& note) {
  StatusOr<Track> track = LoadTrack(name);
  if (!track.ok()) return track.status();
  return MakeTask(std::make_shared<Track>(std::move(track).value()), use_plan, surface, note);
}

// A --surface value as a catalogue surface; prints the error and returns false otherwise.
bool ParseSurface(const std::string& command, const std::string& name, Surface* out,
                  std::ostream& err) {
  StatusOr<Surface> s = SurfaceByName(name);
  if (!s.ok()) {
    err << "driftlabd " << command << ": --surface: unknown surface '" << name
        << "'; known: " << SurfaceNames() << "\n";
    return false;
  }
  *out = *s;
  return true;
}

// Metrics as JSON lines (one line per callback: its kind, step and wall time, then each metric
// by the stable names of TrainMetrics, the same as the server's train jobs), plus a one-line
// progress display on a terminal, and checkpoints every `every` episodes.
class JsonLinesSink {
 public:
  JsonLinesSink(std::ostream* file, std::ostream& err, bool progress)
      : file_(file),
        err_(err),
        progress_(progress),
        start_(std::chrono::steady_clock::now()),
        metrics_([this](const char* kind, std::vector<MetricPoint> points) { Write(kind, points); },
                 [this] { return Elapsed(); }) {
    metrics_.after_episode = [this](const EpisodeMetrics& m) { AfterEpisode(m); };
    metrics_.after_evaluation = [this](const EvaluationMetrics& m) {
      if (m.best && trainer_ && checkpoint_status_.ok()) {
        checkpoint_status_ = SaveBestPolicyAtomically(*trainer_, dir_);
      }
      if (progress_ && m.completed > 0) {
        err_ << "\nevaluation after episode " << m.episode << ": " << m.completed << " of "
             << m.laps << " laps, mean " << m.lap_time_mean_s << " s" << (m.best ? " (best)" : "")
             << "\n";
      }
    };
  }
  MetricsSink* sink() { return &metrics_; }
  // Checkpoints every `every` episodes into `dir` (an episode boundary: safe to save).
  void CheckpointEvery(const Trainer* trainer, std::string dir, int every) {
    trainer_ = trainer;
    dir_ = std::move(dir);
    every_ = every;
  }
  Status checkpoint_status() const { return checkpoint_status_; }

 private:
  double Elapsed() const {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
  }
  void Write(const char* kind, const std::vector<MetricPoint>& points) {
    if (!file_ || points.empty()) return;
    *file_ << std::setprecision(8) << "{\"type\":\"" << kind << "\",\"step\":" << points[0].step
           << ",\"wall_time_s\":" << points[0].wall_time_s;
    for (const MetricPoint& p : points)
      *file_ << "," << JsonString(p.key) << ":" << JsonNumber(p.value);
    *file_ << "}\n";
    if (std::strcmp(kind, "update") != 0) file_->flush();
  }
  static std::string JsonNumber(double v) {
    if (!std::isfinite(v)) return "null";
    std::ostringstream os;
    os << std::setprecision(10) << v;
    return os.str();
  }
  void AfterEpisode(const EpisodeMetrics& m) {
    if (trainer_ && every_ > 0 && (m.episode + 1) % every_ == 0 && checkpoint_status_.ok()) {
      checkpoint_status_ = SaveCheckpointAtomically(*trainer_, dir_);
    }
    if (progress_) {
      err_ << "\repisode " << m.episode + 1 << "  stage " << m.stage << " (" << m.track
           << ")  return " << std::fixed << std::setprecision(0) << m.episode_return << "  "
           << m.end_reason << "  steps " << m.env_steps << "  " << std::setprecision(1)
           << m.wall_time_s << " s      " << std::defaultfloat << std::flush;
    }
  }

  std::ostream* file_;
  std::ostream& err_;
  bool progress_;
  std::chrono::steady_clock::time_point start_;
  TrainMetrics metrics_;
  const Trainer* trainer_ = nullptr;
  std::string dir_;
  int every_ = 0;
  Status checkpoint_status_;
};

}  // namespace

int RunTrainCommand(const std::vector<std::string>& args, std::ostream& out, std::ostream& err) {
  std::string preset_name, track_name, plan_path, out_dir, surface_name = "tarmac";
  bool quiet = false, resume = false, allow_mismatch = false;
  int checkpoint_every = 50;
  bool has_episodes = false;
  TrainerConfig base;
  long long v = 0;
  for (size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    const bool has = i + 1 < args.size();
    if (a == "--preset" && has) {
      preset_name = args[++i];
    } else if (a == "--track" && has) {
      track_name = args[++i];
    } else if (a == "--plan" && has) {
      plan_path = args[++i];
    } else if (a == "--out" && has) {
      out_dir = args[++i];
    } else if (a == "--episodes" && has) {
      if (!ParseInt(args[++i], 1, 100000000, &v)) {
        err << "driftlabd train: --episodes needs a whole number >= 1\n" << kTrainUsage;
        return 2;
      }
      base.episodes = static_cast<int>(v);
      has_episodes = true;
    } else if (a == "--max-env-steps" && has) {
      if (!ParseInt(args[++i], 1, 10000000000LL, &v)) {
        err << "driftlabd train: --max-env-steps needs a whole number in [1, 10000000000]\n"
            << kTrainUsage;
        return 2;
      }
      base.max_env_steps = static_cast<int64_t>(v);
    } else if (a == "--max-train-time" && has) {
      const std::string& t = args[++i];
      char* end = nullptr;
      const double seconds = std::strtod(t.c_str(), &end);
      if (t.empty() || *end != '\0' || !(seconds > 0 && seconds <= 31536000)) {
        err << "driftlabd train: --max-train-time needs seconds in (0, 31536000]\n" << kTrainUsage;
        return 2;
      }
      base.max_train_time_s = seconds;
    } else if (a == "--seed" && has) {
      if (!ParseInt(args[++i], 0, (1LL << 62), &v)) {
        err << "driftlabd train: --seed needs a whole number >= 0\n" << kTrainUsage;
        return 2;
      }
      base.seed = static_cast<uint64_t>(v);
      base.sac.seed = static_cast<uint64_t>(v);
    } else if (a == "--stages" && has) {
      const std::string s = args[++i];
      const auto comma = s.find(',');
      long long m = 0, p = 0;
      if (comma == std::string::npos || !ParseInt(s.substr(0, comma), 0, 100000000, &m) ||
          !ParseInt(s.substr(comma + 1), m, 100000000, &p)) {
        err << "driftlabd train: --stages needs M,P with 0 <= M <= P\n" << kTrainUsage;
        return 2;
      }
      base.stage2_episode = static_cast<int>(m);
      base.stage3_episode = static_cast<int>(p);
    } else if (a == "--settings" && has) {
      StatusOr<std::vector<TrainingSetting>> parsed = ParseTrainingSettings(args[++i]);
      if (!parsed.ok()) {
        err << "driftlabd train: --settings: " << parsed.status().message() << "\n";
        return 2;
      }
      base.settings.insert(base.settings.end(), parsed->begin(), parsed->end());
    } else if (a == "--quiet") {
      quiet = true;
    } else if (a == "--until-lap") {
      base.stop_at_first_lap = true;
    } else if (a == "--overlap") {
      base.overlap = true;
    } else if (a == "--update-threads" && has) {
      if (!ParseInt(args[++i], 1, 2, &v)) {
        err << "driftlabd train: --update-threads needs 1 or 2\n" << kTrainUsage;
        return 2;
      }
      base.sac.update_threads = static_cast<int>(v);
    } else if (a == "--surface" && has) {
      surface_name = args[++i];
    } else if (a == "--allow-surface-mismatch") {
      allow_mismatch = true;
    } else if (a == "--resume") {
      resume = true;
    } else if (a == "--checkpoint-every" && has) {
      if (!ParseInt(args[++i], 1, 100000000, &v)) {
        err << "driftlabd train: --checkpoint-every needs a whole number >= 1\n" << kTrainUsage;
        return 2;
      }
      checkpoint_every = static_cast<int>(v);
    } else if (a == "--help" || a == "-h") {
      out << kTrainUsage;
      return 0;
    } else {
      err << "driftlabd train: unknown or incomplete argument '" << a << "'\n" << kTrainUsage;
      return 2;
    }
  }
  if (preset_name.empty() || track_name.empty()) {
    err << "driftlabd train: --preset and --track are required\n" << kTrainUsage;
    return 2;
  }
  StatusOr<TrainingPreset> preset = ParseTrainingPreset(preset_name);
  if (!preset.ok()) {
    err << "driftlabd train: " << preset.status().message() << "\n";
    return 1;
  }
  Surface surface;
  if (!ParseSurface("train", surface_name, &surface, err)) return 1;
  if (!has_episodes && (base.max_env_steps || base.max_train_time_s)) {
    base.episodes = kMaxTrainingEpisodes;  // The budget decides.
  }
  TrainerConfig config = TrainerConfig::ForPreset(*preset, base);
  config.env.plant.vehicle.surface = surface;
  config.env.allow_surface_mismatch = allow_mismatch;
  if (Status s = config.IsValid(); !s.ok()) {
    err << "driftlabd train: " << s.message() << "\n";
    return 1;
  }
  if (resume && out_dir.empty()) {
    err << "driftlabd train: --resume continues the run in --out DIR\n" << kTrainUsage;
    return 2;
  }
  std::ofstream metrics;
  if (!out_dir.empty()) {
    mkdir(out_dir.c_str(), 0755);
    if (!resume) {
      // A new run in an old directory: the old run's best policy is not this run's.
      std::error_code ec;
      for (const char* d : {"best", "best.tmp", "best.old"}) {
        std::filesystem::remove_all(std::filesystem::path(out_dir) / d, ec);
      }
    }
    metrics.open(out_dir + "/metrics.jsonl", resume ? std::ios::app : std::ios::trunc);
    if (!metrics) {
      err << "driftlabd train: cannot write " << out_dir << "/metrics.jsonl\n";
      return 1;
    }
  }
  // The tracks and their references.
  const bool plans = PresetUsesPlans(*preset);
  auto fail = [&err](const Status& s) {
    err << "driftlabd train: " << s.message() << "\n";
    return 1;
  };
  const NoteFn note = [&err, quiet](const std::string& m) {
    if (!quiet) err << m << "\n";
  };
  TrainingTask circuit;
  if (!plan_path.empty()) {
    if (!plans) return fail(Status::InvalidArgument("--plan is for the mlt-* presets"));
    StatusOr<Track> track = LoadTrack(track_name);
    if (!track.ok()) return fail(track.status());
    StatusOr<Reference> ref = Reference::LoadPlanCsv(plan_path);
    if (!ref.ok()) return fail(ref.status());
    circuit.track = std::make_shared<Track>(std::move(track).value());
    circuit.reference = std::make_shared<Reference>(std::move(ref).value());
  } else {
    StatusOr<TrainingTask> task = MakeNamedTask(track_name, plans, surface, note);
    if (!task.ok()) return fail(task.status());
    circuit = *task;
  }
  StatusOr<Curriculum> built = BuildCurriculum(*preset, circuit, surface, note);
  if (!built.ok()) return fail(built.status());
  const Curriculum& curriculum = *built;
  const bool progress = !quiet && isatty(STDERR_FILENO);
  JsonLinesSink sink(metrics.is_open() ? &metrics : nullptr, err, progress);
  StatusOr<std::unique_ptr<Trainer>> trainer = Trainer::Create(curriculum, config, sink.sink());
  if (!trainer.ok()) return fail(trainer.status());
  if (!out_dir.empty()) sink.CheckpointEvery(trainer->get(), out_dir, checkpoint_every);
  if (resume) {
    if (Status s = (*trainer)->LoadCheckpoint(out_dir + "/checkpoint"); !s.ok()) return fail(s);
    if (!quiet) err << "resuming after episode " << (*trainer)->episodes_done() << "\n";
  }
  if (const std::string hint = BlasKernelHint(); !hint.empty() && !quiet) err << hint << "\n";
  const int64_t steps_before = (*trainer)->env_steps();
  const auto run_start = std::chrono::steady_clock::now();
  const Status run = (*trainer)->Run(InstallCancelOnSignal());
  const double run_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - run_start).count();
  const double steps_per_s =
      run_s > 0 ? static_cast<double>((*trainer)->env_steps() - steps_before) / run_s : 0.0;
  if (progress) err << "\n";
  // A failed run keeps the last good checkpoint; a finished or cancelled one (cancellation stops at
  // an episode boundary) is saved.
  if (!run.ok() && run.code() != StatusCode::kCancelled) return fail(run);
  if (!sink.checkpoint_status().ok()) return fail(sink.checkpoint_status());
  if (!out_dir.empty()) {
    if (Status s = SaveCheckpointAtomically(**trainer, out_dir); !s.ok()) return fail(s);
    std::ofstream summary(out_dir + "/summary.json");
    summary << "{\"preset\":\"" << TrainingPresetName(*preset)
            << "\",\"track\":" << JsonString(track_name)
            << ",\"surface\":" << JsonString(surface.name)
            << ",\"episodes_done\":" << (*trainer)->episodes_done()
            << ",\"env_steps\":" << (*trainer)->env_steps()
            << ",\"critic_updates\":" << (*trainer)->agent().critic_updates()
            << ",\"seed\":" << config.seed << ",\"overlap\":" << (config.overlap ? "true" : "false")
            << ",\"update_threads\":" << config.sac.update_threads
            << ",\"blas_core\":" << JsonString(BlasCoreName()) << ",\"run_wall_time_s\":" << run_s
            << ",\"run_env_steps_per_s\":" << steps_per_s
            << ",\"cancelled\":" << (run.code() == StatusCode::kCancelled ? "true" : "false")
            << ",\"budget_spent\":" << ((*trainer)->budget_spent() ? "true" : "false")
            << std::setprecision(8) << ",\"train_time_s\":" << (*trainer)->train_time_s()
            << ",\"plan_lap_time_s\":" << curriculum.circuit.reference->total_time_s();
    const EvaluationMetrics& lap = (*trainer)->first_lap();
    if (lap.episode >= 0) {
      summary << ",\"first_lap\":{\"after_episode\":" << lap.episode
              << ",\"env_steps\":" << lap.env_steps << ",\"wall_time_s\":" << lap.wall_time_s
              << ",\"lap_time_s\":" << lap.lap_time_s << ",\"lap_time_ratio\":"
              << lap.lap_time_s / curriculum.circuit.reference->total_time_s() << "}";
    } else {
      summary << ",\"first_lap\":null";
    }
    const EvaluationMetrics& best = (*trainer)->best_evaluation();
    if (best.episode >= 0) {
      summary << ",\"best_evaluation\":{\"after_episode\":" << best.episode
              << ",\"env_steps\":" << best.env_steps << ",\"laps\":" << best.laps
              << ",\"completed\":" << best.completed
              << ",\"lap_time_mean_s\":" << best.lap_time_mean_s
              << ",\"lap_time_min_s\":" << best.lap_time_min_s
              << ",\"progress_mean_m\":" << best.progress_mean_m << "}";
    } else {
      summary << ",\"best_evaluation\":null";
    }
    summary << ",\"settings\":" << JsonString(FormatTrainingSettings(config.settings));
    summary << "}\n";
  }
  if (run.code() == StatusCode::kCancelled) {
    err << "driftlabd train: cancelled after " << (*trainer)->episodes_done() << " episodes\n";
    return 130;
  }
  out << "trained " << (*trainer)->episodes_done() << " episodes, " << (*trainer)->env_steps()
      << " env steps, " << (*trainer)->agent().critic_updates() << " critic updates; " << std::fixed
      << std::setprecision(1) << run_s << " s, " << std::setprecision(0) << steps_per_s
      << " env steps/s" << ((*trainer)->budget_spent() ? "; the budget is spent" : "") << "\n";
  return 0;
}

int RunEvaluateCommand(const std::vector<std::string>& args, std::ostream& out, std::ostream& err) {
  std::string policy, track_name, plan_path, preset_name, surface_name;
  bool classical = false, nmpc = false, centreline = false, json = false, allow_mismatch = false;
  int laps = 10;
  uint64_t seed = 1;
  double randomisation = 0.0;
  std::string trace_out;
  PolicyChoice choice_of_policy = PolicyChoice::kBest;
  long long v = 0;
  for (size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    const bool has = i + 1 < args.size();
    if (a == "--randomisation" && has) {
      const std::string& t = args[++i];
      char* end = nullptr;
      randomisation = std::strtod(t.c_str(), &end);
      if (t.empty() || *end != '\0' || !(randomisation >= 0.0 && randomisation <= 0.5)) {
        err << "driftlabd evaluate: --randomisation needs a number in [0, 0.5]\n" << kEvaluateUsage;
        return 2;
      }
    } else if (a == "--checkpoint" && has) {
      const std::string& c = args[++i];
      if (c != "best" && c != "final") {
        err << "driftlabd evaluate: --checkpoint is best or final\n" << kEvaluateUsage;
        return 2;
      }
      choice_of_policy = c == "best" ? PolicyChoice::kBest : PolicyChoice::kFinal;
    } else if (a == "--policy" && has) {
      policy = args[++i];
    } else if (a == "--track" && has) {
      track_name = args[++i];
    } else if (a == "--plan" && has) {
      plan_path = args[++i];
    } else if (a == "--classical") {
      classical = true;
    } else if (a == "--nmpc") {
      nmpc = true;
    } else if (a == "--preset" && has) {
      preset_name = args[++i];
    } else if (a == "--centreline") {
      centreline = true;
    } else if (a == "--surface" && has) {
      surface_name = args[++i];
    } else if (a == "--allow-surface-mismatch") {
      allow_mismatch = true;
    } else if (a == "--json") {
      json = true;
    } else if (a == "--trace-out" && has) {
      trace_out = args[++i];
    } else if (a == "--laps" && has) {
      if (!ParseInt(args[++i], 1, 100000, &v)) {
        err << "driftlabd evaluate: --laps needs a whole number >= 1\n" << kEvaluateUsage;
        return 2;
      }
      laps = static_cast<int>(v);
    } else if (a == "--seed" && has) {
      if (!ParseInt(args[++i], 0, (1LL << 62), &v)) {
        err << "driftlabd evaluate: --seed needs a whole number >= 0\n" << kEvaluateUsage;
        return 2;
      }
      seed = static_cast<uint64_t>(v);
    } else if (a == "--help" || a == "-h") {
      out << kEvaluateUsage;
      return 0;
    } else {
      err << "driftlabd evaluate: unknown or incomplete argument '" << a << "'\n" << kEvaluateUsage;
      return 2;
    }
  }
  if (track_name.empty() || (!policy.empty()) + classical + nmpc != 1) {
    err << "driftlabd evaluate: --track and exactly one of --policy, --classical or --nmpc are "
           "required\n"
        << kEvaluateUsage;
    return 2;
  }
  if (nmpc && (centreline || !plan_path.empty())) {
    err << "driftlabd evaluate: --nmpc tracks the track's plan, made here (give neither --plan "
           "nor --centreline)\n"
        << kEvaluateUsage;
    return 2;
  }
  auto fail = [&err](const Status& s) {
    err << "driftlabd evaluate: " << s.message() << "\n";
    return 1;
  };
  // The policy's checkpoint: a run directory, its checkpoint directory, or the .pt file; the env
  // is configured for the run's preset and surface unless --preset and --surface say otherwise.
  std::string trained_on, settings;
  std::string checkpoint_used;
  if (!policy.empty()) {
    const PolicyLocation loc = LocatePolicy(policy, choice_of_policy);
    policy = loc.checkpoint_pt;
    if (preset_name.empty()) preset_name = loc.preset;
    trained_on = loc.surface;
    settings = loc.settings;
    checkpoint_used = loc.checkpoint;
  }
  if (surface_name.empty()) surface_name = trained_on.empty() ? "tarmac" : trained_on;
  Surface surface;
  if (!ParseSurface("evaluate", surface_name, &surface, err)) return 1;
  if (!trained_on.empty() && trained_on != surface.name && !allow_mismatch) {
    return fail(Status::InvalidArgument("the policy was trained on " + trained_on + ", not on " +
                                        surface.name + "; evaluate it there, or allow the " +
                                        "mismatch (--allow-surface-mismatch)"));
  }
  StatusOr<Track> loaded = LoadTrack(track_name);
  if (!loaded.ok()) return fail(loaded.status());
  auto track = std::make_shared<Track>(std::move(loaded).value());
  std::shared_ptr<const Reference> ref;
  std::optional<Plan> nmpc_plan;
  if (nmpc) {
    const NoteFn note = [&err, json](const std::string& m) {
      if (!json) err << m << "\n";
    };
    StatusOr<Plan> p = PlanForTracking(*track, surface, note);
    if (!p.ok()) return fail(p.status());
    nmpc_plan = std::move(p).value();
    StatusOr<std::shared_ptr<const Reference>> r = ReferenceFromPlan(*nmpc_plan);
    if (!r.ok()) return fail(r.status());
    ref = *r;
  } else if (!plan_path.empty()) {
    StatusOr<Reference> r = Reference::LoadPlanCsv(plan_path);
    if (!r.ok()) return fail(r.status());
    ref = std::make_shared<Reference>(std::move(r).value());
  } else if (centreline || classical) {
    StatusOr<std::shared_ptr<const Reference>> r = CentrelineReference(*track, surface, classical);
    if (!r.ok()) return fail(r.status());
    ref = *r;
  } else {
    const NoteFn note = [&err, json](const std::string& m) {
      if (!json) err << m << "\n";
    };
    StatusOr<std::shared_ptr<const Reference>> r = PlanReference(*track, surface, note);
    if (!r.ok()) return fail(r.status());
    ref = *r;
  }
  // The NMPC with --preset drives in that preset's action space and smoothing (its steer is
  // absolute: no feed-forward is added): the check that the preset's reference is drivable
  // there (docs/trainer.md, "Is the reference drivable?"). Without it, in the classical env.
  const bool nmpc_in_policy_env = nmpc && !preset_name.empty();
  StatusOr<EnvConfig> env_config =
      EvaluationEnvConfig(preset_name, (classical || nmpc) && !nmpc_in_policy_env, settings);
  if (!env_config.ok()) return fail(env_config.status());
  if (nmpc_in_policy_env) env_config->steer_feedforward = false;
  env_config->plant.vehicle.surface = surface;
  env_config->plant.friction_randomisation = randomisation;
  env_config->plant.mass_randomisation = randomisation;
  env_config->allow_surface_mismatch = allow_mismatch;
  StatusOr<std::unique_ptr<DriftEnv>> env = DriftEnv::Create(track, ref, *env_config);
  if (!env.ok()) return fail(env.status());
  // The classical controller at the speed scale its search chooses (the same choice as the
  // evaluate job's), or the policy.
  std::unique_ptr<Controller> controller;
  std::optional<ClassicalControllerChoice> choice;
  if (classical) {
    StatusOr<ClassicalControllerChoice> c = ChooseClassicalController(**env, seed);
    if (!c.ok()) return fail(c.status());
    choice = std::move(c).value();
    if (!json) {
      err << (choice->note.empty()
                  ? "classical controller at " + FormatNumber(choice->config.speed_scale) +
                        " x the reference speed (the largest that completes a lap at seed " +
                        std::to_string(seed) + ", " + std::to_string(choice->search.trials.size()) +
                        " trial laps)"
                  : "note: " + choice->note)
          << "\n";
    }
    controller = std::make_unique<ClassicalController>(choice->config);
  } else if (nmpc) {
    StatusOr<std::unique_ptr<NmpcController>> n = NmpcController::Create(*nmpc_plan, **env);
    if (!n.ok()) return fail(n.status());
    controller = std::move(n).value();
  } else {
    StatusOr<std::unique_ptr<Controller>> p = LoadPolicyController(policy, **env, policy);
    if (!p.ok()) return fail(p.status());
    controller = std::move(p).value();
  }
  StatusOr<std::vector<LapTrace>> laps_run =
      RunEvaluationLaps(**env, *controller, laps, seed, nullptr);
  if (!laps_run.ok()) return fail(laps_run.status());
  const std::vector<LapTrace>& traces = *laps_run;
  const EvaluationSummary s = SummariseLaps(traces);
  if (!trace_out.empty()) {
    // Every step of every lap, to look at where and how laps end.
    std::ofstream f(trace_out);
    f << "lap,time_s,track_s_m,progress_m,offset_m,speed_mps,sideslip_deg,yaw_rate_radps,"
         "lateral_error_m,heading_error_deg,steer_deg,steer_action,throttle_action,end_reason\n";
    f << std::setprecision(6);
    for (size_t k = 0; k < traces.size(); ++k) {
      for (size_t i = 0; i < traces[k].steps.size(); ++i) {
        const StepInfo& x = traces[k].steps[i];
        f << k << "," << x.time_s << "," << x.track_s_m << "," << x.progress_m << ","
          << x.centreline_offset_m << "," << x.speed_mps << "," << RadToDeg(x.sideslip_rad) << ","
          << x.yaw_rate_radps << "," << x.lateral_error_m << "," << RadToDeg(x.heading_error_rad)
          << "," << RadToDeg(x.steer_rad) << "," << x.steer_action << "," << x.throttle_action
          << "," << (i + 1 == traces[k].steps.size() ? EndReasonName(traces[k].end_reason) : "")
          << "\n";
      }
    }
    if (!f) return fail(Status::Internal(trace_out + ": cannot write"));
  }
  if (json) {
    out << std::setprecision(8) << "{\"track\":" << JsonString(track->name())
        << ",\"surface\":" << JsonString(surface.name) << ",\"controller\":"
        << JsonString(classical ? "classical"
                      : nmpc    ? "nmpc"
                                : policy);
    if (choice) {
      out << ",\"classical_speed_scale\":" << choice->config.speed_scale
          << ",\"classical_trial_laps\":" << choice->search.trials.size()
          << ",\"classical_scale_completed\":" << (choice->completed ? "true" : "false");
    }
    out << ",\"reference_lap_time_s\":" << ref->total_time_s()
        << ",\"randomisation\":" << randomisation;
    if (!checkpoint_used.empty()) out << ",\"checkpoint\":" << JsonString(checkpoint_used);
    out << ",\"laps\":" << s.laps << ",\"completed\":" << s.completed
        << ",\"completion_rate\":" << s.completion_rate
        << ",\"lap_time_min_s\":" << s.lap_time_min_s << ",\"lap_time_avg_s\":" << s.lap_time_avg_s
        << ",\"sideslip_max_deg\":" << s.sideslip_max_deg
        << ",\"sideslip_avg_of_lap_max_deg\":" << s.sideslip_avg_of_lap_max_deg
        << ",\"speed_max_mps\":" << s.speed_max_mps << ",\"speed_avg_mps\":" << s.speed_avg_mps
        << ",\"yaw_error_max_deg\":" << s.yaw_error_max_deg
        << ",\"yaw_error_avg_deg\":" << s.yaw_error_avg_deg
        << ",\"offset_max_m\":" << s.offset_max_m << ",\"offset_avg_m\":" << s.offset_avg_m
        << ",\"lap_end_progress_m\":[";
    for (size_t k = 0; k < traces.size(); ++k) {
      out << (k ? "," : "") << (traces[k].steps.empty() ? 0.0 : traces[k].steps.back().progress_m);
    }
    out << "],\"end_reasons\":{";
    bool first = true;
    for (const auto& [reason, count] : s.end_reasons) {
      out << (first ? "" : ",") << JsonString(reason) << ":" << count;
      first = false;
    }
    out << "}}\n";
  } else {
    out << std::fixed << std::setprecision(2);
    out << "track " << track->name() << " on " << surface.name << ", " << s.laps << " laps, "
        << s.completed << " completed\n"
        << "lap time (s)          min " << s.lap_time_min_s << "  avg " << s.lap_time_avg_s << "\n"
        << "sideslip (deg)        max " << s.sideslip_max_deg << "  avg of lap max "
        << s.sideslip_avg_of_lap_max_deg << "\n"
        << "speed (m/s)           max " << s.speed_max_mps << "  avg " << s.speed_avg_mps << "\n"
        << "yaw angle error (deg) max " << s.yaw_error_max_deg << "  avg " << s.yaw_error_avg_deg
        << "\n"
        << "L.O. to CL (m)        max " << std::showpos << s.offset_max_m << "  avg "
        << s.offset_avg_m << std::noshowpos << "\n";
    for (const auto& [reason, count] : s.end_reasons)
      out << "end: " << reason << " " << count << "\n";
  }
  return 0;
}

}  // namespace driftlab
