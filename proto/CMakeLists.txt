# proto/: the API. Generates the C++ messages and gRPC stubs into the build tree, in one library
# that only the service and the C++ clients link (generated headers stay out of everything else).
# google/rpc/{status,error_details}.proto come from Debian (golang-github-gogo-googleapis-dev);
# google/protobuf/*.proto from libprotobuf-dev.
set(DRIFTLAB_PROTO "${CMAKE_CURRENT_SOURCE_DIR}/driftlab/v1/driftlab.proto")
find_path(DRIFTLAB_GOOGLEAPIS_DIR google/rpc/status.proto
          PATHS /usr/share/gocode/src/github.com/gogo/googleapis REQUIRED NO_DEFAULT_PATH)
set(DRIFTLAB_GOOGLEAPIS_DIR "${DRIFTLAB_GOOGLEAPIS_DIR}" PARENT_SCOPE)
set(gen "${CMAKE_CURRENT_BINARY_DIR}/gen")
set(gen_files "${gen}/driftlab/v1/driftlab.pb.cc" "${gen}/driftlab/v1/driftlab.pb.h"
              "${gen}/driftlab/v1/driftlab.grpc.pb.cc" "${gen}/driftlab/v1/driftlab.grpc.pb.h")
set(rpc_files "${gen}/google/rpc/status.pb.cc" "${gen}/google/rpc/status.pb.h"
              "${gen}/google/rpc/error_details.pb.cc" "${gen}/google/rpc/error_details.pb.h")
find_program(DRIFTLAB_PROTOC protoc REQUIRED)
set(DRIFTLAB_PROTOC "${DRIFTLAB_PROTOC}" PARENT_SCOPE)
find_program(DRIFTLAB_GRPC_CPP_PLUGIN grpc_cpp_plugin REQUIRED)
add_custom_command(
  OUTPUT ${rpc_files}
  COMMAND ${CMAKE_COMMAND} -E make_directory "${gen}"
  COMMAND ${DRIFTLAB_PROTOC} -I "${DRIFTLAB_GOOGLEAPIS_DIR}" --cpp_out "${gen}"
          google/rpc/status.proto google/rpc/error_details.proto
  COMMENT "protoc google/rpc/{status,error_details}.proto")
add_custom_command(
  OUTPUT ${gen_files}
  COMMAND ${CMAKE_COMMAND} -E make_directory "${gen}"
  COMMAND ${DRIFTLAB_PROTOC} -I "${CMAKE_CURRENT_SOURCE_DIR}" -I "${DRIFTLAB_GOOGLEAPIS_DIR}"
          --cpp_out "${gen}" --grpc_out "${gen}"
          --plugin=protoc-gen-grpc=${DRIFTLAB_GRPC_CPP_PLUGIN} "${DRIFTLAB_PROTO}"
  DEPENDS "${DRIFTLAB_PROTO}"
  COMMENT "protoc driftlab/v1/driftlab.proto")
# gRPC server reflection v1 (served by server/reflection_v1.cc; Debian's grpc++_reflection has
# only v1alpha). In this library, but linked into a binary only where reflection_v1.cc is.
set(reflection_proto "${CMAKE_CURRENT_SOURCE_DIR}/grpc/reflection/v1/reflection.proto")
set(reflection_files "${gen}/grpc/reflection/v1/reflection.pb.cc"
                     "${gen}/grpc/reflection/v1/reflection.pb.h"
                     "${gen}/grpc/reflection/v1/reflection.grpc.pb.cc"
                     "${gen}/grpc/reflection/v1/reflection.grpc.pb.h")
add_custom_command(
  OUTPUT ${reflection_files}
  COMMAND ${CMAKE_COMMAND} -E make_directory "${gen}"
  COMMAND ${DRIFTLAB_PROTOC} -I "${CMAKE_CURRENT_SOURCE_DIR}" --cpp_out "${gen}" --grpc_out "${gen}"
          --plugin=protoc-gen-grpc=${DRIFTLAB_GRPC_CPP_PLUGIN} "${reflection_proto}"
  DEPENDS "${reflection_proto}"
  COMMENT "protoc grpc/reflection/v1/reflection.proto")
add_library(driftlab_proto STATIC ${gen_files} ${rpc_files} ${reflection_files})
target_include_directories(driftlab_proto PUBLIC "${gen}")
target_link_libraries(driftlab_proto PUBLIC gRPC::grpc++ protobuf::libprotobuf)
target_compile_options(driftlab_proto PRIVATE -Wno-error)
set(DRIFTLAB_PROTO "${DRIFTLAB_PROTO}" PARENT_SCOPE)
