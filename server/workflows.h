// Where the planner and the trainer meet: the steps that the one-shot commands (driftlabd plan,
// train, evaluate) and the server's jobs share. Plans become references here, as data; the
// trainer never links the planner. Trainer-only steps (evaluation laps, checkpoints) live in
// trainer/evaluation.h and trainer/checkpoint.h.
#ifndef DRIFTLAB_SERVER_WORKFLOWS_H_
#define DRIFTLAB_SERVER_WORKFLOWS_H_

#include <atomic>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "base/status.h"
#include "planner/planner.h"
#include "sim/env.h"
#include "trainer/trainer.h"

namespace driftlab {

// Human-readable notes of long steps ("planning senato ..."); may be empty.
using NoteFn = std::function<void(const std::string&)>;

// A plan's raceline as a tracking reference, on the plan's surface.
StatusOr<std::shared_ptr<const Reference>> ReferenceFromPlan(const Plan& plan);

// The plan PlanReference makes a reference of (an NMPC tracks the plan itself).
StatusOr<Plan> PlanForTracking(const Track& track, const Surface& surface, const NoteFn& note,
                               const std::atomic<bool>* cancel = nullptr);

// Plans `track` on `surface` for use as a reference: a 2 m grid with 0.5 m corner clearance so
// that a tracking controller has room (the planner's 5 cm default is for the lap-time bound;
// docs/trainer.md). A plan that stopped short of the tolerances is accepted when its defects
// are small (max scaled defect 1e-3, boundary 5 cm), with a note.
StatusOr<std::shared_ptr<const Reference>> PlanReference(const Track& track, const Surface& surface,
                                                         const NoteFn& note,
                                                         const std::atomic<bool>* cancel = nullptr);

// The centreline with a quasi-steady speed profile at the surface's friction (and acceleration
// limits scaled with it). For the classical controller a conservative profile (2/3 of the
// friction, mu 0.4 on tarmac, and 1 m/s^2 braking there; docs/trainer.md), which it can hold.
StatusOr<std::shared_ptr<const Reference>> CentrelineReference(const Track& track,
                                                               const Surface& surface,
                                                               bool classical);

// A stored plan's nodes (columns as PlanToCsv) as a reference made on `surface` (a name) at
// friction `surface_mu` (0: unknown).
StatusOr<std::shared_ptr<const Reference>> ReferenceFromNodes(
    const std::vector<ReferencePoint>& points, bool closed, double lap_time_s,
    const std::string& name, const std::string& surface, double surface_mu);

// A track with its reference on `surface`: a plan (PlanReference) or the centreline with a
// speed profile.
StatusOr<TrainingTask> MakeTask(std::shared_ptr<const Track> track, bool use_plan,
                                const Surface& surface, const NoteFn& note,
                                const std::atomic<bool>* cancel = nullptr);

// The preset's curriculum around `circuit`: the straight and hairpin-1..5 when the preset uses
// the curriculum, each with the preset's kind of reference on `surface`.
StatusOr<Curriculum> BuildCurriculum(TrainingPreset preset, const TrainingTask& circuit,
                                     const Surface& surface, const NoteFn& note,
                                     const std::atomic<bool>* cancel = nullptr);

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_WORKFLOWS_H_
