# server/: driftlabd. For now its one-shot subcommands (track info); the gRPC server comes later.
add_executable(driftlabd main.cc signals.cc track_commands.cc plan_command.cc train_commands.cc)
target_compile_definitions(driftlabd PRIVATE DRIFTLAB_VERSION="${PROJECT_VERSION}")
target_link_libraries(driftlabd PRIVATE driftlab_sim driftlab_planner driftlab_trainer)
driftlab_prefer_system_blas(driftlabd)
