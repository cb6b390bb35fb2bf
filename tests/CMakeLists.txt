# Cross-component and end-to-end tests.
driftlab_add_test(NAME frenet_kinematics_test SOURCES frenet_kinematics_test.cc LIBS driftlab_sim)
driftlab_add_test(NAME driftlabd_cli_test SOURCES driftlabd_cli_test.cc LIBS driftlab_trainer)
add_dependencies(driftlabd_cli_test driftlabd)
driftlab_add_test(NAME planner_all_tracks_test SOURCES planner_all_tracks_test.cc
                  LIBS driftlab_planner Threads::Threads)
set_tests_properties(planner_all_tracks_test PROPERTIES TIMEOUT 900 LABELS slow)
# The planner against IPOPT on the same NLP (planner/ipopt_nlp.h), where IPOPT was found.
if(TARGET driftlab_planner_ipopt)
  driftlab_add_test(NAME planner_ipopt_test SOURCES planner_ipopt_test.cc
                    LIBS driftlab_planner_ipopt driftlab_planner)
endif()
driftlab_add_test(NAME nmpc_plant_test SOURCES nmpc_plant_test.cc LIBS driftlab_workflows)
driftlab_prefer_system_blas(nmpc_plant_test)
driftlab_add_test(NAME plan_reference_test SOURCES plan_reference_test.cc LIBS driftlab_planner)
driftlab_add_test(NAME server_e2e_test SOURCES server_e2e_test.cc
                  LIBS driftlab_service driftlab_proto driftlab_trainer)
driftlab_prefer_system_blas(server_e2e_test)
add_dependencies(server_e2e_test driftlabd driftctl)
driftlab_add_test(NAME server_security_test SOURCES server_security_test.cc
                  LIBS driftlab_service driftlab_proto)
driftlab_prefer_system_blas(server_security_test)
driftlab_add_test(NAME request_fuzz_test SOURCES request_fuzz_test.cc
                  LIBS driftlab_service driftlab_proto)
driftlab_prefer_system_blas(request_fuzz_test)
# The Slurm executor with sbatch, squeue and scancel stood in for (the batch script runs here).
driftlab_add_test(NAME slurm_executor_test SOURCES slurm_executor_test.cc
                  LIBS driftlab_service driftlab_proto)
driftlab_prefer_system_blas(slurm_executor_test)
add_dependencies(slurm_executor_test driftlabd)
driftlab_add_test(NAME server_load_test SOURCES server_load_test.cc LIBS driftlab_proto)
add_dependencies(server_load_test driftlabd)

# The project's C++ follows .clang-format (scripts/check_format.sh --fix formats it).
add_test(NAME format_check COMMAND "${CMAKE_SOURCE_DIR}/scripts/check_format.sh")
driftlab_add_test(NAME surface_laps_test SOURCES surface_laps_test.cc
                  LIBS driftlab_planner driftlab_trainer)

# The Slurm executor end to end on a one-node cluster on loopback (scripts/slurm_cluster.sh:
# root, munge and slurm-wlm): plan, train, cancel, a killed worker, resume, a server restart,
# then the store. Skipped (exit 77) with the reason where Slurm cannot start. One cluster at a
# time, and it takes both cores of a small machine: RUN_SERIAL.
add_test(NAME slurm_cluster_test
         COMMAND bash "${CMAKE_CURRENT_SOURCE_DIR}/slurm_cluster_test.sh" "${CMAKE_BINARY_DIR}/bin")
set_tests_properties(slurm_cluster_test PROPERTIES TIMEOUT 420 SKIP_RETURN_CODE 77 RUN_SERIAL TRUE)
# The classical controller finishes every shipped track on every surface (issue 16): the full
# matrix, two threads, about a minute and a half on two cores.
driftlab_add_test(NAME classical_floor_test SOURCES classical_floor_test.cc
                  LIBS driftlab_workflows driftlab_trainer)
driftlab_prefer_system_blas(classical_floor_test)
# The tuned preset learns a hairpin to the goal within a fixed budget and seed (issue 26).
driftlab_add_test(NAME learning_regression_test SOURCES learning_regression_test.cc
                  LIBS driftlab_workflows driftlab_trainer)
driftlab_prefer_system_blas(learning_regression_test)
