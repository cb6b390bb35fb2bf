// Evaluation: the env a controller is evaluated in, K deterministic laps of any Controller (a
// policy, the classical controller and its speed-scale search, the NMPC), and the paper's
// results columns (Table resultsTable) computed from the laps' per-step traces. Torch stays in
// the .cc files.
#ifndef DRIFTLAB_TRAINER_EVALUATION_H_
#define DRIFTLAB_TRAINER_EVALUATION_H_

#include <atomic>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "base/status.h"
#include "sim/controller.h"
#include "sim/env.h"
#include "sim/reward.h"
#include "trainer/classical_controller.h"

namespace driftlab {

// One evaluation episode: every step's info, and how it ended.
struct LapTrace {
  std::vector<StepInfo> steps;
  EndReason end_reason = EndReason::kNone;
  double lap_time_s = 0.0;  // Valid when end_reason is kGoal.
};

// The paper's columns. Angles in degrees, as in the paper's table.
struct EvaluationSummary {
  int laps = 0;
  int completed = 0;  // Laps that reached the goal.
  double completion_rate = 0.0;
  std::map<std::string, int> end_reasons;             // "goal", "collision", ...
  double lap_time_min_s = 0.0, lap_time_avg_s = 0.0;  // Over completed laps; 0 when none.
  double sideslip_max_deg = 0.0;                    // Largest |beta| over every step of every lap.
  double sideslip_avg_of_lap_max_deg = 0.0;         // Mean over laps of each lap's max |beta|.
  double speed_max_mps = 0.0, speed_avg_mps = 0.0;  // Avg: time-weighted over all steps.
  double yaw_error_max_deg = 0.0, yaw_error_avg_deg = 0.0;  // |e_psi| to the reference.
  // Lateral offset to the track centreline: the signed value where |offset| is largest, and the
  // signed time-weighted mean (the paper prints signs: "+0.1", "-0.2").
  double offset_max_m = 0.0, offset_avg_m = 0.0;
};

// Summarises `laps`. Steps are weighted by their duration (the time between consecutive steps),
// so averages are time averages whatever the control rate.
EvaluationSummary SummariseLaps(const std::vector<LapTrace>& laps);

// The env configuration for evaluating a controller: a policy runs in its preset's env (the
// training env when the preset is empty); the classical controller gets the full throttle range
// and no action smoothing. Laps start at the start line. `settings` are the run's training
// settings (PolicyLocation::settings, "name=value,..."): the env's are repeated, so that the
// policy sees the observation it was trained on. INVALID_ARGUMENT for an unknown preset or
// setting. The plant is the nominal one: the caller sets its randomisation.
StatusOr<EnvConfig> EvaluationEnvConfig(const std::string& preset_name, bool classical,
                                        const std::string& settings = "");

// A trained policy (a SAC checkpoint, `policy_pt`) as a Controller: its actor's deterministic
// action for each observation. `name` is what its laps store (a preset's name). Fails with the
// checkpoint's load error, or INVALID_ARGUMENT when the policy does not take `env`'s observation
// size. The controller may be used with any env of that observation and action size.
StatusOr<std::unique_ptr<Controller>> LoadPolicyController(const std::string& policy_pt,
                                                           const DriftEnv& env,
                                                           const std::string& name = "policy");

// Runs K episodes deterministically (seeds seed, seed + 1, ...) with `controller` (Reset after
// every env.Reset, then Act until the episode ends); returns every lap's per-step trace. Fails
// with the first failing Act's or Step's status; stops early with CANCELLED when `cancel` is set
// between laps.
StatusOr<std::vector<LapTrace>> RunEvaluationLaps(DriftEnv& env, Controller& controller, int laps,
                                                  uint64_t seed,
                                                  const std::atomic<bool>* cancel = nullptr);

// The same with the policy at `policy_pt` (LoadPolicyController) or, when it is empty, the
// classical controller (`classical`, default: ForSurface of the env's surface).
StatusOr<std::vector<LapTrace>> RunEvaluationLaps(
    DriftEnv& env, const std::string& policy_pt, int laps, uint64_t seed,
    const std::atomic<bool>* cancel = nullptr,
    const std::optional<ClassicalControllerConfig>& classical = std::nullopt);

// How the classical controller's speed scale is searched (SearchSpeedScale; docs/trainer.md).
// Scales live on a grid of `resolution`: every option is rounded to a multiple of it.
struct SpeedScaleSearchOptions {
  double max_scale = 1.0;    // Tried first: the reference's own speed.
  double coarse_step = 0.1;  // Down from max_scale by this until a lap completes ...
  double min_scale = 0.4;    // ... but not below this. Under ~1/3 a lap outlasts the env's
                             // automatic step limit (3 x the reference's time + 10 s) anyway.
  double resolution = 0.01;  // Then bisection up to the failed scale above, to this width.
  // INVALID_ARGUMENT naming the field unless 0 < resolution <= coarse_step and
  // resolution <= min_scale <= max_scale.
  Status IsValid() const;
};

struct SpeedScaleTrial {
  double speed_scale = 0.0;
  bool completed = false;
};

struct SpeedScaleSearchSummary {
  bool completed = false;    // Some scale completed.
  double speed_scale = 0.0;  // The largest completing scale found; 0 when none completed.
  std::vector<SpeedScaleTrial> trials;  // In the order tried.
};

// Searches the largest speed scale in [min_scale, max_scale] with which `completes` (one trial
// lap) returns true: max_scale; then max_scale - coarse_step, - 2 coarse_step, ..., min_scale,
// until one completes; then bisection between it and the failed scale above it, on the grid of
// `resolution`, until they are one resolution apart. The result completed and the scale one
// resolution above it failed (or is above max_scale): the largest completing scale when
// completion is monotone in the scale, a well-defined local one otherwise. At most
// (max - min) / coarse_step + 1 + log2(coarse_step / resolution) trials (11 with the defaults).
// `completes`'s error is returned as it is; `options` must be valid.
StatusOr<SpeedScaleSearchSummary> SearchSpeedScale(
    const std::function<StatusOr<bool>(double speed_scale)>& completes,
    const SpeedScaleSearchOptions& options = {});

// The classical controller for `env` (the floor of a results table should finish).
struct ClassicalControllerChoice {
  ClassicalControllerConfig config;  // ForSurface of the env's surface at the chosen scale.
  bool completed = false;            // Its trial lap at `seed` reached the goal.
  LapTrace lap;                      // That trial lap (the one a lap at `seed` repeats).
  SpeedScaleSearchSummary search;
  std::string note;  // Empty when completed; else what failed and what it drives at.
};

// ForSurface of the env's surface at the speed scale SearchSpeedScale finds, each trial a
// deterministic lap at `seed` (RunEvaluationLaps). When no scale completes, the scale whose lap
// went farthest, and `note` says so. CANCELLED when `cancel` is set.
StatusOr<ClassicalControllerChoice> ChooseClassicalController(
    DriftEnv& env, uint64_t seed, const std::atomic<bool>* cancel = nullptr,
    const SpeedScaleSearchOptions& options = {});

}  // namespace driftlab

#endif  // DRIFTLAB_TRAINER_EVALUATION_H_
