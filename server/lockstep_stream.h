// Internal to the gRPC layer: a bidirectional stream answered in lock-step (one request read,
// answered, written, then the next read), as StreamSession and reflection v1 serve.
#ifndef DRIFTLAB_SERVER_LOCKSTEP_STREAM_H_
#define DRIFTLAB_SERVER_LOCKSTEP_STREAM_H_

#include <grpcpp/grpcpp.h>

namespace driftlab {

template <typename Request, typename Response>
class LockStepStream : public grpc::ServerBidiReactor<Request, Response> {
 public:
  void OnReadDone(bool ok) override {
    if (!ok) {  // The client half-closed (or went away).
      this->Finish(grpc::Status::OK);
      return;
    }
    response_.Clear();
    // A non-OK status ends the stream with it; errors that answer one request go in `response_`.
    if (grpc::Status s = Answer(request_, &response_); !s.ok()) {
      this->Finish(s);
      return;
    }
    this->StartWrite(&response_);
  }
  void OnWriteDone(bool ok) override {
    if (!ok) {
      this->Finish(grpc::Status(grpc::StatusCode::CANCELLED, "the stream was closed"));
      return;
    }
    this->StartRead(&request_);
  }
  void OnDone() override { delete this; }

 protected:
  // The derived constructor's last call: the first read (or `refusal`, to end at once).
  void Begin(const grpc::Status& refusal = grpc::Status::OK) {
    if (refusal.ok()) {
      this->StartRead(&request_);
    } else {
      this->Finish(refusal);
    }
  }
  virtual grpc::Status Answer(const Request& request, Response* response) = 0;

 private:
  Request request_;
  Response response_;
};

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_LOCKSTEP_STREAM_H_
