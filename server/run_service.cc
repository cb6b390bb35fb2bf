// RunService: experiments, runs and metric histories, read from the store.
#include <google/protobuf/util/json_util.h>

#include <cstdlib>

#include "server/api.h"
#include "server/services.h"

namespace driftlab {
namespace {

class RunServiceImpl final : public pb::RunService::CallbackService {
 public:
  explicit RunServiceImpl(ServiceEnv* env) : env_(env) {}

  grpc::ServerUnaryReactor* ListExperiments(grpc::CallbackServerContext* ctx,
                                            const pb::ListExperimentsRequest* req,
                                            pb::ListExperimentsResponse* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    reactor->Finish(ToGrpc(Experiments(*req, resp)));
    return reactor;
  }
  grpc::ServerUnaryReactor* ListRuns(grpc::CallbackServerContext* ctx,
                                     const pb::ListRunsRequest* req,
                                     pb::ListRunsResponse* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    reactor->Finish(ToGrpc(Runs(*req, resp)));
    return reactor;
  }
  grpc::ServerUnaryReactor* GetRun(grpc::CallbackServerContext* ctx, const pb::GetRunRequest* req,
                                   pb::Run* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    reactor->Finish(ToGrpc(Get(*req, resp)));
    return reactor;
  }
  grpc::ServerUnaryReactor* GetMetricHistory(grpc::CallbackServerContext* ctx,
                                             const pb::GetMetricHistoryRequest* req,
                                             pb::GetMetricHistoryResponse* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    reactor->Finish(ToGrpc(History(*req, resp)));
    return reactor;
  }

 private:
  // A run's checkpoint (train runs) beside its record.
  void AddCheckpoint(const RunRecord& r, pb::Run* out) {
    if (r.kind != JobKind::kTrain) return;
    StatusOr<CheckpointRecord> c = env_->store->LatestCheckpoint(r.id);
    if (!c.ok()) return;
    out->set_has_checkpoint(true);
    out->set_checkpoint_episode(static_cast<int32_t>(c->episode));
  }

  Status Get(const pb::GetRunRequest& req, pb::Run* resp) {
    StatusOr<int64_t> id = ParseId(req.name(), "runs", "name");
    if (!id.ok()) return id.status();
    StatusOr<RunRecord> r = env_->store->GetRun(*id);
    if (!r.ok()) return r.status();
    ToProto(*r, resp);
    AddCheckpoint(*r, resp);
    google::protobuf::util::JsonParseOptions o;
    o.ignore_unknown_fields = true;
    (void)google::protobuf::util::JsonStringToMessage(r->config_json, resp->mutable_spec(), o);
    return Status::Ok();
  }

  Status Experiments(const pb::ListExperimentsRequest& req, pb::ListExperimentsResponse* resp) {
    StatusOr<int> size = PageSize(req.page_size(), 100);
    if (!size.ok()) return size.status();
    std::string after;
    if (!req.page_token().empty()) {
      StatusOr<std::string> cursor = DecodePageToken(req.page_token(), "experiments");
      if (!cursor.ok()) return cursor.status();
      after = *cursor;
    }
    StatusOr<std::vector<ExperimentRecord>> e = env_->store->ListExperiments(*size + 1, after);
    if (!e.ok()) return e.status();
    for (int i = 0; i < static_cast<int>(e->size()) && i < *size; ++i) {
      ToProto((*e)[i], resp->add_experiments());
    }
    if (static_cast<int>(e->size()) > *size) {
      resp->set_next_page_token(EncodePageToken("experiments", (*e)[*size - 1].name));
    }
    return Status::Ok();
  }

  Status Runs(const pb::ListRunsRequest& req, pb::ListRunsResponse* resp) {
    StatusOr<int> size = PageSize(req.page_size(), 50);
    if (!size.ok()) return size.status();
    if (!pb::JobKind_IsValid(req.kind())) {
      return Status::InvalidArgument("is not a JobKind").WithField("kind");
    }
    RunFilter f;
    f.kind = FromProto(req.kind());
    if (!req.experiment().empty()) {
      StatusOr<std::string> e = ParseKey(req.experiment(), "experiments", "experiment");
      if (!e.ok()) return e.status();
      f.experiment = *e;
    }
    const std::string filter = "runs|" + req.experiment() + "|" + std::to_string(req.kind());
    if (!req.page_token().empty()) {
      StatusOr<std::string> cursor = DecodePageToken(req.page_token(), filter);
      if (!cursor.ok()) return cursor.status();
      f.before_id = std::atoll(cursor->c_str());
    }
    f.limit = *size + 1;
    StatusOr<std::vector<RunRecord>> runs = env_->store->ListRuns(f);
    if (!runs.ok()) return runs.status();
    for (int i = 0; i < static_cast<int>(runs->size()) && i < *size; ++i) {
      pb::Run* r = resp->add_runs();
      ToProto((*runs)[i], r);
      AddCheckpoint((*runs)[i], r);
    }
    if (static_cast<int>(runs->size()) > *size) {
      resp->set_next_page_token(EncodePageToken(filter, std::to_string((*runs)[*size - 1].id)));
    }
    return Status::Ok();
  }

  Status History(const pb::GetMetricHistoryRequest& req, pb::GetMetricHistoryResponse* resp) {
    StatusOr<int64_t> id = ParseId(req.run(), "runs", "run");
    if (!id.ok()) return id.status();
    if (req.key().empty() || req.key().size() > 128) {
      return Status::InvalidArgument("give a metric key of 1 to 128 bytes").WithField("key");
    }
    if (req.max_points() < 0) return OutOfRange("", "max_points", req.max_points(), "[0, inf)");
    StatusOr<RunRecord> run = env_->store->GetRun(*id);
    if (!run.ok()) return run.status();
    StatusOr<std::vector<MetricPoint>> pts = env_->store->GetMetrics(*id, req.key());
    if (!pts.ok()) return pts.status();
    const size_t n = pts->size();
    resp->set_total_points(static_cast<int64_t>(n));
    const size_t buckets =
        req.max_points() == 0 ? n : std::min(n, static_cast<size_t>(req.max_points()));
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

  ServiceEnv* env_;
};

}  // namespace

std::unique_ptr<grpc::Service> NewRunService(ServiceEnv* env) {
  return std::make_unique<RunServiceImpl>(env);
}

}  // namespace driftlab
