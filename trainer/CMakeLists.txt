# trainer/: SAC with the track-guided curriculum, in LibTorch. Depends on sim's environment only.
# Torch stays inside the .cc files: no public header includes it.
add_library(driftlab_trainer STATIC replay_buffer.cc blas.cc mlp.cc rate_limiter.cc overlapped_learner.cc
            sac.cc evaluation.cc classical_controller.cc
            trainer.cc checkpoint.cc train_metrics.cc)
target_include_directories(driftlab_trainer PUBLIC "${CMAKE_SOURCE_DIR}")
# mlp.cc calls sgemm_ itself: the system BLAS (OpenBLAS), the one LibTorch uses.
target_link_libraries(driftlab_trainer PUBLIC driftlab_sim PRIVATE ${TORCH_LIBRARIES}
                      ${DRIFTLAB_SYSTEM_BLAS})
target_compile_options(driftlab_trainer PRIVATE -Wno-unused-parameter -Wno-sign-compare)

driftlab_add_test(NAME trainer_replay_buffer_test SOURCES replay_buffer_test.cc LIBS driftlab_trainer)
driftlab_add_test(NAME trainer_sac_test SOURCES sac_test.cc sac_autograd_reference.cc
                  LIBS driftlab_trainer ${TORCH_LIBRARIES})
driftlab_add_test(NAME trainer_evaluation_test SOURCES evaluation_test.cc LIBS driftlab_trainer)
driftlab_add_test(NAME trainer_checkpoint_test SOURCES checkpoint_test.cc LIBS driftlab_trainer)
driftlab_add_test(NAME trainer_test SOURCES trainer_test.cc LIBS driftlab_trainer)
driftlab_add_bench(SOURCES trainer_bench.cc ensemble_bench.cc LIBS driftlab_trainer ${TORCH_LIBRARIES})
driftlab_add_test(NAME trainer_classical_controller_test SOURCES classical_controller_test.cc
                  LIBS driftlab_trainer)
driftlab_add_test(NAME trainer_train_metrics_test SOURCES train_metrics_test.cc LIBS driftlab_trainer)
# The update's elementwise loops (Adam's square root above all) vectorise only without errno.
set_source_files_properties(mlp.cc PROPERTIES COMPILE_OPTIONS "-fno-math-errno")
driftlab_add_test(NAME trainer_mlp_test SOURCES mlp_test.cc LIBS driftlab_trainer)
driftlab_add_test(NAME trainer_overlapped_learner_test SOURCES overlapped_learner_test.cc
                  LIBS driftlab_trainer)
