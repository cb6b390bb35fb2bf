# base/: Status and the small helpers every component uses (JSON writing, random numbers,
# angles, bisection, a thread pool for parallel loops). No dependencies beyond the standard
# library.

add_library(driftlab_base STATIC status.cc parallel.cc)
target_include_directories(driftlab_base PUBLIC "${CMAKE_SOURCE_DIR}")
target_link_libraries(driftlab_base PRIVATE Threads::Threads)

driftlab_add_test(NAME base_test SOURCES status_test.cc LIBS driftlab_base)
