// Planar segment-intersection queries used to validate tracks. Grid-hashed: O(n) on tracks whose
// segments are of similar length.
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

// First pair of non-adjacent segments of the polyline that intersect, as the indices of their
// start points (segment i runs from point i to point i+1, wrapping when closed).
std::optional<std::pair<int, int>> FindPolylineCrossing(const std::vector<Eigen::Vector2d>& pts,
                                                        bool closed);

// First crossing between two boundary polylines of equal length, or of either with itself, as the
// indices of the two segments' start points.
std::optional<std::pair<int, int>> FindBoundaryCrossing(const std::vector<Eigen::Vector2d>& left,
                                                        const std::vector<Eigen::Vector2d>& right,
                                                        bool closed);

}  // namespace driftlab

#endif  // DRIFTLAB_SIM_GEOMETRY_H_
