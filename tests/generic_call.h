// Test helper: any method of any service with raw request bytes, through gRPC's generic stub.
#ifndef DRIFTLAB_TESTS_GENERIC_CALL_H_
#define DRIFTLAB_TESTS_GENERIC_CALL_H_

#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/grpcpp.h>

#include <memory>
#include <string>

namespace driftlab {

// Calls `method` ("/driftlab.v1.JobService/CreateJob"; unary or streaming alike: one request
// message, then half-close) with `request` as its serialized message, reads every response,
// and returns the call's status.
inline grpc::Status CallRaw(const std::shared_ptr<grpc::Channel>& channel,
                            const std::string& method, const std::string& request,
                            grpc::ClientContext* ctx) {
  grpc::GenericStub stub(channel);
  grpc::CompletionQueue cq;
  auto call = stub.PrepareCall(ctx, method, &cq);
  void* tag = nullptr;
  bool ok = false;
  call->StartCall(reinterpret_cast<void*>(1));
  cq.Next(&tag, &ok);
  grpc::Slice slice(request);
  grpc::ByteBuffer bytes(&slice, 1);
  call->Write(bytes, reinterpret_cast<void*>(2));
  cq.Next(&tag, &ok);
  call->WritesDone(reinterpret_cast<void*>(3));
  cq.Next(&tag, &ok);
  // Finish waits for the responses to be read: read until the stream ends.
  for (ok = true; ok;) {
    grpc::ByteBuffer response;
    call->Read(&response, reinterpret_cast<void*>(5));
    cq.Next(&tag, &ok);
  }
  grpc::Status status;
  call->Finish(&status, reinterpret_cast<void*>(4));
  while (cq.Next(&tag, &ok)) {
    if (tag == reinterpret_cast<void*>(4)) break;
  }
  cq.Shutdown();
  while (cq.Next(&tag, &ok)) {
  }
  return status;
}

}  // namespace driftlab

#endif  // DRIFTLAB_TESTS_GENERIC_CALL_H_
