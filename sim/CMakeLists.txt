# sim/: track pipeline, vehicle and tyre models, plant, RL environment. Pure C++ + Eigen.

driftlab_embed_tracks(OUT "${CMAKE_CURRENT_BINARY_DIR}/builtin_track_data.cc"
                      DIR "${CMAKE_SOURCE_DIR}/data/tracks")

add_library(driftlab_sim STATIC
  geometry.cc
  path.cc
  track.cc
  builtin_tracks.cc
  surface.cc
  vehicle.cc
  plant.cc
  reference.cc
  reward.cc
  env.cc
  vector_env.cc
  "${CMAKE_CURRENT_BINARY_DIR}/builtin_track_data.cc"
)
target_include_directories(driftlab_sim PUBLIC "${CMAKE_SOURCE_DIR}")
target_link_libraries(driftlab_sim PUBLIC driftlab_base Eigen3::Eigen)

driftlab_add_test(NAME sim_track_test SOURCES track_test.cc path_test.cc LIBS driftlab_sim)
driftlab_add_test(NAME sim_track_fuzz_test SOURCES track_fuzz_test.cc LIBS driftlab_sim)
driftlab_add_test(NAME sim_vehicle_test SOURCES vehicle_test.cc surface_test.cc LIBS driftlab_sim)
driftlab_add_test(NAME sim_plant_test SOURCES plant_test.cc LIBS driftlab_sim)
driftlab_add_test(NAME sim_env_test SOURCES env_test.cc LIBS driftlab_sim)
driftlab_add_test(NAME sim_vector_env_test SOURCES vector_env_test.cc LIBS driftlab_sim)

driftlab_add_bench(SOURCES sim_bench.cc LIBS driftlab_sim)

# libFuzzer target of the track pipeline (-DDRIFTLAB_FUZZ=ON with clang; see track_fuzzer.cc).
if(DRIFTLAB_FUZZ)
  add_executable(track_fuzzer track_fuzzer.cc)
  target_link_libraries(track_fuzzer PRIVATE driftlab_sim)
  target_link_options(track_fuzzer PRIVATE -fsanitize=fuzzer)
endif()
