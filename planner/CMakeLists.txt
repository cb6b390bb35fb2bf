# planner/: the minimum-lap-time OCP on Ceres. Depends on sim's model and track only.
add_library(driftlab_planner STATIC planner.cc nmpc.cc nmpc_controller.cc)
target_include_directories(driftlab_planner PUBLIC "${CMAKE_SOURCE_DIR}")
target_link_libraries(driftlab_planner PUBLIC driftlab_sim PRIVATE Ceres::ceres)

driftlab_add_test(NAME planner_test SOURCES planner_test.cc LIBS driftlab_planner Ceres::ceres)
driftlab_add_test(NAME planner_nmpc_test SOURCES nmpc_test.cc LIBS driftlab_planner)
driftlab_add_bench(SOURCES planner_bench.cc LIBS driftlab_planner)
driftlab_add_bench(SOURCES nmpc_bench.cc LIBS driftlab_planner)

# The IPOPT cross-check of the planner's NLP (planner/ipopt_nlp.h): linked by its test and the
# benchmarks only, never by the server. Built when pkg-config finds IPOPT (Debian:
# coinor-libipopt-dev, deploy/debian-packages.txt).
find_package(PkgConfig QUIET)
if(PkgConfig_FOUND)
  pkg_check_modules(IPOPT QUIET IMPORTED_TARGET GLOBAL ipopt)
endif()
if(IPOPT_FOUND)
  add_library(driftlab_planner_ipopt STATIC ipopt_nlp.cc)
  target_include_directories(driftlab_planner_ipopt PUBLIC "${CMAKE_SOURCE_DIR}")
  target_link_libraries(driftlab_planner_ipopt PUBLIC driftlab_planner driftlab_sim
                        PRIVATE PkgConfig::IPOPT)
  driftlab_add_bench(SOURCES ipopt_bench.cc LIBS driftlab_planner_ipopt)
else()
  message(STATUS "IPOPT not found (pkg-config ipopt; Debian: coinor-libipopt-dev): the "
                 "planner's IPOPT cross-check (planner_ipopt_test, BM_IpoptSolve) is not built")
endif()
