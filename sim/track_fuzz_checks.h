// The properties every outcome of the track pipeline must have, shared by the property-based test
// (sim/track_fuzz_test.cc) and the libFuzzer target (sim/track_fuzzer.cc): an accepted track
// satisfies the invariants of CheckTrack, a refused one has an error as CheckError describes
// (docs/tracks.md, "Errors"). Test code only.
#ifndef DRIFTLAB_SIM_TRACK_FUZZ_CHECKS_H_
#define DRIFTLAB_SIM_TRACK_FUZZ_CHECKS_H_

#include <Eigen/Core>
#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdlib>
#include <sstream>
#include <string>
#include <vector>

#include "base/status.h"
#include "sim/track.h"

namespace driftlab {
namespace track_fuzz {

// An error message longer than this echoes its input.
constexpr size_t kMaxMessageBytes = 1024;
constexpr const char* kColumns[4] = {"x_m", "y_m", "w_tr_right_m", "w_tr_left_m"};

// Phrases of every documented problem (docs/tracks.md, "Errors"); an error must contain one.
const char* const kKnownProblems[] = {
    "is not a number",
    "expected 4 comma-separated fields",
    "is not finite",
    "must be > 0 m",
    "is beyond +-1e6 m",
    "is wider than 1000 m",
    "points; a track needs at least 4",
    "repeats the point of",
    "(self-crossing centreline)",
    "too dense",
    "m long; at most 200 km is supported",
    "m long; it needs at least 10 x step_m",
    "boundary folds over",
    "the track boundaries cross",
    "the centreline leaves the track",
};

inline std::vector<std::string> SplitLines(const std::string& text) {
  std::vector<std::string> lines;
  std::string cur;
  std::istringstream in(text);
  while (std::getline(in, cur)) lines.push_back(cur);
  return lines;
}

inline std::string Trim(const std::string& s) {
  const auto b = s.find_first_not_of(" \t\r\n");
  if (b == std::string::npos) return "";
  return s.substr(b, s.find_last_not_of(" \t\r\n") - b + 1);
}

inline std::vector<std::string> Fields(const std::string& line) {
  std::vector<std::string> f;
  size_t start = 0;
  while (true) {
    const size_t comma = line.find(',', start);
    f.push_back(Trim(line.substr(start, comma == std::string::npos ? comma : comma - start)));
    if (comma == std::string::npos) break;
    start = comma + 1;
  }
  return f;
}

// The (x, y) of every data row of an input the pipeline accepted: an independent reading of the
// format (blank lines and '#' comments skipped, a first row without numbers is a header).
inline std::vector<Eigen::Vector2d> ReferencePoints(const std::string& text) {
  std::vector<Eigen::Vector2d> pts;
  bool first = true;
  for (const std::string& raw : SplitLines(text)) {
    const std::string line = Trim(raw);
    if (line.empty() || line[0] == '#') continue;
    const std::vector<std::string> f = Fields(line);
    char* end = nullptr;
    const double x = std::strtod(f[0].c_str(), &end);
    const bool x_ok = !f[0].empty() && *end == '\0' && f[0].find_first_of("xX") == f[0].npos;
    if (first && !x_ok) {
      first = false;
      continue;
    }
    first = false;
    const double y = f.size() > 1 ? std::strtod(f[1].c_str(), nullptr) : 0.0;
    pts.emplace_back(x, y);
  }
  return pts;
}

// The invariants of an accepted track; "" when they hold, else what is wrong.
inline std::string CheckTrack(const std::string& text, const Track& t,
                              const TrackOptions& options) {
  std::ostringstream why;
  const Path& c = t.centreline();
  const double len = t.length_m();
  if (!(std::isfinite(len) && len >= 10.0 * options.step_m * 0.99 && len <= 200e3 * 1.01)) {
    why << "length " << len << " m outside [10 step, 200 km]; ";
  }
  const int n = c.num_nodes();
  if (n < 4 || n > len / options.step_m * 1.01 + 2) why << n << " nodes for " << len << " m; ";
  if (!(c.node_spacing_m() > 0.0 && std::isfinite(c.node_spacing_m()))) {
    why << "node spacing " << c.node_spacing_m() << "; ";
  }
  for (int i = 0; i < n && why.str().empty(); ++i) {
    const double s = c.node_s(i);
    if (!(std::isfinite(s) && s >= 0.0 && s <= len * (1 + 1e-9))) why << "node_s " << s << "; ";
    if (i > 0 && !(s > c.node_s(i - 1))) why << "node_s not increasing at " << i << "; ";
    const Eigen::Vector2d p = c.node_position(i);
    if (!p.allFinite()) why << "node " << i << " not finite; ";
    const double wl = t.WidthLeft(s), wr = t.WidthRight(s);
    if (!(wl > 0.0 && wr > 0.0 && std::isfinite(wl) && std::isfinite(wr))) {
      why << "widths " << wl << ", " << wr << " at s = " << s << "; ";
    }
  }
  if (!(t.diagnostics().max_smoothing_shift_m <= options.max_smoothing_shift_m + 1e-9)) {
    why << "smoothing shift " << t.diagnostics().max_smoothing_shift_m << "; ";
  }
  if (!std::isfinite(t.diagnostics().max_arc_length_error)) why << "arc length error not finite; ";
  // Closure as documented: explicit (last point == first) or a gap of at most twice the longest
  // segment; the input point count excludes an explicit closing point.
  std::vector<Eigen::Vector2d> pts = ReferencePoints(text);
  if (pts.size() >= 4) {
    bool explicit_close = (pts.back() - pts.front()).norm() < 1e-3;
    if (explicit_close) pts.pop_back();
    double longest = 0.0;
    for (size_t i = 1; i < pts.size(); ++i)
      longest = std::max(longest, (pts[i] - pts[i - 1]).norm());
    const bool want_closed = explicit_close || (pts.back() - pts.front()).norm() <= 2.0 * longest;
    if (t.closed() != want_closed)
      why << "closed() = " << t.closed() << ", expected " << want_closed << "; ";
    if (t.diagnostics().input_points != static_cast<int>(pts.size())) {
      why << "input_points " << t.diagnostics().input_points << ", expected " << pts.size() << "; ";
    }
    // An open track starts and ends where the file does, give or take the smoothing bound.
    const double tol = options.max_smoothing_shift_m + 1e-3;
    if (!t.closed() && ((c.Position(0.0) - pts.front()).norm() > tol ||
                        (c.Position(len) - pts.back()).norm() > tol)) {
      why << "open track ends moved by more than the smoothing bound; ";
    }
  } else {
    why << "accepted with " << pts.size() << " points; ";
  }
  if (t.closed() && (c.Position(0.0) - c.Position(len)).norm() > 1e-6 * std::max(1.0, len)) {
    why << "closed track does not join up; ";
  }
  return why.str();
}

// The error contract for an input named `source`; "" when it holds, else what is wrong.
inline std::string CheckError(const std::string& text, const Status& s, const std::string& source) {
  std::ostringstream why;
  const std::string& m = s.message();
  if (s.code() != StatusCode::kInvalidArgument) why << "code " << StatusCodeName(s.code()) << "; ";
  if (m.size() > kMaxMessageBytes) why << "message of " << m.size() << " bytes; ";
  const std::string prefix = source + ":";
  if (m.compare(0, prefix.size(), prefix) != 0) {
    why << "message does not start with '" << prefix << "'; ";
    return why.str();
  }
  // "fuzz.csv:LINE: problem" names a line of the input; "fuzz.csv: problem" is about the whole.
  size_t pos = prefix.size();
  if (pos < m.size() && std::isdigit(static_cast<unsigned char>(m[pos]))) {
    const long line = std::strtol(m.c_str() + pos, nullptr, 10);
    long lines = static_cast<long>(std::count(text.begin(), text.end(), '\n'));
    if (!text.empty() && text.back() != '\n') ++lines;
    if (line < 1 || line > lines) why << "line " << line << " of " << lines << "; ";
    pos = m.find(':', pos);
    if (pos == std::string::npos || m.compare(pos, 2, ": ") != 0) why << "no ': ' after line; ";
  } else if (m.compare(pos, 1, " ") != 0) {
    why << "no ' ' after '" << prefix << "'; ";
  }
  // "field K (NAME)" names the right column.
  const size_t f = m.find("field ");
  if (f != std::string::npos && f + 6 < m.size() &&
      std::isdigit(static_cast<unsigned char>(m[f + 6]))) {
    const int k = m[f + 6] - '0';
    const std::string want =
        (k >= 1 && k <= 4) ? "field " + std::to_string(k) + " (" + kColumns[k - 1] + ")" : "?";
    if (m.compare(f, want.size(), want) != 0) why << "column named wrongly; ";
  }
  bool known = false;
  for (const char* p : kKnownProblems) known |= m.find(p) != std::string::npos;
  if (!known) why << "unknown problem; ";
  return why.str();
}

}  // namespace track_fuzz
}  // namespace driftlab

#endif  // DRIFTLAB_SIM_TRACK_FUZZ_CHECKS_H_
