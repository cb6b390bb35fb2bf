// gRPC server reflection v1 (grpc.reflection.v1.ServerReflection, proto/grpc/reflection/v1/
// reflection.proto), served beside the v1alpha service of Debian's grpc++_reflection plugin:
// newer clients (grpcurl, Postman) ask for v1 only and get UNIMPLEMENTED without it.
#ifndef DRIFTLAB_SERVER_REFLECTION_V1_H_
#define DRIFTLAB_SERVER_REFLECTION_V1_H_

#include <memory>
#include <string>
#include <vector>

namespace grpc {
class Service;
}  // namespace grpc

namespace driftlab {

// A callback service that answers every request of a ServerReflectionInfo stream in order:
// list_services with `service_names` as given (pass every service the server registers,
// reflection and health included); file_by_filename, file_containing_symbol and
// file_containing_extension with the file from the descriptors compiled into the binary
// (google::protobuf::DescriptorPool::generated_pool()) followed by its transitive dependencies,
// each once, as serialized FileDescriptorProtos; all_extension_numbers_of_type with the
// extension numbers of the message type. Unknown names get an error_response with NOT_FOUND and
// a message naming them (cut to 100 bytes); a request with none of these set (or one this
// version does not know) UNIMPLEMENTED, as v1alpha answers; a request over 64 KiB
// INVALID_ARGUMENT, without the echo of original_request. The service must outlive the
// grpc::Server it is registered with.
std::unique_ptr<grpc::Service> NewReflectionV1Service(std::vector<std::string> service_names);

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_REFLECTION_V1_H_
