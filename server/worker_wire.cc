#include "server/worker_wire.h"

#include "server/api.h"

namespace driftlab {

void ToWire(const PlanRecord& p, pb::WorkerPlan* out) {
  out->set_id(p.id);
  out->set_run_id(p.run_id);
  out->set_track(p.track);
  out->set_closed(p.closed);
  out->set_lap_time_s(p.lap_time_s);
  out->set_converged(p.converged);
  out->set_summary_json(p.summary_json);
  ToProto(p.nodes, out->mutable_nodes());
  out->set_surface(p.surface);
}

PlanRecord FromWire(const pb::WorkerPlan& p) {
  PlanRecord out;
  out.id = p.id();
  out.run_id = p.run_id();
  out.track = p.track();
  out.closed = p.closed();
  out.lap_time_s = p.lap_time_s();
  out.converged = p.converged();
  out.summary_json = p.summary_json();
  out.nodes = FromProto(p.nodes());
  out.surface = p.surface();
  return out;
}

void ToWire(const LapRecord& l, pb::WorkerLap* out) {
  out->set_run_id(l.run_id);
  out->set_track(l.track);
  out->set_method(l.method);
  out->set_completed(l.completed);
  out->set_end_reason(l.end_reason);
  out->set_lap_time_s(l.lap_time_s);
  ToProto(l, out->mutable_statistics());
  ToProto(l.trace, out->mutable_trace());
  out->set_surface(l.surface);
}

LapRecord FromWire(const pb::WorkerLap& l) {
  LapRecord out;
  out.run_id = l.run_id();
  out.track = l.track();
  out.method = l.method();
  out.completed = l.completed();
  out.end_reason = l.end_reason();
  out.lap_time_s = l.lap_time_s();
  const pb::LapStatistics& s = l.statistics();
  out.sideslip_max_deg = s.sideslip_max_deg();
  out.speed_max_mps = s.speed_max_mps();
  out.speed_avg_mps = s.speed_avg_mps();
  out.yaw_error_max_deg = s.yaw_error_max_deg();
  out.yaw_error_avg_deg = s.yaw_error_avg_deg();
  out.offset_max_m = s.offset_max_m();
  out.offset_avg_m = s.offset_avg_m();
  out.trace = FromProto(l.trace());
  out.surface = l.surface();
  return out;
}

void ResultToWire(const JobRecord& j, pb::WorkerResult* out) {
  out->set_plan_id(j.plan_id);
  out->mutable_lap_ids()->Add(j.lap_ids.begin(), j.lap_ids.end());
  out->set_lap_time_s(j.lap_time_s);
  out->set_converged(j.converged);
  out->set_has_checkpoint(j.has_checkpoint);
  out->set_episodes_done(j.episodes_done);
  out->set_env_steps(j.env_steps);
  out->set_checkpoint_episode(j.checkpoint_episode);
  out->set_first_lap_time_s(j.first_lap_time_s);
  out->set_first_lap_episode(j.first_lap_episode);
  out->set_best_lap_time_s(j.best_lap_time_s);
  ToProto(j.statistics, out->mutable_statistics());
}

void ApplyResult(const pb::WorkerResult& r, JobRecord* j) {
  j->plan_id = r.plan_id();
  j->lap_ids.assign(r.lap_ids().begin(), r.lap_ids().end());
  j->lap_time_s = r.lap_time_s();
  j->converged = r.converged();
  j->has_checkpoint = r.has_checkpoint();
  j->episodes_done = r.episodes_done();
  j->env_steps = r.env_steps();
  j->checkpoint_episode = r.checkpoint_episode();
  j->first_lap_time_s = r.first_lap_time_s();
  j->first_lap_episode = r.first_lap_episode();
  j->best_lap_time_s = r.best_lap_time_s();
  j->statistics = FromProto(r.statistics());
}

void ToWire(const RunRecord& r, const CheckpointRecord& latest, pb::WorkerRun* out) {
  out->set_id(r.id);
  out->set_kind(static_cast<pb::JobKind>(static_cast<int>(r.kind)));
  for (const auto& [k, v] : r.params) (*out->mutable_params())[k] = v;
  out->set_config_json(r.config_json);
  out->set_checkpoint_path(latest.path);
  out->set_checkpoint_episode(static_cast<int32_t>(latest.episode));
  out->set_state(static_cast<pb::JobState>(static_cast<int>(r.state)));
  out->set_job_id(r.job_id);
}

}  // namespace driftlab
