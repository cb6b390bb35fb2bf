// PlanService and LapService: stored plans and laps.
#include <cstdio>
#include <cstdlib>

#include "server/api.h"
#include "server/job_bodies.h"
#include "server/services.h"

namespace driftlab {
namespace {

class PlanServiceImpl final : public pb::PlanService::CallbackService {
 public:
  explicit PlanServiceImpl(ServiceEnv* env) : env_(env) {}

  grpc::ServerUnaryReactor* GetPlan(grpc::CallbackServerContext* ctx, const pb::GetPlanRequest* req,
                                    pb::Plan* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    StatusOr<int64_t> id = ParseId(req->name(), "plans", "name");
    StatusOr<PlanRecord> p =
        id.ok() ? env_->store->GetPlan(*id) : StatusOr<PlanRecord>(id.status());
    if (p.ok()) ToProto(*p, resp);
    reactor->Finish(ToGrpc(p.status()));
    return reactor;
  }
  grpc::ServerUnaryReactor* ListPlans(grpc::CallbackServerContext* ctx,
                                      const pb::ListPlansRequest* req,
                                      pb::ListPlansResponse* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    reactor->Finish(ToGrpc(List(*req, resp)));
    return reactor;
  }

 private:
  Status List(const pb::ListPlansRequest& req, pb::ListPlansResponse* resp) {
    StatusOr<int> size = PageSize(req.page_size(), 50);
    if (!size.ok()) return size.status();
    PlanFilter f;
    f.track = req.track();
    StatusOr<std::string> surface = SurfaceFilter(req.surface());
    if (!surface.ok()) return surface.status();
    f.surface = *surface;
    const std::string filter = "plans|" + req.track() + "|" + req.surface();
    if (!req.page_token().empty()) {
      StatusOr<std::string> cursor = DecodePageToken(req.page_token(), filter);
      if (!cursor.ok()) return cursor.status();
      f.before_id = std::atoll(cursor->c_str());
    }
    f.limit = *size + 1;
    StatusOr<std::vector<PlanRecord>> plans = env_->store->ListPlans(f);
    if (!plans.ok()) return plans.status();
    for (int i = 0; i < static_cast<int>(plans->size()) && i < *size; ++i) {
      ToProto((*plans)[i], resp->add_plans());
    }
    if (static_cast<int>(plans->size()) > *size) {
      resp->set_next_page_token(EncodePageToken(filter, std::to_string((*plans)[*size - 1].id)));
    }
    return Status::Ok();
  }

  ServiceEnv* env_;
};

class LapServiceImpl final : public pb::LapService::CallbackService {
 public:
  explicit LapServiceImpl(ServiceEnv* env) : env_(env) {}

  grpc::ServerUnaryReactor* GetLap(grpc::CallbackServerContext* ctx, const pb::GetLapRequest* req,
                                   pb::Lap* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    StatusOr<int64_t> id = ParseId(req->name(), "laps", "name");
    StatusOr<LapRecord> l = id.ok() ? env_->store->GetLap(*id) : StatusOr<LapRecord>(id.status());
    if (l.ok()) ToProto(*l, resp);
    reactor->Finish(ToGrpc(l.status()));
    return reactor;
  }
  grpc::ServerUnaryReactor* ListLaps(grpc::CallbackServerContext* ctx,
                                     const pb::ListLapsRequest* req,
                                     pb::ListLapsResponse* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    reactor->Finish(ToGrpc(List(*req, resp)));
    return reactor;
  }
  grpc::ServerUnaryReactor* CreateLap(grpc::CallbackServerContext* ctx,
                                      const pb::CreateLapRequest* req, pb::Lap* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    reactor->Finish(ToGrpc(Create(req->lap(), caller, resp), "lap"));
    return reactor;
  }

 private:
  // Converts the request into a RecordedLapInput (the server's checks and statistics are
  // RecordedLap's) and stores the lap.
  Status Create(const pb::Lap& lap, const Principal& caller, pb::Lap* resp) {
    RecordedLapInput in;
    pb::TrackSource source;
    source.set_track(lap.track().rfind("tracks/", 0) == 0 ? lap.track() : "tracks/" + lap.track());
    StatusOr<TrackInput> track = TrackFrom(source, "lap");
    if (!track.ok()) return track.status().WithField("lap.track");
    in.track = track->track;
    in.track_label = track->label;
    in.method = lap.method();
    StatusOr<Surface> surface = SurfaceFrom(lap.surface(), "lap.surface", Surface());
    if (!surface.ok()) return surface.status();
    in.surface = surface->name;
    StatusOr<int64_t> run = ParseOptionalId(lap.run(), "runs", "lap.run");
    if (!run.ok()) return run.status();
    if (*run != 0) {
      StatusOr<RunRecord> r = env_->store->GetRun(*run);
      if (!r.ok()) return r.status().WithField("lap.run");
      StatusOr<JobRecord> job = env_->store->GetJob(r->job_id, /*with_request=*/false);
      if (!job.ok()) return job.status();
      if (Status s = MayActOn(caller, job->principal, lap.run(), "saving a lap to"); !s.ok())
        return s;
      in.run_id = *run;
    }
    if (!FromProto(lap.end_reason(), &in.end_reason)) {
      return Status::InvalidArgument("is not an end reason of a driven lap")
          .WithField("lap.end_reason");
    }
    in.lap_time_s = lap.lap_time_s();
    in.trace = FromProto(lap.trace());
    StatusOr<LapRecord> rec = RecordedLap(in);
    if (!rec.ok()) return rec.status();
    StatusOr<int64_t> id = env_->store->PutLap(*rec);
    if (!id.ok()) return id.status();
    rec->id = *id;
    rec->trace = TraceTable();
    ToProto(*rec, resp);
    return Status::Ok();
  }

  Status List(const pb::ListLapsRequest& req, pb::ListLapsResponse* resp) {
    StatusOr<int> size = PageSize(req.page_size(), 100);
    if (!size.ok()) return size.status();
    LapFilter f;
    f.track = req.track();
    f.method = req.method();
    StatusOr<std::string> surface = SurfaceFilter(req.surface());
    if (!surface.ok()) return surface.status();
    f.surface = *surface;
    StatusOr<int64_t> run = ParseOptionalId(req.run(), "runs", "run");
    if (!run.ok()) return run.status();
    f.run_id = *run;
    if (req.has_max_lap_time_s()) {
      if (!(req.max_lap_time_s() >= 0)) {
        return OutOfRange("", "max_lap_time_s", req.max_lap_time_s(), "[0, inf)");
      }
      f.max_lap_time_s = req.max_lap_time_s();
    }
    f.completed_only = req.completed_only();
    char limit[32] = "";
    if (req.has_max_lap_time_s()) std::snprintf(limit, sizeof limit, "%a", req.max_lap_time_s());
    const std::string filter = "laps|" + req.track() + "|" + req.method() + "|" + req.run() + "|" +
                               limit + "|" + (req.completed_only() ? "1" : "0") + "|" +
                               req.surface();
    if (!req.page_token().empty()) {
      StatusOr<std::string> cursor = DecodePageToken(req.page_token(), filter);
      if (!cursor.ok()) return cursor.status();
      LapFilter::After after;
      int completed = 0;
      long long id = 0;
      if (std::sscanf(cursor->c_str(), "%d %la %lld", &completed, &after.lap_time_s, &id) != 3) {
        return Status::InvalidArgument("is not a page token of this server")
            .WithField("page_token");
      }
      after.completed = completed != 0;
      after.id = id;
      f.after = after;
    }
    f.limit = *size + 1;
    StatusOr<std::vector<LapRecord>> laps = env_->store->ListLaps(f);
    if (!laps.ok()) return laps.status();
    for (int i = 0; i < static_cast<int>(laps->size()) && i < *size; ++i) {
      ToProto((*laps)[i], resp->add_laps());
    }
    if (static_cast<int>(laps->size()) > *size) {
      const LapRecord& last = (*laps)[*size - 1];
      char cursor[96];
      std::snprintf(cursor, sizeof cursor, "%d %a %lld", last.completed ? 1 : 0, last.lap_time_s,
                    static_cast<long long>(last.id));
      resp->set_next_page_token(EncodePageToken(filter, cursor));
    }
    return Status::Ok();
  }

  ServiceEnv* env_;
};

}  // namespace

std::unique_ptr<grpc::Service> NewPlanService(ServiceEnv* env) {
  return std::make_unique<PlanServiceImpl>(env);
}
std::unique_ptr<grpc::Service> NewLapService(ServiceEnv* env) {
  return std::make_unique<LapServiceImpl>(env);
}

}  // namespace driftlab
