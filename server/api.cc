#include "server/api.h"

#include <google/protobuf/struct.pb.h>
#include <google/protobuf/util/json_util.h>
#include <google/protobuf/util/time_util.h>
#include <openssl/sha.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>

#include "google/rpc/error_details.pb.h"
#include "google/rpc/status.pb.h"
#include "planner/planner.h"
#include "sim/builtin_tracks.h"

namespace driftlab {

// ----- resource names --------------------------------------------------------------------------

std::string ResourceName(const char* collection, int64_t id) {
  return std::string(collection) + "/" + std::to_string(id);
}

StatusOr<std::string> ParseKey(const std::string& name, const char* collection,
                               const std::string& field) {
  const std::string prefix = std::string(collection) + "/";
  if (name.compare(0, prefix.size(), prefix) != 0 || name.size() == prefix.size() ||
      name.size() > prefix.size() + 128 || name.find('/', prefix.size()) != std::string::npos) {
    return Status::InvalidArgument(QuoteInput(name) + " is not a resource name of the form " +
                                   prefix + "ID")
        .WithField(field);
  }
  return name.substr(prefix.size());
}

StatusOr<int64_t> ParseId(const std::string& name, const char* collection,
                          const std::string& field) {
  StatusOr<std::string> key = ParseKey(name, collection, field);
  if (!key.ok()) {
    return Status::InvalidArgument(QuoteInput(name) + " is not a resource name of the form " +
                                   collection + "/N")
        .WithField(field);
  }
  char* end = nullptr;
  const long long v = std::strtoll(key->c_str(), &end, 10);
  if (*end != '\0' || v < 1 || !std::isdigit(static_cast<unsigned char>((*key)[0]))) {
    return Status::InvalidArgument(QuoteInput(name) + " is not a resource name of the form " +
                                   collection + "/N (N a positive integer)")
        .WithField(field);
  }
  return static_cast<int64_t>(v);
}

StatusOr<int64_t> ParseOptionalId(const std::string& name, const char* collection,
                                  const std::string& field) {
  if (name.empty()) return int64_t{0};
  return ParseId(name, collection, field);
}

// ----- inputs ----------------------------------------------------------------------------------

std::string UploadLabel(const std::string& name, const std::string& text) {
  unsigned char digest[SHA256_DIGEST_LENGTH];
  SHA256(reinterpret_cast<const unsigned char*>(text.data()), text.size(), digest);
  static const char* hex = "0123456789abcdef";
  std::string h;
  for (int i = 0; i < 8; ++i) {
    h += hex[digest[i] >> 4];
    h += hex[digest[i] & 15];
  }
  // Only plain characters in the label: no '@' or ':' to fake another's, no bidi controls.
  std::string plain = name;
  for (char& c : plain) {
    const bool ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') ||
                    c == '.' || c == '_' || c == '-';
    if (!ok) c = '_';
  }
  return "upload:" + plain + "@" + h;
}

StatusOr<TrackInput> TrackFrom(const pb::TrackSource& src, const std::string& field) {
  StatusOr<Track> t = Status::InvalidArgument("give a track (tracks/NAME) or csv").WithField(field);
  std::string label;
  if (src.source_case() == pb::TrackSource::kTrack) {
    StatusOr<std::string> name = ParseKey(src.track(), "tracks", field + ".track");
    if (!name.ok()) return name.status();
    t = LoadBuiltinTrack(*name);
    if (!t.ok()) {
      return Status(t.status().code(), QuoteInput(src.track()) + ": " + t.status().message())
          .WithField(field + ".track");
    }
    label = *name;
  } else if (src.source_case() == pb::TrackSource::kCsv) {
    if (src.csv().size() > kMaxTrackCsvBytes) {
      return Status::InvalidArgument("is " + std::to_string(src.csv().size()) +
                                     " bytes; the limit is 8 MiB")
          .WithField(field + ".csv");
    }
    if (src.csv_name().size() > 128) {
      return Status::InvalidArgument(QuoteInput(src.csv_name()) + " is longer than 128 bytes")
          .WithField(field + ".csv_name");
    }
    for (char c : src.csv_name()) {
      if (static_cast<unsigned char>(c) < 0x20 || c == 0x7f) {
        return Status::InvalidArgument(QuoteInput(src.csv_name()) + " holds a control character")
            .WithField(field + ".csv_name");
      }
    }
    label = UploadLabel(src.csv_name().empty() ? std::string("track") : src.csv_name(), src.csv());
    t = Track::FromCsvText(src.csv(), label, label);
    if (!t.ok()) return Status(t.status().code(), t.status().message()).WithField(field + ".csv");
  } else {
    return t.status();
  }
  return TrackInput{std::make_shared<const Track>(std::move(t).value()), label};
}

StatusOr<Surface> SurfaceFrom(const std::string& name, const std::string& field,
                              const Surface& fallback) {
  if (name.empty()) return fallback;
  StatusOr<std::string> key = ParseKey(name, "surfaces", field);
  if (!key.ok()) return key.status();
  StatusOr<Surface> surface = SurfaceByName(*key);
  if (!surface.ok()) {
    return Status::InvalidArgument("unknown surface " + QuoteInput(name) +
                                   "; known: " + SurfaceNames())
        .WithField(field);
  }
  return surface;
}

StatusOr<std::string> SurfaceFilter(const std::string& name) {
  if (name.empty()) return std::string();
  return ParseKey(name, "surfaces", "surface");
}

void ToProto(const SurfaceInfo& info, pb::Surface* out) {
  const Surface& s = info.surface;
  out->set_name("surfaces/" + s.name);
  out->set_description(info.description);
  out->set_source(info.source);
  out->set_mu(s.mu);
  out->set_stiffness_b(s.tyre.stiffness_b);
  out->set_shape_c(s.tyre.shape_c);
  out->set_curvature_e(s.tyre.curvature_e);
  out->set_peak_slip(PeakSlip(s.tyre));
  PlannerOptions o;
  o.vehicle.surface = s;
  const SlipRatioRange slip = o.slip_ratio_range();
  out->set_min_slip_ratio(slip.min);
  out->set_max_slip_ratio(slip.max);
}

// ----- errors ----------------------------------------------------------------------------------

grpc::StatusCode GrpcCode(StatusCode code) {
  switch (code) {
    case StatusCode::kOk:
      return grpc::StatusCode::OK;
    case StatusCode::kInvalidArgument:
      return grpc::StatusCode::INVALID_ARGUMENT;
    case StatusCode::kNotFound:
      return grpc::StatusCode::NOT_FOUND;
    case StatusCode::kFailedPrecondition:
      return grpc::StatusCode::FAILED_PRECONDITION;
    case StatusCode::kResourceExhausted:
      return grpc::StatusCode::RESOURCE_EXHAUSTED;
    case StatusCode::kUnavailable:
      return grpc::StatusCode::UNAVAILABLE;
    case StatusCode::kCancelled:
      return grpc::StatusCode::CANCELLED;
    case StatusCode::kAborted:
      return grpc::StatusCode::ABORTED;
    case StatusCode::kInternal:
      return grpc::StatusCode::INTERNAL;
    case StatusCode::kPermissionDenied:
      return grpc::StatusCode::PERMISSION_DENIED;
  }
  return grpc::StatusCode::UNKNOWN;
}

StatusCode FromGrpcCode(int grpc_code) {
  for (StatusCode c : {StatusCode::kOk, StatusCode::kInvalidArgument, StatusCode::kNotFound,
                       StatusCode::kFailedPrecondition, StatusCode::kResourceExhausted,
                       StatusCode::kUnavailable, StatusCode::kCancelled, StatusCode::kAborted,
                       StatusCode::kInternal, StatusCode::kPermissionDenied}) {
    if (static_cast<int>(GrpcCode(c)) == grpc_code) return c;
  }
  return StatusCode::kInternal;
}

namespace {

// The field path of a failure and its message with the path in place of the component's name.
void Describe(const Status& s, const std::string& default_field,
              const std::map<std::string, std::string>& field_of, std::string* field,
              std::string* message, std::string* description_out = nullptr) {
  *message = s.message();
  field->clear();
  if (s.code() != StatusCode::kInvalidArgument) return;
  if (!s.field().empty()) {
    auto it = field_of.find(s.field());
    *field = it != field_of.end() ? it->second : s.field();
  }
  if (field->empty()) *field = default_field;
  if (field->empty()) return;
  // The message is "<field>: <description>". A component's "Owner.field = v is out of range R"
  // becomes "<path>: v is out of range R"; a message that already starts with "<path>: " keeps it.
  std::string description = *message;
  const size_t space = description.find(' ');
  const std::string first = description.substr(0, space);
  if (!s.field().empty() && space != std::string::npos && first.size() >= s.field().size() &&
      first.compare(first.size() - s.field().size(), s.field().size(), s.field()) == 0 &&
      description.compare(space, 3, " = ") == 0) {
    description = description.substr(space + 3);
  } else if (description.compare(0, field->size() + 2, *field + ": ") == 0) {
    description = description.substr(field->size() + 2);
  } else if (description.compare(0, field->size() + 1, *field + " ") == 0) {
    description = description.substr(field->size() + 1);  // "actions[7] (env 3 ...) = ..."
  }
  *message = *field + ": " + description;
  if (description_out) *description_out = description;
}

}  // namespace

void ToRpcStatus(const Status& s, google::rpc::Status* out, const std::string& default_field,
                 const std::map<std::string, std::string>& field_of) {
  std::string field, message, description;
  Describe(s, default_field, field_of, &field, &message, &description);
  out->set_code(static_cast<int>(GrpcCode(s.code())));
  out->set_message(message);
  if (s.code() == StatusCode::kInvalidArgument) {
    google::rpc::BadRequest bad;
    google::rpc::BadRequest::FieldViolation* v = bad.add_field_violations();
    v->set_field(field);
    v->set_description(description);
    out->add_details()->PackFrom(bad);
  }
}

grpc::Status ToGrpc(const Status& s, const std::string& default_field,
                    const std::map<std::string, std::string>& field_of) {
  if (s.ok()) return grpc::Status::OK;
  google::rpc::Status rpc;
  ToRpcStatus(s, &rpc, default_field, field_of);
  if (s.code() != StatusCode::kInvalidArgument) return {GrpcCode(s.code()), rpc.message()};
  return {GrpcCode(s.code()), rpc.message(), rpc.SerializeAsString()};
}

// ----- time ------------------------------------------------------------------------------------

void SetTimestamp(double unix_s, google::protobuf::Timestamp* out) {
  if (!(unix_s > 0)) return;
  const double whole = std::floor(unix_s);
  out->set_seconds(static_cast<int64_t>(whole));
  out->set_nanos(std::min(999999999, static_cast<int>(std::lround((unix_s - whole) * 1e9))));
}

// ----- paging ----------------------------------------------------------------------------------

namespace {

uint64_t Fnv1a(const std::string& s) {
  uint64_t h = 1469598103934665603ull;
  for (unsigned char c : s) {
    h ^= c;
    h *= 1099511628211ull;
  }
  return h;
}

const char kB64[] = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789-_";

std::string Base64Url(const std::string& in) {
  std::string out;
  uint32_t val = 0;
  int bits = -6;
  for (unsigned char c : in) {
    val = ((val << 8) + c) & 0xFFFFFFu;
    bits += 8;
    while (bits >= 0) {
      out.push_back(kB64[(val >> bits) & 0x3F]);
      bits -= 6;
    }
  }
  if (bits > -6) out.push_back(kB64[((val << 8) >> (bits + 8)) & 0x3F]);
  return out;
}

bool FromBase64Url(const std::string& in, std::string* out) {
  out->clear();
  uint32_t val = 0;
  int bits = -8;
  for (char c : in) {
    const char* p = std::strchr(kB64, c);
    if (c == '\0' || p == nullptr) return false;
    val = ((val << 6) + static_cast<uint32_t>(p - kB64)) & 0xFFFFFFu;
    bits += 6;
    if (bits >= 0) {
      out->push_back(static_cast<char>((val >> bits) & 0xFF));
      bits -= 8;
    }
  }
  return true;
}

}  // namespace

std::string EncodePageToken(const std::string& filter, const std::string& cursor) {
  char hash[17];
  std::snprintf(hash, sizeof hash, "%016llx", static_cast<unsigned long long>(Fnv1a(filter)));
  return Base64Url(std::string("v1:") + hash + ":" + cursor);
}

StatusOr<std::string> DecodePageToken(const std::string& token, const std::string& filter) {
  const Status bad =
      Status::InvalidArgument(QuoteInput(token, 40) + " is not a page token of this server")
          .WithField("page_token");
  std::string raw;
  if (token.size() > 4096 || !FromBase64Url(token, &raw) || raw.size() < 21 ||
      raw.compare(0, 3, "v1:") != 0 || raw[19] != ':') {
    return bad;
  }
  char hash[17];
  std::snprintf(hash, sizeof hash, "%016llx", static_cast<unsigned long long>(Fnv1a(filter)));
  if (raw.compare(3, 16, hash) != 0) {
    return Status::InvalidArgument(
               "the page token belongs to a list with other filters; repeat "
               "the filters of the first page or start without a token")
        .WithField("page_token");
  }
  return raw.substr(20);
}

StatusOr<int> PageSize(int requested, int default_size) {
  if (requested < 0) return OutOfRange("", "page_size", requested, "[0, 1000]");
  if (requested == 0) return default_size;
  return std::min(requested, 1000);
}

// ----- records as messages ---------------------------------------------------------------------

pb::JobKind ToProto(JobKind k) {
  switch (k) {
    case JobKind::kPlan:
      return pb::JOB_KIND_PLAN;
    case JobKind::kTrain:
      return pb::JOB_KIND_TRAIN;
    case JobKind::kEvaluate:
      return pb::JOB_KIND_EVALUATE;
    case JobKind::kUnspecified:
      break;
  }
  return pb::JOB_KIND_UNSPECIFIED;
}
JobKind FromProto(pb::JobKind k) {
  switch (k) {
    case pb::JOB_KIND_PLAN:
      return JobKind::kPlan;
    case pb::JOB_KIND_TRAIN:
      return JobKind::kTrain;
    case pb::JOB_KIND_EVALUATE:
      return JobKind::kEvaluate;
    default:
      return JobKind::kUnspecified;
  }
}
pb::JobState ToProto(JobState s) { return static_cast<pb::JobState>(static_cast<int>(s)); }
JobState FromProto(pb::JobState s) {
  return s >= pb::JOB_STATE_QUEUED && s <= pb::JOB_STATE_INTERRUPTED
             ? static_cast<JobState>(static_cast<int>(s))
             : JobState::kUnspecified;
}
static_assert(static_cast<int>(JobState::kInterrupted) == pb::JOB_STATE_INTERRUPTED,
              "JobState and the proto's JobState share their numbers");

pb::EndReason ToProto(EndReason r) {
  switch (r) {
    case EndReason::kNone:
      return pb::END_REASON_UNSPECIFIED;
    case EndReason::kCollision:
      return pb::END_REASON_COLLISION;
    case EndReason::kRollover:
      return pb::END_REASON_ROLLOVER;
    case EndReason::kUTurn:
      return pb::END_REASON_U_TURN;
    case EndReason::kGoal:
      return pb::END_REASON_GOAL;
    case EndReason::kMaxSteps:
      return pb::END_REASON_MAX_STEPS;
  }
  return pb::END_REASON_UNSPECIFIED;
}

bool FromProto(pb::EndReason r, EndReason* out) {
  for (EndReason e : {EndReason::kNone, EndReason::kCollision, EndReason::kRollover,
                      EndReason::kUTurn, EndReason::kGoal, EndReason::kMaxSteps}) {
    if (ToProto(e) == r) {
      *out = e;
      return true;
    }
  }
  return false;
}

pb::EndReason EndReasonFromName(const std::string& n) {
  if (n == "collision") return pb::END_REASON_COLLISION;
  if (n == "rollover") return pb::END_REASON_ROLLOVER;
  if (n == "u_turn") return pb::END_REASON_U_TURN;
  if (n == "goal") return pb::END_REASON_GOAL;
  if (n == "max_steps") return pb::END_REASON_MAX_STEPS;
  if (n == "not_converged") return pb::END_REASON_NOT_CONVERGED;
  return pb::END_REASON_UNSPECIFIED;
}

void ToProto(const TraceTable& t, pb::Trace* out) {
  for (const std::string& c : t.columns) out->add_columns(c);
  out->set_rows(t.rows);
  out->mutable_values()->Add(t.values.begin(), t.values.end());
}

TraceTable FromProto(const pb::Trace& t) {
  TraceTable out;
  out.columns.assign(t.columns().begin(), t.columns().end());
  out.rows = t.rows();
  out.values.assign(t.values().begin(), t.values().end());
  return out;
}

namespace {
double Stat(const TraceTable& t, const char* column) {
  const std::vector<double> v = t.Column(column);
  return v.empty() ? 0.0 : v.front();
}
}  // namespace

void ToProto(const JobRecord& j, pb::Job* out) {
  out->set_name(ResourceName("jobs", j.id));
  out->set_experiment("experiments/" + j.experiment);
  out->set_request_id(j.request_id);
  out->set_kind(ToProto(j.kind));
  out->set_state(ToProto(j.state));
  out->set_progress(j.progress);
  out->set_progress_text(j.progress_text);
  SetTimestamp(j.created_unix_s, out->mutable_create_time());
  if (j.started_unix_s > 0) SetTimestamp(j.started_unix_s, out->mutable_start_time());
  if (j.finished_unix_s > 0) SetTimestamp(j.finished_unix_s, out->mutable_end_time());
  if (j.run_id != 0) out->set_run(ResourceName("runs", j.run_id));
  out->set_last_sequence(j.last_sequence);
  out->set_principal(j.principal);
  pb::Execution* x = out->mutable_execution();
  x->set_executor(j.executor);
  x->set_slurm_job_id(j.slurm_job_id);
  x->set_slurm_state(j.slurm_state);
  x->set_slurm_reason(j.slurm_reason);
  x->set_node(j.node);
  if (j.last_heartbeat_unix_s > 0) {
    SetTimestamp(j.last_heartbeat_unix_s, x->mutable_last_heartbeat_time());
  }
  x->set_attempt(j.attempt);
  if (j.error_code != StatusCode::kOk) {
    out->mutable_error()->set_code(static_cast<int>(GrpcCode(j.error_code)));
    out->mutable_error()->set_message(j.error);
    return;
  }
  switch (j.kind) {
    case JobKind::kPlan:
      if (j.plan_id != 0) {
        pb::PlanJobResult* r = out->mutable_plan_result();
        r->set_plan(ResourceName("plans", j.plan_id));
        if (!j.lap_ids.empty()) r->set_lap(ResourceName("laps", j.lap_ids.front()));
        r->set_lap_time_s(j.lap_time_s);
        r->set_converged(j.converged);
      }
      break;
    case JobKind::kTrain:
      if (j.state != JobState::kQueued) {
        pb::TrainJobResult* r = out->mutable_train_result();
        r->set_episodes_done(static_cast<int32_t>(j.episodes_done));
        r->set_env_steps(j.env_steps);
        r->set_has_checkpoint(j.has_checkpoint);
        r->set_checkpoint_episode(static_cast<int32_t>(j.checkpoint_episode));
        if (j.first_lap_time_s > 0) {
          r->set_first_lap_time_s(j.first_lap_time_s);
          r->set_first_lap_episode(static_cast<int32_t>(j.first_lap_episode));
        }
        r->set_best_eval_lap_time_s(j.best_lap_time_s);
      }
      break;
    case JobKind::kEvaluate:
      if (j.state != JobState::kQueued) {
        pb::EvaluateJobResult* r = out->mutable_evaluate_result();
        for (int64_t id : j.lap_ids) r->add_laps(ResourceName("laps", id));
        pb::LapStatistics* s = r->mutable_statistics();
        const TraceTable& t = j.statistics;
        s->set_laps(static_cast<int32_t>(Stat(t, "laps")));
        s->set_completed_laps(static_cast<int32_t>(Stat(t, "completed_laps")));
        s->set_completion_rate(Stat(t, "completion_rate"));
        s->set_lap_time_min_s(Stat(t, "lap_time_min_s"));
        s->set_lap_time_avg_s(Stat(t, "lap_time_avg_s"));
        s->set_sideslip_max_deg(Stat(t, "sideslip_max_deg"));
        s->set_sideslip_avg_of_lap_max_deg(Stat(t, "sideslip_avg_of_lap_max_deg"));
        s->set_speed_max_mps(Stat(t, "speed_max_mps"));
        s->set_speed_avg_mps(Stat(t, "speed_avg_mps"));
        s->set_yaw_error_max_deg(Stat(t, "yaw_error_max_deg"));
        s->set_yaw_error_avg_deg(Stat(t, "yaw_error_avg_deg"));
        s->set_offset_max_m(Stat(t, "offset_max_m"));
        s->set_offset_avg_m(Stat(t, "offset_avg_m"));
      }
      break;
    case JobKind::kUnspecified:
      break;
  }
}

void ToProto(const RunRecord& r, pb::Run* out) {
  out->set_name(ResourceName("runs", r.id));
  out->set_experiment("experiments/" + r.experiment);
  out->set_kind(ToProto(r.kind));
  out->set_state(ToProto(r.state));
  out->set_seed(r.seed);
  out->set_code_version(r.code_version);
  SetTimestamp(r.created_unix_s, out->mutable_create_time());
  if (r.started_unix_s > 0) SetTimestamp(r.started_unix_s, out->mutable_start_time());
  if (r.finished_unix_s > 0) SetTimestamp(r.finished_unix_s, out->mutable_end_time());
  if (r.error_code != StatusCode::kOk) {
    out->mutable_error()->set_code(static_cast<int>(GrpcCode(r.error_code)));
    out->mutable_error()->set_message(r.error);
  }
  if (r.job_id != 0) out->set_job(ResourceName("jobs", r.job_id));
  for (const auto& [k, v] : r.params) (*out->mutable_params())[k] = v;
  // Runs stored before surfaces planned, trained and drove on tarmac.
  const auto surface = r.params.find("surface");
  out->set_surface("surfaces/" + (surface == r.params.end() ? "tarmac" : surface->second));
  for (const auto& [k, v] : r.latest_metrics) (*out->mutable_latest_metrics())[k] = v;
}

void ToProto(const LapRecord& l, pb::LapStatistics* s) {
  s->set_laps(1);
  s->set_completed_laps(l.completed ? 1 : 0);
  s->set_completion_rate(l.completed ? 1.0 : 0.0);
  s->set_lap_time_min_s(l.lap_time_s);
  s->set_lap_time_avg_s(l.lap_time_s);
  s->set_sideslip_max_deg(l.sideslip_max_deg);
  s->set_sideslip_avg_of_lap_max_deg(l.sideslip_max_deg);
  s->set_speed_max_mps(l.speed_max_mps);
  s->set_speed_avg_mps(l.speed_avg_mps);
  s->set_yaw_error_max_deg(l.yaw_error_max_deg);
  s->set_yaw_error_avg_deg(l.yaw_error_avg_deg);
  s->set_offset_max_m(l.offset_max_m);
  s->set_offset_avg_m(l.offset_avg_m);
}

void ToProto(const LapRecord& l, pb::Lap* out) {
  out->set_name(ResourceName("laps", l.id));
  if (l.run_id != 0) out->set_run(ResourceName("runs", l.run_id));
  out->set_track(l.track);
  out->set_method(l.method);
  out->set_surface("surfaces/" + l.surface);
  out->set_completed(l.completed);
  out->set_end_reason(EndReasonFromName(l.end_reason));
  out->set_lap_time_s(l.lap_time_s);
  ToProto(l, out->mutable_statistics());
  SetTimestamp(l.created_unix_s, out->mutable_create_time());
  if (!l.trace.empty()) ToProto(l.trace, out->mutable_trace());
}

void ToProto(const PlanRecord& p, pb::Plan* out) {
  out->set_name(ResourceName("plans", p.id));
  if (p.run_id != 0) out->set_run(ResourceName("runs", p.run_id));
  out->set_track(p.track);
  out->set_lap_time_s(p.lap_time_s);
  out->set_converged(p.converged);
  out->set_closed(p.closed);
  out->set_surface("surfaces/" + p.surface);
  // The planner's summary JSON (PlanSummaryJson) holds the PlanSummary fields by name; the
  // settings sit under "options" and "vehicle".
  google::protobuf::util::JsonParseOptions o;
  o.ignore_unknown_fields = true;
  pb::PlanSummary* s = out->mutable_summary();
  (void)google::protobuf::util::JsonStringToMessage(p.summary_json, s, o);
  // The settings under "options" and "vehicle". The top level's "max_speed_mps" is the plan's
  // fastest node; the cap is the option's.
  google::protobuf::Struct json;
  if (google::protobuf::util::JsonStringToMessage(p.summary_json, &json, o).ok()) {
    auto number = [&json](const char* object, const char* key) {
      auto obj = json.fields().find(object);
      if (obj == json.fields().end()) return 0.0;
      auto v = obj->second.struct_value().fields().find(key);
      return v == obj->second.struct_value().fields().end() ? 0.0 : v->second.number_value();
    };
    s->set_ds_m(number("options", "ds_m"));
    if (s->grid_spacing_m() == 0) s->set_grid_spacing_m(number("options", "grid_spacing_m"));
    s->set_boundary_margin_m(number("options", "boundary_margin_m"));
    s->set_speed_cap_mps(number("options", "max_speed_mps"));
    s->set_mu(number("vehicle", "mu"));
    s->set_mass_kg(number("vehicle", "mass_kg"));
    s->set_min_slip_ratio(number("options", "min_slip_ratio"));
    s->set_max_slip_ratio(number("options", "max_slip_ratio"));
  }
  s->set_surface("surfaces/" + p.surface);
  SetTimestamp(p.created_unix_s, out->mutable_create_time());
  if (!p.nodes.empty()) ToProto(p.nodes, out->mutable_nodes());
}

void ToProto(const ExperimentRecord& e, pb::Experiment* out) {
  out->set_name("experiments/" + e.name);
  SetTimestamp(e.created_unix_s, out->mutable_create_time());
  out->set_run_count(e.run_count);
}

}  // namespace driftlab
