# deploy/: install rules and the Debian package (CPack), built by `./driftlab package` into
# build/driftlab_VERSION_amd64.deb; the systemd units, the container and the Kubernetes manifests
# beside them, and their tests (docs/deploy.md).
#
# Paths are Debian's (bookworm): binaries in /usr/bin, the Python package in
# /usr/lib/python3/dist-packages, data in /usr/share/driftlab, units in /lib/systemd/system, the
# configuration in /etc/driftlab. CPack installs with DESTDIR, so the absolute destinations (/etc,
# /lib/systemd) land inside the package too.

set(DRIFTLAB_DEB_ARCH amd64)
set(DRIFTLAB_DEB_MAINTAINER "driftlab maintainers <driftlab@localhost>" CACHE STRING
    "Maintainer of the Debian package (name <email>); set it to a real address before publishing")
set(DRIFTLAB_DEB_FILE "driftlab_${PROJECT_VERSION}_${DRIFTLAB_DEB_ARCH}.deb")

# Programs. The shipped tracks are embedded in driftlabd; nothing under data/ is installed
# except the tracks' licences.
install(TARGETS driftlabd driftctl RUNTIME DESTINATION bin)
install(PROGRAMS healthcheck.py DESTINATION lib/driftlab RENAME healthcheck)

# The Python client, with its generated stubs in driftlab/_generated (client/python/driftlab/
# _stubs.py looks there when it is installed).
install(DIRECTORY "${CMAKE_SOURCE_DIR}/client/python/driftlab/" DESTINATION lib/python3/dist-packages/driftlab
        FILES_MATCHING PATTERN "*.py" PATTERN "py.typed" PATTERN "*.pyi" PATTERN "__pycache__" EXCLUDE)
if(TARGET driftlab_python_stubs)
  install(DIRECTORY "${CMAKE_BINARY_DIR}/python/" DESTINATION lib/python3/dist-packages/driftlab/_generated
          FILES_MATCHING PATTERN "*.py" PATTERN "__pycache__" EXCLUDE)
else()
  message(WARNING "grpc_python_plugin not found: the package's Python client will lack its stubs")
endif()

# The API, for any gRPC client and for the dashboard (which loads it at run time), with the two
# google.rpc protos it imports.
install(FILES "${CMAKE_SOURCE_DIR}/proto/driftlab/v1/driftlab.proto"
        DESTINATION share/driftlab/proto/driftlab/v1)
install(FILES "${DRIFTLAB_GOOGLEAPIS_DIR}/google/rpc/status.proto"
              "${DRIFTLAB_GOOGLEAPIS_DIR}/google/rpc/error_details.proto"
        DESTINATION share/driftlab/proto/google/rpc)

# The dashboard bridge, without node_modules: its npm packages (@grpc/grpc-js,
# @grpc/proto-loader, protobufjs, uplot) are not packaged by Debian. `npm ci --omit=dev` in
# /usr/share/driftlab/dashboard installs them (docs/deploy.md); driftlab-dashboard.service starts
# only once they are there.
set(dash "${CMAKE_SOURCE_DIR}/client/dashboard")
install(PROGRAMS "${dash}/server.js" DESTINATION share/driftlab/dashboard)
install(FILES "${dash}/package.json" "${dash}/package-lock.json" DESTINATION share/driftlab/dashboard)
install(DIRECTORY "${dash}/public/" DESTINATION share/driftlab/dashboard/public)

# systemd: the units, the system user (sysusers.d) and the state directory (tmpfiles.d).
install(FILES driftlabd.service driftlab-dashboard.service DESTINATION /lib/systemd/system)
install(FILES driftlab.sysusers DESTINATION lib/sysusers.d RENAME driftlab.conf)
install(FILES driftlab.tmpfiles DESTINATION lib/tmpfiles.d RENAME driftlab.conf)
# The configuration: conffiles (debian/conffiles), kept across upgrades when edited.
install(FILES driftlabd.conf dashboard.conf DESTINATION /etc/driftlab)

# Documentation, the track data's licences and attribution, and the changelog (changelog.gz: a
# version without a Debian revision makes this a native package).
set(doc share/doc/driftlab)
install(FILES "${CMAKE_SOURCE_DIR}/README.md" debian/copyright DESTINATION ${doc})
file(GLOB docs_md CONFIGURE_DEPENDS "${CMAKE_SOURCE_DIR}/docs/*.md")
install(FILES ${docs_md} DESTINATION ${doc})
install(DIRECTORY "${CMAKE_SOURCE_DIR}/docs/figures" DESTINATION ${doc})
file(GLOB_RECURSE track_licences CONFIGURE_DEPENDS "${CMAKE_SOURCE_DIR}/data/tracks/*/LICENSE*")
install(FILES "${CMAKE_SOURCE_DIR}/data/tracks/SOURCES.md" ${track_licences} DESTINATION ${doc}/tracks)
string(TIMESTAMP changelog_date "%a, %d %b %Y %H:%M:%S +0000" UTC)
file(WRITE "${CMAKE_CURRENT_BINARY_DIR}/changelog"
  "driftlab (${PROJECT_VERSION}) unstable; urgency=medium\n\n"
  "  * Built from git ${DRIFTLAB_GIT_REVISION} with CPack (deploy/CMakeLists.txt).\n\n"
  " -- ${DRIFTLAB_DEB_MAINTAINER}  ${changelog_date}\n")
file(ARCHIVE_CREATE OUTPUT "${CMAKE_CURRENT_BINARY_DIR}/changelog.gz"
     PATHS "${CMAKE_CURRENT_BINARY_DIR}/changelog" FORMAT raw COMPRESSION GZip COMPRESSION_LEVEL 9)
install(FILES "${CMAKE_CURRENT_BINARY_DIR}/changelog.gz" DESTINATION ${doc})

# The Debian package.
set(CPACK_GENERATOR DEB)
set(CPACK_PACKAGE_NAME driftlab)
set(CPACK_PACKAGE_VERSION "${PROJECT_VERSION}")
set(CPACK_PACKAGE_DIRECTORY "${CMAKE_BINARY_DIR}")
set(CPACK_PACKAGE_CONTACT "${DRIFTLAB_DEB_MAINTAINER}")
set(CPACK_PACKAGE_DESCRIPTION_SUMMARY
    "minimum-lap-time drift planning and track-guided SAC training, as a gRPC server")
set(CPACK_SET_DESTDIR ON)
set(CPACK_PACKAGING_INSTALL_PREFIX /usr)
set(CPACK_INSTALL_PREFIX /usr)
set(CPACK_STRIP_FILES ON)
set(CPACK_DEBIAN_FILE_NAME "${DRIFTLAB_DEB_FILE}")
set(CPACK_DEBIAN_PACKAGE_ARCHITECTURE ${DRIFTLAB_DEB_ARCH})
set(CPACK_DEBIAN_PACKAGE_SECTION science)
set(CPACK_DEBIAN_PACKAGE_PRIORITY optional)
string(CONCAT CPACK_DEBIAN_PACKAGE_DESCRIPTION
    "driftlabd serves minimum-lap-time planning (MLTDP), track-guided SAC\n"
    "training and evaluation of drift controllers, and a step-by-step simulator,\n"
    "over gRPC, with every job, run, plan and lap in one SQLite database. The\n"
    "package holds the server with its systemd unit, the command-line client\n"
    "driftctl, the Python client and the web dashboard bridge (whose npm\n"
    "packages are installed separately).")
# The shared libraries' packages, found by dpkg-shlibdeps (dpkg-dev); the maintainer scripts
# need adduser where systemd-sysusers is missing.
set(CPACK_DEBIAN_PACKAGE_SHLIBDEPS ON)
set(CPACK_DEBIAN_PACKAGE_DEPENDS "adduser")
# OpenBLAS as the libblas.so.3 alternative: SAC updates run 2.5x faster than on ATLAS (DESIGN.md).
set(CPACK_DEBIAN_PACKAGE_RECOMMENDS
    "libopenblas0-pthread, python3, python3-grpcio, python3-protobuf, python3-numpy")
set(CPACK_DEBIAN_PACKAGE_SUGGESTS "nodejs (>= 18), npm, sqlite3")
set(CPACK_DEBIAN_PACKAGE_CONTROL_EXTRA
    "${CMAKE_CURRENT_SOURCE_DIR}/debian/postinst" "${CMAKE_CURRENT_SOURCE_DIR}/debian/prerm"
    "${CMAKE_CURRENT_SOURCE_DIR}/debian/postrm" "${CMAKE_CURRENT_SOURCE_DIR}/debian/conffiles")
set(CPACK_DEBIAN_PACKAGE_CONTROL_STRICT_PERMISSION ON)
include(CPack)

# Tests (docs/deploy.md, "Tests"): the package's contents, its unit (systemd-analyze verify)
# and the packaged server inside the unit's filters; the server doing a deployed server's work
# inside those filters, with the health check; the Containerfile, the manifests and the scripts
# through the linters Debian has.
add_test(NAME deploy_package_test
         COMMAND bash "${CMAKE_CURRENT_SOURCE_DIR}/tests/package_test.sh" "${CMAKE_BINARY_DIR}"
                 "${DRIFTLAB_DEB_FILE}")
set_tests_properties(deploy_package_test PROPERTIES TIMEOUT 180)
add_test(NAME deploy_service_test
         COMMAND bash "${CMAKE_CURRENT_SOURCE_DIR}/tests/service_test.sh" "${CMAKE_BINARY_DIR}/bin")
set_tests_properties(deploy_service_test PROPERTIES TIMEOUT 180)
add_test(NAME deploy_lint_test COMMAND bash "${CMAKE_CURRENT_SOURCE_DIR}/tests/lint_test.sh")
set_tests_properties(deploy_lint_test PROPERTIES TIMEOUT 60)
