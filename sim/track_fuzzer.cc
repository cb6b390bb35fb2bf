// libFuzzer target for the track pipeline (Track::FromCsvText): every input must end in a track
// with the invariants of track_fuzz::CheckTrack or in an error of the form track_fuzz::CheckError
// describes; anything else (and any ASan/UBSan report) aborts. Built only with
// -DDRIFTLAB_FUZZ=ON and clang, with ASan and UBSan (CMakeLists.txt):
//
//   cmake -S . -B build-fuzz -G Ninja -DCMAKE_CXX_COMPILER=clang++ -DDRIFTLAB_FUZZ=ON
//   cmake --build build-fuzz --target track_fuzzer
//   mkdir -p build-fuzz/corpus
//   build-fuzz/bin/track_fuzzer build-fuzz/corpus data/tracks/*/ -max_total_time=60 \
//       -max_len=40000 -timeout=60 -rss_limit_mb=4096
//
// The shipped tracks seed the corpus; new inputs go to the first directory.
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string>

#include "sim/track.h"
#include "sim/track_fuzz_checks.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace driftlab;
  const std::string text(reinterpret_cast<const char*>(data), size);
  const TrackOptions options;
  StatusOr<Track> track = Track::FromCsvText(text, "fuzz.csv", "fuzz", options);
  const std::string why = track.ok() ? track_fuzz::CheckTrack(text, *track, options)
                                     : track_fuzz::CheckError(text, track.status(), "fuzz.csv");
  if (!why.empty()) {
    const std::string m = track.ok() ? "OK" : track.status().message().substr(0, 300);
    std::fprintf(stderr, "track_fuzzer: %s\n  outcome: %s\n", why.c_str(), m.c_str());
    std::abort();
  }
  return 0;
}
