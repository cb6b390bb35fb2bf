// Built-in tracks by name: every shipped file under data/tracks/ (embedded in the binary) and the
// generated curriculum tracks of the track-guided training (paper Sec. 4.6).
//
// Generated tracks take parameters in the name: "hairpin:radius=15,angle=180,width=5".
//   straight        length=200 (m), width=5 (free width each side, m)
//   hairpin         radius=20 (m), angle=180 (deg, turn angle, 10..180), width=5, approach=60 (m
//   straight
//                   before), exit=60 (m straight after), dir=left|right
//   hairpin-1..5    graded hairpins, easy to hard (radius/angle 40/60, 30/90, 22/120, 16/150,
//   12/180) hairpin-chain   count=4 hairpins alternating left and right, radius=16, angle=180,
//   width=5,
//                   gap=40 (m straight between)
// Aliases: lkarting -> senato, willow_springs -> willow_springs_big_willow.
#ifndef DRIFTLAB_SIM_BUILTIN_TRACKS_H_
#define DRIFTLAB_SIM_BUILTIN_TRACKS_H_

#include <string>
#include <vector>

#include "base/status.h"
#include "sim/track.h"

namespace driftlab {

struct BuiltinTrackInfo {
  std::string name;
  std::string kind;         // "file" or "generated".
  std::string description;  // Source path of a file, or the parameters of a generator.
};

// Every built-in name, files first, sorted.
std::vector<BuiltinTrackInfo> ListBuiltinTracks();

// Loads a built-in track by name (case-insensitive), with generator parameters if any.
StatusOr<Track> LoadBuiltinTrack(const std::string& spec, const TrackOptions& options = {});

// Loads `file_or_name`: a path to an existing CSV file, else a built-in name. The error for an
// unknown name lists the built-in names.
StatusOr<Track> LoadTrack(const std::string& file_or_name, const TrackOptions& options = {});

// The CSV text of a shipped track file, for tools that want the raw data.
StatusOr<std::string> BuiltinTrackCsv(const std::string& name);

}  // namespace driftlab

#endif  // DRIFTLAB_SIM_BUILTIN_TRACKS_H_
