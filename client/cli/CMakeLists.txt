# driftctl: the command-line client. Knows only the proto.
add_executable(driftctl driftctl.cc)
target_link_libraries(driftctl PRIVATE driftlab_proto)
