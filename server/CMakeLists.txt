# server/: driftlabd — the gRPC server (`serve`) and the one-shot subcommands; the SQLite store.

# The store: no gRPC, no Torch.
add_library(driftlab_store STATIC trace_blob.cc sqlite_store.cc)
target_include_directories(driftlab_store PUBLIC "${CMAKE_SOURCE_DIR}")
target_link_libraries(driftlab_store PUBLIC driftlab_sim SQLite::SQLite3 Threads::Threads)

# Plans as references, curricula, evaluation laps: shared by the commands and the jobs.
add_library(driftlab_workflows STATIC workflows.cc)
target_link_libraries(driftlab_workflows PUBLIC driftlab_planner driftlab_trainer)

# The gRPC services, the job runner and the simulator sessions.
add_library(driftlab_service STATIC service.cc jobs.cc sessions.cc)
target_compile_definitions(driftlab_service PRIVATE DRIFTLAB_VERSION="${PROJECT_VERSION}"
  DRIFTLAB_BUILD="${CMAKE_CXX_COMPILER_ID} ${CMAKE_CXX_COMPILER_VERSION} ${CMAKE_BUILD_TYPE} git ${DRIFTLAB_GIT_REVISION}")
target_link_libraries(driftlab_service PUBLIC driftlab_store driftlab_workflows
  PRIVATE driftlab_proto gRPC::grpc++_reflection)

add_executable(driftlabd main.cc signals.cc track_commands.cc plan_command.cc train_commands.cc
               serve_command.cc)
target_compile_definitions(driftlabd PRIVATE DRIFTLAB_VERSION="${PROJECT_VERSION}")
target_link_libraries(driftlabd PRIVATE driftlab_sim driftlab_planner driftlab_trainer
                      driftlab_workflows driftlab_service)
driftlab_prefer_system_blas(driftlabd)

driftlab_add_test(NAME server_store_test SOURCES store_test.cc LIBS driftlab_store)
driftlab_add_bench(SOURCES server_bench.cc LIBS driftlab_service driftlab_proto)
