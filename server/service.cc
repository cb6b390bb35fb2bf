// The gRPC services. Handlers run on gRPC's callback threads: unary calls finish inline (they
// are short: validation, a store read, or one batch of env steps); WatchJob is a write reactor
// fed by the job runner. Long work runs in the job runner's workers.
#include "server/service.h"

#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <google/protobuf/util/json_util.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstring>
#include <filesystem>
#include <sstream>
#include <thread>

#include "driftlab/v1/driftlab.grpc.pb.h"
#include "planner/planner.h"
#include "server/build_info.h"
#include "server/workflows.h"
#include "sim/angles.h"
#include "sim/builtin_tracks.h"
#include "trainer/evaluation.h"
#include "trainer/trainer.h"

namespace driftlab {
namespace {

namespace pb = ::driftlab::v1;

grpc::Status ToGrpc(const Status& s) {
  switch (s.code()) {
    case StatusCode::kOk: return grpc::Status::OK;
    case StatusCode::kInvalidArgument: return {grpc::StatusCode::INVALID_ARGUMENT, s.message()};
    case StatusCode::kNotFound: return {grpc::StatusCode::NOT_FOUND, s.message()};
    case StatusCode::kFailedPrecondition: return {grpc::StatusCode::FAILED_PRECONDITION, s.message()};
    case StatusCode::kResourceExhausted: return {grpc::StatusCode::RESOURCE_EXHAUSTED, s.message()};
    case StatusCode::kUnavailable: return {grpc::StatusCode::UNAVAILABLE, s.message()};
    case StatusCode::kCancelled: return {grpc::StatusCode::CANCELLED, s.message()};
    case StatusCode::kInternal: return {grpc::StatusCode::INTERNAL, s.message()};
  }
  return {grpc::StatusCode::UNKNOWN, s.message()};
}

// Prefixes the request field that a failure is about.
Status InField(const std::string& field, const Status& s) {
  if (s.ok()) return s;
  return Status(s.code(), field + ": " + s.message());
}

Status OutOfRangeField(const std::string& field, double v, const std::string& range) {
  std::ostringstream os;
  os << field << " = " << v << " is out of range " << range;
  return Status::InvalidArgument(os.str());
}

// ----- enums and records <-> messages --------------------------------------------------------

const char* KindName(pb::JobKind k) {
  switch (k) {
    case pb::JOB_KIND_PLAN: return "plan";
    case pb::JOB_KIND_TRAIN: return "train";
    case pb::JOB_KIND_EVALUATE: return "evaluate";
    default: return "";
  }
}
pb::JobKind KindOf(const std::string& k) {
  if (k == "plan") return pb::JOB_KIND_PLAN;
  if (k == "train") return pb::JOB_KIND_TRAIN;
  if (k == "evaluate") return pb::JOB_KIND_EVALUATE;
  return pb::JOB_KIND_UNSPECIFIED;
}
const char* StateName(pb::JobState s) {
  switch (s) {
    case pb::JOB_STATE_QUEUED: return "queued";
    case pb::JOB_STATE_RUNNING: return "running";
    case pb::JOB_STATE_SUCCEEDED: return "succeeded";
    case pb::JOB_STATE_FAILED: return "failed";
    case pb::JOB_STATE_CANCELLED: return "cancelled";
    case pb::JOB_STATE_INTERRUPTED: return "interrupted";
    default: return "";
  }
}
pb::JobState StateOf(const std::string& s) {
  for (int v = pb::JOB_STATE_QUEUED; v <= pb::JOB_STATE_INTERRUPTED; ++v) {
    if (s == StateName(static_cast<pb::JobState>(v))) return static_cast<pb::JobState>(v);
  }
  return pb::JOB_STATE_UNSPECIFIED;
}

void ToProto(const JobRecord& j, pb::Job* out) {
  out->set_id(j.id);
  out->set_kind(KindOf(j.kind));
  out->set_state(StateOf(j.state));
  out->set_progress(j.progress);
  out->set_progress_text(j.progress_text);
  out->set_created_unix_s(j.created_unix_s);
  out->set_started_unix_s(j.started_unix_s);
  out->set_finished_unix_s(j.finished_unix_s);
  out->set_error(j.error);
  out->set_experiment(j.experiment);
  out->set_run_id(j.run_id);
  out->set_request_id(j.request_id);
  out->set_plan_id(j.plan_id);
  for (int64_t id : j.lap_ids) out->add_lap_ids(id);
  out->set_has_checkpoint(j.has_checkpoint);
  out->set_lap_time_s(j.lap_time_s);
  out->set_last_sequence(j.last_sequence);
}

void ToProto(const TraceTable& t, pb::Trace* out) {
  for (const std::string& c : t.columns) out->add_columns(c);
  out->set_rows(t.rows);
  out->mutable_values()->Add(t.values.begin(), t.values.end());
}

void ToProto(const LapRecord& l, pb::Lap* out) {
  out->set_id(l.id);
  out->set_run_id(l.run_id);
  out->set_track(l.track);
  out->set_method(l.method);
  out->set_completed(l.completed);
  out->set_end_reason(l.end_reason);
  out->set_lap_time_s(l.lap_time_s);
  out->set_sideslip_max_deg(l.sideslip_max_deg);
  out->set_speed_max_mps(l.speed_max_mps);
  out->set_speed_avg_mps(l.speed_avg_mps);
  out->set_yaw_error_max_deg(l.yaw_error_max_deg);
  out->set_offset_max_m(l.offset_max_m);
  out->set_offset_avg_m(l.offset_avg_m);
  out->set_created_unix_s(l.created_unix_s);
  if (!l.trace.empty()) ToProto(l.trace, out->mutable_trace());
}

void ToProto(const RunRecord& r, pb::Run* out) {
  out->set_id(r.id);
  out->set_experiment(r.experiment);
  out->set_kind(KindOf(r.kind));
  out->set_status(r.status);
  out->set_config_json(r.config_json);
  out->set_seed(r.seed);
  out->set_code_version(r.code_version);
  out->set_created_unix_s(r.created_unix_s);
  out->set_started_unix_s(r.started_unix_s);
  out->set_finished_unix_s(r.finished_unix_s);
  out->set_error(r.error);
  out->set_job_id(r.job_id);
  for (const auto& [k, v] : r.params) (*out->mutable_params())[k] = v;
  for (const auto& [k, v] : r.latest_metrics) (*out->mutable_latest_metrics())[k] = v;
}

pb::EndReason EndReasonToProto(EndReason r) {
  switch (r) {
    case EndReason::kNone: return pb::END_REASON_NONE;
    case EndReason::kCollision: return pb::END_REASON_COLLISION;
    case EndReason::kRollover: return pb::END_REASON_ROLLOVER;
    case EndReason::kUTurn: return pb::END_REASON_U_TURN;
    case EndReason::kGoal: return pb::END_REASON_GOAL;
    case EndReason::kMaxSteps: return pb::END_REASON_MAX_STEPS;
  }
  return pb::END_REASON_NONE;
}

std::string ToJson(const google::protobuf::Message& m) {
  std::string out;
  google::protobuf::util::JsonPrintOptions o;
  o.preserve_proto_field_names = true;
  (void)google::protobuf::util::MessageToJsonString(m, &out, o);
  return out;
}

std::string Serialized(const google::protobuf::Message& m) {
  std::string out;
  google::protobuf::io::StringOutputStream stream(&out);
  google::protobuf::io::CodedOutputStream coded(&stream);
  coded.SetSerializationDeterministic(true);
  m.SerializeToCodedStream(&coded);
  return out;
}

// Page tokens are offsets.
StatusOr<int> ParsePageToken(const std::string& token) {
  if (token.empty()) return 0;
  char* end = nullptr;
  const long v = std::strtol(token.c_str(), &end, 10);
  if (*end != '\0' || v < 0 || v > (1 << 30)) {
    return Status::InvalidArgument("page_token '" + token + "' is not a token of this server");
  }
  return static_cast<int>(v);
}
StatusOr<int> PageSize(int requested, int def, int max) {
  if (requested < 0 || requested > max) {
    return OutOfRangeField("page_size", requested, "[0, " + std::to_string(max) + "]");
  }
  return requested == 0 ? def : requested;
}

// ----- inputs --------------------------------------------------------------------------------

constexpr size_t kMaxTrackCsvBytes = 8 << 20;

// A track from a request: a built-in name (never a server-side path) or uploaded CSV text.
StatusOr<std::shared_ptr<const Track>> TrackFrom(const pb::TrackSource& src, const std::string& field) {
  StatusOr<Track> t = Status::InvalidArgument(field + ": give a track name or csv");
  if (src.source_case() == pb::TrackSource::kName) {
    if (src.name().empty()) return Status::InvalidArgument(field + ".name is empty");
    t = LoadBuiltinTrack(src.name());
    if (!t.ok()) return InField(field + ".name", t.status());
  } else if (src.source_case() == pb::TrackSource::kCsv) {
    if (src.csv().size() > kMaxTrackCsvBytes) {
      return Status::InvalidArgument(field + ".csv is " + std::to_string(src.csv().size()) +
                                     " bytes; the limit is 8 MiB");
    }
    const std::string name = src.csv_name().empty() ? "upload" : src.csv_name();
    t = Track::FromCsvText(src.csv(), field + ".csv", name);
    if (!t.ok()) return InField(field + ".csv", t.status());
  } else {
    return Status::InvalidArgument(field + ": give a track name or csv");
  }
  return std::shared_ptr<const Track>(std::make_shared<Track>(std::move(t).value()));
}

std::string TrackLabel(const pb::TrackSource& src) {
  if (src.source_case() == pb::TrackSource::kName) return src.name();
  return "csv:" + (src.csv_name().empty() ? std::string("upload") : src.csv_name());
}

StatusOr<std::shared_ptr<const Reference>> ReferenceFromStoredPlan(Store& store, int64_t plan_id,
                                                                   const std::string& field) {
  StatusOr<PlanRecord> plan = store.GetPlan(plan_id);
  if (!plan.ok()) return InField(field, plan.status());
  const TraceTable& n = plan->nodes;
  const std::vector<double> x = n.Column("x_m"), y = n.Column("y_m"), yaw = n.Column("yaw_rad"),
                            v = n.Column("speed_mps"), beta = n.Column("sideslip_rad"),
                            r = n.Column("yaw_rate_radps"), t = n.Column("time_s");
  if (x.empty() || t.empty()) return Status::Internal(field + ": plan has no nodes");
  std::vector<ReferencePoint> pts;
  for (size_t i = 0; i < x.size(); ++i) pts.push_back({x[i], y[i], yaw[i], v[i], beta[i], r[i], t[i]});
  return ReferenceFromNodes(pts, plan->closed, plan->lap_time_s, plan->track + ":plan" +
                                                                     std::to_string(plan_id));
}

TraceTable PlanNodesTable(const Plan& plan) {
  TraceTable t;
  auto col = [&](const char* name, double PlanNode::*f) {
    std::vector<double> v;
    for (const PlanNode& n : plan.nodes) v.push_back(n.*f);
    t.AddColumn(name, v);
  };
  col("s_m", &PlanNode::s_m);
  col("x_m", &PlanNode::x_m);
  col("y_m", &PlanNode::y_m);
  col("yaw_rad", &PlanNode::yaw_rad);
  col("speed_mps", &PlanNode::speed_mps);
  col("sideslip_rad", &PlanNode::sideslip_rad);
  col("yaw_rate_radps", &PlanNode::yaw_rate_radps);
  col("lateral_m", &PlanNode::lateral_m);
  col("heading_error_rad", &PlanNode::heading_error_rad);
  col("steer_rad", &PlanNode::steer_rad);
  col("slip_ratio", &PlanNode::slip_ratio);
  col("time_s", &PlanNode::time_s);
  return t;
}

TraceTable LapTraceTable(const LapTrace& lap) {
  TraceTable t;
  auto col = [&](const char* name, auto get) {
    std::vector<double> v;
    v.reserve(lap.steps.size());
    for (const StepInfo& s : lap.steps) v.push_back(get(s));
    t.AddColumn(name, v);
  };
  col("time_s", [](const StepInfo& s) { return s.time_s; });
  col("s_m", [](const StepInfo& s) { return s.track_s_m; });
  col("progress_m", [](const StepInfo& s) { return s.progress_m; });
  col("x_m", [](const StepInfo& s) { return s.x_m; });
  col("y_m", [](const StepInfo& s) { return s.y_m; });
  col("yaw_rad", [](const StepInfo& s) { return s.yaw_rad; });
  col("speed_mps", [](const StepInfo& s) { return s.speed_mps; });
  col("sideslip_rad", [](const StepInfo& s) { return s.sideslip_rad; });
  col("yaw_rate_radps", [](const StepInfo& s) { return s.yaw_rate_radps; });
  col("offset_m", [](const StepInfo& s) { return s.centreline_offset_m; });
  col("lateral_error_m", [](const StepInfo& s) { return s.lateral_error_m; });
  col("heading_error_rad", [](const StepInfo& s) { return s.heading_error_rad; });
  col("steer_rad", [](const StepInfo& s) { return s.steer_rad; });
  col("steer_action", [](const StepInfo& s) { return s.steer_action; });
  col("throttle_action", [](const StepInfo& s) { return s.throttle_action; });
  col("reward", [](const StepInfo& s) { return s.reward.total; });
  return t;
}

// The plan as a lap of the "mlt-plan" method, with the paper's columns from its nodes.
LapRecord PlanLap(const Plan& plan, int64_t run_id) {
  LapRecord l;
  l.run_id = run_id;
  l.track = plan.track_name;
  l.method = "mlt-plan";
  l.completed = plan.summary.converged;
  l.end_reason = plan.summary.converged ? "goal" : "not_converged";
  l.lap_time_s = plan.summary.converged ? plan.lap_time_s : 0.0;
  double weighted_speed = 0, weighted_offset = 0, total = 0;
  for (size_t i = 0; i < plan.nodes.size(); ++i) {
    const PlanNode& n = plan.nodes[i];
    l.sideslip_max_deg = std::max(l.sideslip_max_deg, std::abs(RadToDeg(n.sideslip_rad)));
    l.speed_max_mps = std::max(l.speed_max_mps, n.speed_mps);
    if (std::abs(n.lateral_m) > std::abs(l.offset_max_m)) l.offset_max_m = n.lateral_m;
    if (i + 1 < plan.nodes.size()) {
      const double dt = plan.nodes[i + 1].time_s - n.time_s;
      weighted_speed += dt * 0.5 * (n.speed_mps + plan.nodes[i + 1].speed_mps);
      weighted_offset += dt * 0.5 * (n.lateral_m + plan.nodes[i + 1].lateral_m);
      total += dt;
    }
  }
  if (total > 0) {
    l.speed_avg_mps = weighted_speed / total;
    l.offset_avg_m = weighted_offset / total;
  }
  l.created_unix_s = UnixNow();
  TraceTable t = PlanNodesTable(plan);
  // The lap-trace name of the lateral offset to the centreline.
  for (std::string& c : t.columns) {
    if (c == "lateral_m") c = "offset_m";
  }
  l.trace = std::move(t);
  return l;
}

}  // namespace

// ----- the server ------------------------------------------------------------------------------

class DriftlabServer::Impl {
 public:
  Store* store = nullptr;
  ServerOptions options;
  std::unique_ptr<JobRunner> runner;
  std::unique_ptr<SessionManager> sessions;
  std::atomic<bool> draining{false};
  double started_unix_s = 0.0;
  std::unique_ptr<grpc::Server> server;
  int port = 0;
  std::thread reaper;
  std::mutex reaper_mu;
  std::condition_variable reaper_cv;
  bool stop_reaper = false;
  std::string code_version = std::string(kDriftlabVersion) + " (" + kDriftlabBuild + ")";
  std::vector<std::unique_ptr<grpc::Service>> services;  // Outlive the grpc::Server.

  bool Draining() const { return draining.load(); }

  // ----- job bodies ----------------------------------------------------------------------------

  StatusOr<JobRecord> SubmitPlan(const pb::PlanRequest& req) {
    StatusOr<std::shared_ptr<const Track>> track = TrackFrom(req.track(), "track");
    if (!track.ok()) return track.status();
    PlannerOptions o;
    if (req.ds_m() != 0) o.ds_m = req.ds_m();
    if (req.mu() != 0) o.vehicle.mu = req.mu();
    if (req.max_speed_mps() != 0) o.max_speed_mps = req.max_speed_mps();
    if (req.boundary_margin_m() != 0) o.boundary_margin_m = req.boundary_margin_m();
    if (req.max_outer_iterations() != 0) o.max_outer_iterations = req.max_outer_iterations();
    o.num_threads = req.threads() != 0 ? req.threads() : options.planner_threads;
    if (!(req.ds_m() >= 0 && req.ds_m() <= 50)) return OutOfRangeField("ds_m", req.ds_m(), "[0, 50]");
    if (!(req.mu() >= 0 && req.mu() <= 3)) return OutOfRangeField("mu", req.mu(), "[0, 3]");
    if (!(req.max_speed_mps() >= 0 && req.max_speed_mps() <= 150)) {
      return OutOfRangeField("max_speed_mps", req.max_speed_mps(), "[0, 150]");
    }
    if (!(req.boundary_margin_m() >= 0 && req.boundary_margin_m() <= 5)) {
      return OutOfRangeField("boundary_margin_m", req.boundary_margin_m(), "[0, 5]");
    }
    if (req.max_outer_iterations() < 0 || req.max_outer_iterations() > 1000) {
      return OutOfRangeField("max_outer_iterations", req.max_outer_iterations(), "[0, 1000]");
    }
    if (req.threads() < 0 || req.threads() > 64) return OutOfRangeField("threads", req.threads(), "[0, 64]");
    if (Status s = o.IsValid(); !s.ok()) return s;
    JobSubmission sub = Submission("plan", req, req.request_id(), req.experiment(), 0);
    sub.params["track"] = TrackLabel(req.track());
    sub.params["ds_m"] = std::to_string(o.ds_m);
    sub.params["mu"] = std::to_string(o.vehicle.mu);
    sub.params["boundary_margin_m"] = std::to_string(o.boundary_margin_m);
    std::shared_ptr<const Track> t = *track;
    return runner->Submit(sub, [t, o](JobContext& ctx) -> Status {
      PlannerControl control;
      control.cancel = ctx.cancel_flag();
      int64_t step = 0;
      control.on_progress = [&](const PlannerProgress& p) {
        const double frac = std::min(0.99, (p.level + std::min(1.0, p.outer_iteration / 10.0)) /
                                               std::max(1, p.levels));
        std::ostringstream os;
        os << "level " << p.level + 1 << "/" << p.levels << ", outer iteration "
           << p.outer_iteration << ": lap " << p.lap_time_s << " s";
        ctx.Progress(frac, os.str());
        const double t_s = ctx.elapsed_s();
        ctx.Metrics({{"lap_time_s", step, p.lap_time_s, t_s},
                     {"max_scaled_defect", step, p.max_scaled_defect, t_s},
                     {"level", step, static_cast<double>(p.level), t_s}});
        ++step;
      };
      StatusOr<Plan> plan = PlanMinimumLapTime(*t, o, control);
      if (!plan.ok()) return plan.status();
      PlanRecord rec;
      rec.run_id = ctx.run_id();
      rec.track = plan->track_name;
      rec.closed = plan->closed;
      rec.lap_time_s = plan->lap_time_s;
      rec.converged = plan->summary.converged;
      rec.summary_json = PlanSummaryJson(*plan);
      rec.nodes = PlanNodesTable(*plan);
      rec.created_unix_s = UnixNow();
      StatusOr<int64_t> plan_id = ctx.store().PutPlan(rec);
      if (!plan_id.ok()) return plan_id.status();
      StatusOr<int64_t> lap_id = ctx.store().PutLap(PlanLap(*plan, ctx.run_id()));
      if (!lap_id.ok()) return lap_id.status();
      const double t_s = ctx.elapsed_s();
      ctx.Metrics({{"final_lap_time_s", 0, plan->lap_time_s, t_s},
                   {"converged", 0, plan->summary.converged ? 1.0 : 0.0, t_s},
                   {"solve_time_s", 0, plan->summary.solve_time_s, t_s}});
      ctx.SetResult([&](JobRecord& j) {
        j.plan_id = *plan_id;
        j.lap_ids = {*lap_id};
        j.lap_time_s = plan->lap_time_s;
        j.progress_text = plan->summary.converged ? "converged" : "not converged: " + plan->summary.termination;
      });
      return Status::Ok();
    });
  }

  StatusOr<JobRecord> SubmitTrain(const pb::TrainRequest& req) {
    StatusOr<TrainingPreset> preset = ParseTrainingPreset(req.preset());
    if (!preset.ok()) return InField("preset", preset.status());
    StatusOr<std::shared_ptr<const Track>> track = TrackFrom(req.track(), "track");
    if (!track.ok()) return track.status();
    std::shared_ptr<const Reference> plan_ref;
    if (req.reference_plan_id() != 0) {
      if (!PresetUsesPlans(*preset)) {
        return Status::InvalidArgument("reference_plan_id: the " + req.preset() +
                                       " preset uses centreline references, not plans");
      }
      StatusOr<std::shared_ptr<const Reference>> r =
          ReferenceFromStoredPlan(*store, req.reference_plan_id(), "reference_plan_id");
      if (!r.ok()) return r.status();
      plan_ref = *r;
    }
    if (req.episodes() < 0 || req.episodes() > 10000000) {
      return OutOfRangeField("episodes", req.episodes(), "[0, 10000000]");
    }
    if (req.checkpoint_every() < 0) return OutOfRangeField("checkpoint_every", req.checkpoint_every(), "[0, inf)");
    TrainerConfig base;
    if (req.episodes() != 0) base.episodes = req.episodes();
    if (req.has_stage2_episode()) base.stage2_episode = req.stage2_episode();
    if (req.has_stage3_episode()) base.stage3_episode = req.stage3_episode();
    if (base.stage2_episode < 0) return OutOfRangeField("stage2_episode", base.stage2_episode, "[0, inf)");
    if (base.stage3_episode < base.stage2_episode) {
      return OutOfRangeField("stage3_episode", base.stage3_episode,
                             "[stage2_episode = " + std::to_string(base.stage2_episode) + ", inf)");
    }
    base.stop_at_first_lap = req.until_lap();
    base.seed = req.seed() != 0 ? req.seed() : 1;
    base.sac.seed = base.seed;
    const TrainerConfig config = TrainerConfig::ForPreset(*preset, base);
    if (Status s = config.IsValid(); !s.ok()) return s;
    if (plan_ref) {  // The plan must be of this track: an env on them must build.
      StatusOr<std::unique_ptr<DriftEnv>> probe = DriftEnv::Create(*track, plan_ref, config.env);
      if (!probe.ok()) return InField("reference_plan_id", probe.status());
    }
    const int every = req.checkpoint_every() != 0 ? req.checkpoint_every() : 50;
    JobSubmission sub = Submission("train", req, req.request_id(), req.experiment(), config.seed);
    sub.params["preset"] = TrainingPresetName(*preset);
    sub.params["track"] = TrackLabel(req.track());
    sub.params["episodes"] = std::to_string(config.episodes);
    sub.params["stages"] = std::to_string(config.stage2_episode) + "," + std::to_string(config.stage3_episode);
    if (req.reference_plan_id() != 0) sub.params["reference_plan_id"] = std::to_string(req.reference_plan_id());
    std::shared_ptr<const Track> t = *track;
    const std::string data_dir = options.data_dir;
    const TrainingPreset p = *preset;
    return runner->Submit(sub, [=](JobContext& ctx) -> Status {
      const NoteFn note = [&ctx](const std::string& m) { ctx.Progress(0.0, m); };
      TrainingTask circuit;
      circuit.track = t;
      if (plan_ref) {
        circuit.reference = plan_ref;
      } else {
        StatusOr<TrainingTask> task = MakeTask(t, PresetUsesPlans(p), note, ctx.cancel_flag());
        if (!task.ok()) return task.status();
        circuit = *task;
      }
      StatusOr<Curriculum> curriculum = BuildCurriculum(p, circuit, note, ctx.cancel_flag());
      if (!curriculum.ok()) return curriculum.status();
      const std::string dir = (std::filesystem::path(data_dir) / "runs" / std::to_string(ctx.run_id())).string();
      std::error_code ec;
      std::filesystem::create_directories(dir, ec);
      if (ec) return Status::Internal(dir + ": cannot create: " + ec.message());

      class Sink : public MetricsSink {
       public:
        Sink(JobContext& ctx, int episodes) : ctx_(ctx), episodes_(episodes) {}
        void OnEpisode(const EpisodeMetrics& m) override {
          const double t = m.wall_time_s;
          std::vector<MetricPoint> pts = {
              {"episode_return", m.episode, m.episode_return, t},
              {"episode_length", m.episode, static_cast<double>(m.length), t},
              {"progress_m", m.episode, m.progress_m, t},
              {"stage", m.episode, static_cast<double>(m.stage), t},
              {"env_steps", m.episode, static_cast<double>(m.env_steps), t}};
          if (m.end_reason == "goal") pts.push_back({"lap_time_s", m.episode, m.lap_time_s, t});
          ctx_.Metrics(std::move(pts));
          std::ostringstream os;
          os << "episode " << m.episode + 1 << "/" << episodes_ << ", stage " << m.stage << " ("
             << m.track << "), " << m.end_reason;
          ctx_.Progress(static_cast<double>(m.episode + 1) / episodes_, os.str());
          if (after_episode) after_episode(m.episode);
        }
        void OnUpdate(const UpdateMetrics& u) override {
          const double t = ctx_.elapsed_s();
          ctx_.Metrics({{"critic_loss", u.update, u.info.critic_loss, t},
                        {"actor_loss", u.update, u.info.actor_loss, t},
                        {"alpha", u.update, u.info.alpha, t},
                        {"entropy", u.update, u.info.entropy, t},
                        {"q_mean", u.update, u.info.q_mean, t}});
        }
        void OnStageChange(int episode, int stage) override {
          ctx_.Metrics({{"stage_change", episode, static_cast<double>(stage), ctx_.elapsed_s()}});
        }
        // The deterministic evaluation laps (step = training episodes done before each).
        void OnEvaluation(const EvaluationMetrics& m) override {
          const double t = m.wall_time_s;
          std::vector<MetricPoint> pts = {{"eval_return", m.episode, m.episode_return, t},
                                          {"eval_progress_m", m.episode, m.progress_m, t}};
          if (m.end_reason == "goal") {
            pts.push_back({"eval_lap_time_s", m.episode, m.lap_time_s, t});
            if (!first_lap_) {
              first_lap_ = true;
              pts.push_back({"first_lap_time_s", m.episode, m.lap_time_s, t});
              pts.push_back({"first_lap_wall_time_s", m.episode, t, t});
              pts.push_back({"first_lap_env_steps", m.episode, static_cast<double>(m.env_steps), t});
            }
          }
          ctx_.Metrics(std::move(pts));
        }
        bool first_lap_ = false;
        std::function<void(int)> after_episode;

       private:
        JobContext& ctx_;
        int episodes_;
      } sink(ctx, config.episodes);

      StatusOr<std::unique_ptr<Trainer>> trainer = Trainer::Create(*curriculum, config, &sink);
      if (!trainer.ok()) return trainer.status();
      Status checkpoint_status;
      auto checkpoint = [&](int episodes_done) {
        Status s = SaveCheckpointAtomically(**trainer, dir);
        if (s.ok()) s = ctx.store().PutCheckpoint(ctx.run_id(), episodes_done, dir + "/checkpoint");
        if (s.ok()) {
          ctx.SetResult([](JobRecord& j) { j.has_checkpoint = true; });
        } else if (checkpoint_status.ok()) {
          checkpoint_status = s;
        }
      };
      sink.after_episode = [&](int episode) {
        if ((episode + 1) % every == 0) checkpoint(episode + 1);
      };
      const Status run = (*trainer)->Run(ctx.cancel_flag());
      if (!run.ok() && run.code() != StatusCode::kCancelled) return run;
      if ((*trainer)->episodes_done() > 0) checkpoint((*trainer)->episodes_done());
      if (!checkpoint_status.ok()) return checkpoint_status;
      return run;
    });
  }

  StatusOr<JobRecord> SubmitEvaluate(const pb::EvaluateRequest& req) {
    StatusOr<std::shared_ptr<const Track>> track = TrackFrom(req.track(), "track");
    if (!track.ok()) return track.status();
    const bool classical = req.policy_case() == pb::EvaluateRequest::kClassical && req.classical();
    std::string policy_pt, preset;
    if (!classical) {
      if (req.policy_case() != pb::EvaluateRequest::kPolicyRunId) {
        return Status::InvalidArgument("policy: give policy_run_id (a train run) or classical = true");
      }
      StatusOr<RunRecord> run = store->GetRun(req.policy_run_id());
      if (!run.ok()) return InField("policy_run_id", run.status());
      if (run->kind != "train") {
        return Status::InvalidArgument("policy_run_id: run " + std::to_string(run->id) + " is a " +
                                       run->kind + " run, not a train run");
      }
      StatusOr<std::string> ckpt = store->LatestCheckpoint(req.policy_run_id());
      if (!ckpt.ok()) {
        return Status::FailedPrecondition("policy_run_id: run " + std::to_string(run->id) +
                                          " has no checkpoint yet");
      }
      const PolicyLocation loc = LocatePolicy(*ckpt);
      policy_pt = loc.checkpoint_pt;
      preset = loc.preset;
    }
    std::shared_ptr<const Reference> plan_ref;
    if (req.reference_plan_id() != 0) {
      StatusOr<std::shared_ptr<const Reference>> r =
          ReferenceFromStoredPlan(*store, req.reference_plan_id(), "reference_plan_id");
      if (!r.ok()) return r.status();
      plan_ref = *r;
    }
    if (req.laps() < 0 || req.laps() > 10000) return OutOfRangeField("laps", req.laps(), "[0, 10000]");
    const int laps = req.laps() != 0 ? req.laps() : 10;
    const uint64_t seed = req.seed() != 0 ? req.seed() : 1;
    StatusOr<EnvConfig> env_config = EvaluationEnvConfig(preset, classical);
    if (!env_config.ok()) return env_config.status();
    if (plan_ref) {  // The plan must be of this track: an env on them must build.
      StatusOr<std::unique_ptr<DriftEnv>> probe = DriftEnv::Create(*track, plan_ref, *env_config);
      if (!probe.ok()) return InField("reference_plan_id", probe.status());
    }
    JobSubmission sub = Submission("evaluate", req, req.request_id(), req.experiment(), seed);
    sub.params["track"] = TrackLabel(req.track());
    sub.params["controller"] = classical ? "classical" : "run " + std::to_string(req.policy_run_id());
    sub.params["laps"] = std::to_string(laps);
    std::shared_ptr<const Track> t = *track;
    const bool centreline = req.centreline();
    const std::string method = classical ? "classical" : preset.empty() ? "policy" : preset;
    const EnvConfig env_cfg = *env_config;
    return runner->Submit(sub, [=](JobContext& ctx) -> Status {
      std::shared_ptr<const Reference> ref = plan_ref;
      if (!ref) {
        StatusOr<std::shared_ptr<const Reference>> r =
            centreline || classical ? CentrelineReference(*t, classical)
                                    : PlanReference(*t, [&ctx](const std::string& m) { ctx.Progress(0, m); },
                                                    ctx.cancel_flag());
        if (!r.ok()) return r.status();
        ref = *r;
      }
      StatusOr<std::unique_ptr<DriftEnv>> env = DriftEnv::Create(t, ref, env_cfg);
      if (!env.ok()) return env.status();
      std::vector<int64_t> lap_ids;
      double best = 0.0;
      std::vector<LapTrace> all;
      for (int lap = 0; lap < laps; ++lap) {
        StatusOr<std::vector<LapTrace>> one =
            RunEvaluationLaps(**env, policy_pt, 1, seed + lap, ctx.cancel_flag());
        if (!one.ok()) return one.status();
        const LapTrace& trace = one->front();
        const EvaluationSummary s = SummariseLaps(*one);
        LapRecord rec;
        rec.run_id = ctx.run_id();
        rec.track = t->name();
        rec.method = method;
        rec.completed = trace.end_reason == EndReason::kGoal;
        rec.end_reason = EndReasonName(trace.end_reason);
        rec.lap_time_s = rec.completed ? trace.lap_time_s : 0.0;
        rec.sideslip_max_deg = s.sideslip_max_deg;
        rec.speed_max_mps = s.speed_max_mps;
        rec.speed_avg_mps = s.speed_avg_mps;
        rec.yaw_error_max_deg = s.yaw_error_max_deg;
        rec.offset_max_m = s.offset_max_m;
        rec.offset_avg_m = s.offset_avg_m;
        rec.created_unix_s = UnixNow();
        rec.trace = LapTraceTable(trace);
        StatusOr<int64_t> id = ctx.store().PutLap(rec);
        if (!id.ok()) return id.status();
        lap_ids.push_back(*id);
        if (rec.completed && (best == 0.0 || rec.lap_time_s < best)) best = rec.lap_time_s;
        ctx.Metrics({{"lap_time_s", lap, rec.completed ? rec.lap_time_s : std::nan(""), ctx.elapsed_s()},
                     {"progress_m", lap, trace.steps.back().progress_m, ctx.elapsed_s()}});
        ctx.SetResult([&](JobRecord& j) {
          j.lap_ids = lap_ids;
          j.lap_time_s = best;
        });
        ctx.Progress(static_cast<double>(lap + 1) / laps,
                     "lap " + std::to_string(lap + 1) + "/" + std::to_string(laps) + ": " +
                         rec.end_reason);
        all.push_back(trace);
      }
      const EvaluationSummary s = SummariseLaps(all);
      const double t_s = ctx.elapsed_s();
      ctx.Metrics({{"completion_rate", 0, s.completion_rate, t_s},
                   {"lap_time_min_s", 0, s.lap_time_min_s, t_s},
                   {"lap_time_avg_s", 0, s.lap_time_avg_s, t_s},
                   {"sideslip_max_deg", 0, s.sideslip_max_deg, t_s},
                   {"sideslip_avg_of_lap_max_deg", 0, s.sideslip_avg_of_lap_max_deg, t_s},
                   {"speed_max_mps", 0, s.speed_max_mps, t_s},
                   {"speed_avg_mps", 0, s.speed_avg_mps, t_s},
                   {"yaw_error_max_deg", 0, s.yaw_error_max_deg, t_s},
                   {"yaw_error_avg_deg", 0, s.yaw_error_avg_deg, t_s},
                   {"offset_max_m", 0, s.offset_max_m, t_s},
                   {"offset_avg_m", 0, s.offset_avg_m, t_s}});
      return Status::Ok();
    });
  }

  JobSubmission Submission(const char* kind, const google::protobuf::Message& req,
                           const std::string& request_id, const std::string& experiment,
                           uint64_t seed) {
    JobSubmission sub;
    sub.kind = kind;
    sub.request_id = request_id;
    sub.request = Serialized(req);
    sub.experiment = experiment;
    sub.config_json = ToJson(req);
    sub.seed = seed;
    sub.code_version = code_version;
    return sub;
  }
};

namespace {

using Impl = DriftlabServer::Impl;

#define DRIFTLAB_UNARY(ctx)                                                      \
  auto* reactor = (ctx)->DefaultReactor();                                       \
  if (impl_->Draining()) {                                                       \
    reactor->Finish({grpc::StatusCode::UNAVAILABLE, "the server is shutting down"}); \
    return reactor;                                                              \
  }

// WatchJob: writes the job's events after a sequence number, one write in flight at a time,
// woken by the job runner; finishes when the job has ended and every event is written.
class WatchReactor : public grpc::ServerWriteReactor<pb::JobEvent> {
 public:
  WatchReactor(JobRunner* runner, std::string job_id, int64_t after)
      : runner_(runner), job_id_(std::move(job_id)), after_(after) {
    token_ = runner_->Subscribe(job_id_, [this] { Pump(); });
    Pump();
  }

  void OnWriteDone(bool ok) override {
    {
      std::lock_guard<std::mutex> lock(mu_);
      writing_ = false;
      if (!ok) {
        FinishLocked(grpc::Status(grpc::StatusCode::CANCELLED, "the stream was closed"));
        return;
      }
    }
    Pump();
  }
  void OnCancel() override {
    std::lock_guard<std::mutex> lock(mu_);
    cancelled_ = true;
    if (!writing_) FinishLocked(grpc::Status(grpc::StatusCode::CANCELLED, "cancelled"));
  }
  void OnDone() override {
    runner_->Unsubscribe(token_);
    delete this;
  }

 private:
  void Pump() {
    std::lock_guard<std::mutex> lock(mu_);
    if (writing_ || finished_) return;
    if (cancelled_) {
      FinishLocked(grpc::Status(grpc::StatusCode::CANCELLED, "cancelled"));
      return;
    }
    std::vector<JobEventRecord> events;
    bool ended = false;
    Status s = runner_->EventsAfter(job_id_, after_, 1, &events, &ended);
    if (!s.ok()) {
      FinishLocked(ToGrpc(s));
      return;
    }
    if (events.empty() || final_written_) {
      if (ended || final_written_) FinishLocked(grpc::Status::OK);
      return;  // Woken again by the next event.
    }
    const JobEventRecord& e = events.front();
    if (e.has_job && JobStateEnded(e.job.state)) {
      final_written_ = true;  // The stream ends after this event.
    }
    after_ = e.sequence;
    event_.Clear();
    event_.set_sequence(e.sequence);
    if (e.has_job) {
      ToProto(e.job, event_.mutable_job());
    } else {
      for (const MetricPoint& p : e.metrics) {
        pb::Metric* m = event_.mutable_metrics()->add_metrics();
        m->set_key(p.key);
        m->set_step(p.step);
        m->set_value(p.value);
        m->set_wall_time_s(p.wall_time_s);
      }
    }
    writing_ = true;
    StartWrite(&event_);
  }
  void FinishLocked(const grpc::Status& status) {
    if (finished_) return;
    finished_ = true;
    Finish(status);
  }

  JobRunner* runner_;
  std::string job_id_;
  int64_t after_;
  int64_t token_ = 0;
  std::mutex mu_;
  pb::JobEvent event_;
  bool writing_ = false, finished_ = false, cancelled_ = false, final_written_ = false;
};

class JobsService final : public pb::Jobs::CallbackService {
 public:
  explicit JobsService(Impl* impl) : impl_(impl) {}

  grpc::ServerUnaryReactor* SubmitPlan(grpc::CallbackServerContext* ctx, const pb::PlanRequest* req,
                                       pb::Job* resp) override {
    DRIFTLAB_UNARY(ctx);
    reactor->Finish(Reply(impl_->SubmitPlan(*req), resp));
    return reactor;
  }
  grpc::ServerUnaryReactor* SubmitTrain(grpc::CallbackServerContext* ctx, const pb::TrainRequest* req,
                                        pb::Job* resp) override {
    DRIFTLAB_UNARY(ctx);
    reactor->Finish(Reply(impl_->SubmitTrain(*req), resp));
    return reactor;
  }
  grpc::ServerUnaryReactor* SubmitEvaluate(grpc::CallbackServerContext* ctx,
                                           const pb::EvaluateRequest* req, pb::Job* resp) override {
    DRIFTLAB_UNARY(ctx);
    reactor->Finish(Reply(impl_->SubmitEvaluate(*req), resp));
    return reactor;
  }
  grpc::ServerUnaryReactor* GetJob(grpc::CallbackServerContext* ctx, const pb::GetJobRequest* req,
                                   pb::Job* resp) override {
    DRIFTLAB_UNARY(ctx);
    if (req->job_id().empty()) {
      reactor->Finish({grpc::StatusCode::INVALID_ARGUMENT, "job_id is empty"});
      return reactor;
    }
    reactor->Finish(Reply(impl_->runner->Get(req->job_id()), resp));
    return reactor;
  }
  grpc::ServerUnaryReactor* ListJobs(grpc::CallbackServerContext* ctx, const pb::ListJobsRequest* req,
                                     pb::ListJobsResponse* resp) override {
    DRIFTLAB_UNARY(ctx);
    reactor->Finish(ToGrpc(List(*req, resp)));
    return reactor;
  }
  grpc::ServerUnaryReactor* CancelJob(grpc::CallbackServerContext* ctx,
                                      const pb::CancelJobRequest* req, pb::Job* resp) override {
    DRIFTLAB_UNARY(ctx);
    if (req->job_id().empty()) {
      reactor->Finish({grpc::StatusCode::INVALID_ARGUMENT, "job_id is empty"});
      return reactor;
    }
    reactor->Finish(Reply(impl_->runner->Cancel(req->job_id()), resp));
    return reactor;
  }
  grpc::ServerWriteReactor<pb::JobEvent>* WatchJob(grpc::CallbackServerContext* ctx,
                                                   const pb::WatchJobRequest* req) override {
    auto fail = [](grpc::Status s) {
      class Failed : public grpc::ServerWriteReactor<pb::JobEvent> {
       public:
        explicit Failed(grpc::Status s) { Finish(s); }
        void OnDone() override { delete this; }
      };
      return new Failed(std::move(s));
    };
    if (impl_->Draining()) return fail({grpc::StatusCode::UNAVAILABLE, "the server is shutting down"});
    if (req->job_id().empty()) return fail({grpc::StatusCode::INVALID_ARGUMENT, "job_id is empty"});
    if (req->after_sequence() < 0) {
      return fail({grpc::StatusCode::INVALID_ARGUMENT, "after_sequence must be >= 0"});
    }
    StatusOr<JobRecord> job = impl_->runner->Get(req->job_id());
    if (!job.ok()) return fail(ToGrpc(job.status()));
    return new WatchReactor(impl_->runner.get(), req->job_id(), req->after_sequence());
  }

 private:
  static grpc::Status Reply(const StatusOr<JobRecord>& job, pb::Job* resp) {
    if (!job.ok()) return ToGrpc(job.status());
    ToProto(*job, resp);
    return grpc::Status::OK;
  }
  Status List(const pb::ListJobsRequest& req, pb::ListJobsResponse* resp) {
    StatusOr<int> size = PageSize(req.page_size(), 50, 1000);
    if (!size.ok()) return size.status();
    StatusOr<int> offset = ParsePageToken(req.page_token());
    if (!offset.ok()) return offset.status();
    if (!pb::JobKind_IsValid(req.kind())) return Status::InvalidArgument("kind is not a JobKind");
    if (!pb::JobState_IsValid(req.state())) return Status::InvalidArgument("state is not a JobState");
    JobFilter f;
    f.kind = KindName(req.kind());
    f.state = StateName(req.state());
    f.experiment = req.experiment();
    f.limit = *size + 1;
    f.offset = *offset;
    StatusOr<std::vector<JobRecord>> jobs = impl_->store->ListJobs(f);
    if (!jobs.ok()) return jobs.status();
    for (int i = 0; i < static_cast<int>(jobs->size()) && i < *size; ++i) {
      // Live jobs have fresher progress than their stored row.
      StatusOr<JobRecord> live = impl_->runner->Get((*jobs)[i].id);
      ToProto(live.ok() ? *live : (*jobs)[i], resp->add_jobs());
    }
    if (static_cast<int>(jobs->size()) > *size) resp->set_next_page_token(std::to_string(*offset + *size));
    return Status::Ok();
  }

  Impl* impl_;
};

class SimService final : public pb::Sim::CallbackService {
 public:
  explicit SimService(Impl* impl) : impl_(impl) {}

  grpc::ServerUnaryReactor* CreateSession(grpc::CallbackServerContext* ctx,
                                          const pb::CreateSessionRequest* req,
                                          pb::CreateSessionResponse* resp) override {
    DRIFTLAB_UNARY(ctx);
    reactor->Finish(ToGrpc(Create(*req, resp)));
    return reactor;
  }
  grpc::ServerUnaryReactor* Reset(grpc::CallbackServerContext* ctx, const pb::ResetRequest* req,
                                  pb::ResetResponse* resp) override {
    DRIFTLAB_UNARY(ctx);
    std::vector<int> indices(req->env_indices().begin(), req->env_indices().end());
    std::optional<uint64_t> seed;
    if (req->has_seed()) seed = req->seed();
    std::vector<double> obs;
    int dim = 0;
    Status s = impl_->sessions->Reset(req->session_id(), indices, seed, UnixNow(), &obs, &dim);
    if (s.ok()) {
      resp->mutable_observations()->Add(obs.begin(), obs.end());
      resp->set_obs_dim(dim);
    }
    reactor->Finish(ToGrpc(s));
    return reactor;
  }
  grpc::ServerUnaryReactor* Step(grpc::CallbackServerContext* ctx, const pb::StepRequest* req,
                                 pb::StepResponse* resp) override {
    DRIFTLAB_UNARY(ctx);
    thread_local StepBatch batch;
    Status s = impl_->sessions->Step(req->session_id(), req->actions().data(), req->actions_size(),
                                     UnixNow(), &batch);
    if (s.ok()) {
      auto copy = [](const std::vector<double>& v, google::protobuf::RepeatedField<double>* f) {
        f->Resize(static_cast<int>(v.size()), 0.0);
        if (!v.empty()) std::memcpy(f->mutable_data(), v.data(), v.size() * sizeof(double));
      };
      copy(batch.observations, resp->mutable_observations());
      copy(batch.rewards, resp->mutable_rewards());
      copy(batch.lap_time_s, resp->mutable_lap_time_s());
      copy(batch.progress_m, resp->mutable_progress_m());
      copy(batch.speed_mps, resp->mutable_speed_mps());
      copy(batch.sideslip_rad, resp->mutable_sideslip_rad());
      copy(batch.time_s, resp->mutable_time_s());
      copy(batch.final_observations, resp->mutable_final_observations());
      const size_t n = batch.rewards.size();
      resp->mutable_terminated()->Reserve(n);
      resp->mutable_truncated()->Reserve(n);
      resp->mutable_end_reasons()->Reserve(n);
      for (size_t e = 0; e < n; ++e) {
        resp->add_terminated(batch.terminated[e] != 0);
        resp->add_truncated(batch.truncated[e] != 0);
        resp->add_end_reasons(EndReasonToProto(batch.end_reasons[e]));
      }
      resp->set_obs_dim(batch.obs_dim);
    }
    reactor->Finish(ToGrpc(s));
    return reactor;
  }
  grpc::ServerUnaryReactor* CloseSession(grpc::CallbackServerContext* ctx,
                                         const pb::CloseSessionRequest* req,
                                         pb::CloseSessionResponse*) override {
    DRIFTLAB_UNARY(ctx);
    reactor->Finish(ToGrpc(impl_->sessions->Close(req->session_id())));
    return reactor;
  }

 private:
  Status Create(const pb::CreateSessionRequest& req, pb::CreateSessionResponse* resp) {
    StatusOr<std::shared_ptr<const Track>> track = TrackFrom(req.track(), "track");
    if (!track.ok()) return track.status();
    SessionSpec spec;
    spec.track = *track;
    if (req.reference_plan_id() != 0) {
      StatusOr<std::shared_ptr<const Reference>> r =
          ReferenceFromStoredPlan(*impl_->store, req.reference_plan_id(), "reference_plan_id");
      if (!r.ok()) return r.status();
      spec.reference = *r;
    } else {
      StatusOr<std::shared_ptr<const Reference>> r = CentrelineReference(**track, req.classical_env());
      if (!r.ok()) return InField("track", r.status());
      spec.reference = *r;
    }
    TrainingPreset preset = TrainingPreset::kMltTgrl;
    if (!req.preset().empty()) {
      StatusOr<TrainingPreset> p = ParseTrainingPreset(req.preset());
      if (!p.ok()) return InField("preset", p.status());
      preset = *p;
    }
    spec.env = TrainerConfig::ForPreset(preset).env;
    if (req.classical_env()) {
      StatusOr<EnvConfig> classical = EvaluationEnvConfig("", /*classical=*/true);
      if (!classical.ok()) return classical.status();
      spec.env = *classical;
    }
    spec.env.plant.action_latency_steps = req.action_latency() ? 1 : 0;
    if (req.randomise()) {
      spec.env.plant.friction_randomisation = 0.1;
      spec.env.plant.mass_randomisation = 0.1;
    }
    if (req.max_steps() < 0) return OutOfRangeField("max_steps", req.max_steps(), "[0, inf)");
    spec.env.max_steps = req.max_steps();
    spec.env.random_start = req.random_start();
    if (req.num_envs() < 0) return OutOfRangeField("num_envs", req.num_envs(), "[0, inf)");
    spec.num_envs = req.num_envs() == 0 ? 1 : req.num_envs();
    spec.seed = req.seed();
    spec.auto_reset = req.auto_reset();
    StatusOr<SessionInfo> info = impl_->sessions->Create(spec, UnixNow());
    if (!info.ok()) return InField(req.reference_plan_id() != 0 ? "reference_plan_id" : "track", info.status());
    resp->set_session_id(info->id);
    auto box = [](const BoxSpec& b, pb::BoxSpec* out) {
      out->mutable_low()->Add(b.low.begin(), b.low.end());
      out->mutable_high()->Add(b.high.begin(), b.high.end());
      for (const std::string& n : b.names) out->add_names(n);
    };
    box(info->observation_spec, resp->mutable_observation_spec());
    box(info->action_spec, resp->mutable_action_spec());
    resp->set_num_envs(spec.num_envs);
    resp->set_control_period_s(info->control_period_s);
    resp->set_reference_lap_time_s(spec.reference->total_time_s());
    resp->set_track_length_m((*track)->length_m());
    resp->set_idle_timeout_s(impl_->sessions->limits().idle_timeout_s);
    return Status::Ok();
  }

  Impl* impl_;
};

class QueryService final : public pb::Query::CallbackService {
 public:
  explicit QueryService(Impl* impl) : impl_(impl) {}

  grpc::ServerUnaryReactor* ListExperiments(grpc::CallbackServerContext* ctx,
                                            const pb::ListExperimentsRequest*,
                                            pb::ListExperimentsResponse* resp) override {
    DRIFTLAB_UNARY(ctx);
    StatusOr<std::vector<ExperimentRecord>> e = impl_->store->ListExperiments();
    if (e.ok()) {
      for (const ExperimentRecord& r : *e) {
        pb::Experiment* x = resp->add_experiments();
        x->set_name(r.name);
        x->set_created_unix_s(r.created_unix_s);
        x->set_run_count(r.run_count);
      }
    }
    reactor->Finish(ToGrpc(e.status()));
    return reactor;
  }
  grpc::ServerUnaryReactor* ListRuns(grpc::CallbackServerContext* ctx, const pb::ListRunsRequest* req,
                                     pb::ListRunsResponse* resp) override {
    DRIFTLAB_UNARY(ctx);
    reactor->Finish(ToGrpc(Runs(*req, resp)));
    return reactor;
  }
  grpc::ServerUnaryReactor* GetRun(grpc::CallbackServerContext* ctx, const pb::GetRunRequest* req,
                                   pb::Run* resp) override {
    DRIFTLAB_UNARY(ctx);
    StatusOr<RunRecord> r = impl_->store->GetRun(req->run_id());
    if (r.ok()) ToProto(*r, resp);
    reactor->Finish(ToGrpc(r.status()));
    return reactor;
  }
  grpc::ServerUnaryReactor* GetMetricHistory(grpc::CallbackServerContext* ctx,
                                             const pb::GetMetricHistoryRequest* req,
                                             pb::GetMetricHistoryResponse* resp) override {
    DRIFTLAB_UNARY(ctx);
    reactor->Finish(ToGrpc(History(*req, resp)));
    return reactor;
  }
  grpc::ServerUnaryReactor* ListLaps(grpc::CallbackServerContext* ctx, const pb::ListLapsRequest* req,
                                     pb::ListLapsResponse* resp) override {
    DRIFTLAB_UNARY(ctx);
    reactor->Finish(ToGrpc(Laps(*req, resp)));
    return reactor;
  }
  grpc::ServerUnaryReactor* GetLap(grpc::CallbackServerContext* ctx, const pb::GetLapRequest* req,
                                   pb::Lap* resp) override {
    DRIFTLAB_UNARY(ctx);
    StatusOr<LapRecord> l = impl_->store->GetLap(req->lap_id());
    if (l.ok()) ToProto(*l, resp);
    reactor->Finish(ToGrpc(l.status()));
    return reactor;
  }
  grpc::ServerUnaryReactor* GetPlan(grpc::CallbackServerContext* ctx, const pb::GetPlanRequest* req,
                                    pb::Plan* resp) override {
    DRIFTLAB_UNARY(ctx);
    StatusOr<PlanRecord> p = impl_->store->GetPlan(req->plan_id());
    if (p.ok()) {
      resp->set_id(p->id);
      resp->set_run_id(p->run_id);
      resp->set_track(p->track);
      resp->set_lap_time_s(p->lap_time_s);
      resp->set_converged(p->converged);
      resp->set_summary_json(p->summary_json);
      ToProto(p->nodes, resp->mutable_nodes());
      resp->set_closed(p->closed);
      resp->set_created_unix_s(p->created_unix_s);
    }
    reactor->Finish(ToGrpc(p.status()));
    return reactor;
  }
  grpc::ServerUnaryReactor* ListTracks(grpc::CallbackServerContext* ctx, const pb::ListTracksRequest*,
                                       pb::ListTracksResponse* resp) override {
    DRIFTLAB_UNARY(ctx);
    for (const BuiltinTrackInfo& info : ListBuiltinTracks()) {
      pb::TrackInfo* t = resp->add_tracks();
      t->set_name(info.name);
      StatusOr<const Track*> track = CachedTrack(info.name);
      if (track.ok()) {
        t->set_length_m((*track)->length_m());
        t->set_closed((*track)->closed());
      }
    }
    reactor->Finish(grpc::Status::OK);
    return reactor;
  }
  grpc::ServerUnaryReactor* GetServerInfo(grpc::CallbackServerContext* ctx,
                                          const pb::GetServerInfoRequest*,
                                          pb::ServerInfo* resp) override {
    auto* reactor = ctx->DefaultReactor();
    resp->set_version(kDriftlabVersion);
    resp->set_build(kDriftlabBuild);
    resp->set_started_unix_s(impl_->started_unix_s);
    resp->set_database(impl_->store->location());
    resp->set_workers(impl_->runner->workers());
    resp->set_queue_limit(impl_->runner->queue_limit());
    resp->set_open_sessions(impl_->sessions->open());
    resp->set_max_sessions(impl_->sessions->limits().max_sessions);
    reactor->Finish(grpc::Status::OK);
    return reactor;
  }

 private:
  Status Runs(const pb::ListRunsRequest& req, pb::ListRunsResponse* resp) {
    StatusOr<int> size = PageSize(req.page_size(), 50, 1000);
    if (!size.ok()) return size.status();
    StatusOr<int> offset = ParsePageToken(req.page_token());
    if (!offset.ok()) return offset.status();
    if (!pb::JobKind_IsValid(req.kind())) return Status::InvalidArgument("kind is not a JobKind");
    StatusOr<std::vector<RunRecord>> runs =
        impl_->store->ListRuns(req.experiment(), KindName(req.kind()), *size + 1, *offset);
    if (!runs.ok()) return runs.status();
    for (int i = 0; i < static_cast<int>(runs->size()) && i < *size; ++i) ToProto((*runs)[i], resp->add_runs());
    if (static_cast<int>(runs->size()) > *size) resp->set_next_page_token(std::to_string(*offset + *size));
    return Status::Ok();
  }
  Status History(const pb::GetMetricHistoryRequest& req, pb::GetMetricHistoryResponse* resp) {
    if (req.key().empty()) return Status::InvalidArgument("key is empty");
    if (req.max_points() < 0) return OutOfRangeField("max_points", req.max_points(), "[0, inf)");
    StatusOr<RunRecord> run = impl_->store->GetRun(req.run_id());
    if (!run.ok()) return run.status();
    StatusOr<std::vector<MetricPoint>> pts = impl_->store->GetMetrics(req.run_id(), req.key());
    if (!pts.ok()) return pts.status();
    const size_t n = pts->size();
    resp->set_total_points(static_cast<int64_t>(n));
    const size_t buckets = req.max_points() == 0 ? n : std::min(n, static_cast<size_t>(req.max_points()));
    for (size_t b = 0; b < buckets; ++b) {
      // Bucket b holds points [b n / buckets, (b + 1) n / buckets).
      const size_t lo = b * n / buckets, hi = (b + 1) * n / buckets;
      double sum = 0.0;
      for (size_t i = lo; i < hi; ++i) sum += (*pts)[i].value;
      resp->add_steps((*pts)[hi - 1].step);
      resp->add_values(sum / static_cast<double>(hi - lo));
      resp->add_wall_time_s((*pts)[hi - 1].wall_time_s);
    }
    return Status::Ok();
  }
  Status Laps(const pb::ListLapsRequest& req, pb::ListLapsResponse* resp) {
    StatusOr<int> size = PageSize(req.page_size(), 100, 1000);
    if (!size.ok()) return size.status();
    StatusOr<int> offset = ParsePageToken(req.page_token());
    if (!offset.ok()) return offset.status();
    if (!(req.max_lap_time_s() >= 0)) return OutOfRangeField("max_lap_time_s", req.max_lap_time_s(), "[0, inf)");
    LapFilter f;
    f.track = req.track();
    f.method = req.method();
    f.run_id = req.run_id();
    f.max_lap_time_s = req.max_lap_time_s();
    f.completed_only = req.completed_only();
    f.limit = *size + 1;
    f.offset = *offset;
    StatusOr<std::vector<LapRecord>> laps = impl_->store->ListLaps(f);
    if (!laps.ok()) return laps.status();
    for (int i = 0; i < static_cast<int>(laps->size()) && i < *size; ++i) ToProto((*laps)[i], resp->add_laps());
    if (static_cast<int>(laps->size()) > *size) resp->set_next_page_token(std::to_string(*offset + *size));
    return Status::Ok();
  }
  StatusOr<const Track*> CachedTrack(const std::string& name) {
    std::lock_guard<std::mutex> lock(cache_mu_);
    auto it = cache_.find(name);
    if (it == cache_.end()) {
      StatusOr<Track> t = LoadBuiltinTrack(name);
      if (!t.ok()) return t.status();
      it = cache_.emplace(name, std::make_unique<Track>(std::move(t).value())).first;
    }
    return static_cast<const Track*>(it->second.get());
  }

  Impl* impl_;
  std::mutex cache_mu_;
  std::map<std::string, std::unique_ptr<Track>> cache_;
};

}  // namespace

DriftlabServer::DriftlabServer(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

DriftlabServer::~DriftlabServer() {
  if (impl_->server) Shutdown(0.0);
}

int DriftlabServer::port() const { return impl_->port; }

bool DriftlabServer::has_stragglers() const { return impl_->runner->has_stragglers(); }

StatusOr<std::unique_ptr<DriftlabServer>> DriftlabServer::Start(Store* store,
                                                                const ServerOptions& options) {
  auto impl = std::make_unique<Impl>();
  impl->store = store;
  impl->options = options;
  impl->started_unix_s = UnixNow();
  if (options.jobs.workers < 1 || options.jobs.workers > 64) {
    return OutOfRangeField("workers", options.jobs.workers, "[1, 64]");
  }
  if (options.jobs.queue_limit < 0) return OutOfRangeField("queue_limit", options.jobs.queue_limit, "[0, inf)");
  StatusOr<int> interrupted = store->MarkUnfinishedJobsInterrupted(UnixNow());
  if (!interrupted.ok()) return interrupted.status();
  impl->runner = std::make_unique<JobRunner>(store, options.jobs);
  if (Status s = impl->runner->Start(); !s.ok()) return s;
  impl->sessions = std::make_unique<SessionManager>(options.sessions);

  impl->services.push_back(std::make_unique<JobsService>(impl.get()));
  impl->services.push_back(std::make_unique<SimService>(impl.get()));
  impl->services.push_back(std::make_unique<QueryService>(impl.get()));

  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  builder.AddListeningPort(options.listen, grpc::InsecureServerCredentials(), &impl->port);
  builder.SetMaxReceiveMessageSize(options.max_message_bytes);
  builder.SetMaxSendMessageSize(options.max_message_bytes);
  for (auto& service : impl->services) builder.RegisterService(service.get());
  impl->server = builder.BuildAndStart();
  if (!impl->server || impl->port == 0) {
    impl->runner->Shutdown(0);
    return Status::InvalidArgument("listen: cannot listen on '" + options.listen +
                                   "' (in use, or not host:port)");
  }
  impl->server->GetHealthCheckService()->SetServingStatus(true);
  Impl* raw = impl.get();
  const double period = std::max(0.05, std::min(1.0, options.sessions.idle_timeout_s / 4));
  impl->reaper = std::thread([raw, period] {
    std::unique_lock<std::mutex> lock(raw->reaper_mu);
    while (!raw->reaper_cv.wait_for(lock, std::chrono::duration<double>(period),
                                    [raw] { return raw->stop_reaper; })) {
      raw->sessions->ExpireIdle(UnixNow());
    }
  });
  return std::unique_ptr<DriftlabServer>(new DriftlabServer(std::move(impl)));
}

int DriftlabServer::Shutdown(double grace_s) {
  if (!impl_->server) return 0;
  impl_->draining = true;
  impl_->server->GetHealthCheckService()->SetServingStatus(false);
  const int interrupted = impl_->runner->Shutdown(grace_s);
  // Watch streams end with their jobs; give in-flight calls a moment, then cancel the rest.
  impl_->server->Shutdown(std::chrono::system_clock::now() + std::chrono::milliseconds(500));
  impl_->server->Wait();
  impl_->server.reset();
  {
    std::lock_guard<std::mutex> lock(impl_->reaper_mu);
    impl_->stop_reaper = true;
  }
  impl_->reaper_cv.notify_all();
  if (impl_->reaper.joinable()) impl_->reaper.join();
  impl_->store->Flush();
  return interrupted;
}

}  // namespace driftlab
