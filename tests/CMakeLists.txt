# Cross-component and end-to-end tests.
driftlab_add_test(NAME frenet_kinematics_test SOURCES frenet_kinematics_test.cc LIBS driftlab_sim)
driftlab_add_test(NAME driftlabd_cli_test SOURCES driftlabd_cli_test.cc LIBS)
add_dependencies(driftlabd_cli_test driftlabd)
