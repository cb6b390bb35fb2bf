# driftctl: the command-line client. Knows only the proto.
# Its connection settings (address, TLS, bearer token from flags and environment variables).
add_library(driftctl_connection STATIC connection.cc)
target_include_directories(driftctl_connection PUBLIC "${CMAKE_SOURCE_DIR}")
target_link_libraries(driftctl_connection PUBLIC gRPC::grpc++)
driftlab_add_test(NAME driftctl_connection_test SOURCES connection_test.cc
                  LIBS driftctl_connection)

add_executable(driftctl driftctl.cc)
target_link_libraries(driftctl PRIVATE driftctl_connection driftlab_proto)
# `study report` runs the Python client's report from this source tree when it is there (an
# installed driftctl finds the installed package).
target_compile_definitions(driftctl PRIVATE
  DRIFTCTL_SOURCE_PYTHON_DIR="${CMAKE_SOURCE_DIR}/client/python"
  DRIFTCTL_BUILD_PYTHON_DIR="${CMAKE_BINARY_DIR}/python")
