#include "server/job_bodies.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <iterator>
#include <limits>
#include <map>
#include <sstream>
#include <utility>
#include <vector>

#include "base/angles.h"
#include "planner/nmpc_controller.h"
#include "server/workflows.h"
#include "trainer/checkpoint.h"
#include "trainer/evaluation.h"
#include "trainer/train_metrics.h"

namespace driftlab {
namespace {

// An evaluation's NMPC solve stops after its iterations (NmpcOptions::max_iterations, ~20 ms
// of CPU at most on this machine's long circuits); this wall-clock cap only guards against a
// solve that would hang, far above what a busy machine makes of one.
constexpr double kEvaluationNmpcSolveTimeS = 5.0;

// 37s, 4m05s, 1h02m: an ETA for a progress line.
std::string FormatDuration(double seconds) {
  const long long t = std::llround(std::max(0.0, seconds));
  char buf[32];
  if (t < 60) {
    std::snprintf(buf, sizeof buf, "%llds", t);
  } else if (t < 3600) {
    std::snprintf(buf, sizeof buf, "%lldm%02llds", t / 60, t % 60);
  } else {
    std::snprintf(buf, sizeof buf, "%lldh%02lldm", t / 3600, (t % 3600) / 60);
  }
  return buf;
}

// Why an env cannot be built on a stored reference plan: the surface mismatch names `surface`,
// anything else the plan.
Status ReferenceError(const Status& s) {
  return s.field() == "surface" ? s : s.WithField("reference_plan");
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

// The paper's per-lap columns of a one-lap summary.
void SetLapStatistics(const EvaluationSummary& s, LapRecord* rec) {
  rec->sideslip_max_deg = s.sideslip_max_deg;
  rec->speed_max_mps = s.speed_max_mps;
  rec->speed_avg_mps = s.speed_avg_mps;
  rec->yaw_error_max_deg = s.yaw_error_max_deg;
  rec->yaw_error_avg_deg = s.yaw_error_avg_deg;
  rec->offset_max_m = s.offset_max_m;
  rec->offset_avg_m = s.offset_avg_m;
}

// The plan as a lap of the "mlt-plan" method, with the paper's columns from its nodes.
LapRecord PlanLap(const Plan& plan, int64_t run_id, const std::string& track_label) {
  LapRecord l;
  l.run_id = run_id;
  l.track = track_label;
  l.method = "mlt-plan";
  l.surface = plan.options.vehicle.surface.name;
  l.completed = plan.summary.converged;
  l.end_reason = plan.summary.converged ? "goal" : "not_converged";
  l.lap_time_s = plan.summary.converged ? plan.lap_time_s : 0.0;
  double weighted_speed = 0, weighted_offset = 0, total = 0;
  for (size_t i = 0; i < plan.nodes.size(); ++i) {
    const PlanNode& n = plan.nodes[i];
    l.sideslip_max_deg = std::max(l.sideslip_max_deg, std::abs(RadToDeg(n.sideslip_rad)));
    l.speed_max_mps = std::max(l.speed_max_mps, n.speed_mps);
    if (std::abs(n.offset_m) > std::abs(l.offset_max_m)) l.offset_max_m = n.offset_m;
    if (i + 1 < plan.nodes.size()) {
      const double dt = plan.nodes[i + 1].time_s - n.time_s;
      weighted_speed += dt * 0.5 * (n.speed_mps + plan.nodes[i + 1].speed_mps);
      weighted_offset += dt * 0.5 * (n.offset_m + plan.nodes[i + 1].offset_m);
      total += dt;
    }
  }
  if (total > 0) {
    l.speed_avg_mps = weighted_speed / total;
    l.offset_avg_m = weighted_offset / total;
  }
  l.created_unix_s = UnixNow();
  l.trace = PlanNodesTable(plan);
  return l;
}

// The paper's columns over laps, as one row of named values (the evaluate job's result).
TraceTable StatisticsRow(const EvaluationSummary& s, int laps) {
  TraceTable t;
  auto col = [&](const char* name, double v) { t.AddColumn(name, std::vector<double>{v}); };
  col("laps", laps);
  col("completed_laps", std::round(s.completion_rate * laps));
  col("completion_rate", s.completion_rate);
  col("lap_time_min_s", s.lap_time_min_s);
  col("lap_time_avg_s", s.lap_time_avg_s);
  col("sideslip_max_deg", s.sideslip_max_deg);
  col("sideslip_avg_of_lap_max_deg", s.sideslip_avg_of_lap_max_deg);
  col("speed_max_mps", s.speed_max_mps);
  col("speed_avg_mps", s.speed_avg_mps);
  col("yaw_error_max_deg", s.yaw_error_max_deg);
  col("yaw_error_avg_deg", s.yaw_error_avg_deg);
  col("offset_max_m", s.offset_max_m);
  col("offset_avg_m", s.offset_avg_m);
  return t;
}

Status RequireTrack(const std::shared_ptr<const Track>& track) {
  if (!track) return Status::InvalidArgument("track is required").WithField("track");
  return Status::Ok();
}

}  // namespace

TraceTable PlanNodesTable(const Plan& plan) {
  TraceTable t;
  auto col = [&](const char* name, double PlanNode::*f) {
    std::vector<double> v;
    v.reserve(plan.nodes.size());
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
  col("offset_m", &PlanNode::offset_m);
  col("heading_error_rad", &PlanNode::heading_error_rad);
  col("steer_rad", &PlanNode::steer_rad);
  col("slip_ratio", &PlanNode::slip_ratio);
  col("time_s", &PlanNode::time_s);
  return t;
}

StatusOr<LapRecord> RecordedLap(const RecordedLapInput& in) {
  DRIFTLAB_CHECK(in.track != nullptr);
  const Track& track = *in.track;
  if (in.method.empty() || in.method.size() > 64) {
    return Status::InvalidArgument("is " + std::to_string(in.method.size()) +
                                   " bytes; give 1 to 64 (e.g. \"python:my-policy\")")
        .WithField("lap.method");
  }
  for (char c : in.method) {
    if (c < 0x21 || c > 0x7e) {
      return Status::InvalidArgument(
                 "holds a space, control or non-ASCII byte; give printable "
                 "ASCII (e.g. \"python:my-policy\")")
          .WithField("lap.method");
    }
  }
  const TraceTable& t = in.trace;
  if (t.rows < 2 || t.rows > kMaxRecordedLapRows) {
    return OutOfRange("Lap", "trace.rows", t.rows,
                      "[2, " + std::to_string(kMaxRecordedLapRows) + "]")
        .WithField("lap.trace.rows");
  }
  if (t.values.size() != t.columns.size() * static_cast<size_t>(t.rows)) {
    return Status::InvalidArgument("has " + std::to_string(t.values.size()) + " values; " +
                                   std::to_string(t.columns.size()) + " columns x " +
                                   std::to_string(t.rows) + " rows need " +
                                   std::to_string(t.columns.size() * t.rows))
        .WithField("lap.trace.values");
  }
  // The columns a lap's trace may hold (the proto's Trace comment).
  static const char* const kKnown[] = {"s_m",
                                       "x_m",
                                       "y_m",
                                       "yaw_rad",
                                       "speed_mps",
                                       "sideslip_rad",
                                       "yaw_rate_radps",
                                       "offset_m",
                                       "heading_error_rad",
                                       "steer_rad",
                                       "time_s",
                                       "progress_m",
                                       "lateral_error_m",
                                       "steer_action",
                                       "throttle_action",
                                       "reward"};
  std::map<std::string, int> index;
  for (size_t c = 0; c < t.columns.size(); ++c) {
    const std::string field = "lap.trace.columns[" + std::to_string(c) + "]";
    const std::string& name = t.columns[c];
    if (std::find(std::begin(kKnown), std::end(kKnown), name) == std::end(kKnown)) {
      std::string known;
      for (const char* k : kKnown) known += known.empty() ? k : std::string(", ") + k;
      return Status::InvalidArgument(QuoteInput(name) +
                                     " is not a lap trace column (known: " + known + ")")
          .WithField(field);
    }
    if (!index.emplace(name, static_cast<int>(c)).second) {
      return Status::InvalidArgument("'" + name + "' is given twice").WithField(field);
    }
  }
  for (const char* required : {"x_m", "y_m", "speed_mps", "sideslip_rad", "time_s"}) {
    if (!index.count(required)) {
      return Status::InvalidArgument(std::string("needs the column '") + required + "'")
          .WithField("lap.trace.columns");
    }
  }
  for (size_t i = 0; i < t.values.size(); ++i) {
    if (!std::isfinite(t.values[i])) {
      return Status::InvalidArgument("values[" + std::to_string(i) + "] (column '" +
                                     t.columns[i / t.rows] + "', row " +
                                     std::to_string(i % t.rows) + ") is not finite")
          .WithField("lap.trace.values");
    }
  }
  auto column = [&](const std::string& name) { return t.values.data() + index.at(name) * t.rows; };
  const double* time = column("time_s");
  const double* x = column("x_m");
  const double* y = column("y_m");
  if (time[0] < 0) {
    return Status::InvalidArgument("time_s starts at " + FormatNumber(time[0]) + " s; give >= 0")
        .WithField("lap.trace.values");
  }
  for (int i = 1; i < t.rows; ++i) {
    if (!(time[i] > time[i - 1])) {
      return Status::InvalidArgument("time_s is not strictly increasing at row " +
                                     std::to_string(i) + " (" + FormatNumber(time[i - 1]) +
                                     " then " + FormatNumber(time[i]) + " s)")
          .WithField("lap.trace.values");
    }
  }
  // Where the car was on the track: the server's s_m and offset_m, and the distance covered.
  std::vector<double> s_m(t.rows), offset_m(t.rows);
  double hint = std::numeric_limits<double>::quiet_NaN(), covered = 0.0;
  const double length = track.length_m();
  for (int i = 0; i < t.rows; ++i) {
    const FrenetPoint f = track.centreline().Project(Eigen::Vector2d(x[i], y[i]), hint);
    hint = f.s_m;
    s_m[i] = f.s_m;
    offset_m[i] = f.l_m;
    const double edge = f.l_m >= 0 ? track.WidthLeft(f.s_m) : track.WidthRight(f.s_m);
    if (std::abs(f.l_m) > edge + 10.0) {
      return Status::InvalidArgument("row " + std::to_string(i) + " (x_m " + FormatNumber(x[i]) +
                                     ", y_m " + FormatNumber(y[i]) + ") is " +
                                     FormatNumber(std::abs(f.l_m) - edge) +
                                     " m beyond the edge of track '" + in.track_label +
                                     "'; is it a lap of another track?")
          .WithField("lap.trace.values");
    }
    if (i > 0) {
      double ds = s_m[i] - s_m[i - 1];
      if (track.closed()) ds -= length * std::round(ds / length);
      covered += ds;
    }
  }
  const bool goal = in.end_reason == EndReason::kGoal;
  if (goal) {
    if (!(in.lap_time_s >= time[t.rows - 2] - 1e-9 && in.lap_time_s <= time[t.rows - 1] + 1e-9)) {
      return Status::InvalidArgument(
                 "= " + FormatNumber(in.lap_time_s) + " s is not within the last step (" +
                 FormatNumber(time[t.rows - 2]) + ", " + FormatNumber(time[t.rows - 1]) + " s)")
          .WithField("lap.lap_time_s");
    }
    const bool whole = track.closed() ? covered >= 0.97 * length : s_m.back() >= 0.97 * length;
    if (!whole) {
      return Status::InvalidArgument("is GOAL but the trace covers " + FormatNumber(covered) +
                                     " m of the " + FormatNumber(length) + " m track")
          .WithField("lap.end_reason");
    }
  } else if (in.lap_time_s != 0.0) {
    return Status::InvalidArgument("= " + FormatNumber(in.lap_time_s) +
                                   " s; a lap that did not reach the goal has 0")
        .WithField("lap.lap_time_s");
  }

  // The statistics, as the evaluate job computes them.
  LapTrace lap;
  lap.end_reason = in.end_reason;
  lap.lap_time_s = in.lap_time_s;
  lap.steps.resize(t.rows);
  const double* speed = column("speed_mps");
  const double* beta = column("sideslip_rad");
  const double* heading = index.count("heading_error_rad") ? column("heading_error_rad") : nullptr;
  for (int i = 0; i < t.rows; ++i) {
    StepInfo& st = lap.steps[i];
    st.time_s = time[i];
    st.speed_mps = speed[i];
    st.sideslip_rad = beta[i];
    st.heading_error_rad = heading != nullptr ? heading[i] : 0.0;
    st.centreline_offset_m = offset_m[i];
  }
  LapRecord rec;
  rec.run_id = in.run_id;
  rec.track = in.track_label;
  rec.method = in.method;
  rec.surface = in.surface;
  rec.completed = goal;
  rec.end_reason = EndReasonName(in.end_reason);
  rec.lap_time_s = goal ? in.lap_time_s : 0.0;
  SetLapStatistics(SummariseLaps({lap}), &rec);
  rec.created_unix_s = UnixNow();
  // The trace as given, with the server's s_m and offset_m first.
  rec.trace.AddColumn("s_m", s_m);
  rec.trace.AddColumn("offset_m", offset_m);
  for (size_t c = 0; c < t.columns.size(); ++c) {
    if (t.columns[c] == "s_m" || t.columns[c] == "offset_m") continue;
    rec.trace.AddColumn(t.columns[c], std::vector<double>(t.values.begin() + c * t.rows,
                                                          t.values.begin() + (c + 1) * t.rows));
  }
  return rec;
}

StatusOr<std::shared_ptr<const Reference>> ReferenceFromStoredPlan(Store& store, int64_t plan_id) {
  StatusOr<PlanRecord> plan = store.GetPlan(plan_id);
  if (!plan.ok()) return plan.status();
  const TraceTable& n = plan->nodes;
  const std::vector<double> x = n.Column("x_m"), y = n.Column("y_m"), yaw = n.Column("yaw_rad"),
                            v = n.Column("speed_mps"), beta = n.Column("sideslip_rad"),
                            r = n.Column("yaw_rate_radps"), t = n.Column("time_s"),
                            steer = n.Column("steer_rad"), slip = n.Column("slip_ratio");
  if (x.empty() || t.empty()) {
    return Status::Internal("plans/" + std::to_string(plan_id) + " has no nodes");
  }
  std::vector<ReferencePoint> pts;
  pts.reserve(x.size());
  for (size_t i = 0; i < x.size(); ++i)
    pts.push_back({x[i], y[i], yaw[i], v[i], beta[i], r[i], t[i], i < steer.size() ? steer[i] : 0.0,
                   i < slip.size() ? slip[i] : 0.0});
  return ReferenceFromNodes(pts, plan->closed, plan->lap_time_s,
                            "plans/" + std::to_string(plan_id) + " (" + plan->track + ")",
                            plan->surface, PlanSurfaceFromSummary(plan->summary_json).mu);
}

StatusOr<std::shared_ptr<const Plan>> PlanFromStore(Store& store, int64_t plan_id) {
  StatusOr<PlanRecord> rec = store.GetPlan(plan_id);
  if (!rec.ok()) return rec.status();
  const TraceTable& n = rec->nodes;
  auto col = [&](const char* name) { return n.Column(name); };
  const std::vector<double> s = col("s_m"), x = col("x_m"), y = col("y_m"), yaw = col("yaw_rad"),
                            v = col("speed_mps"), beta = col("sideslip_rad"),
                            r = col("yaw_rate_radps"), l = col("offset_m"),
                            dpsi = col("heading_error_rad"), delta = col("steer_rad"),
                            lambda = col("slip_ratio"), t = col("time_s");
  const size_t rows = static_cast<size_t>(n.rows);
  for (const std::vector<double>* c :
       {&s, &x, &y, &yaw, &v, &beta, &r, &l, &dpsi, &delta, &lambda, &t}) {
    if (c->size() != rows || rows < 3) {
      return Status::FailedPrecondition("plans/" + std::to_string(plan_id) +
                                        " lacks a node column an NMPC needs");
    }
  }
  auto plan = std::make_shared<Plan>();
  plan->track_name = rec->track;
  plan->closed = rec->closed;
  plan->lap_time_s = rec->lap_time_s;
  plan->summary.converged = rec->converged;
  for (size_t i = 0; i < rows; ++i) {
    plan->nodes.push_back(
        {s[i], x[i], y[i], yaw[i], v[i], beta[i], r[i], l[i], dpsi[i], delta[i], lambda[i], t[i]});
  }
  StatusOr<Surface> surface = SurfaceByName(rec->surface);
  if (!surface.ok()) return surface.status();
  plan->options.vehicle.surface = *surface;
  const PlanSurface ps = PlanSurfaceFromSummary(rec->summary_json);
  if (ps.mu > 0) plan->options.vehicle.surface.mu = ps.mu;
  // The slip-ratio bounds it was planned with (PlanSummary's min/max_slip_ratio).
  auto number = [&](const std::string& key) -> std::optional<double> {
    const size_t at = rec->summary_json.find("\"" + key + "\":");
    if (at == std::string::npos) return std::nullopt;
    return std::strtod(rec->summary_json.c_str() + at + key.size() + 3, nullptr);
  };
  plan->options.min_slip_ratio = number("min_slip_ratio");
  plan->options.max_slip_ratio = number("max_slip_ratio");
  return std::shared_ptr<const Plan>(plan);
}

// ----- plan ------------------------------------------------------------------------------------

Status PlanJobOptions::IsValid() const {
  if (Status s = RequireTrack(track); !s.ok()) return s;
  return planner.IsValid();
}

std::map<std::string, std::string> PlanJobOptions::Params() const {
  return {{"track", track_label},
          {"surface", planner.vehicle.surface.name},
          {"ds_m", FormatNumber(planner.ds_m)},
          {"mu", FormatNumber(planner.vehicle.surface.mu)},
          {"max_speed_mps", FormatNumber(planner.max_speed_mps)},
          {"boundary_margin_m", FormatNumber(planner.boundary_margin_m)},
          {"max_outer_iterations", FormatNumber(planner.max_outer_iterations)},
          {"threads", FormatNumber(planner.num_threads)}};
}

Status RunPlanJob(const PlanJobOptions& o, JobContext& ctx) {
  PlannerControl control;
  control.cancel = ctx.cancel_flag();
  int64_t step = 0;
  // The latest outer iteration's report, refreshed with the inner iteration at most once a
  // second so that a long inner solve still shows it is moving.
  double frac = 0.0;
  std::string outer_text = "level 1, outer iteration 0";
  double last_report_s = ctx.elapsed_s();
  ctx.Progress(0.0, "setting up " + o.track_label + " at ds_m " + FormatNumber(o.planner.ds_m));
  control.on_inner_iteration = [&](int inner) {
    const double now = ctx.elapsed_s();
    if (now - last_report_s < 1.0) return;
    last_report_s = now;
    ctx.Progress(frac, outer_text + ", inner iteration " + std::to_string(inner));
  };
  control.on_progress = [&](const PlannerProgress& p) {
    frac =
        std::min(0.99, (p.level + std::min(1.0, p.outer_iteration / 10.0)) / std::max(1, p.levels));
    std::ostringstream os;
    os << "level " << p.level + 1 << "/" << p.levels << ", outer iteration " << p.outer_iteration
       << ": lap " << p.lap_time_s << " s";
    outer_text = os.str();
    last_report_s = ctx.elapsed_s();
    ctx.Progress(frac, outer_text);
    const double t_s = ctx.elapsed_s();
    ctx.Metrics({{"lap_time_s", step, p.lap_time_s, t_s},
                 {"max_scaled_defect", step, p.max_scaled_defect, t_s},
                 {"level", step, static_cast<double>(p.level), t_s}});
    ++step;
  };
  StatusOr<Plan> plan = PlanMinimumLapTime(*o.track, o.planner, control);
  if (!plan.ok()) return plan.status();
  PlanRecord rec;
  rec.run_id = ctx.run_id();
  rec.track = o.track_label;
  rec.closed = plan->closed;
  rec.lap_time_s = plan->lap_time_s;
  rec.converged = plan->summary.converged;
  rec.summary_json = PlanSummaryJson(*plan);
  rec.surface = o.planner.vehicle.surface.name;
  rec.nodes = PlanNodesTable(*plan);
  rec.created_unix_s = UnixNow();
  StatusOr<int64_t> plan_id = ctx.store().PutPlan(rec);
  if (!plan_id.ok()) return plan_id.status();
  StatusOr<int64_t> lap_id = ctx.store().PutLap(PlanLap(*plan, ctx.run_id(), o.track_label));
  if (!lap_id.ok()) return lap_id.status();
  const double t_s = ctx.elapsed_s();
  ctx.Metrics({{"final_lap_time_s", 0, plan->lap_time_s, t_s},
               {"converged", 0, plan->summary.converged ? 1.0 : 0.0, t_s},
               {"solve_time_s", 0, plan->summary.solve_time_s, t_s}});
  ctx.SetResult([&](JobRecord& j) {
    j.plan_id = *plan_id;
    j.lap_ids = {*lap_id};
    j.lap_time_s = plan->lap_time_s;
    j.converged = plan->summary.converged;
    j.progress_text =
        plan->summary.converged ? "converged" : "not converged: " + plan->summary.termination;
  });
  return Status::Ok();
}

// ----- train -----------------------------------------------------------------------------------

Status TrainJobOptions::IsValid() const {
  if (Status s = RequireTrack(track); !s.ok()) return s;
  if (checkpoint_every < 1 || checkpoint_every > 10000000) {
    return OutOfRange("TrainJobOptions", "checkpoint_every", checkpoint_every, "[1, 10000000]");
  }
  if (reference && !PresetUsesPlans(preset)) {
    return Status::InvalidArgument(std::string("the ") + TrainingPresetName(preset) +
                                   " preset uses centreline references, not plans")
        .WithField("reference_plan");
  }
  if (Status s = config.IsValid(); !s.ok()) return s;
  if (reference) {  // The plan must be of this track and surface: an env on them must build.
    StatusOr<std::unique_ptr<DriftEnv>> probe = DriftEnv::Create(track, reference, config.env);
    if (!probe.ok()) return ReferenceError(probe.status());
  }
  return Status::Ok();
}

std::map<std::string, std::string> TrainJobOptions::Params() const {
  std::map<std::string, std::string> p = {
      {"preset", TrainingPresetName(preset)},
      {"track", track_label},
      {"episodes", FormatNumber(config.episodes)},
      {"stages", FormatNumber(config.stage2_episode) + "," + FormatNumber(config.stage3_episode)},
      {"seed", std::to_string(config.seed)},
      {"surface", config.env.plant.vehicle.surface.name},
      {"checkpoint_every", FormatNumber(checkpoint_every)},
      {"until_lap", config.stop_at_first_lap ? "true" : "false"}};
  if (reference_plan_id != 0) p["reference_plan"] = "plans/" + std::to_string(reference_plan_id);
  if (config.env.allow_surface_mismatch) p["allow_surface_mismatch"] = "true";
  if (config.overlap) p["overlap"] = "true";
  if (config.max_env_steps) p["max_env_steps"] = FormatNumber(*config.max_env_steps);
  if (config.max_train_time_s) p["max_train_time_s"] = FormatNumber(*config.max_train_time_s);
  if (!config.settings.empty()) p["settings"] = FormatTrainingSettings(config.settings);
  return p;
}

Status RunTrainJob(const TrainJobOptions& o, JobContext& ctx) {
  const NoteFn note = [&ctx](const std::string& m) { ctx.Progress(0.0, m); };
  const Surface& surface = o.config.env.plant.vehicle.surface;
  TrainingTask circuit;
  circuit.track = o.track;
  if (o.reference) {
    circuit.reference = o.reference;
  } else {
    StatusOr<TrainingTask> task =
        MakeTask(o.track, PresetUsesPlans(o.preset), surface, note, ctx.cancel_flag());
    if (!task.ok()) return task.status();
    circuit = *task;
  }
  StatusOr<Curriculum> curriculum =
      BuildCurriculum(o.preset, circuit, surface, note, ctx.cancel_flag());
  if (!curriculum.ok()) return curriculum.status();
  const std::string dir =
      (std::filesystem::path(o.runs_dir) / std::to_string(ctx.run_id())).string();
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) return Status::Internal(dir + ": cannot create: " + ec.message());

  const int episodes = o.config.episodes;
  TrainMetrics metrics(
      [&ctx](const char*, std::vector<MetricPoint> pts) { ctx.Metrics(std::move(pts)); },
      [&ctx] { return ctx.elapsed_s(); });
  StatusOr<std::unique_ptr<Trainer>> trainer = Trainer::Create(*curriculum, o.config, &metrics);
  if (!trainer.ok()) return trainer.status();
  // The job's progress: the spent share of the budget when there is one (the larger share of
  // the two), else episodes done of the total.
  const bool budget = o.config.max_env_steps || o.config.max_train_time_s;
  auto fraction = [&](int episodes_done) {
    if (!budget) return episodes > 0 ? static_cast<double>(episodes_done) / episodes : 1.0;
    double f = 0.0;
    if (o.config.max_env_steps) {
      f = static_cast<double>((*trainer)->env_steps()) /
          static_cast<double>(*o.config.max_env_steps);
    }
    if (o.config.max_train_time_s) {
      f = std::max(f, (*trainer)->train_time_s() / *o.config.max_train_time_s);
    }
    return std::min(1.0, f);
  };
  if (!o.resume_checkpoint.empty()) {
    if (Status s = (*trainer)->LoadCheckpoint(o.resume_checkpoint); !s.ok()) {
      return Status::FailedPrecondition("cannot resume from " + o.resume_checkpoint + ": " +
                                        s.message());
    }
    ctx.Progress(fraction((*trainer)->episodes_done()),
                 "resuming after episode " + std::to_string((*trainer)->episodes_done()));
    ctx.SetResult([&](JobRecord& j) {
      j.episodes_done = (*trainer)->episodes_done();
      j.env_steps = (*trainer)->env_steps();
      j.has_checkpoint = true;
      j.checkpoint_episode = (*trainer)->episodes_done();
    });
  }
  Status checkpoint_status;
  // One directory per checkpoint, the older ones removed once the store has the newer: a
  // process killed between writing a checkpoint and recording it leaves the recorded one intact,
  // so a resume starts where the store (and its metrics) say.
  auto checkpoint = [&](int episodes_done) {
    const std::string name = "checkpoint-" + std::to_string(episodes_done);
    Status s = SaveCheckpointAtomically(**trainer, dir, name);
    if (s.ok()) s = ctx.store().PutCheckpoint(ctx.run_id(), episodes_done, dir + "/" + name);
    if (s.ok()) {
      std::error_code ec;
      for (const auto& e : std::filesystem::directory_iterator(dir, ec)) {
        const std::string n = e.path().filename().string();
        if (n != name && n.rfind("checkpoint", 0) == 0 && e.is_directory()) {
          std::filesystem::remove_all(e.path(), ec);
        }
      }
    }
    if (s.ok()) {
      ctx.SetResult([&](JobRecord& j) {
        j.has_checkpoint = true;
        j.checkpoint_episode = episodes_done;
      });
    } else if (checkpoint_status.ok()) {
      checkpoint_status = s;
    }
  };
  // What the progress line and the final summary say: rates over this job's own episodes (a
  // resumed run starts counting again), end reasons and laps over all of them.
  struct Tally {
    int first_episode = 0;
    int64_t first_steps = 0;
    double first_elapsed = 0.0;
    double first_fraction = 0.0;  // Of the budget, when the job began.
    int laps = 0;
    std::map<std::string, int> ends;
  } tally;
  tally.first_episode = (*trainer)->episodes_done();
  tally.first_steps = (*trainer)->env_steps();
  tally.first_elapsed = ctx.elapsed_s();
  tally.first_fraction = fraction(tally.first_episode);
  metrics.after_episode = [&](const EpisodeMetrics& m) {
    ++tally.ends[m.end_reason];
    if (m.end_reason == "goal") ++tally.laps;
    const double spent = ctx.elapsed_s() - tally.first_elapsed;
    const int done_here = m.episode + 1 - tally.first_episode;
    std::ostringstream os;
    os.setf(std::ios::fixed);
    os.precision(1);
    os << "episode " << m.episode + 1;
    if (budget) {
      os << ", " << m.env_steps;
      if (o.config.max_env_steps) os << "/" << *o.config.max_env_steps;
      os << " env steps";
    } else {
      os << "/" << episodes;
    }
    os << ", stage " << m.stage << " (" << m.track << "), " << m.end_reason << ", return "
       << m.episode_return << ", " << m.progress_m << " m";
    const double done = fraction(m.episode + 1);
    if (spent > 0 && done_here > 0) {
      os.precision(0);
      os << ", " << static_cast<double>(m.env_steps - tally.first_steps) / spent << " env steps/s";
      // Under a budget, at this job's rate of spending it; else at its rate of episodes.
      if (!budget) {
        os << ", ETA " << FormatDuration(spent / done_here * (episodes - m.episode - 1));
      } else if (done > tally.first_fraction) {
        os << ", ETA " << FormatDuration(spent / (done - tally.first_fraction) * (1.0 - done));
      }
    }
    ctx.Progress(done, os.str());
    ctx.SetResult([&](JobRecord& j) {
      j.episodes_done = m.episode + 1;
      j.env_steps = m.env_steps;
    });
    if ((m.episode + 1) % o.checkpoint_every == 0) checkpoint(m.episode + 1);
  };
  metrics.after_evaluation = [&](const EvaluationMetrics& m) {
    // The best evaluation's policy, which evaluate jobs use by default (RUN_DIR/best).
    if (m.best && checkpoint_status.ok()) {
      checkpoint_status = SaveBestPolicyAtomically(**trainer, dir);
    }
    if (!metrics.has_first_lap()) return;
    ctx.SetResult([&](JobRecord& j) {
      j.first_lap_time_s = metrics.first_lap().lap_time_s;
      j.first_lap_episode = metrics.first_lap().episode;
      j.best_lap_time_s = metrics.best_eval_lap_time_s();
    });
  };
  const Status run = (*trainer)->Run(ctx.cancel_flag());
  if (!run.ok() && run.code() != StatusCode::kCancelled) return run;
  // A budget stop leaves steps after the last episode (the abandoned one's): they count.
  ctx.SetResult([&](JobRecord& j) {
    j.episodes_done = (*trainer)->episodes_done();
    j.env_steps = (*trainer)->env_steps();
  });
  if ((*trainer)->episodes_done() > 0 || (*trainer)->env_steps() > 0) {
    checkpoint((*trainer)->episodes_done());
  }
  {
    // How the run went, in one line (driftctl prints it under the job).
    std::ostringstream os;
    os.setf(std::ios::fixed);
    os.precision(0);
    const double spent = ctx.elapsed_s() - tally.first_elapsed;
    const int64_t steps = (*trainer)->env_steps();
    os << (*trainer)->episodes_done() << " episodes, " << steps << " env steps";
    if (spent > 0) os << " at " << static_cast<double>(steps - tally.first_steps) / spent << "/s";
    if ((*trainer)->budget_spent()) {
      os.precision(1);
      os << "; budget spent (" << (*trainer)->train_time_s() << " s of training)";
      os.precision(0);
    }
    os << "; " << tally.laps << " training laps";
    const double plan_s = curriculum->circuit.reference->total_time_s();
    if (metrics.has_first_lap()) {
      os.precision(2);
      os << "; best evaluation lap " << metrics.best_eval_lap_time_s() << " s ("
         << metrics.best_eval_lap_time_s() / plan_s << " x plan " << plan_s << " s)";
    } else {
      os << "; no evaluation lap";
    }
    os << "; ends:";
    for (const auto& [reason, count] : tally.ends) os << " " << reason << " " << count;
    ctx.Summary(os.str());
  }
  if (!checkpoint_status.ok()) return checkpoint_status;
  return run;
}

// ----- evaluate --------------------------------------------------------------------------------

Status EvaluateJobOptions::IsValid() const {
  if (Status s = RequireTrack(track); !s.ok()) return s;
  if (laps < 1 || laps > 1000) return OutOfRange("EvaluateJobOptions", "laps", laps, "[1, 1000]");
  if (!(randomisation >= 0.0 && randomisation <= 0.5)) {
    return OutOfRange("EvaluateJobOptions", "randomisation", randomisation, "[0, 0.5]");
  }
  if (!classical && !nmpc && policy_pt.empty()) {
    return Status::InvalidArgument(
               "give a policy (a train run with a checkpoint), the classical controller or "
               "the NMPC")
        .WithField("controller");
  }
  if (nmpc && centreline) {
    return Status::InvalidArgument(
               "the NMPC tracks a plan: give reference_plan, or neither it nor centreline "
               "(the track is then planned)")
        .WithField("centreline");
  }
  if (Status s = env.IsValid(); !s.ok()) return s;
  if (reference) {  // The plan must be of this track and surface: an env on them must build.
    StatusOr<std::unique_ptr<DriftEnv>> probe = DriftEnv::Create(track, reference, env);
    if (!probe.ok()) return ReferenceError(probe.status());
  }
  return Status::Ok();
}

std::map<std::string, std::string> EvaluateJobOptions::Params() const {
  std::map<std::string, std::string> p = {
      {"track", track_label},
      {"controller", classical ? "classical"
                     : nmpc    ? "nmpc"
                               : "runs/" + std::to_string(policy_run_id)},
      {"method", method},
      {"laps", FormatNumber(laps)},
      {"seed", std::to_string(seed)},
      {"surface", env.plant.vehicle.surface.name},
      {"reference", reference                 ? "plans/" + std::to_string(reference_plan_id)
                    : centreline || classical ? "centreline"
                                              : "plan"}};
  if (env.allow_surface_mismatch) p["allow_surface_mismatch"] = "true";
  if (randomisation > 0.0) p["randomisation"] = FormatNumber(randomisation);
  if (!policy_checkpoint.empty()) p["policy_checkpoint"] = policy_checkpoint;
  return p;
}

Status RunEvaluateJob(const EvaluateJobOptions& o, JobContext& ctx) {
  std::shared_ptr<const Reference> ref = o.reference;
  std::shared_ptr<const Plan> nmpc_plan = o.nmpc_plan;
  if (o.nmpc && !nmpc_plan) {  // The NMPC tracks the plan itself; its reference is that plan.
    StatusOr<Plan> p = PlanForTracking(
        *o.track, o.env.plant.vehicle.surface, [&ctx](const std::string& m) { ctx.Progress(0, m); },
        ctx.cancel_flag());
    if (!p.ok()) return p.status();
    nmpc_plan = std::make_shared<const Plan>(std::move(p).value());
    StatusOr<std::shared_ptr<const Reference>> r = ReferenceFromPlan(*nmpc_plan);
    if (!r.ok()) return r.status();
    ref = *r;
  }
  if (!ref) {
    StatusOr<std::shared_ptr<const Reference>> r =
        o.centreline || o.classical
            ? CentrelineReference(*o.track, o.env.plant.vehicle.surface, o.classical)
            : PlanReference(
                  *o.track, o.env.plant.vehicle.surface,
                  [&ctx](const std::string& m) { ctx.Progress(0, m); }, ctx.cancel_flag());
    if (!r.ok()) return r.status();
    ref = *r;
  }
  EnvConfig env_config = o.env;
  env_config.plant.friction_randomisation = o.randomisation;
  env_config.plant.mass_randomisation = o.randomisation;
  StatusOr<std::unique_ptr<DriftEnv>> env = DriftEnv::Create(o.track, ref, env_config);
  if (!env.ok()) return env.status();
  // The classical controller drives at the largest speed scale that completes a lap (the floor
  // of a results table should finish; ChooseClassicalController); a policy is loaded once.
  std::unique_ptr<Controller> controller;
  const NmpcController* nmpc = nullptr;  // The controller, when it is the NMPC.
  std::vector<double> solve_cpu_s;       // The NMPC's, over every lap.
  std::string choice_note;
  if (o.classical) {
    ctx.Progress(0.0, "choosing the classical controller's speed scale");
    // On the nominal plant: the scale is the controller's setting, then driven on each lap's
    // plant (a search on one lap's draw would tune it to that draw).
    StatusOr<std::unique_ptr<DriftEnv>> nominal = DriftEnv::Create(o.track, ref, o.env);
    if (!nominal.ok()) return nominal.status();
    StatusOr<ClassicalControllerChoice> c =
        ChooseClassicalController(**nominal, o.seed, ctx.cancel_flag());
    if (!c.ok()) return c.status();
    choice_note = c->note.empty() ? "classical controller at speed scale " +
                                        FormatNumber(c->config.speed_scale) + " (" +
                                        std::to_string(c->search.trials.size()) + " trial laps)"
                                  : "note: " + c->note;
    ctx.Progress(0.0, choice_note);
    ctx.Metrics({{"classical_speed_scale", 0, c->config.speed_scale, ctx.elapsed_s()}});
    controller = std::make_unique<ClassicalController>(c->config);
  } else if (o.nmpc) {
    // Its solves end after their iterations, not at the real-time wall-clock cap: capped
    // solves would make the laps depend on what else the machine runs (docs/nmpc.md). Whether
    // it keeps to real time is in the job's metrics (each solve's CPU time against the step).
    NmpcOptions nmpc_options;
    nmpc_options.max_solve_time_s = kEvaluationNmpcSolveTimeS;
    StatusOr<std::unique_ptr<NmpcController>> n =
        NmpcController::Create(*nmpc_plan, **env, nmpc_options);
    if (!n.ok()) return n.status();
    nmpc = n->get();
    controller = std::move(n).value();
  } else {
    StatusOr<std::unique_ptr<Controller>> policy =
        LoadPolicyController(o.policy_pt, **env, o.method);
    if (!policy.ok()) return policy.status();
    controller = std::move(policy).value();
  }
  std::vector<int64_t> lap_ids;
  double best = 0.0;
  std::vector<LapTrace> all;
  for (int lap = 0; lap < o.laps; ++lap) {
    StatusOr<std::vector<LapTrace>> one =
        RunEvaluationLaps(**env, *controller, 1, o.seed + lap, ctx.cancel_flag());
    if (!one.ok()) return one.status();
    const LapTrace& trace = one->front();
    const EvaluationSummary s = SummariseLaps(*one);
    LapRecord rec;
    rec.run_id = ctx.run_id();
    rec.track = o.track_label;
    rec.method = o.method;
    rec.surface = o.env.plant.vehicle.surface.name;
    rec.completed = trace.end_reason == EndReason::kGoal;
    rec.end_reason = EndReasonName(trace.end_reason);
    rec.lap_time_s = rec.completed ? trace.lap_time_s : 0.0;
    SetLapStatistics(s, &rec);
    rec.created_unix_s = UnixNow();
    rec.trace = LapTraceTable(trace);
    StatusOr<int64_t> id = ctx.store().PutLap(rec);
    if (!id.ok()) return id.status();
    lap_ids.push_back(*id);
    if (rec.completed && (best == 0.0 || rec.lap_time_s < best)) best = rec.lap_time_s;
    all.push_back(trace);
    const double t_s = ctx.elapsed_s();
    ctx.Metrics({{"lap_time_s", lap, rec.completed ? rec.lap_time_s : std::nan(""), t_s},
                 {"progress_m", lap, trace.steps.back().progress_m, t_s},
                 {"lap_friction_mu", lap, (*env)->plant().episode_mu(), t_s},
                 {"lap_mass_kg", lap, (*env)->plant().episode_mass_kg(), t_s}});
    if (nmpc != nullptr) {
      solve_cpu_s.insert(solve_cpu_s.end(), nmpc->solve_cpu_times_s().begin(),
                         nmpc->solve_cpu_times_s().end());
    }
    const TraceTable stats = StatisticsRow(SummariseLaps(all), static_cast<int>(all.size()));
    ctx.SetResult([&](JobRecord& j) {
      j.lap_ids = lap_ids;
      j.lap_time_s = best;
      j.statistics = stats;
    });
    ctx.Progress(
        static_cast<double>(lap + 1) / o.laps,
        "lap " + std::to_string(lap + 1) + "/" + std::to_string(o.laps) + ": " + rec.end_reason);
  }
  const EvaluationSummary s = SummariseLaps(all);
  const double t_s = ctx.elapsed_s();
  if (!solve_cpu_s.empty()) {  // The NMPC against real time: each solve's CPU time, ms.
    std::sort(solve_cpu_s.begin(), solve_cpu_s.end());
    const size_t n = solve_cpu_s.size();
    const double step_s = (*env)->config().control_dt_s;
    const auto over =
        std::count_if(solve_cpu_s.begin(), solve_cpu_s.end(), [&](double c) { return c > step_s; });
    ctx.Metrics(
        {{"nmpc_solve_cpu_median_ms", 0, 1e3 * solve_cpu_s[n / 2], t_s},
         {"nmpc_solve_cpu_p99_ms", 0, 1e3 * solve_cpu_s[std::min(n - 1, n * 99 / 100)], t_s},
         {"nmpc_solve_cpu_max_ms", 0, 1e3 * solve_cpu_s.back(), t_s},
         {"nmpc_solves_over_step", 0, static_cast<double>(over), t_s}});
  }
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
  // The paper's columns in one line (driftctl prints it under the job).
  std::ostringstream os;
  os.setf(std::ios::fixed);
  os.precision(2);
  os << s.completed << "/" << s.laps << " laps completed";
  if (s.completed > 0) {
    os << "; lap time min " << s.lap_time_min_s << " s, avg " << s.lap_time_avg_s << " s ("
       << s.lap_time_min_s / ref->total_time_s() << " x the reference's " << ref->total_time_s()
       << " s)";
  }
  os.precision(1);
  os << "; sideslip max " << s.sideslip_max_deg << " deg, avg of lap maxima "
     << s.sideslip_avg_of_lap_max_deg << "; speed max " << s.speed_max_mps << ", avg "
     << s.speed_avg_mps << " m/s; yaw error max " << s.yaw_error_max_deg << ", avg "
     << s.yaw_error_avg_deg << " deg; offset max " << std::showpos << s.offset_max_m << ", avg "
     << s.offset_avg_m << std::noshowpos << " m; ends:";
  for (const auto& [reason, count] : s.end_reasons) os << " " << reason << " " << count;
  if (!choice_note.empty()) os << "; " << choice_note;
  ctx.Summary(os.str());
  return Status::Ok();
}

}  // namespace driftlab
