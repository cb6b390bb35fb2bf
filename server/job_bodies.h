// The job bodies: what a plan, train or evaluate job does, proto-free. Each takes its Options
// (validated by IsValid before the job is queued) and reports through the JobContext (progress,
// metrics with the stable names of docs/server.md, results) into the store. The gRPC layer only
// converts a request into these Options.
#ifndef DRIFTLAB_SERVER_JOB_BODIES_H_
#define DRIFTLAB_SERVER_JOB_BODIES_H_

#include <cstdint>
#include <map>
#include <memory>
#include <string>

#include "base/status.h"
#include "planner/planner.h"
#include "server/jobs.h"
#include "server/store.h"
#include "sim/env.h"
#include "sim/reference.h"
#include "sim/track.h"
#include "trainer/trainer.h"

namespace driftlab {

struct PlanJobOptions {
  std::shared_ptr<const Track> track;  // Required.
  std::string track_label;             // How runs name the track ("senato", "csv:upload").
  PlannerOptions planner;
  // OK, or the first bad setting (field() names the PlannerOptions field).
  Status IsValid() const;
  // The settings after defaults, as a run's params.
  std::map<std::string, std::string> Params() const;
};

struct TrainJobOptions {
  std::shared_ptr<const Track> track;  // The circuit. Required.
  std::string track_label;
  std::shared_ptr<const Reference> reference;  // A stored plan of the track; null: make one.
  int64_t reference_plan_id = 0;               // Its id, for the params.
  TrainingPreset preset = TrainingPreset::kMltTgrl;
  TrainerConfig config;  // The preset's (TrainerConfig::ForPreset) with the request's settings.
  int checkpoint_every = 50;  // Episodes, [1, 10000000].
  std::string runs_dir;       // Checkpoints go to runs_dir/<run id>/.
  // A checkpoint to continue from (TrainJobSpec.resume_run: the run's latest); empty: start
  // afresh.
  std::string resume_checkpoint;
  Status IsValid() const;
  std::map<std::string, std::string> Params() const;
};

struct EvaluateJobOptions {
  std::shared_ptr<const Track> track;  // Required.
  std::string track_label;
  std::shared_ptr<const Reference> reference;  // A stored plan; null: see centreline.
  int64_t reference_plan_id = 0;
  bool centreline = false;  // Centreline reference; false and no plan: plan the track.
  bool classical = false;   // The classical controller, else the policy below.
  // The NMPC tracker (planner/nmpc_controller.h) of `nmpc_plan` (the stored reference plan's;
  // null: the track planned for tracking, PlanForTracking).
  bool nmpc = false;
  std::shared_ptr<const Plan> nmpc_plan;
  int64_t policy_run_id = 0;
  std::string policy_pt;          // The policy's checkpoint file.
  std::string policy_checkpoint;  // "best" or "final": which of the run's policies it is.
  std::string method;             // Stored with each lap: "classical" or the policy's preset.
  EnvConfig env;
  int laps = 10;      // [1, 1000].
  uint64_t seed = 1;  // Lap k uses seed + k.
  // Each lap's friction and mass within +-this fraction, drawn from the lap's seed; [0, 0.5]
  // (EvaluateJobSpec.randomisation). Applied to env.plant by the job.
  double randomisation = 0.0;
  Status IsValid() const;
  std::map<std::string, std::string> Params() const;
};

// The job bodies. They return CANCELLED when the context's cancel flag stops them.
Status RunPlanJob(const PlanJobOptions& options, JobContext& ctx);
Status RunTrainJob(const TrainJobOptions& options, JobContext& ctx);
Status RunEvaluateJob(const EvaluateJobOptions& options, JobContext& ctx);

// A lap driven outside the server (LapService.CreateLap), as the client gives it.
struct RecordedLapInput {
  std::shared_ptr<const Track> track;       // Required.
  std::string track_label;                  // As LapRecord::track.
  std::string method;                       // 1 to 64 printable ASCII bytes.
  std::string surface = "tarmac";           // A catalogue name.
  int64_t run_id = 0;                       // 0: none.
  EndReason end_reason = EndReason::kNone;  // kNone: the lap had not ended.
  double lap_time_s = 0.0;                  // On kGoal: the time at the line; else 0.
  TraceTable trace;  // Columns as the proto's Trace names for a lap; see RecordedLap.
};

// The lap as the store keeps it, its statistics computed here (as an evaluate job's laps, by
// SummariseLaps), never taken from the client. The trace needs x_m, y_m, speed_mps, sideslip_rad
// and time_s (strictly increasing, first >= 0), 2 to kMaxRecordedLapRows rows of finite values,
// and no column the lap trace does not name (or named twice); s_m and offset_m are projected
// from x_m, y_m onto the track's centreline (replacing given ones), and every row lies within
// 10 m of the track's edges. On kGoal, lap_time_s lies within the last step and the trace
// covers the lap (97% of a closed track's length; the last 3% of an open one reached).
// INVALID_ARGUMENT naming the field ("lap.trace.columns[2]", "lap.lap_time_s", ...) otherwise.
constexpr int kMaxRecordedLapRows = 20000;
StatusOr<LapRecord> RecordedLap(const RecordedLapInput& input);

// A stored plan as a tracking reference. NOT_FOUND when there is no such plan.
StatusOr<std::shared_ptr<const Reference>> ReferenceFromStoredPlan(Store& store, int64_t plan_id);
// A stored plan as the planner made it (nodes with their controls, the surface and slip-ratio
// bounds from its summary), for an NMPC to track. NOT_FOUND when there is no such plan.
StatusOr<std::shared_ptr<const Plan>> PlanFromStore(Store& store, int64_t plan_id);

// A plan's nodes as stored: s_m, x_m, y_m, yaw_rad, speed_mps, sideslip_rad, yaw_rate_radps,
// offset_m, heading_error_rad, steer_rad, slip_ratio, time_s.
TraceTable PlanNodesTable(const Plan& plan);

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_JOB_BODIES_H_
