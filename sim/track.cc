#include "sim/track.h"

#include <Eigen/Sparse>
#include <Eigen/SparseCholesky>
#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <unordered_map>

#include "base/angles.h"
#include "sim/geometry.h"

namespace driftlab {
namespace {

constexpr const char* kColumnNames[4] = {"x_m", "y_m", "w_tr_right_m", "w_tr_left_m"};
// Points closer than this are "repeated".
constexpr double kRepeatDistanceM = 1e-3;
constexpr int kMinPoints = 4;
// Coordinates and widths beyond these are refused (they would overflow the node count or the
// arithmetic long before they describe a race track).
constexpr double kMaxCoordinateM = 1e6;
constexpr double kMaxWidthM = 1000.0;
constexpr double kMaxLengthM = 200e3;

std::string Trim(const std::string& s) {
  const auto b = s.find_first_not_of(" \t\r\n");
  if (b == std::string::npos) return "";
  const auto e = s.find_last_not_of(" \t\r\n");
  return s.substr(b, e - b + 1);
}

// Parses a whole field as a double; false on trailing garbage or an empty field.
bool ParseDouble(const std::string& field, double* out) {
  if (field.empty() || field.find_first_of("xX") != std::string::npos) return false;  // No hex.
  errno = 0;
  char* end = nullptr;
  *out = std::strtod(field.c_str(), &end);
  return end == field.c_str() + field.size();
}

// A numeric field for a message: whole when short, else cut as QuoteInput does, so that an error
// never echoes a huge field whole.
std::string ShowField(const std::string& field) {
  return field.size() <= 32 ? field : QuoteInput(field, 32);
}

// The first five comma-separated fields of `line`, trimmed. Columns after the fourth are ignored,
// so a line of millions of commas costs its length, not a string per comma.
std::vector<std::string> SplitFields(const std::string& line) {
  std::vector<std::string> fields;
  size_t start = 0;
  while (fields.size() < 5) {
    const size_t comma = line.find(',', start);
    fields.push_back(Trim(line.substr(start, comma == std::string::npos ? comma : comma - start)));
    if (comma == std::string::npos) break;
    start = comma + 1;
  }
  return fields;
}

StatusOr<std::vector<TrackPoint>> ParseCsv(const std::string& text, const std::string& source) {
  std::vector<TrackPoint> points;
  std::istringstream in(text);
  std::string raw;
  int line_no = 0;
  bool seen_data = false;
  while (std::getline(in, raw)) {
    ++line_no;
    const std::string line = Trim(raw);
    if (line.empty() || line[0] == '#') continue;
    const std::vector<std::string> fields = SplitFields(line);
    const std::string where = source + ":" + std::to_string(line_no) + ": ";
    double v[4];
    bool any_number = false;
    for (size_t k = 0; k < fields.size() && k < 4; ++k) {
      double d;
      any_number |= ParseDouble(fields[k], &d);
    }
    // A first non-comment row with no number at all is a header row ("x_m,y_m,...").
    if (!seen_data && !any_number) {
      seen_data = true;
      continue;
    }
    seen_data = true;
    if (fields.size() < 4) {
      return Status::InvalidArgument(
          where + "expected 4 comma-separated fields (x_m,y_m,w_tr_right_m,w_tr_left_m), found " +
          std::to_string(fields.size()));
    }
    for (int k = 0; k < 4; ++k) {
      if (!ParseDouble(fields[k], &v[k])) {
        return Status::InvalidArgument(where + "field " + std::to_string(k + 1) + " (" +
                                       kColumnNames[k] +
                                       ") is not a number: " + QuoteInput(fields[k]));
      }
      if (!std::isfinite(v[k])) {
        return Status::InvalidArgument(where + "field " + std::to_string(k + 1) + " (" +
                                       kColumnNames[k] +
                                       ") is not finite: " + QuoteInput(fields[k]));
      }
    }
    for (int k = 0; k < 2; ++k) {
      if (std::abs(v[k]) > kMaxCoordinateM) {
        return Status::InvalidArgument(where + "field " + std::to_string(k + 1) + " (" +
                                       kColumnNames[k] + ") = " + ShowField(fields[k]) +
                                       " is beyond +-1e6 m");
      }
    }
    for (int k = 2; k < 4; ++k) {
      if (!(v[k] > 0.0)) {
        return Status::InvalidArgument(where + "field " + std::to_string(k + 1) + " (" +
                                       kColumnNames[k] + ") must be > 0 m, got " +
                                       ShowField(fields[k]));
      }
      if (v[k] > kMaxWidthM) {
        return Status::InvalidArgument(where + "field " + std::to_string(k + 1) + " (" +
                                       kColumnNames[k] + ") = " + ShowField(fields[k]) +
                                       " m is wider than 1000 m");
      }
    }
    points.push_back({v[0], v[1], v[2], v[3], line_no});
  }
  return points;
}

std::string LineRef(const TrackPoint& p) {
  return p.line > 0 ? "line " + std::to_string(p.line) : "generated point";
}

// Whittaker smoother with a third-difference penalty: argmin |q - p|^2 + lambda |D3 q|^2, with
// periodic differences on closed curves. Equivalent to a discrete quintic smoothing spline.
class Smoother {
 public:
  Smoother(int n, bool closed) : n_(n) {
    const int rows = closed ? n : n - 3;
    std::vector<Eigen::Triplet<double>> trip;
    const double coef[4] = {-1.0, 3.0, -3.0, 1.0};
    for (int r = 0; r < rows; ++r) {
      for (int k = 0; k < 4; ++k) trip.emplace_back(r, (r + k) % n, coef[k]);
    }
    Eigen::SparseMatrix<double> d(rows, n);
    d.setFromTriplets(trip.begin(), trip.end());
    dtd_ = Eigen::SparseMatrix<double>(d.transpose() * d);
    // The fill-reducing ordering is most of the cost of a factorisation and the same for every
    // lambda: computed once here, not at each step of the bisection in SmoothBounded.
    ldlt_.analyzePattern(System(1.0));
  }

  // Smooths x and y with weight lambda; false when the factorisation fails.
  bool Smooth(double lambda, const Eigen::VectorXd& x, const Eigen::VectorXd& y,
              Eigen::VectorXd* qx, Eigen::VectorXd* qy) {
    ldlt_.factorize(System(lambda));
    if (ldlt_.info() != Eigen::Success) return false;
    *qx = ldlt_.solve(x);
    *qy = ldlt_.solve(y);
    return true;
  }

 private:
  // I + lambda D'D, with the same sparsity pattern for every lambda.
  Eigen::SparseMatrix<double> System(double lambda) const {
    Eigen::SparseMatrix<double> a = lambda * dtd_;
    for (int i = 0; i < n_; ++i) a.coeffRef(i, i) += 1.0;
    return a;
  }

  int n_;
  Eigen::SparseMatrix<double> dtd_;
  Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> ldlt_;
};

// Where a message about input point `p` starts: "source:line: ", or "source: " for a generated
// point.
std::string Where(const std::string& source, const TrackPoint& p) {
  return p.line > 0 ? source + ":" + std::to_string(p.line) + ": " : source + ": ";
}

// The input polyline, validated.
struct Polyline {
  std::vector<Eigen::Vector2d> xy;  // The input points, m.
  std::vector<double> seg_len;      // From point i to i + 1 (the last to the first when closed), m.
};

// Validates the input: enough points, finite coordinates and widths within range, no repeated
// consecutive points, at most 200 km long, no self-crossing centreline.
StatusOr<Polyline> ValidatePoints(const std::vector<TrackPoint>& pts, bool closed,
                                  const std::string& source) {
  const int m = static_cast<int>(pts.size());
  if (m < kMinPoints) {
    return Status::InvalidArgument(source + ": " + std::to_string(m) +
                                   " points; a track needs at least " + std::to_string(kMinPoints));
  }
  Polyline poly;
  std::vector<Eigen::Vector2d>& xy = poly.xy;
  xy.resize(m);
  for (int i = 0; i < m; ++i) {
    const TrackPoint& p = pts[i];
    if (!std::isfinite(p.x_m) || !std::isfinite(p.y_m) || !std::isfinite(p.width_left_m) ||
        !std::isfinite(p.width_right_m)) {
      return Status::InvalidArgument(Where(source, p) + "non-finite coordinate or width");
    }
    if (!(p.width_left_m > 0) || !(p.width_right_m > 0)) {
      return Status::InvalidArgument(Where(source, p) + "widths must be > 0 m");
    }
    if (std::abs(p.x_m) > kMaxCoordinateM || std::abs(p.y_m) > kMaxCoordinateM ||
        p.width_left_m > kMaxWidthM || p.width_right_m > kMaxWidthM) {
      return Status::InvalidArgument(Where(source, p) +
                                     "coordinates beyond +-1e6 m or widths over 1000 m");
    }
    xy[i] = {p.x_m, p.y_m};
  }
  // Repeated consecutive points.
  const int segs = closed ? m : m - 1;
  poly.seg_len.resize(segs);
  for (int i = 0; i < segs; ++i) {
    const int j = (i + 1) % m;
    poly.seg_len[i] = (xy[j] - xy[i]).norm();
    if (poly.seg_len[i] < kRepeatDistanceM) {
      return Status::InvalidArgument(Where(source, pts[j]) + "repeats the point of " +
                                     LineRef(pts[i]) + " (x=" + FormatNumber(pts[i].x_m) +
                                     ", y=" + FormatNumber(pts[i].y_m) + ")");
    }
  }
  // Before the crossing check, which is the costliest step here.
  double total = 0.0;
  for (double len : poly.seg_len) total += len;
  if (total > kMaxLengthM) {
    return Status::InvalidArgument(source + ": the track is " + FormatNumber(total) +
                                   " m long; at most 200 km is supported");
  }
  // A self-crossing centreline.
  const CrossingSearch search = FindPolylineCrossing(xy, closed);
  if (search.gave_up()) {
    return Status::InvalidArgument(Where(source, pts[search.dense_segment]) +
                                   "the centreline is too dense to check for self-crossing: " +
                                   std::to_string(search.dense_count) + " of its " +
                                   std::to_string(segs) + " segments lie within one " +
                                   FormatNumber(search.cell_m) +
                                   " m square; thin out the points there");
  }
  if (const auto& cross = search.crossing) {
    auto seg = [&](int i) {
      const TrackPoint &a = pts[i], &b = pts[(i + 1) % m];
      if (a.line > 0 && b.line > 0) {
        return "between lines " + std::to_string(a.line) + " and " + std::to_string(b.line);
      }
      return "from point " + std::to_string(i) + " to " + std::to_string((i + 1) % m);
    };
    return Status::InvalidArgument(Where(source, pts[cross->first]) + "the centreline segment " +
                                   seg(cross->first) + " crosses the segment " +
                                   seg(cross->second) + " (self-crossing centreline)");
  }
  return poly;
}

// The polyline resampled at uniform arc length.
struct Resampled {
  int n = 0;                                    // Nodes.
  double spacing_m = 0.0;                       // Arc length between nodes.
  Eigen::VectorXd x, y;                         // Node positions, m.
  std::vector<double> width_left, width_right;  // Free widths at the nodes, m.
  std::vector<int> src_point;                   // Index of the input point nearest each node.
  std::vector<Eigen::Vector2d> normal;          // Unit left normals of the resampled polyline.
};

// Resamples linearly at the spacing nearest step_m that divides the length (at least 8
// intervals), carrying widths and source points along; refuses tracks shorter than 10 step_m.
StatusOr<Resampled> Resample(const std::vector<TrackPoint>& pts, const Polyline& poly, bool closed,
                             const std::string& source, double step_m) {
  const int m = static_cast<int>(pts.size());
  const std::vector<Eigen::Vector2d>& xy = poly.xy;
  const std::vector<double>& seg_len = poly.seg_len;
  const int segs = static_cast<int>(seg_len.size());
  std::vector<double> cum(segs + 1, 0.0);
  for (int i = 0; i < segs; ++i) cum[i + 1] = cum[i] + seg_len[i];
  const double total = cum[segs];  // At most kMaxLengthM (ValidatePoints).
  if (total < 10.0 * step_m) {
    return Status::InvalidArgument(
        source + ": the track is " + FormatNumber(total) +
        " m long; it needs at least 10 x step_m = " + FormatNumber(10.0 * step_m) + " m");
  }
  const int n_int = std::max(8, static_cast<int>(std::lround(total / step_m)));
  const int n = closed ? n_int : n_int + 1;
  Resampled r;
  r.n = n;
  r.spacing_m = total / n_int;
  r.x.resize(n);
  r.y.resize(n);
  r.width_left.resize(n);
  r.width_right.resize(n);
  r.src_point.resize(n);
  r.normal.resize(n);
  int seg = 0;
  for (int k = 0; k < n; ++k) {
    const double s = k * r.spacing_m;
    while (seg < segs - 1 && cum[seg + 1] < s) ++seg;
    const int j = (seg + 1) % m;
    const double f = std::clamp((s - cum[seg]) / seg_len[seg], 0.0, 1.0);
    const Eigen::Vector2d p = (1 - f) * xy[seg] + f * xy[j];
    r.x[k] = p.x();
    r.y[k] = p.y();
    r.width_left[k] = (1 - f) * pts[seg].width_left_m + f * pts[j].width_left_m;
    r.width_right[k] = (1 - f) * pts[seg].width_right_m + f * pts[j].width_right_m;
    r.src_point[k] = f < 0.5 ? seg : j;
  }
  for (int k = 0; k < n; ++k) {
    const int a = closed ? (k + n - 1) % n : std::max(k - 1, 0);
    const int b = closed ? (k + 1) % n : std::min(k + 1, n - 1);
    const Eigen::Vector2d t = Eigen::Vector2d(r.x[b] - r.x[a], r.y[b] - r.y[a]).normalized();
    r.normal[k] = {-t.y(), t.x()};
  }
  return r;
}

// The smoothed centreline and what the smoothing did.
struct Smoothed {
  Eigen::VectorXd x, y;       // Node positions, m.
  double shift_m = 0.0;       // Largest displacement of a node, m.
  double wavelength_m = 0.0;  // The wavelength the smoother used, m.
};

// Bounded smoothing: the requested wavelength (from the options and the median input spacing
// `seg_len`), weakened (bisection on log lambda) until the centreline moves at most
// max_smoothing_shift_m.
StatusOr<Smoothed> SmoothBounded(const Resampled& r, const std::vector<double>& seg_len,
                                 bool closed, const std::string& source,
                                 const TrackOptions& options) {
  const int n = r.n;
  const Eigen::VectorXd &rx = r.x, &ry = r.y;
  const int segs = static_cast<int>(seg_len.size());
  std::vector<double> sorted_len = seg_len;
  std::nth_element(sorted_len.begin(), sorted_len.begin() + segs / 2, sorted_len.end());
  const double median_spacing = sorted_len[segs / 2];
  double wavelength =
      std::max(options.smoothing_length_m, options.smoothing_spacing_factor * median_spacing);
  auto lambda_of = [&](double wl_m) { return std::pow(wl_m / (2 * kPi * r.spacing_m), 6.0); };
  Smoother smoother(n, closed);
  Smoothed q;
  q.x = rx;
  q.y = ry;
  double shift = 0.0;
  auto max_shift = [&](const Eigen::VectorXd& ax, const Eigen::VectorXd& ay) {
    double worst = 0.0;
    for (int k = 0; k < n; ++k) worst = std::max(worst, std::hypot(ax[k] - rx[k], ay[k] - ry[k]));
    return worst;
  };
  if (wavelength > 0.0) {
    Eigen::VectorXd tx, ty;
    if (!smoother.Smooth(lambda_of(wavelength), rx, ry, &tx, &ty)) {
      return Status::Internal(source + ": smoothing factorisation failed");
    }
    shift = max_shift(tx, ty);
    if (shift <= options.max_smoothing_shift_m) {
      q.x = tx;
      q.y = ty;
    } else {
      double lo = 0.0, hi = wavelength;  // Wavelengths: lo satisfies the bound, hi does not.
      for (int it = 0; it < 30 && hi - lo > 1e-3 * hi; ++it) {
        const double mid = 0.5 * (lo + hi);
        if (!smoother.Smooth(lambda_of(mid), rx, ry, &tx, &ty)) {
          return Status::Internal(source + ": smoothing factorisation failed");
        }
        if (max_shift(tx, ty) <= options.max_smoothing_shift_m) {
          lo = mid;
          q.x = tx;
          q.y = ty;
        } else {
          hi = mid;
        }
      }
      wavelength = lo;
      if (lo == 0.0) {
        q.x = rx;
        q.y = ry;
      }
      shift = max_shift(q.x, q.y);
    }
  } else {
    wavelength = 0.0;
  }
  q.shift_m = shift;
  q.wavelength_m = wavelength;
  return q;
}

// Keeps the boundaries where they were: moves the smoothing's lateral shift of each node from
// one side's width to the other's. Returns the smoothed nodes as points.
std::vector<Eigen::Vector2d> CorrectWidthsForShift(const Smoothed& q, Resampled* r) {
  std::vector<Eigen::Vector2d> smoothed(r->n);
  for (int k = 0; k < r->n; ++k) {
    smoothed[k] = {q.x[k], q.y[k]};
    const double lateral = (smoothed[k] - Eigen::Vector2d(r->x[k], r->y[k])).dot(r->normal[k]);
    r->width_left[k] -= lateral;
    r->width_right[k] += lateral;
  }
  return smoothed;
}

// Free widths at the nodes of the final spline, and the input point nearest each node.
struct NodeWidths {
  std::vector<double> left, right;  // m.
  std::vector<int> point;           // Index into the input points.
};

// Interpolates the resampled widths at each of the spline's `nn` nodes, whose fractional index
// into the resampled nodes is `src`.
NodeWidths WidthsAtNodes(const Resampled& r, const std::vector<double>& src, int nn, bool closed) {
  const int n = r.n;
  NodeWidths w;
  w.left.resize(nn);
  w.right.resize(nn);
  w.point.resize(nn);
  for (int i = 0; i < nn; ++i) {
    const double u = src[i];
    int a = static_cast<int>(std::floor(u));
    const double f = u - a;
    a = std::clamp(a, 0, n - 1);
    const int b = closed ? (a + 1) % n : std::min(a + 1, n - 1);
    w.left[i] = (1 - f) * r.width_left[a] + f * r.width_left[b];
    w.right[i] = (1 - f) * r.width_right[a] + f * r.width_right[b];
    w.point[i] = r.src_point[f < 0.5 ? a : b];
  }
  return w;
}

// Final checks: widths still positive after the shift correction, no boundary folding over on
// the inside of a corner, and no boundaries crossing each other (or themselves) anywhere.
Status CheckBoundaries(const Path& path, const NodeWidths& w, const std::vector<TrackPoint>& pts,
                       bool closed, const std::string& source) {
  const int nn = path.num_nodes();
  auto near = [&](int node) {
    const TrackPoint& p = pts[w.point[node]];
    std::string at = " (s = " + FormatNumber(path.node_s(node)) + " m";
    if (p.line > 0) at += ", near line " + std::to_string(p.line);
    return at + ")";
  };
  for (int i = 0; i < nn; ++i) {
    const double kappa = path.Curvature(path.node_s(i));
    if (!(w.left[i] > 0.0) || !(w.right[i] > 0.0)) {
      return Status::InvalidArgument(source + ": after smoothing the centreline leaves the track" +
                                     near(i) + ": widths left " + FormatNumber(w.left[i]) +
                                     " m, right " + FormatNumber(w.right[i]) + " m");
    }
    if (kappa * w.left[i] >= 1.0 || -kappa * w.right[i] >= 1.0) {
      const bool left = kappa > 0;
      return Status::InvalidArgument(
          source + ": after smoothing the " + (left ? "left" : "right") + " boundary folds over" +
          near(i) + ": corner radius " + FormatNumber(1.0 / std::abs(kappa)) +
          " m is smaller than the " + (left ? "left" : "right") + " width " +
          FormatNumber(left ? w.left[i] : w.right[i]) +
          " m; round the corner in the file, or smooth more (TrackOptions.smoothing_length_m, "
          "max_smoothing_shift_m)");
    }
  }
  std::vector<Eigen::Vector2d> left(nn), right(nn);
  for (int i = 0; i < nn; ++i) {
    left[i] = path.FromFrenet(path.node_s(i), w.left[i]);
    right[i] = path.FromFrenet(path.node_s(i), -w.right[i]);
  }
  const CrossingSearch search = FindBoundaryCrossing(left, right, closed);
  if (search.gave_up()) {
    return Status::InvalidArgument(
        source + ": after smoothing the track boundaries are too dense to check for crossings" +
        near(search.dense_segment) + ": " + std::to_string(search.dense_count) +
        " boundary segments lie within one " + FormatNumber(search.cell_m) +
        " m square; parts of the track lie closer together than its nodes are spaced");
  }
  if (const auto& cross = search.crossing) {
    return Status::InvalidArgument(source + ": after smoothing the track boundaries cross" +
                                   near(cross->first) + " and" + near(cross->second));
  }
  return Status::Ok();
}

}  // namespace

Status TrackOptions::IsValid() const {
  auto bad = [](const char* field, double v, const char* range) {
    return Status::InvalidArgument(std::string("TrackOptions.") + field + " = " + FormatNumber(v) +
                                   " is out of range " + range);
  };
  if (!(step_m >= 0.05 && step_m <= 50.0)) return bad("step_m", step_m, "[0.05, 50] m");
  if (!(smoothing_length_m >= 0.0 && smoothing_length_m <= 1000.0)) {
    return bad("smoothing_length_m", smoothing_length_m, "[0, 1000] m");
  }
  if (!(smoothing_spacing_factor >= 0.0 && smoothing_spacing_factor <= 20.0)) {
    return bad("smoothing_spacing_factor", smoothing_spacing_factor, "[0, 20]");
  }
  if (!(max_smoothing_shift_m >= 0.0 && max_smoothing_shift_m <= 50.0)) {
    return bad("max_smoothing_shift_m", max_smoothing_shift_m, "[0, 50] m");
  }
  return Status::Ok();
}

StatusOr<Track> Track::LoadCsvFile(const std::string& path, const TrackOptions& options) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return Status::NotFound(path + ": cannot open track file");
  std::stringstream buf;
  buf << in.rdbuf();
  std::string name = path;
  const auto slash = name.find_last_of('/');
  if (slash != std::string::npos) name = name.substr(slash + 1);
  const auto dot = name.find_last_of('.');
  if (dot != std::string::npos && dot > 0) name = name.substr(0, dot);
  return FromCsvText(buf.str(), path, name, options);
}

StatusOr<Track> Track::FromCsvText(const std::string& text, const std::string& source,
                                   const std::string& name, const TrackOptions& options) {
  StatusOr<std::vector<TrackPoint>> points = ParseCsv(text, source);
  if (!points.ok()) return points.status();
  std::vector<TrackPoint>& pts = *points;
  if (static_cast<int>(pts.size()) < kMinPoints) {
    return Status::InvalidArgument(source + ": " + std::to_string(pts.size()) +
                                   " points; a track needs at least " + std::to_string(kMinPoints));
  }
  // A last point that repeats the first marks a closed track explicitly.
  bool explicit_close = false;
  if (std::hypot(pts.back().x_m - pts.front().x_m, pts.back().y_m - pts.front().y_m) <
      kRepeatDistanceM) {
    explicit_close = true;
    pts.pop_back();
  }
  double longest = 0.0;
  for (size_t i = 1; i < pts.size(); ++i) {
    longest =
        std::max(longest, std::hypot(pts[i].x_m - pts[i - 1].x_m, pts[i].y_m - pts[i - 1].y_m));
  }
  const double gap = std::hypot(pts.back().x_m - pts.front().x_m, pts.back().y_m - pts.front().y_m);
  bool closed;
  switch (options.closure) {
    case TrackOptions::Closure::kClosed:
      closed = true;
      break;
    case TrackOptions::Closure::kOpen:
      closed = false;
      break;
    default:
      closed = explicit_close || gap <= 2.0 * longest;
  }
  return FromPoints(pts, closed, source, name, options);
}

StatusOr<Track> Track::FromPoints(const std::vector<TrackPoint>& pts, bool closed,
                                  const std::string& source, const std::string& name,
                                  const TrackOptions& options) {
  if (Status s = options.IsValid(); !s.ok()) return s;
  StatusOr<Polyline> poly = ValidatePoints(pts, closed, source);
  if (!poly.ok()) return poly.status();
  StatusOr<Resampled> resampled = Resample(pts, *poly, closed, source, options.step_m);
  if (!resampled.ok()) return resampled.status();
  StatusOr<Smoothed> smoothed = SmoothBounded(*resampled, poly->seg_len, closed, source, options);
  if (!smoothed.ok()) return smoothed.status();
  const std::vector<Eigen::Vector2d> centre = CorrectWidthsForShift(*smoothed, &*resampled);
  std::vector<double> src;
  StatusOr<Path> path = Path::FromPoints(centre, closed, options.step_m, &src);
  if (!path.ok()) return Status::InvalidArgument(source + ": " + path.status().message());
  NodeWidths widths = WidthsAtNodes(*resampled, src, path->num_nodes(), closed);
  if (Status s = CheckBoundaries(*path, widths, pts, closed, source); !s.ok()) return s;

  Track track;
  track.name_ = name;
  track.source_ = source;
  track.path_ = std::move(*path);
  track.width_left_ = std::move(widths.left);
  track.width_right_ = std::move(widths.right);
  track.diag_.input_points = static_cast<int>(pts.size());
  track.diag_.max_smoothing_shift_m = smoothed->shift_m;
  track.diag_.smoothing_length_m = smoothed->wavelength_m;
  track.diag_.max_arc_length_error = track.path_.MaxArcLengthError();
  return track;
}

double Track::Interp(const std::vector<double>& v, double s) const {
  s = path_.WrapS(s);
  const double h = path_.node_spacing_m();
  const int n = path_.num_nodes();
  int i = std::clamp(static_cast<int>(s / h), 0, n - 1);
  const double f = s / h - i;
  const int j = closed() ? (i + 1) % n : std::min(i + 1, n - 1);
  return (1 - f) * v[i] + f * v[j];
}

double Track::WidthLeft(double s) const { return Interp(width_left_, s); }
double Track::WidthRight(double s) const { return Interp(width_right_, s); }

double Track::MinTotalWidth() const {
  double w = std::numeric_limits<double>::infinity();
  for (size_t i = 0; i < width_left_.size(); ++i) w = std::min(w, width_left_[i] + width_right_[i]);
  return w;
}

double Track::MaxTotalWidth() const {
  double w = 0.0;
  for (size_t i = 0; i < width_left_.size(); ++i) w = std::max(w, width_left_[i] + width_right_[i]);
  return w;
}

double Track::MaxAbsCurvature() const {
  double k = 0.0;
  for (int i = 0; i < path_.num_nodes(); ++i) {
    k = std::max(k, std::abs(path_.Curvature(path_.node_s(i))));
  }
  return k;
}

FrenetPose Track::ToFrenet(const Eigen::Vector2d& p, double heading, double hint_s) const {
  const FrenetPoint f = path_.Project(p, hint_s);
  return {f.s_m, f.l_m, WrapAngle(heading - path_.Heading(f.s_m))};
}

bool Track::Contains(const Eigen::Vector2d& p, double hint_s) const {
  const FrenetPoint f = path_.Project(p, hint_s);
  if (!closed() && (f.s_m <= 0.0 || f.s_m >= length_m())) {
    // Beyond the ends of an open track the foot is clamped; inside only if it projects onto it.
    if ((path_.FromFrenet(f.s_m, f.l_m) - p).norm() > 1e-6) return false;
  }
  return f.l_m <= WidthLeft(f.s_m) && -f.l_m <= WidthRight(f.s_m);
}

}  // namespace driftlab
