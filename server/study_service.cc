// StudyService: converts requests and delegates to the study manager (server/studies.h).
#include "server/api.h"
#include "server/services.h"
#include "server/studies.h"

namespace driftlab {
namespace {

class StudyServiceImpl final : public pb::StudyService::CallbackService {
 public:
  explicit StudyServiceImpl(ServiceEnv* env) : env_(env) {}

  grpc::ServerUnaryReactor* CreateStudy(grpc::CallbackServerContext* ctx,
                                        const pb::CreateStudyRequest* req,
                                        pb::Study* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    reactor->Finish(env_->studies->Create(*req, caller, resp));
    return reactor;
  }
  grpc::ServerUnaryReactor* GetStudy(grpc::CallbackServerContext* ctx,
                                     const pb::GetStudyRequest* req, pb::Study* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    StatusOr<int64_t> id = ParseId(req->name(), "studies", "name");
    reactor->Finish(id.ok() ? env_->studies->Get(*id, resp) : ToGrpc(id.status()));
    return reactor;
  }
  grpc::ServerUnaryReactor* ListStudies(grpc::CallbackServerContext* ctx,
                                        const pb::ListStudiesRequest* req,
                                        pb::ListStudiesResponse* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    reactor->Finish(env_->studies->List(*req, resp));
    return reactor;
  }
  grpc::ServerUnaryReactor* CancelStudy(grpc::CallbackServerContext* ctx,
                                        const pb::CancelStudyRequest* req,
                                        pb::Study* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    StatusOr<int64_t> id = ParseId(req->name(), "studies", "name");
    reactor->Finish(id.ok() ? env_->studies->Cancel(*id, caller, resp) : ToGrpc(id.status()));
    return reactor;
  }
  grpc::ServerUnaryReactor* ResumeStudy(grpc::CallbackServerContext* ctx,
                                        const pb::ResumeStudyRequest* req,
                                        pb::Study* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    StatusOr<int64_t> id = ParseId(req->name(), "studies", "name");
    reactor->Finish(id.ok() ? env_->studies->Resume(*id, caller, resp) : ToGrpc(id.status()));
    return reactor;
  }
  grpc::ServerUnaryReactor* ReevaluateStudy(grpc::CallbackServerContext* ctx,
                                            const pb::ReevaluateStudyRequest* req,
                                            pb::Study* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    StatusOr<int64_t> id = ParseId(req->name(), "studies", "name");
    reactor->Finish(id.ok() ? env_->studies->Reevaluate(*id, *req, caller, resp)
                            : ToGrpc(id.status()));
    return reactor;
  }

 private:
  ServiceEnv* env_;
};

}  // namespace

std::unique_ptr<grpc::Service> NewStudyService(ServiceEnv* env) {
  return std::make_unique<StudyServiceImpl>(env);
}

}  // namespace driftlab
