#include "sim/geometry.h"

#include <algorithm>
#include <cmath>
#include <unordered_map>

namespace driftlab {
namespace {

double Cross(const Eigen::Vector2d& o, const Eigen::Vector2d& a, const Eigen::Vector2d& b) {
  return (a.x() - o.x()) * (b.y() - o.y()) - (a.y() - o.y()) * (b.x() - o.x());
}

bool OnSegment(const Eigen::Vector2d& p, const Eigen::Vector2d& q, const Eigen::Vector2d& r) {
  return std::min(p.x(), r.x()) <= q.x() && q.x() <= std::max(p.x(), r.x()) &&
         std::min(p.y(), r.y()) <= q.y() && q.y() <= std::max(p.y(), r.y());
}

struct Segment {
  Eigen::Vector2d a, b;
  int poly;   // Which polyline.
  int index;  // Start point index within it.
};

// Finds the first intersecting pair among `segs` for which `skip(s, t)` is false.
template <typename Skip>
std::optional<std::pair<const Segment*, const Segment*>> FirstCrossing(
    const std::vector<Segment>& segs, Skip skip) {
  if (segs.empty()) return std::nullopt;
  double lo_x = segs[0].a.x(), lo_y = segs[0].a.y(), total = 0.0;
  for (const Segment& s : segs) {
    lo_x = std::min({lo_x, s.a.x(), s.b.x()});
    lo_y = std::min({lo_y, s.a.y(), s.b.y()});
    total += (s.b - s.a).norm();
  }
  const double cell = std::max(2.0 * total / segs.size(), 1e-6);
  std::unordered_map<long long, std::vector<int>> grid;
  auto key = [](long long cx, long long cy) { return cx * 1000003LL + cy; };
  for (int k = 0; k < static_cast<int>(segs.size()); ++k) {
    const Segment& s = segs[k];
    const long long x0 = static_cast<long long>((std::min(s.a.x(), s.b.x()) - lo_x) / cell);
    const long long x1 = static_cast<long long>((std::max(s.a.x(), s.b.x()) - lo_x) / cell);
    const long long y0 = static_cast<long long>((std::min(s.a.y(), s.b.y()) - lo_y) / cell);
    const long long y1 = static_cast<long long>((std::max(s.a.y(), s.b.y()) - lo_y) / cell);
    for (long long cx = x0; cx <= x1; ++cx) {
      for (long long cy = y0; cy <= y1; ++cy) grid[key(cx, cy)].push_back(k);
    }
  }
  std::optional<std::pair<const Segment*, const Segment*>> best;
  for (const auto& [k, members] : grid) {
    for (size_t i = 0; i < members.size(); ++i) {
      for (size_t j = i + 1; j < members.size(); ++j) {
        const Segment& s = segs[members[i]];
        const Segment& t = segs[members[j]];
        if (skip(s, t) || !SegmentsIntersect(s.a, s.b, t.a, t.b)) continue;
        // Report the crossing with the smallest indices so that messages are deterministic.
        auto order = [](const Segment* x, const Segment* y) {
          return std::make_pair(std::min(x->index, y->index), std::max(x->index, y->index));
        };
        if (!best || order(&s, &t) < order(best->first, best->second)) best = {{&s, &t}};
      }
    }
  }
  return best;
}

std::vector<Segment> Segments(const std::vector<Eigen::Vector2d>& pts, bool closed, int poly) {
  const int n = static_cast<int>(pts.size());
  std::vector<Segment> segs;
  for (int i = 0; i < (closed ? n : n - 1); ++i)
    segs.push_back({pts[i], pts[(i + 1) % n], poly, i});
  return segs;
}

bool Adjacent(const Segment& s, const Segment& t, int n, bool closed) {
  if (s.poly != t.poly) return false;
  const int d = std::abs(s.index - t.index);
  return d <= 1 || (closed && d == n - 1);
}

}  // namespace

bool SegmentsIntersect(const Eigen::Vector2d& a0, const Eigen::Vector2d& a1,
                       const Eigen::Vector2d& b0, const Eigen::Vector2d& b1) {
  const double d1 = Cross(b0, b1, a0), d2 = Cross(b0, b1, a1);
  const double d3 = Cross(a0, a1, b0), d4 = Cross(a0, a1, b1);
  if (((d1 > 0 && d2 < 0) || (d1 < 0 && d2 > 0)) && ((d3 > 0 && d4 < 0) || (d3 < 0 && d4 > 0))) {
    return true;
  }
  return (d1 == 0 && OnSegment(b0, a0, b1)) || (d2 == 0 && OnSegment(b0, a1, b1)) ||
         (d3 == 0 && OnSegment(a0, b0, a1)) || (d4 == 0 && OnSegment(a0, b1, a1));
}

std::optional<std::pair<int, int>> FindPolylineCrossing(const std::vector<Eigen::Vector2d>& pts,
                                                        bool closed) {
  const int n = static_cast<int>(pts.size());
  const auto segs = Segments(pts, closed, 0);
  auto hit = FirstCrossing(
      segs, [&](const Segment& s, const Segment& t) { return Adjacent(s, t, n, closed); });
  if (!hit) return std::nullopt;
  return std::make_pair(std::min(hit->first->index, hit->second->index),
                        std::max(hit->first->index, hit->second->index));
}

std::optional<std::pair<int, int>> FindBoundaryCrossing(const std::vector<Eigen::Vector2d>& left,
                                                        const std::vector<Eigen::Vector2d>& right,
                                                        bool closed) {
  const int n = static_cast<int>(left.size());
  std::vector<Segment> segs = Segments(left, closed, 0);
  const std::vector<Segment> r = Segments(right, closed, 1);
  segs.insert(segs.end(), r.begin(), r.end());
  auto hit = FirstCrossing(
      segs, [&](const Segment& s, const Segment& t) { return Adjacent(s, t, n, closed); });
  if (!hit) return std::nullopt;
  return std::make_pair(std::min(hit->first->index, hit->second->index),
                        std::max(hit->first->index, hit->second->index));
}

}  // namespace driftlab
