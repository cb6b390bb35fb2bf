// The version and build of this binary (generated at configure time: server/CMakeLists.txt).
#ifndef DRIFTLAB_SERVER_BUILD_INFO_H_
#define DRIFTLAB_SERVER_BUILD_INFO_H_

namespace driftlab {
extern const char* const kDriftlabVersion;  // The project version, e.g. "0.1.0".
extern const char* const kDriftlabBuild;    // Compiler, build type and git revision.
}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_BUILD_INFO_H_
