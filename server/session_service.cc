// SessionService: simulator sessions. Converts a SessionConfig into a SessionSpec, validates it
// and delegates to the SessionManager; steps one call at a time (unary) or over one
// bidirectional stream (StreamSession), with the same conversion for both.
#include <cstring>

#include "server/api.h"
#include "server/job_bodies.h"
#include "server/lockstep_stream.h"
#include "server/services.h"
#include "server/workflows.h"
#include "trainer/evaluation.h"

namespace driftlab {
namespace {

// Fields of SessionConfig by the name the env's and the manager's checks use.
const std::map<std::string, std::string>& ConfigFields() {
  static const auto* m =
      new std::map<std::string, std::string>{{"num_envs", "session.config.num_envs"},
                                             {"max_steps", "session.config.max_steps"},
                                             {"track", "session.config.track"},
                                             {"reference_plan", "session.config.reference_plan"}};
  return *m;
}

// Fields of ResetSessionRequest.options by the name the env's and the manager's checks use.
const std::map<std::string, std::string>& ResetFields() {
  static const auto* m =
      new std::map<std::string, std::string>{{"start_s_m", "options.start_s_m"},
                                             {"start_fraction", "options.start_fraction"},
                                             {"random_start", "options.random_start"},
                                             {"reference", "options.reference"},
                                             {"surface", "options.surface"}};
  return *m;
}

void ToProto(const BoxSpec& b, pb::BoxSpec* out) {
  out->mutable_low()->Add(b.low.begin(), b.low.end());
  out->mutable_high()->Add(b.high.begin(), b.high.end());
  for (const std::string& n : b.names) out->add_names(n);
}

class SessionServiceImpl final : public pb::SessionService::CallbackService {
 public:
  explicit SessionServiceImpl(ServiceEnv* env) : env_(env) {}

  grpc::ServerUnaryReactor* CreateSession(grpc::CallbackServerContext* ctx,
                                          const pb::CreateSessionRequest* req,
                                          pb::Session* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    reactor->Finish(
        ToGrpc(Create(req->session().config(), caller, resp), "session.config", ConfigFields()));
    return reactor;
  }
  grpc::ServerUnaryReactor* GetSession(grpc::CallbackServerContext* ctx,
                                       const pb::GetSessionRequest* req,
                                       pb::Session* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    StatusOr<std::string> id = ParseKey(req->name(), "sessions", "name");
    StatusOr<SessionInfo> info =
        id.ok() ? env_->sessions->Get(*id) : StatusOr<SessionInfo>(id.status());
    if (info.ok()) Describe(*info, resp);
    reactor->Finish(ToGrpc(info.status()));
    return reactor;
  }
  grpc::ServerUnaryReactor* ListSessions(grpc::CallbackServerContext* ctx,
                                         const pb::ListSessionsRequest* req,
                                         pb::ListSessionsResponse* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    reactor->Finish(ToGrpc(List(*req, resp)));
    return reactor;
  }
  grpc::ServerUnaryReactor* DeleteSession(grpc::CallbackServerContext* ctx,
                                          const pb::DeleteSessionRequest* req,
                                          pb::DeleteSessionResponse*) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    StatusOr<std::string> id = OwnedSession(*env_, req->name(), "name", caller, "deleting");
    reactor->Finish(ToGrpc(id.ok() ? env_->sessions->Close(*id) : id.status()));
    return reactor;
  }
  grpc::ServerUnaryReactor* ResetSession(grpc::CallbackServerContext* ctx,
                                         const pb::ResetSessionRequest* req,
                                         pb::ResetSessionResponse* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    reactor->Finish(ToGrpc(Reset(*env_, *req, caller, resp), "env_indices", ResetFields()));
    return reactor;
  }
  grpc::ServerUnaryReactor* StepSession(grpc::CallbackServerContext* ctx,
                                        const pb::StepSessionRequest* req,
                                        pb::StepSessionResponse* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    reactor->Finish(ToGrpc(Step(*env_, *req, caller, resp), "actions"));
    return reactor;
  }
  grpc::ServerBidiReactor<pb::SessionRequest, pb::SessionResponse>* StreamSession(
      grpc::CallbackServerContext* ctx) override;

  // The id of session `name` when `caller` may act on it (its creator, or an admin).
  static StatusOr<std::string> OwnedSession(const ServiceEnv& env, const std::string& name,
                                            const std::string& field, const Principal& caller,
                                            const char* action) {
    StatusOr<std::string> id = ParseKey(name, "sessions", field);
    if (!id.ok()) return id.status();
    if (caller.may(Scope::kAdmin)) return id;
    StatusOr<std::string> owner = env.sessions->OwnerOf(*id);
    if (!owner.ok()) return owner.status();
    if (Status s = MayActOn(caller, *owner, name, action); !s.ok()) return s;
    return id;
  }

  // ResetSessionRequest.options as the manager's SessionResetOptions: the start, and, when the
  // reference or surface changes, the new reference and the session's new description.
  static Status ResetOptionsFrom(ServiceEnv& env, const std::string& id, const pb::ResetOptions& o,
                                 SessionResetOptions* out) {
    if (o.has_start_s_m()) out->start.track_s_m = o.start_s_m();
    if (o.has_start_fraction()) out->start.lap_fraction = o.start_fraction();
    if (o.has_random_start()) out->start.random_start = o.random_start();
    if (o.reference().empty() && o.surface().empty()) return Status::Ok();
    StatusOr<SessionInfo> info = env.sessions->Get(id);
    if (!info.ok()) return info.status();
    pb::SessionConfig config;
    (void)config.ParseFromString(info->description);
    StatusOr<Surface> current = SurfaceFrom("surfaces/" + info->surface, "surface", Surface());
    if (!current.ok()) return current.status();
    StatusOr<Surface> surface = SurfaceFrom(o.surface(), "options.surface", *current);
    if (!surface.ok()) return surface.status();
    const bool new_surface = surface->name != current->name;
    const bool on_centreline = config.reference_plan().empty();
    std::shared_ptr<const Reference> reference;
    if (o.reference() == "centreline") {
      if (!on_centreline || new_surface) {
        StatusOr<std::shared_ptr<const Reference>> r =
            CentrelineReference(*info->track, *surface, config.classical_env());
        if (!r.ok()) return r.status().WithField("options.reference");
        reference = *r;
      }
      config.clear_reference_plan();
    } else if (!o.reference().empty()) {
      if (o.reference().compare(0, 6, "plans/") != 0) {
        return Status::InvalidArgument(QuoteInput(o.reference()) +
                                       " is neither \"centreline\" nor a stored plan (\"plans/7\")")
            .WithField("options.reference");
      }
      StatusOr<int64_t> plan_id = ParseId(o.reference(), "plans", "options.reference");
      if (!plan_id.ok()) return plan_id.status();
      const std::string name = ResourceName("plans", *plan_id);
      if (name != config.reference_plan()) {
        StatusOr<std::shared_ptr<const Reference>> r =
            ReferenceFromStoredPlan(*env.store, *plan_id);
        if (!r.ok()) return r.status().WithField("options.reference");
        reference = *r;
      }
      config.set_reference_plan(name);
    } else if (on_centreline && new_surface) {
      // The centreline's speed profile is the surface's: re-profile it.
      StatusOr<std::shared_ptr<const Reference>> r =
          CentrelineReference(*info->track, *surface, config.classical_env());
      if (!r.ok()) return r.status().WithField("options.surface");
      reference = *r;
    }
    if (new_surface) {
      out->surface = *surface;
      config.set_surface("surfaces/" + surface->name);
    }
    out->reference = std::move(reference);
    out->description = config.SerializeAsString();
    return Status::Ok();
  }

  static Status Reset(ServiceEnv& env, const pb::ResetSessionRequest& req, const Principal& caller,
                      pb::ResetSessionResponse* resp) {
    StatusOr<std::string> id = OwnedSession(env, req.session(), "session", caller, "resetting");
    if (!id.ok()) return id.status();
    std::vector<int> indices(req.env_indices().begin(), req.env_indices().end());
    std::optional<uint64_t> seed;
    if (req.has_seed()) seed = req.seed();
    SessionResetOptions options;
    if (req.has_options()) {
      if (Status s = ResetOptionsFrom(env, *id, req.options(), &options); !s.ok()) return s;
    }
    thread_local std::vector<double> obs;
    thread_local std::vector<StepInfo> infos;
    int dim = 0;
    Status s = env.sessions->Reset(*id, indices, seed, options, UnixNow(), &obs, &dim, &infos);
    if (s.ok()) {
      resp->mutable_observations()->Resize(static_cast<int>(obs.size()), 0.0);
      if (!obs.empty()) {
        std::memcpy(resp->mutable_observations()->mutable_data(), obs.data(),
                    obs.size() * sizeof(double));
      }
      resp->set_obs_dim(dim);
      for (const StepInfo& i : infos) {
        resp->add_track_s_m(i.track_s_m);
        resp->add_centreline_offset_m(i.centreline_offset_m);
        resp->add_x_m(i.x_m);
        resp->add_y_m(i.y_m);
        resp->add_yaw_rad(i.yaw_rad);
        resp->add_speed_mps(i.speed_mps);
      }
    }
    return s;
  }

  static Status Step(ServiceEnv& env, const pb::StepSessionRequest& req, const Principal& caller,
                     pb::StepSessionResponse* resp) {
    StatusOr<std::string> id = OwnedSession(env, req.session(), "session", caller, "stepping");
    if (!id.ok()) return id.status();
    thread_local StepBatch batch;
    thread_local std::vector<int> resets;
    resets.assign(req.reset_env_indices().begin(), req.reset_env_indices().end());
    Status s = env.sessions->Step(*id, req.actions().data(), req.actions_size(), resets, UnixNow(),
                                  &batch);
    if (!s.ok()) return s;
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
    copy(batch.reward_parts, resp->mutable_reward_terms());
    copy(batch.x_m, resp->mutable_x_m());
    copy(batch.y_m, resp->mutable_y_m());
    copy(batch.yaw_rad, resp->mutable_yaw_rad());
    const size_t n = batch.rewards.size();
    resp->mutable_terminated()->Resize(static_cast<int>(n), false);
    resp->mutable_truncated()->Resize(static_cast<int>(n), false);
    resp->mutable_end_reasons()->Clear();
    resp->mutable_end_reasons()->Reserve(static_cast<int>(n));
    for (size_t e = 0; e < n; ++e) {
      resp->mutable_terminated()->Set(static_cast<int>(e), batch.terminated[e] != 0);
      resp->mutable_truncated()->Set(static_cast<int>(e), batch.truncated[e] != 0);
      resp->add_end_reasons(ToProto(batch.end_reasons[e]));
    }
    resp->set_obs_dim(batch.obs_dim);
    return Status::Ok();
  }

 private:
  void Describe(const SessionInfo& info, pb::Session* out) {
    out->set_name("sessions/" + info.id);
    (void)out->mutable_config()->ParseFromString(info.description);
    ToProto(info.observation_spec, out->mutable_observation_spec());
    ToProto(info.action_spec, out->mutable_action_spec());
    out->set_num_envs(info.num_envs);
    out->set_control_period_s(info.control_period_s);
    const double idle = env_->sessions->limits().idle_timeout_s;
    out->set_idle_timeout_s(idle);
    SetTimestamp(info.created_s, out->mutable_create_time());
    SetTimestamp(info.last_used_s + idle, out->mutable_expire_time());
    out->set_steps(info.steps);
    out->set_reference_lap_time_s(info.reference_lap_time_s);
    out->set_track_length_m(info.track_length_m);
    out->set_surface("surfaces/" + info.surface);
    out->set_principal(info.principal);
    for (const char* n : kRewardPartNames) out->add_reward_term_names(n);
  }

  Status Create(const pb::SessionConfig& config, const Principal& caller, pb::Session* resp) {
    StatusOr<TrackInput> track = TrackFrom(config.track(), "session.config.track");
    if (!track.ok()) return track.status();
    SessionSpec spec;
    spec.principal = caller.name;
    spec.track = track->track;
    StatusOr<Surface> surface = SurfaceFrom(config.surface(), "session.config.surface", Surface());
    if (!surface.ok()) return surface.status();
    StatusOr<int64_t> plan_id =
        ParseOptionalId(config.reference_plan(), "plans", "session.config.reference_plan");
    if (!plan_id.ok()) return plan_id.status();
    if (*plan_id != 0) {
      StatusOr<std::shared_ptr<const Reference>> r =
          ReferenceFromStoredPlan(*env_->store, *plan_id);
      if (!r.ok()) return r.status().WithField("session.config.reference_plan");
      spec.reference = *r;
    } else {
      StatusOr<std::shared_ptr<const Reference>> r =
          CentrelineReference(*track->track, *surface, config.classical_env());
      if (!r.ok()) return r.status().WithField("session.config.track");
      spec.reference = *r;
    }
    TrainingPreset preset = TrainingPreset::kMltTgrl;
    switch (config.preset()) {
      case pb::PRESET_UNSPECIFIED:
      case pb::PRESET_MLT_TGRL:
        break;
      case pb::PRESET_MLT_RL:
        preset = TrainingPreset::kMltRl;
        break;
      case pb::PRESET_CL_TGRL:
        preset = TrainingPreset::kClTgrl;
        break;
      case pb::PRESET_CL_RL:
        preset = TrainingPreset::kClRl;
        break;
      case pb::PRESET_CAI2020:
        preset = TrainingPreset::kCai2020;
        break;
      case pb::PRESET_MLT_TGRL_NO_END_REWARD:
        preset = TrainingPreset::kMltTgrlNoEndReward;
        break;
      case pb::PRESET_MLT_TGRL_NO_AAS:
        preset = TrainingPreset::kMltTgrlNoAas;
        break;
      case pb::PRESET_MLT_TGRL_TUNED:
        preset = TrainingPreset::kMltTgrlTuned;
        break;
      default:
        return Status::InvalidArgument("is not a Preset").WithField("session.config.preset");
    }
    spec.env = TrainerConfig::ForPreset(preset).env;
    if (config.classical_env()) {
      StatusOr<EnvConfig> classical = EvaluationEnvConfig("", /*classical=*/true);
      if (!classical.ok()) return classical.status();
      spec.env = *classical;
    }
    spec.env.plant.vehicle.surface = *surface;
    spec.env.allow_surface_mismatch = config.allow_surface_mismatch();
    spec.env.plant.action_latency_steps = config.action_latency() ? 1 : 0;
    // The session's own plant: randomised only when asked (the tuned preset trains on a
    // randomised plant, but a session says what it drives).
    spec.env.plant.friction_randomisation = config.randomise() ? 0.1 : 0.0;
    spec.env.plant.mass_randomisation = config.randomise() ? 0.1 : 0.0;
    if (config.has_max_steps()) {
      if (config.max_steps() < 1)
        return OutOfRange("SessionConfig", "max_steps", config.max_steps(), "[1, inf)");
      spec.env.max_steps = config.max_steps();
    }
    spec.env.random_start = config.random_start();
    spec.num_envs = config.has_num_envs() ? config.num_envs() : 1;
    spec.seed = config.has_seed() ? config.seed() : 1;
    spec.auto_reset = config.auto_reset();
    pb::SessionConfig described = config;
    if (described.track().source_case() == pb::TrackSource::kCsv)
      described.mutable_track()->clear_csv();
    spec.description = described.SerializeAsString();
    StatusOr<SessionInfo> info = env_->sessions->Create(spec, UnixNow());
    if (!info.ok()) {
      if (info.status().field() == "surface")
        return info.status().WithField("session.config.surface");
      return info.status().field().empty()
                 ? info.status().WithField(*plan_id != 0 ? "session.config.reference_plan"
                                                         : "session.config.track")
                 : info.status();
    }
    Describe(*info, resp);
    return Status::Ok();
  }

  Status List(const pb::ListSessionsRequest& req, pb::ListSessionsResponse* resp) {
    StatusOr<int> size = PageSize(req.page_size(), 50);
    if (!size.ok()) return size.status();
    std::string after;
    if (!req.page_token().empty()) {
      StatusOr<std::string> cursor = DecodePageToken(req.page_token(), "sessions");
      if (!cursor.ok()) return cursor.status();
      after = *cursor;
    }
    const std::vector<SessionInfo> infos = env_->sessions->List(after, *size + 1);
    for (int i = 0; i < static_cast<int>(infos.size()) && i < *size; ++i) {
      Describe(infos[i], resp->add_sessions());
    }
    if (static_cast<int>(infos.size()) > *size) {
      resp->set_next_page_token(EncodePageToken("sessions", infos[*size - 1].id));
    }
    return Status::Ok();
  }

  ServiceEnv* env_;
};

// StreamSession: one request read, answered, written, then the next read (lock-step). Errors
// answer their request in-band.
class SessionStream : public LockStepStream<pb::SessionRequest, pb::SessionResponse> {
 public:
  // Starts reading, or finishes at once with `refusal` (the call was not admitted).
  SessionStream(ServiceEnv* env, Principal caller, const grpc::Status& refusal)
      : env_(env), caller_(std::move(caller)) {
    Begin(refusal);
  }

 private:
  grpc::Status Answer(const pb::SessionRequest& request, pb::SessionResponse* response) override {
    if (env_->draining) return {grpc::StatusCode::UNAVAILABLE, "the server is shutting down"};
    Status s = CheckRequestBounds(request);
    if (!s.ok()) {
      ToRpcStatus(s, response->mutable_error());
      return grpc::Status::OK;
    }
    switch (request.request_case()) {
      case pb::SessionRequest::kReset:
        s = SessionServiceImpl::Reset(*env_, request.reset(), caller_, response->mutable_reset());
        if (!s.ok()) ToRpcStatus(s, response->mutable_error(), "env_indices", ResetFields());
        break;
      case pb::SessionRequest::kStep:
        s = SessionServiceImpl::Step(*env_, request.step(), caller_, response->mutable_step());
        if (!s.ok()) ToRpcStatus(s, response->mutable_error(), "actions");
        break;
      default:
        ToRpcStatus(Status::InvalidArgument("give a reset or a step").WithField("request"),
                    response->mutable_error());
    }
    return grpc::Status::OK;
  }

  ServiceEnv* env_;
  const Principal caller_;
};

grpc::ServerBidiReactor<pb::SessionRequest, pb::SessionResponse>* SessionServiceImpl::StreamSession(
    grpc::CallbackServerContext* ctx) {
  Principal caller;
  const grpc::Status admitted =
      Authenticate(*env_, *ctx, pb::SessionRequest::descriptor(), &caller);
  return new SessionStream(env_, caller, admitted);
}

}  // namespace

std::unique_ptr<grpc::Service> NewSessionService(ServiceEnv* env) {
  return std::make_unique<SessionServiceImpl>(env);
}

}  // namespace driftlab
