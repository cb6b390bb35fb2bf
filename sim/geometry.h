// Planar segment-intersection queries used to validate tracks. Grid-hashed: O(n) in the number of
// segments, whatever their lengths, with a bound on the work where segments crowd together.
#ifndef DRIFTLAB_SIM_GEOMETRY_H_
#define DRIFTLAB_SIM_GEOMETRY_H_

#include <Eigen/Core>
#include <optional>
#include <utility>
#include <vector>

namespace driftlab {

// True when segments [a0, a1] and [b0, b1] intersect (touching counts).
bool SegmentsIntersect(const Eigen::Vector2d& a0, const Eigen::Vector2d& a1,
                       const Eigen::Vector2d& b0, const Eigen::Vector2d& b1);

// What a crossing search found. The search bins segments into a grid (cells of twice the median
// segment length) and compares the segments that share a cell: O(n) for tracks, but quadratic
// where very many segments crowd into one cell (a spiral with sub-millimetre turns). Rather than
// run for minutes it gives up when the comparisons would exceed kMaxCrossingChecks + 64 n, and
// says where: `dense_segment` is then set and `crossing` is empty.
struct CrossingSearch {
  // The first intersecting pair, as the indices of the two segments' start points (smallest
  // first, then the lowest such pair).
  std::optional<std::pair<int, int>> crossing;
  int dense_segment = -1;  // Start index of the first segment in the most crowded cell.
  int dense_count = 0;     // Segments in that cell.
  double cell_m = 0.0;     // Side of a grid cell, m.
  bool gave_up() const { return dense_segment >= 0; }
};
inline constexpr double kMaxCrossingChecks = 3e7;

// First pair of non-adjacent segments of the polyline that intersect (segment i runs from point i
// to point i+1, wrapping when closed).
CrossingSearch FindPolylineCrossing(const std::vector<Eigen::Vector2d>& pts, bool closed);

// First crossing between two boundary polylines of equal length, or of either with itself.
CrossingSearch FindBoundaryCrossing(const std::vector<Eigen::Vector2d>& left,
                                    const std::vector<Eigen::Vector2d>& right, bool closed);

}  // namespace driftlab

#endif  // DRIFTLAB_SIM_GEOMETRY_H_
