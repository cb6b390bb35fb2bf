#include "sim/reference.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <sstream>

#include "base/angles.h"

namespace driftlab {

std::vector<double> QuasiSteadySpeedProfile(const std::vector<double>& kappa, double ds,
                                            bool closed, const SpeedProfileOptions& o) {
  const int n = static_cast<int>(kappa.size());
  const double grip = o.mu * o.gravity_mps2;
  std::vector<double> v(n);
  for (int i = 0; i < n; ++i) {
    const double k = std::abs(kappa[i]);
    v[i] = std::min(o.max_speed_mps, k > 1e-9 ? std::sqrt(grip / k) : o.max_speed_mps);
  }
  // Longitudinal acceleration left inside the friction circle at speed u on curvature k.
  auto available = [&](double u, double k, double limit) {
    const double lat = u * u * std::abs(k);
    return std::min(limit, std::sqrt(std::max(0.0, grip * grip - lat * lat)));
  };
  // Start both passes at the slowest point of the lateral limit: there the speed is exact.
  const int start = closed ? static_cast<int>(std::min_element(v.begin(), v.end()) - v.begin()) : 0;
  const int steps = closed ? n : n - 1;
  for (int k = 0; k < steps; ++k) {  // Forward: acceleration limit.
    const int i = (start + k) % n, j = (i + 1) % n;
    const double a = available(v[i], kappa[i], o.max_accel_mps2);
    v[j] = std::min(v[j], std::sqrt(v[i] * v[i] + 2 * a * ds));
  }
  const int back_start = closed ? start : n - 1;
  for (int k = 0; k < steps; ++k) {  // Backward: braking limit.
    const int j = ((back_start - k) % n + n) % n, i = (j - 1 + n) % n;
    const double d = available(v[j], kappa[j], o.max_decel_mps2);
    v[i] = std::min(v[i], std::sqrt(v[j] * v[j] + 2 * d * ds));
  }
  for (double& x : v) x = std::max(x, o.min_speed_mps);
  return v;
}

StatusOr<Reference> Reference::FromPoints(const std::vector<ReferencePoint>& pts, bool closed,
                                          double lap_time_s, const std::string& name) {
  const int m = static_cast<int>(pts.size());
  if (m < 4) {
    return Status::InvalidArgument("reference '" + name + "' needs at least 4 points, got " +
                                   std::to_string(m));
  }
  std::vector<Eigen::Vector2d> xy(m);
  double chord = 0.0;
  for (int i = 0; i < m; ++i) {
    const ReferencePoint& p = pts[i];
    for (double v : {p.x_m, p.y_m, p.yaw_rad, p.speed_mps, p.sideslip_rad, p.yaw_rate_radps,
                     p.time_s, p.steer_rad, p.slip_ratio}) {
      if (!std::isfinite(v)) {
        return Status::InvalidArgument("reference '" + name + "' point " + std::to_string(i) +
                                       " has a non-finite value");
      }
    }
    if (!(p.speed_mps > 0)) {
      return Status::InvalidArgument("reference '" + name + "' point " + std::to_string(i) +
                                     " has speed " + std::to_string(p.speed_mps) +
                                     " m/s; must be > 0");
    }
    if (i > 0 && !(p.time_s > pts[i - 1].time_s)) {
      return Status::InvalidArgument("reference '" + name + "' time is not increasing at point " +
                                     std::to_string(i));
    }
    xy[i] = {p.x_m, p.y_m};
    if (i > 0) chord += (xy[i] - xy[i - 1]).norm();
  }
  double total = closed ? lap_time_s : (lap_time_s > 0 ? lap_time_s : pts.back().time_s);
  if (closed && !(total > pts.back().time_s)) {
    return Status::InvalidArgument("reference '" + name +
                                   "': the lap time must exceed the last point's time");
  }
  std::vector<double> src;
  StatusOr<Path> path = Path::FromPoints(xy, closed, chord / (m - 1), &src);
  if (!path.ok())
    return Status::InvalidArgument("reference '" + name + "': " + path.status().message());

  Reference ref;
  ref.name_ = name;
  ref.path_ = std::move(*path);
  ref.total_time_s_ = total - pts.front().time_s;
  // Unwrapped yaw along the input, plus the closing values for a closed reference.
  std::vector<double> yaw(m + 1), time(m + 1);
  yaw[0] = pts[0].yaw_rad;
  for (int i = 1; i < m; ++i) yaw[i] = yaw[i - 1] + WrapAngle(pts[i].yaw_rad - yaw[i - 1]);
  yaw[m] = yaw[m - 1] + WrapAngle(pts[0].yaw_rad - yaw[m - 1]);
  for (int i = 0; i < m; ++i) time[i] = pts[i].time_s - pts[0].time_s;
  time[m] = ref.total_time_s_;
  const int nn = ref.path_.num_nodes();
  for (std::vector<double>* v : {&ref.yaw_, &ref.speed_, &ref.sideslip_, &ref.yaw_rate_, &ref.time_,
                                 &ref.steer_, &ref.slip_ratio_}) {
    v->resize(nn);
  }
  for (int k = 0; k < nn; ++k) {
    const double u = std::clamp(src[k], 0.0, static_cast<double>(closed ? m : m - 1));
    int a = std::min(static_cast<int>(std::floor(u)), closed ? m - 1 : m - 2);
    const double f = u - a;
    const int b = a + 1;                // Index into yaw/time (m = closing node).
    const int bp = closed ? b % m : b;  // Index into pts.
    auto lerp = [&](double x0, double x1) { return (1 - f) * x0 + f * x1; };
    ref.yaw_[k] = lerp(yaw[a], yaw[b]);
    ref.time_[k] = lerp(time[a], time[b]);
    ref.speed_[k] = lerp(pts[a].speed_mps, pts[bp].speed_mps);
    ref.sideslip_[k] = lerp(pts[a].sideslip_rad, pts[bp].sideslip_rad);
    ref.yaw_rate_[k] = lerp(pts[a].yaw_rate_radps, pts[bp].yaw_rate_radps);
    ref.steer_[k] = lerp(pts[a].steer_rad, pts[bp].steer_rad);
    ref.slip_ratio_[k] = lerp(pts[a].slip_ratio, pts[bp].slip_ratio);
  }
  return ref;
}

StatusOr<Reference> Reference::Centreline(const Track& track, const SpeedProfileOptions& options) {
  const Path& c = track.centreline();
  const int n = c.num_nodes();
  std::vector<double> kappa(n);
  for (int i = 0; i < n; ++i) kappa[i] = c.Curvature(c.node_s(i));
  const std::vector<double> v =
      QuasiSteadySpeedProfile(kappa, c.node_spacing_m(), c.closed(), options);
  std::vector<ReferencePoint> pts(n);
  double t = 0.0;
  for (int i = 0; i < n; ++i) {
    if (i > 0) t += 2 * c.node_spacing_m() / (v[i - 1] + v[i]);
    const Eigen::Vector2d p = c.node_position(i);
    pts[i] = {p.x(), p.y(), c.node_heading(i), v[i], 0.0, v[i] * kappa[i], t};
  }
  const double lap = c.closed() ? t + 2 * c.node_spacing_m() / (v[n - 1] + v[0]) : t;
  return FromPoints(pts, c.closed(), lap, track.name() + ":centreline");
}

PlanSurface PlanSurfaceFromSummary(const std::string& summary_json) {
  // The summary is one JSON object; its vehicle's "surface" and "mu" are the only such keys.
  PlanSurface out;
  const std::string name_key = "\"surface\":\"", mu_key = "\"mu\":";
  const size_t name_at = summary_json.find(name_key);
  if (name_at != std::string::npos) {
    const size_t from = name_at + name_key.size();
    out.name = summary_json.substr(from, summary_json.find('"', from) - from);
  }
  const size_t mu_at = summary_json.find(mu_key);
  if (mu_at != std::string::npos) {
    out.mu = std::strtod(summary_json.c_str() + mu_at + mu_key.size(), nullptr);
  }
  return out;
}

StatusOr<Reference> Reference::LoadPlanCsv(const std::string& path) {
  std::ifstream in(path);
  if (!in) return Status::NotFound(path + ": cannot open plan file");
  std::string line;
  int line_no = 0;
  bool closed = true, have_header = false;
  double lap_time = 0.0;
  std::string name = path;
  PlanSurface surface;
  std::vector<ReferencePoint> pts;
  while (std::getline(in, line)) {
    ++line_no;
    if (line.empty()) continue;
    if (line[0] == '#') {
      const std::string tag = "# driftlab plan: track ";
      if (line.rfind(tag, 0) == 0) {
        have_header = true;
        const std::string rest = line.substr(tag.size());
        const auto comma = rest.find(',');
        name = rest.substr(0, comma);
        closed = rest.find(", closed,") != std::string::npos;
        const auto lt = rest.find("lap time ");
        if (lt != std::string::npos) lap_time = std::strtod(rest.c_str() + lt + 9, nullptr);
      }
      if (line.rfind("# summary: ", 0) == 0) surface = PlanSurfaceFromSummary(line);
      continue;
    }
    std::vector<double> v;
    std::istringstream fields(line);
    std::string f;
    while (std::getline(fields, f, ',')) {
      char* end = nullptr;
      const double d = std::strtod(f.c_str(), &end);
      if (f.empty() || *end != '\0' || !std::isfinite(d)) {
        return Status::InvalidArgument(path + ":" + std::to_string(line_no) + ": field " +
                                       std::to_string(v.size() + 1) + " is not a number: '" + f +
                                       "'");
      }
      v.push_back(d);
    }
    if (v.size() != 12) {
      return Status::InvalidArgument(path + ":" + std::to_string(line_no) +
                                     ": expected 12 fields " + "(a driftlab plan CSV), found " +
                                     std::to_string(v.size()));
    }
    pts.push_back({v[1], v[2], v[3], v[4], v[5], v[6], v[11], v[9], v[10]});
  }
  if (!have_header) {
    return Status::InvalidArgument(path + ": no '# driftlab plan:' header; not a plan CSV");
  }
  StatusOr<Reference> ref = FromPoints(pts, closed, lap_time, name + ":plan");
  if (!ref.ok()) return Status::InvalidArgument(path + ": " + ref.status().message());
  ref->set_surface(surface.name, surface.mu);
  return ref;
}

ReferenceSample Reference::At(double sigma) const {
  sigma = path_.WrapS(sigma);
  const int n = path_.num_nodes();
  const double h = path_.node_spacing_m();
  const int i = std::clamp(static_cast<int>(sigma / h), 0, closed() ? n - 1 : n - 2);
  const double f = std::clamp(sigma / h - i, 0.0, 1.0);
  const bool wrap = closed() && i == n - 1;
  const int j = wrap ? 0 : i + 1;
  auto lerp = [&](const std::vector<double>& v) { return (1 - f) * v[i] + f * v[j]; };
  ReferenceSample s;
  s.position_m = path_.Position(sigma);
  s.yaw_rad =
      (1 - f) * yaw_[i] + f * (wrap ? yaw_[n - 1] + WrapAngle(yaw_[0] - yaw_[n - 1]) : yaw_[j]);
  s.time_s = (1 - f) * time_[i] + f * (wrap ? total_time_s_ : time_[j]);
  s.speed_mps = lerp(speed_);
  s.sideslip_rad = lerp(sideslip_);
  s.yaw_rate_radps = lerp(yaw_rate_);
  s.steer_rad = lerp(steer_);
  s.slip_ratio = lerp(slip_ratio_);
  return s;
}

}  // namespace driftlab
