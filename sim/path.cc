#include "sim/path.h"

#include <algorithm>
#include <cmath>
#include <sstream>

#include "base/angles.h"

namespace driftlab {
namespace {

// Solves the tridiagonal system with constant sub/super diagonal `off` and diagonal `diag`:
// off*m[i-1] + diag*m[i] + off*m[i+1] = rhs[i]. Cyclic when `cyclic` (Sherman-Morrison).
std::vector<double> SolveConstantTridiagonal(double off, double diag, std::vector<double> rhs,
                                             bool cyclic) {
  const int n = static_cast<int>(rhs.size());
  auto thomas = [&](std::vector<double> d, double first_diag, double last_diag) {
    std::vector<double> c(n), x(n);
    double b = first_diag;
    c[0] = off / b;
    d[0] /= b;
    for (int i = 1; i < n; ++i) {
      b = (i == n - 1 ? last_diag : diag) - off * c[i - 1];
      c[i] = off / b;
      d[i] = (d[i] - off * d[i - 1]) / b;
    }
    x[n - 1] = d[n - 1];
    for (int i = n - 2; i >= 0; --i) x[i] = d[i] - c[i] * x[i + 1];
    return x;
  };
  if (!cyclic) return thomas(std::move(rhs), diag, diag);
  // Cyclic: A = B + u v^T with u = (gamma, 0.., off), v = (1, 0.., off/gamma).
  const double gamma = -diag;
  std::vector<double> u(n, 0.0);
  u[0] = gamma;
  u[n - 1] = off;
  const double first = diag - gamma, last = diag - off * off / gamma;
  std::vector<double> y = thomas(std::move(rhs), first, last);
  std::vector<double> z = thomas(u, first, last);
  const double fact = (y[0] + off * y[n - 1] / gamma) / (1.0 + z[0] + off * z[n - 1] / gamma);
  for (int i = 0; i < n; ++i) y[i] -= fact * z[i];
  return y;
}

// Cubic-spline moments (second derivatives) for values on a uniform grid of spacing h.
std::vector<double> SplineMoments(const std::vector<double>& v, double h, bool closed) {
  const int n = static_cast<int>(v.size());
  const double k = 6.0 / (h * h);
  if (closed) {
    std::vector<double> rhs(n);
    for (int i = 0; i < n; ++i) rhs[i] = k * (v[(i + 1) % n] - 2 * v[i] + v[(i + n - 1) % n]);
    return SolveConstantTridiagonal(1.0, 4.0, std::move(rhs), /*cyclic=*/true);
  }
  // Natural spline: zero moments at both ends.
  std::vector<double> m(n, 0.0);
  if (n > 2) {
    std::vector<double> rhs(n - 2);
    for (int i = 1; i < n - 1; ++i) rhs[i - 1] = k * (v[i + 1] - 2 * v[i] + v[i - 1]);
    std::vector<double> inner = SolveConstantTridiagonal(1.0, 4.0, std::move(rhs), false);
    std::copy(inner.begin(), inner.end(), m.begin() + 1);
  }
  return m;
}

// Five-point Gauss-Legendre nodes and weights on [-1, 1].
constexpr double kGaussX[5] = {-0.9061798459386640, -0.5384693101056831, 0.0, 0.5384693101056831,
                               0.9061798459386640};
constexpr double kGaussW[5] = {0.2369268850561891, 0.4786286704993665, 0.5688888888888889,
                               0.4786286704993665, 0.2369268850561891};

}  // namespace

void Path::BuildSpline(const std::vector<double>& x, const std::vector<double>& y) {
  node_x_ = x;
  node_y_ = y;
  mx_ = SplineMoments(x, h_, closed_);
  my_ = SplineMoments(y, h_, closed_);
  const int n = num_nodes();
  node_heading_.assign(n, 0.0);
  for (int i = 0; i < n; ++i) {
    Eigen::Vector2d p, dp, ddp;
    if (i < num_intervals()) {
      EvalInterval(i, 0.0, &p, &dp, &ddp);
    } else {
      EvalInterval(i - 1, h_, &p, &dp, &ddp);
    }
    const double raw = std::atan2(dp.y(), dp.x());
    node_heading_[i] = i == 0 ? raw : node_heading_[i - 1] + WrapAngle(raw - node_heading_[i - 1]);
  }
}

void Path::EvalInterval(int i, double t, Eigen::Vector2d* p, Eigen::Vector2d* dp,
                        Eigen::Vector2d* ddp) const {
  const int j = (i + 1) % num_nodes();
  const double h = h_, u = h - t;
  const double cx_i = node_x_[i] / h - mx_[i] * h / 6, cx_j = node_x_[j] / h - mx_[j] * h / 6;
  const double cy_i = node_y_[i] / h - my_[i] * h / 6, cy_j = node_y_[j] / h - my_[j] * h / 6;
  const double u3 = u * u * u / (6 * h), t3 = t * t * t / (6 * h);
  *p = {mx_[i] * u3 + mx_[j] * t3 + cx_i * u + cx_j * t,
        my_[i] * u3 + my_[j] * t3 + cy_i * u + cy_j * t};
  const double u2 = u * u / (2 * h), t2 = t * t / (2 * h);
  *dp = {-mx_[i] * u2 + mx_[j] * t2 - cx_i + cx_j, -my_[i] * u2 + my_[j] * t2 - cy_i + cy_j};
  *ddp = {(mx_[i] * u + mx_[j] * t) / h, (my_[i] * u + my_[j] * t) / h};
}

StatusOr<Path> Path::FromPoints(const std::vector<Eigen::Vector2d>& points, bool closed,
                                double step_m, std::vector<double>* source_index) {
  const int m = static_cast<int>(points.size());
  if (m < 4) {
    return Status::InvalidArgument("a path needs at least 4 points, got " + std::to_string(m));
  }
  if (!(step_m > 0.0) || !std::isfinite(step_m)) {
    return Status::InvalidArgument("path step must be a positive number of metres");
  }
  const int segs = closed ? m : m - 1;
  double chord = 0.0;
  for (int k = 0; k < segs; ++k) {
    const double d = (points[(k + 1) % m] - points[k]).norm();
    if (!(d > 1e-9)) {
      return Status::InvalidArgument("path points " + std::to_string(k) + " and " +
                                     std::to_string((k + 1) % m) + " coincide");
    }
    chord += d;
  }
  if (!std::isfinite(chord) || chord / step_m > 1e7) {
    return Status::InvalidArgument("path is too long for its step: " + std::to_string(chord) +
                                   " m at " + std::to_string(step_m) + " m (at most 1e7 nodes)");
  }

  // Pass 0: spline with a uniform parameter over the input points (spacing = mean chord).
  Path path;
  path.closed_ = closed;
  path.h_ = chord / segs;
  std::vector<double> x(m), y(m), src(m);
  for (int k = 0; k < m; ++k) {
    x[k] = points[k].x();
    y[k] = points[k].y();
    src[k] = k;
  }
  path.BuildSpline(x, y);

  // Two passes of arc-length re-parameterisation; each resamples the current spline at uniform
  // arc length and refits. The second pass removes what the first left of |dp/ds| - 1.
  for (int pass = 0; pass < 2; ++pass) {
    const int intervals = path.num_intervals();
    std::vector<double> cum(intervals + 1, 0.0);
    auto speed = [&](int i, double t) {
      Eigen::Vector2d p, dp, ddp;
      path.EvalInterval(i, t, &p, &dp, &ddp);
      return dp.norm();
    };
    auto arc = [&](int i, double t) {  // Arc length from the interval start to t.
      double sum = 0.0;
      for (int g = 0; g < 5; ++g) sum += kGaussW[g] * speed(i, 0.5 * t * (kGaussX[g] + 1.0));
      return 0.5 * t * sum;
    };
    for (int i = 0; i < intervals; ++i) cum[i + 1] = cum[i] + arc(i, path.h_);
    const double length = cum[intervals];
    const int n_int = std::max(closed ? 4 : 3, static_cast<int>(std::lround(length / step_m)));
    const int n_nodes = closed ? n_int : n_int + 1;
    const double h = length / n_int;
    std::vector<double> nx(n_nodes), ny(n_nodes), nsrc(n_nodes);
    int i = 0;
    for (int k = 0; k < n_nodes; ++k) {
      const double target = k * h;
      while (i < intervals - 1 && cum[i + 1] < target) ++i;
      // Newton on the arc length within interval i.
      double t = path.h_ * std::clamp((target - cum[i]) / (cum[i + 1] - cum[i]), 0.0, 1.0);
      for (int it = 0; it < 6; ++it) {
        const double err = cum[i] + arc(i, t) - target;
        t = std::clamp(t - err / std::max(speed(i, t), 1e-12), 0.0, path.h_);
        if (std::abs(err) < 1e-10) break;
      }
      Eigen::Vector2d p, dp, ddp;
      path.EvalInterval(i, t, &p, &dp, &ddp);
      nx[k] = p.x();
      ny[k] = p.y();
      const double f = t / path.h_;
      const int j = (i + 1) % path.num_nodes();
      double src_j = src[j];
      if (closed && j == 0) src_j = m;  // Continue past the last input point.
      nsrc[k] = src[i] + f * (src_j - src[i]);
    }
    path.h_ = h;
    path.length_m_ = length;
    path.BuildSpline(nx, ny);
    src = std::move(nsrc);
  }
  if (source_index) *source_index = src;
  return path;
}

double Path::WrapS(double s) const {
  if (closed_) {
    s = std::fmod(s, length_m_);
    if (s < 0) s += length_m_;
    if (s >= length_m_) s = 0.0;
    return s;
  }
  return std::clamp(s, 0.0, length_m_);
}

double Path::DeltaS(double a, double b) const {
  double d = b - a;
  if (closed_) {
    d = std::fmod(d, length_m_);
    if (d > 0.5 * length_m_) d -= length_m_;
    if (d <= -0.5 * length_m_) d += length_m_;
  }
  return d;
}

void Path::Locate(double s, int* interval, double* t) const {
  s = WrapS(s);
  int i = static_cast<int>(s / h_);
  i = std::clamp(i, 0, num_intervals() - 1);
  *interval = i;
  *t = std::clamp(s - i * h_, 0.0, h_);
}

PathPose Path::Evaluate(double s) const {
  int i;
  double t;
  Locate(s, &i, &t);
  Eigen::Vector2d p, dp, ddp;
  EvalInterval(i, t, &p, &dp, &ddp);
  PathPose pose;
  pose.position_m = p;
  const double raw = std::atan2(dp.y(), dp.x());
  pose.heading_rad = node_heading_[i] + WrapAngle(raw - node_heading_[i]);
  const double sp = dp.norm();
  pose.curvature_1pm = (dp.x() * ddp.y() - dp.y() * ddp.x()) / (sp * sp * sp);
  return pose;
}

Eigen::Vector2d Path::Position(double s) const {
  int i;
  double t;
  Locate(s, &i, &t);
  Eigen::Vector2d p, dp, ddp;
  EvalInterval(i, t, &p, &dp, &ddp);
  return p;
}

Eigen::Vector2d Path::FromFrenet(double s, double l) const {
  int i;
  double t;
  Locate(s, &i, &t);
  Eigen::Vector2d p, dp, ddp;
  EvalInterval(i, t, &p, &dp, &ddp);
  const Eigen::Vector2d tangent = dp.normalized();
  return p + l * Eigen::Vector2d(-tangent.y(), tangent.x());
}

int Path::NearestNode(const Eigen::Vector2d& p) const {
  int best = 0;
  double best_d2 = std::numeric_limits<double>::infinity();
  const int n = num_nodes();
  for (int i = 0; i < n; ++i) {
    const double dx = node_x_[i] - p.x(), dy = node_y_[i] - p.y();
    const double d2 = dx * dx + dy * dy;
    if (d2 < best_d2) {
      best_d2 = d2;
      best = i;
    }
  }
  return best;
}

FrenetPoint Path::ProjectFrom(const Eigen::Vector2d& p, int i, bool* converged) const {
  const int n = num_nodes(), intervals = num_intervals();
  auto ahead_of_node = [&](int k) {  // (p - P_k) . T_k
    const double c = std::cos(node_heading_[k]), s = std::sin(node_heading_[k]);
    return (p.x() - node_x_[k]) * c + (p.y() - node_y_[k]) * s;
  };
  i = std::clamp(i, 0, intervals - 1);
  // Walk interval by interval until the foot lies between the interval's end nodes.
  int direction = 0;
  for (int steps = 0; steps < n; ++steps) {
    const int j = (i + 1) % n;
    if (ahead_of_node(j) > 0 && (closed_ || i < intervals - 1)) {
      if (direction < 0) break;
      direction = 1;
      i = closed_ ? j : i + 1;
    } else if (ahead_of_node(i) < 0 && (closed_ || i > 0)) {
      if (direction > 0) break;
      direction = -1;
      i = closed_ ? (i + n - 1) % n : i - 1;
    } else {
      break;
    }
  }
  // Newton on g(t) = (c(t) - p) . c'(t) within the interval.
  double t = std::clamp(ahead_of_node(i), 0.0, h_);
  Eigen::Vector2d c, dc, ddc;
  for (int it = 0; it < 8; ++it) {
    EvalInterval(i, t, &c, &dc, &ddc);
    const Eigen::Vector2d r = c - p;
    const double g = r.dot(dc);
    const double dg = dc.squaredNorm() + r.dot(ddc);
    const double step = dg > 1e-12 ? g / dg : g;
    const double t_new = std::clamp(t - step, 0.0, h_);
    if (std::abs(t_new - t) < 1e-12) {
      t = t_new;
      break;
    }
    t = t_new;
  }
  EvalInterval(i, t, &c, &dc, &ddc);
  const Eigen::Vector2d r = p - c;
  if (converged) {
    // A true foot point: p - c(s) is normal to the tangent, or the foot is an open path's end.
    const bool at_end = !closed_ && ((i == 0 && t == 0.0) || (i == intervals - 1 && t == h_));
    *converged = at_end || std::abs(r.dot(dc)) <= 1e-9 * (1.0 + r.norm());
  }
  FrenetPoint f;
  // An open path's end node is s = length exactly: (intervals - 1) * h + h can round below it.
  f.s_m = !closed_ && i == intervals - 1 && t == h_ ? length_m_ : WrapS(i * h_ + t);
  const double cross = dc.x() * r.y() - dc.y() * r.x();
  f.l_m = cross / dc.norm();
  return f;
}

FrenetPoint Path::Project(const Eigen::Vector2d& p, double hint_s) const {
  if (std::isfinite(hint_s)) {
    int i;
    double t;
    Locate(hint_s, &i, &t);
    bool converged = false;
    const FrenetPoint f = ProjectFrom(p, i, &converged);
    if (converged && std::abs(f.l_m) < kHintFallbackDistanceM) return f;
  }
  const int node = NearestNode(p);
  return ProjectFrom(p, closed_ ? node : std::min(node, num_intervals() - 1), nullptr);
}

double Path::MaxArcLengthError() const {
  double worst = 0.0;
  for (int i = 0; i < num_intervals(); ++i) {
    for (double f : {0.0, 0.5}) {
      Eigen::Vector2d p, dp, ddp;
      EvalInterval(i, f * h_, &p, &dp, &ddp);
      worst = std::max(worst, std::abs(dp.norm() - 1.0));
    }
  }
  return worst;
}

}  // namespace driftlab
