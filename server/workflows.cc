#include "server/workflows.h"

#include <sstream>

#include "sim/builtin_tracks.h"

namespace driftlab {

StatusOr<std::shared_ptr<const Reference>> ReferenceFromPlan(const Plan& plan) {
  std::vector<ReferencePoint> pts;
  for (const PlanNode& n : plan.nodes) {
    pts.push_back({n.x_m, n.y_m, n.yaw_rad, n.speed_mps, n.sideslip_rad, n.yaw_rate_radps, n.time_s,
                   n.steer_rad, n.slip_ratio});
  }
  return ReferenceFromNodes(pts, plan.closed, plan.lap_time_s, plan.track_name + ":plan",
                            plan.options.vehicle.surface.name, plan.options.vehicle.surface.mu);
}

StatusOr<std::shared_ptr<const Reference>> CentrelineReference(const Track& track,
                                                               const Surface& surface,
                                                               bool classical) {
  // The defaults are tarmac's (mu 0.6, 2.9 m/s^2 of rear-axle grip); other surfaces scale them.
  SpeedProfileOptions profile;
  const double scale = surface.mu / profile.mu;
  profile.mu = surface.mu;
  profile.max_accel_mps2 *= scale;
  profile.max_decel_mps2 *= scale;
  if (classical) {
    profile.mu = surface.mu * 2.0 / 3.0;
    profile.max_decel_mps2 = 1.0 * scale;
  }
  StatusOr<Reference> r = Reference::Centreline(track, profile);
  if (!r.ok()) return r.status();
  r->set_surface(surface.name, surface.mu);
  return std::shared_ptr<const Reference>(std::make_shared<Reference>(std::move(r).value()));
}

StatusOr<std::shared_ptr<const Reference>> ReferenceFromNodes(
    const std::vector<ReferencePoint>& points, bool closed, double lap_time_s,
    const std::string& name, const std::string& surface, double surface_mu) {
  StatusOr<Reference> ref = Reference::FromPoints(points, closed, lap_time_s, name);
  if (!ref.ok()) return ref.status();
  ref->set_surface(surface, surface_mu);
  return std::shared_ptr<const Reference>(std::make_shared<Reference>(std::move(ref).value()));
}

StatusOr<std::shared_ptr<const Reference>> PlanReference(const Track& track, const Surface& surface,
                                                         const NoteFn& note,
                                                         const std::atomic<bool>* cancel) {
  StatusOr<Plan> plan = PlanForTracking(track, surface, note, cancel);
  if (!plan.ok()) return plan.status();
  return ReferenceFromPlan(*plan);
}

StatusOr<Plan> PlanForTracking(const Track& track, const Surface& surface, const NoteFn& note,
                               const std::atomic<bool>* cancel) {
  PlannerOptions o;
  o.vehicle.surface = surface;
  o.ds_m = 2.0;
  o.boundary_margin_m = 0.5;
  if (note) note("planning " + track.name() + " on " + surface.name + " ...");
  PlannerControl control;
  control.cancel = cancel;
  StatusOr<Plan> plan = PlanMinimumLapTime(track, o, control);
  if (!plan.ok()) return plan.status();
  // A reference needs a good plan, not the planner's 1e-6 defect tolerance.
  if (!plan->summary.converged) {
    if (plan->summary.max_scaled_defect > 1e-3 || plan->summary.max_boundary_violation_m > 0.05) {
      return Status::FailedPrecondition("the plan of '" + track.name() +
                                        "' did not converge: " + plan->summary.termination);
    }
    if (note) {
      std::ostringstream os;
      os << "note: the plan of " << track.name() << " stopped short of the tolerances (max "
         << "scaled defect " << plan->summary.max_scaled_defect << "); used as a reference";
      note(os.str());
    }
  }
  return plan;
}

StatusOr<TrainingTask> MakeTask(std::shared_ptr<const Track> track, bool use_plan,
                                const Surface& surface, const NoteFn& note,
                                const std::atomic<bool>* cancel) {
  TrainingTask task;
  task.track = std::move(track);
  if (use_plan) {
    StatusOr<std::shared_ptr<const Reference>> ref =
        PlanReference(*task.track, surface, note, cancel);
    if (!ref.ok()) return ref.status();
    task.reference = *ref;
  } else {
    StatusOr<std::shared_ptr<const Reference>> ref =
        CentrelineReference(*task.track, surface, false);
    if (!ref.ok()) return ref.status();
    task.reference = *ref;
  }
  return task;
}

StatusOr<Curriculum> BuildCurriculum(TrainingPreset preset, const TrainingTask& circuit,
                                     const Surface& surface, const NoteFn& note,
                                     const std::atomic<bool>* cancel) {
  Curriculum curriculum;
  curriculum.circuit = circuit;
  if (!PresetUsesCurriculum(preset)) return curriculum;
  const bool plans = PresetUsesPlans(preset);
  std::vector<std::string> names = {"straight"};
  for (int level = 1; level <= 5; ++level) names.push_back("hairpin-" + std::to_string(level));
  for (const std::string& name : names) {
    StatusOr<Track> track = LoadBuiltinTrack(name);
    if (!track.ok()) return track.status();
    StatusOr<TrainingTask> task =
        MakeTask(std::make_shared<Track>(std::move(track).value()), plans, surface, note, cancel);
    if (!task.ok()) return task.status();
    (name == "straight" ? curriculum.straight : curriculum.hairpins).push_back(*task);
  }
  return curriculum;
}

}  // namespace driftlab
