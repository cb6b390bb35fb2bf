cmake_minimum_required(VERSION 3.25)
project(driftlab VERSION 0.1.0 LANGUAGES CXX)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM)
  set(CMAKE_CXX_COMPILER_LAUNCHER "${CCACHE_PROGRAM}")
endif()

set(CMAKE_RUNTIME_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/bin")
add_compile_options(-Wall -Wextra -Wno-unused-parameter)
# Warnings are errors in the project's own code (generated protobuf code is exempt: see proto/).
option(DRIFTLAB_WERROR "Treat compiler warnings as errors" ON)
if(DRIFTLAB_WERROR)
  add_compile_options(-Werror)
endif()
# A ThreadSanitizer build (./driftlab test runs the server, job-runner, session and vector-env
# tests in one, build-tsan/).
option(DRIFTLAB_TSAN "Build with -fsanitize=thread" OFF)
if(DRIFTLAB_TSAN)
  add_compile_options(-fsanitize=thread -g -O1)
  add_link_options(-fsanitize=thread)
endif()
# libFuzzer targets (sim/track_fuzzer.cc) under AddressSanitizer and UBSan, in their own build
# directory with Debian's clang: -DCMAKE_CXX_COMPILER=clang++ -DDRIFTLAB_FUZZ=ON. The normal
# build neither needs clang nor builds them.
option(DRIFTLAB_FUZZ "Build the libFuzzer targets (clang only) with ASan and UBSan" OFF)
if(DRIFTLAB_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "DRIFTLAB_FUZZ=ON needs clang: add -DCMAKE_CXX_COMPILER=clang++")
  endif()
  add_compile_options(-fsanitize=address,undefined,fuzzer-no-link
                      -fno-sanitize-recover=undefined -g -O1)
  add_link_options(-fsanitize=address,undefined)
endif()

list(APPEND CMAKE_MODULE_PATH "${CMAKE_SOURCE_DIR}/cmake")
include(DriftlabHelpers)

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(GTest REQUIRED)
find_package(benchmark REQUIRED)
find_package(Threads REQUIRED)
find_package(Ceres 2.1 REQUIRED)
find_package(Torch REQUIRED)
find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)
find_package(SQLite3 REQUIRED)
find_package(OpenSSL REQUIRED)

# The code version stored with every run: the project version and the git revision at configure.
execute_process(COMMAND git describe --always --dirty --tags
                WORKING_DIRECTORY "${CMAKE_SOURCE_DIR}" OUTPUT_VARIABLE DRIFTLAB_GIT_REVISION
                OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET)
if(NOT DRIFTLAB_GIT_REVISION)
  set(DRIFTLAB_GIT_REVISION "unknown")
endif()

enable_testing()

add_subdirectory(base)
add_subdirectory(sim)
add_subdirectory(planner)
add_subdirectory(trainer)
add_subdirectory(proto)
add_subdirectory(server)
add_subdirectory(client)
add_subdirectory(tests)

# One benchmark binary for every component: build/bin/driftlab_bench.
add_executable(driftlab_bench ${DRIFTLAB_BENCH_SOURCES})
target_link_libraries(driftlab_bench PRIVATE ${DRIFTLAB_BENCH_LIBS} benchmark::benchmark_main)
target_compile_definitions(driftlab_bench PRIVATE DRIFTLAB_BENCH_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
driftlab_prefer_system_blas(driftlab_bench)

# Install rules, the Debian package (CPack) and the deployment tests (docs/deploy.md).
add_subdirectory(deploy)
