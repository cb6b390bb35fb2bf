// The shipped track files, embedded at build time (cmake/DriftlabHelpers.cmake). Internal.
#ifndef DRIFTLAB_SIM_BUILTIN_TRACK_DATA_H_
#define DRIFTLAB_SIM_BUILTIN_TRACK_DATA_H_

namespace driftlab::internal {

struct EmbeddedTrackFile {
  const char* name;  // Lower-case file stem: "senato".
  const char* path;  // Path in the source tree: "data/tracks/karting/senato.csv".
  const char* csv;   // File contents.
};

extern const EmbeddedTrackFile kEmbeddedTrackFiles[];
extern const int kNumEmbeddedTrackFiles;

}  // namespace driftlab::internal

#endif  // DRIFTLAB_SIM_BUILTIN_TRACK_DATA_H_
