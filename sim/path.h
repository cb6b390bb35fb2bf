// Path: a smooth planar curve parameterised by arc length, with Frenet projection.
//
// The curve is a cubic spline (C2: continuous curvature) through nodes at uniform arc-length
// spacing; closed paths are periodic, open paths have natural ends. Both the track centreline and
// a reference trajectory (a plan's raceline) are Paths.
#ifndef DRIFTLAB_SIM_PATH_H_
#define DRIFTLAB_SIM_PATH_H_

#include <Eigen/Core>
#include <limits>
#include <vector>

#include "base/status.h"

namespace driftlab {

// A point of the path: position, heading of the tangent and signed curvature (left turn > 0).
struct PathPose {
  Eigen::Vector2d position_m = Eigen::Vector2d::Zero();
  double heading_rad = 0.0;    // Angle of the tangent, continuous along s from node 0.
  double curvature_1pm = 0.0;  // d(heading)/ds, 1/m.
};

// Frenet coordinates of a point relative to a path.
struct FrenetPoint {
  double s_m = 0.0;  // Arc length of the foot point, in [0, length) when closed.
  double l_m = 0.0;  // Signed lateral offset, positive to the left of the direction of travel.
};

class Path {
 public:
  Path() = default;

  // Builds a path through `points` (at least 4, consecutive points distinct), re-parameterised by
  // arc length with node spacing as close to `step_m` as divides the length evenly. When
  // `source_index` is given it receives, for each node, the fractional index into `points` it
  // came from (for interpolating attributes such as widths).
  static StatusOr<Path> FromPoints(const std::vector<Eigen::Vector2d>& points, bool closed,
                                   double step_m, std::vector<double>* source_index = nullptr);

  double length_m() const { return length_m_; }
  bool closed() const { return closed_; }
  // Number of nodes; closed paths do not repeat node 0 at s = length.
  int num_nodes() const { return static_cast<int>(node_x_.size()); }
  double node_spacing_m() const { return h_; }
  double node_s(int i) const { return i * h_; }
  Eigen::Vector2d node_position(int i) const { return {node_x_[i], node_y_[i]}; }
  double node_heading(int i) const { return node_heading_[i]; }

  // Maps s into [0, length) on a closed path; clamps into [0, length] on an open one.
  double WrapS(double s_m) const;
  // Signed shortest arc-length difference b - a (in (-L/2, L/2] on closed paths).
  double DeltaS(double a_m, double b_m) const;

  // Pose at arc length s (wrapped or clamped as by WrapS).
  PathPose Evaluate(double s_m) const;
  Eigen::Vector2d Position(double s_m) const;
  double Heading(double s_m) const { return Evaluate(s_m).heading_rad; }
  double Curvature(double s_m) const { return Evaluate(s_m).curvature_1pm; }

  // Point at Frenet coordinates (s, l).
  Eigen::Vector2d FromFrenet(double s_m, double l_m) const;

  // Frenet projection: the foot point nearest to `p`. With a finite `hint_s_m` (the s of the last
  // projection along a trajectory) the search walks from the hint and costs O(1) amortised; it
  // falls back to the global O(n) search when the hinted foot is farther than
  // `kHintFallbackDistanceM` from `p`. Without a hint the search is global.
  FrenetPoint Project(const Eigen::Vector2d& p,
                      double hint_s_m = std::numeric_limits<double>::quiet_NaN()) const;

  // Largest deviation of |dp/ds| from 1 over the nodes: how exactly s is arc length.
  double MaxArcLengthError() const;

  static constexpr double kHintFallbackDistanceM = 30.0;

 private:
  int num_intervals() const { return closed_ ? num_nodes() : num_nodes() - 1; }
  // Interval index and local parameter t in [0, h] for a wrapped/clamped s.
  void Locate(double s_m, int* interval, double* t) const;
  // Position, first and second derivative w.r.t. s on `interval` at local parameter t.
  void EvalInterval(int interval, double t, Eigen::Vector2d* p, Eigen::Vector2d* dp,
                    Eigen::Vector2d* ddp) const;
  // Walks from `interval` to the foot point; `converged` (optional) tells whether it is one.
  FrenetPoint ProjectFrom(const Eigen::Vector2d& p, int interval, bool* converged) const;
  int NearestNode(const Eigen::Vector2d& p) const;
  void BuildSpline(const std::vector<double>& x, const std::vector<double>& y);

  bool closed_ = false;
  double length_m_ = 0.0;
  double h_ = 1.0;  // Node spacing, m.
  std::vector<double> node_x_, node_y_, node_heading_;
  // Second derivatives at the nodes (spline moments), for x and y.
  std::vector<double> mx_, my_;
};

}  // namespace driftlab

#endif  // DRIFTLAB_SIM_PATH_H_
