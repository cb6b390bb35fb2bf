# planner/: the minimum-lap-time OCP on Ceres. Depends on sim's model and track only.
add_library(driftlab_planner STATIC planner.cc)
target_include_directories(driftlab_planner PUBLIC "${CMAKE_SOURCE_DIR}")
target_link_libraries(driftlab_planner PUBLIC driftlab_sim PRIVATE Ceres::ceres)

driftlab_add_test(NAME planner_test SOURCES planner_test.cc LIBS driftlab_planner Ceres::ceres)
driftlab_add_bench(SOURCES planner_bench.cc LIBS driftlab_planner)
