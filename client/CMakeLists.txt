# client/: thin clients that know only the proto.
add_subdirectory(cli)

# Python stubs, generated at build time into build/python (client/python/driftlab finds them
# there, or in $DRIFTLAB_PY_STUBS; `pip install ./client/python` copies them into the package as
# driftlab/_generated, client/python/setup.py).
find_program(DRIFTLAB_GRPC_PYTHON_PLUGIN grpc_python_plugin)
if(DRIFTLAB_GRPC_PYTHON_PLUGIN)
  set(py_out "${CMAKE_BINARY_DIR}/python")
  set(py_files "${py_out}/driftlab_pb2.py" "${py_out}/driftlab_pb2_grpc.py"
               "${py_out}/google/rpc/status_pb2.py" "${py_out}/google/rpc/error_details_pb2.py")
  add_custom_command(
    OUTPUT ${py_files}
    COMMAND ${CMAKE_COMMAND} -E make_directory "${py_out}"
    COMMAND ${DRIFTLAB_PROTOC} -I "${DRIFTLAB_GOOGLEAPIS_DIR}" --python_out "${py_out}"
            google/rpc/status.proto google/rpc/error_details.proto
    COMMAND ${DRIFTLAB_PROTOC} -I "${CMAKE_SOURCE_DIR}/proto/driftlab/v1"
            -I "${DRIFTLAB_GOOGLEAPIS_DIR}" --python_out "${py_out}"
            --grpc_out "${py_out}" --plugin=protoc-gen-grpc=${DRIFTLAB_GRPC_PYTHON_PLUGIN}
            "${CMAKE_SOURCE_DIR}/proto/driftlab/v1/driftlab.proto"
    DEPENDS "${CMAKE_SOURCE_DIR}/proto/driftlab/v1/driftlab.proto"
    COMMENT "protoc (python) driftlab/v1/driftlab.proto")
  add_custom_target(driftlab_python_stubs ALL
                    DEPENDS ${py_files})
  # The Python client's and driftctl's end-to-end tests: pytest with Debian's interpreter,
  # against a real server.
  add_test(NAME clients_e2e_test
           COMMAND /usr/bin/python3 -m pytest -q -p no:cacheprovider "${CMAKE_SOURCE_DIR}/client/python/tests")
  set_tests_properties(clients_e2e_test PROPERTIES TIMEOUT 600 ENVIRONMENT
    "DRIFTLAB_PY_STUBS=${py_out};DRIFTLAB_BIN_DIR=${CMAKE_BINARY_DIR}/bin;PYTHONDONTWRITEBYTECODE=1")
endif()

# The dashboard in a real browser (Debian's chromium via playwright-core), against a real server.
find_program(DRIFTLAB_NODE node)
if(DRIFTLAB_NODE)
  add_test(NAME dashboard_browser_test
           COMMAND ${DRIFTLAB_NODE} "${CMAKE_SOURCE_DIR}/client/dashboard/test/browser_test.js")
  set_tests_properties(dashboard_browser_test PROPERTIES TIMEOUT 300
                       ENVIRONMENT "DRIFTLAB_BIN_DIR=${CMAKE_BINARY_DIR}/bin")
endif()
