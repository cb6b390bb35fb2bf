// Track: a race track's centreline with free widths to either side, built from the CSV layout
// `x_m,y_m,w_tr_right_m,w_tr_left_m` (lines starting with '#' are comments).
//
// Pipeline: parse and validate -> linear resample at uniform spacing -> bounded smoothing
// (periodic on closed tracks) -> cubic spline re-parameterised by arc length -> widths corrected
// for the centreline shift -> boundary checks. Every failure names the file, the line and the
// problem. See docs/tracks.md.
#ifndef DRIFTLAB_SIM_TRACK_H_
#define DRIFTLAB_SIM_TRACK_H_

#include <Eigen/Core>
#include <string>
#include <vector>

#include "base/status.h"
#include "sim/path.h"

namespace driftlab {

struct TrackOptions {
  // Node spacing of the resampled centreline, m.
  double step_m = 1.0;
  // Wiggles shorter than this wavelength are smoothed away, m. The smoother uses the larger of
  // this and `smoothing_spacing_factor` times the median input point spacing, so that sparse
  // polylines (GPS) are rounded between their points.
  double smoothing_length_m = 8.0;
  double smoothing_spacing_factor = 2.0;
  // Bound on how far smoothing may move the centreline, m. When the smoothing above would move
  // it farther, the smoothing is weakened until the bound holds.
  double max_smoothing_shift_m = 2.0;
  // Whether the last point connects back to the first. kAuto: closed when the gap from the last
  // point to the first is at most twice the longest segment of the polyline.
  enum class Closure { kAuto, kClosed, kOpen };
  Closure closure = Closure::kAuto;

  // OK, or the first invalid field with its value and allowed range.
  Status IsValid() const;
};

// One input row of a track file (or a generated track).
struct TrackPoint {
  double x_m = 0.0;
  double y_m = 0.0;
  double width_right_m = 0.0;  // Free width right of the centreline, looking along travel.
  double width_left_m = 0.0;   // Free width left of the centreline.
  int line = 0;                // Source line (1-based) for messages; 0 for generated points.
};

// What the pipeline did, for `driftlabd track info` and tests.
struct TrackDiagnostics {
  int input_points = 0;
  double max_smoothing_shift_m = 0.0;  // Largest centreline displacement by smoothing.
  double smoothing_length_m = 0.0;     // Wavelength the smoother actually used.
  double max_arc_length_error = 0.0;   // max ||dp/ds| - 1| of the final spline.
};

// Frenet pose of a vehicle relative to the track.
struct FrenetPose {
  double s_m = 0.0;              // Arc length along the centreline.
  double l_m = 0.0;              // Lateral offset, positive left.
  double heading_error_rad = 0;  // Vehicle heading minus centreline heading, in (-pi, pi].
};

class Track {
 public:
  Track() = default;

  // Loads a track CSV file. `name` defaults to the file's stem.
  static StatusOr<Track> LoadCsvFile(const std::string& path, const TrackOptions& options = {});
  // Parses CSV text; `source` names it in messages (a path or "builtin:senato").
  static StatusOr<Track> FromCsvText(const std::string& text, const std::string& source,
                                     const std::string& name, const TrackOptions& options = {});
  // Builds from rows already in memory (generated tracks). `closed` overrides options.closure.
  static StatusOr<Track> FromPoints(const std::vector<TrackPoint>& points, bool closed,
                                    const std::string& source, const std::string& name,
                                    const TrackOptions& options = {});

  const std::string& name() const { return name_; }
  const std::string& source() const { return source_; }
  const Path& centreline() const { return path_; }
  double length_m() const { return path_.length_m(); }
  bool closed() const { return path_.closed(); }
  const TrackDiagnostics& diagnostics() const { return diag_; }

  // Free widths at s (linear between nodes), m.
  double WidthLeft(double s_m) const;
  double WidthRight(double s_m) const;
  double MinTotalWidth() const;
  double MaxTotalWidth() const;
  // Largest |curvature| over the nodes, 1/m.
  double MaxAbsCurvature() const;

  // Frenet pose of a vehicle at (x, y) with heading psi; see Path::Project for the hint.
  FrenetPose ToFrenet(const Eigen::Vector2d& p, double heading_rad,
                      double hint_s_m = std::numeric_limits<double>::quiet_NaN()) const;
  // True when `p` lies within the boundaries; `hint_s_m` as for ToFrenet.
  bool Contains(const Eigen::Vector2d& p,
                double hint_s_m = std::numeric_limits<double>::quiet_NaN()) const;

 private:
  double Interp(const std::vector<double>& v, double s_m) const;

  std::string name_, source_;
  Path path_;
  std::vector<double> width_left_, width_right_;  // At the path nodes.
  TrackDiagnostics diag_;
};

}  // namespace driftlab

#endif  // DRIFTLAB_SIM_TRACK_H_
