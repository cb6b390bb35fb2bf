# proto/: the API. Generates the C++ messages and gRPC stubs into the build tree, in one library
# that only the service and the C++ clients link (generated headers stay out of everything else).
set(DRIFTLAB_PROTO "${CMAKE_CURRENT_SOURCE_DIR}/driftlab/v1/driftlab.proto")
set(gen "${CMAKE_CURRENT_BINARY_DIR}/gen")
set(gen_files "${gen}/driftlab/v1/driftlab.pb.cc" "${gen}/driftlab/v1/driftlab.pb.h"
              "${gen}/driftlab/v1/driftlab.grpc.pb.cc" "${gen}/driftlab/v1/driftlab.grpc.pb.h")
find_program(DRIFTLAB_PROTOC protoc REQUIRED)
set(DRIFTLAB_PROTOC "${DRIFTLAB_PROTOC}" PARENT_SCOPE)
find_program(DRIFTLAB_GRPC_CPP_PLUGIN grpc_cpp_plugin REQUIRED)
add_custom_command(
  OUTPUT ${gen_files}
  COMMAND ${CMAKE_COMMAND} -E make_directory "${gen}"
  COMMAND ${DRIFTLAB_PROTOC} -I "${CMAKE_CURRENT_SOURCE_DIR}" --cpp_out "${gen}"
          --grpc_out "${gen}" --plugin=protoc-gen-grpc=${DRIFTLAB_GRPC_CPP_PLUGIN}
          "${DRIFTLAB_PROTO}"
  DEPENDS "${DRIFTLAB_PROTO}"
  COMMENT "protoc driftlab/v1/driftlab.proto")
add_library(driftlab_proto STATIC ${gen_files})
target_include_directories(driftlab_proto PUBLIC "${gen}")
target_link_libraries(driftlab_proto PUBLIC gRPC::grpc++ protobuf::libprotobuf)
set(DRIFTLAB_PROTO "${DRIFTLAB_PROTO}" PARENT_SCOPE)
