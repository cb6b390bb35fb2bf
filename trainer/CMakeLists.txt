# trainer/: SAC with the track-guided curriculum, in LibTorch. Depends on sim's environment only.
# Torch stays inside the .cc files: no public header includes it.
add_library(driftlab_trainer STATIC replay_buffer.cc sac.cc evaluation.cc classical_controller.cc
            trainer.cc checkpoint.cc train_metrics.cc)
target_include_directories(driftlab_trainer PUBLIC "${CMAKE_SOURCE_DIR}")
target_link_libraries(driftlab_trainer PUBLIC driftlab_sim PRIVATE ${TORCH_LIBRARIES})
target_compile_options(driftlab_trainer PRIVATE -Wno-unused-parameter -Wno-sign-compare)

driftlab_add_test(NAME trainer_replay_buffer_test SOURCES replay_buffer_test.cc LIBS driftlab_trainer)
driftlab_add_test(NAME trainer_sac_test SOURCES sac_test.cc LIBS driftlab_trainer)
driftlab_add_test(NAME trainer_evaluation_test SOURCES evaluation_test.cc LIBS driftlab_trainer)
driftlab_add_test(NAME trainer_checkpoint_test SOURCES checkpoint_test.cc LIBS driftlab_trainer)
driftlab_add_test(NAME trainer_test SOURCES trainer_test.cc LIBS driftlab_trainer)
driftlab_add_bench(SOURCES trainer_bench.cc LIBS driftlab_trainer)
driftlab_add_test(NAME trainer_classical_controller_test SOURCES classical_controller_test.cc
                  LIBS driftlab_trainer)
driftlab_add_test(NAME trainer_train_metrics_test SOURCES train_metrics_test.cc LIBS driftlab_trainer)
