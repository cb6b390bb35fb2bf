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

// What FirstCrossing found: a pair, or where it gave up.
struct Hit {
  std::optional<std::pair<const Segment*, const Segment*>> pair;
  const Segment* dense = nullptr;
  int dense_count = 0;
  double cell = 0.0;
};

// Finds the first intersecting pair among `segs` for which `skip(s, t)` is false.
template <typename Skip>
Hit FirstCrossing(const std::vector<Segment>& segs, Skip skip) {
  Hit hit;
  if (segs.empty()) return hit;
  double lo_x = segs[0].a.x(), lo_y = segs[0].a.y(), total = 0.0, scale = 0.0;
  std::vector<double> lengths(segs.size());
  for (size_t k = 0; k < segs.size(); ++k) {
    const Segment& s = segs[k];
    lo_x = std::min({lo_x, s.a.x(), s.b.x()});
    lo_y = std::min({lo_y, s.a.y(), s.b.y()});
    scale = std::max({scale, s.a.cwiseAbs().maxCoeff(), s.b.cwiseAbs().maxCoeff()});
    lengths[k] = (s.b - s.a).norm();
    total += lengths[k];
  }
  // Cells of twice the typical (median) segment length, so that a cluster of short segments
  // among long ones spreads over many cells; but at least total / (8 n), which bounds the cells
  // the long ones take.
  std::nth_element(lengths.begin(), lengths.begin() + lengths.size() / 2, lengths.end());
  const double cell =
      std::max({2.0 * lengths[lengths.size() / 2], total / (8.0 * segs.size()), 1e-6});
  hit.cell = cell;
  // Covers the rounding of the piece ends below, so that two segments that meet share a cell.
  const double pad = 1e-15 * scale + 1e-9 * cell;
  std::unordered_map<long long, std::vector<int>> grid;
  auto key = [](long long cx, long long cy) { return cx * 1000003LL + cy; };
  auto index = [&](double v, double lo) {
    return static_cast<long long>(std::floor((v - lo) / cell));
  };
  for (int k = 0; k < static_cast<int>(segs.size()); ++k) {
    const Segment& s = segs[k];
    // Binned in pieces no longer than a cell: a long segment takes cells in proportion to its
    // length, not to the area of its bounding box (quadratic in n). At most 9 n pieces in all.
    const int pieces = std::max(1, static_cast<int>(std::ceil((s.b - s.a).norm() / cell)));
    for (int p = 0; p < pieces; ++p) {
      const Eigen::Vector2d u =
          p == 0 ? s.a : Eigen::Vector2d(s.a + (s.b - s.a) * (double(p) / pieces));
      const Eigen::Vector2d v =
          p + 1 == pieces ? s.b : Eigen::Vector2d(s.a + (s.b - s.a) * (double(p + 1) / pieces));
      const long long x0 = index(std::min(u.x(), v.x()) - pad, lo_x);
      const long long x1 = index(std::max(u.x(), v.x()) + pad, lo_x);
      const long long y0 = index(std::min(u.y(), v.y()) - pad, lo_y);
      const long long y1 = index(std::max(u.y(), v.y()) + pad, lo_y);
      for (long long cx = x0; cx <= x1; ++cx) {
        for (long long cy = y0; cy <= y1; ++cy) {
          std::vector<int>& members = grid[key(cx, cy)];
          if (members.empty() || members.back() != k) members.push_back(k);
        }
      }
    }
  }
  // Bound the pairwise comparisons before making them.
  double checks = 0.0;
  const std::vector<int>* crowded = nullptr;
  for (const auto& [k, members] : grid) {
    checks += 0.5 * static_cast<double>(members.size()) * (members.size() - 1.0);
    if (!crowded || members.size() > crowded->size() ||
        (members.size() == crowded->size() && members.front() < crowded->front())) {
      crowded = &members;
    }
  }
  if (checks > kMaxCrossingChecks + 64.0 * segs.size()) {
    hit.dense = &segs[crowded->front()];
    hit.dense_count = static_cast<int>(crowded->size());
    return hit;
  }
  std::optional<std::pair<const Segment*, const Segment*>>& best = hit.pair;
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
  return hit;
}

// The public result of a search.
CrossingSearch ToSearch(const Hit& hit) {
  CrossingSearch out;
  out.cell_m = hit.cell;
  if (hit.dense) {
    out.dense_segment = hit.dense->index;
    out.dense_count = hit.dense_count;
  } else if (hit.pair) {
    out.crossing = std::make_pair(std::min(hit.pair->first->index, hit.pair->second->index),
                                  std::max(hit.pair->first->index, hit.pair->second->index));
  }
  return out;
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

CrossingSearch FindPolylineCrossing(const std::vector<Eigen::Vector2d>& pts, bool closed) {
  const int n = static_cast<int>(pts.size());
  const auto segs = Segments(pts, closed, 0);
  return ToSearch(FirstCrossing(
      segs, [&](const Segment& s, const Segment& t) { return Adjacent(s, t, n, closed); }));
}

CrossingSearch FindBoundaryCrossing(const std::vector<Eigen::Vector2d>& left,
                                    const std::vector<Eigen::Vector2d>& right, bool closed) {
  const int n = static_cast<int>(left.size());
  std::vector<Segment> segs = Segments(left, closed, 0);
  const std::vector<Segment> r = Segments(right, closed, 1);
  segs.insert(segs.end(), r.begin(), r.end());
  return ToSearch(FirstCrossing(
      segs, [&](const Segment& s, const Segment& t) { return Adjacent(s, t, n, closed); }));
}

}  // namespace driftlab
