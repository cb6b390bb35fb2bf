#include "planner/nmpc.h"

#include <ceres/ceres.h>
#include <time.h>

#include <algorithm>
#include <chrono>
#include <cmath>

namespace driftlab {

struct NmpcTracker::Tables {
  VehicleParams vehicle;
  std::shared_ptr<const Track> track;
  bool closed = true;
  double length_m = 0.0;
  double min_slip = -0.1, max_slip = 0.1;
  // Per plan node: s, and the columns below.
  std::vector<double> s;
  enum Col { kL, kDpsi, kV, kBeta, kR, kDelta, kLambda, kKappa, kLeft, kRight, kCols };
  std::vector<double> col[kCols];
};

namespace {

constexpr int kN = NmpcOptions::kIntervals;

double ThreadCpuSeconds() {
  timespec t;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return static_cast<double>(t.tv_sec) + 1e-9 * static_cast<double>(t.tv_nsec);
}
constexpr int kPerStage = 10;

inline double Val(double x) { return x; }
template <typename J>
double Val(const J& j) {
  return j.a;
}

// Linear interpolation of column `c` at arc length `s` (a scalar or a Jet), wrapped on a
// closed track; the derivative is the segment's slope.
template <typename T>
T Lookup(const NmpcTracker::Tables& t, int c, const T& s) {
  const std::vector<double>& g = t.s;
  const std::vector<double>& v = t.col[c];
  const int n = static_cast<int>(g.size());
  double sv = Val(s);
  double shift = 0.0;
  if (t.closed) {
    shift = std::floor(sv / t.length_m) * t.length_m;
    sv -= shift;
  }
  int i = static_cast<int>(std::upper_bound(g.begin(), g.end(), sv) - g.begin()) - 1;
  double s0, s1, v0, v1;
  if (i < 0) {
    i = 0;
  }
  if (i >= n - 1) {
    if (t.closed) {  // Between the last node and the first node one lap on.
      s0 = g[n - 1];
      s1 = g[0] + t.length_m;
      v0 = v[n - 1];
      v1 = v[0];
    } else {
      s0 = g[n - 2];
      s1 = g[n - 1];
      v0 = v[n - 2];
      v1 = v[n - 1];
    }
  } else {
    s0 = g[i];
    s1 = g[i + 1];
    v0 = v[i];
    v1 = v[i + 1];
  }
  const T frac = (s - shift - s0) / std::max(1e-9, s1 - s0);
  return v0 + frac * (v1 - v0);
}

// x = [s, l, dpsi, v, beta, r, delta_actual]; u = [delta_cmd, lambda].
template <typename T>
void Derivative(const NmpcTracker::Tables& t, const NmpcOptions& o, const T* x, const T* u, T* dx) {
  using std::max;
  using std::tanh;
  const T v = x[3] < T(1.0) ? T(1.0) : x[3];  // The model is singular at rest.
  const bool lag = o.steer_time_constant_s > 0;
  const T delta = lag ? x[6] : u[0];
  const T kappa = Lookup(t, NmpcTracker::Tables::kKappa, x[0]);
  const model::BodyRates<T> b = model::SingleTrackDynamics(t.vehicle, v, x[4], x[5], delta, u[1]);
  const model::FrenetRates<T> f = model::FrenetKinematics(v, x[4], x[5], x[1], x[2], kappa);
  dx[0] = f.ds;
  dx[1] = f.dl;
  dx[2] = f.ddpsi;
  dx[3] = b.dv;
  dx[4] = b.dbeta;
  dx[5] = b.dr;
  if (lag) {
    // First-order lag, its rate limited smoothly (tanh) as the plant's actuator is.
    const T rate = (u[0] - x[6]) / o.steer_time_constant_s;
    dx[6] = o.max_steer_rate_radps * tanh(rate / o.max_steer_rate_radps);
  } else {
    dx[6] = T(0.0);
  }
}

template <typename T>
void Integrate(const NmpcTracker::Tables& t, const NmpcOptions& o, T* x, const T* u, double dt,
               int steps) {
  const double h = dt / steps;
  T k1[7], k2[7], k3[7], k4[7], tmp[7];
  for (int n = 0; n < steps; ++n) {
    Derivative(t, o, x, u, k1);
    for (int i = 0; i < 7; ++i) tmp[i] = x[i] + 0.5 * h * k1[i];
    Derivative(t, o, tmp, u, k2);
    for (int i = 0; i < 7; ++i) tmp[i] = x[i] + 0.5 * h * k2[i];
    Derivative(t, o, tmp, u, k3);
    for (int i = 0; i < 7; ++i) tmp[i] = x[i] + h * k3[i];
    Derivative(t, o, tmp, u, k4);
    for (int i = 0; i < 7; ++i) x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
  }
}

// The horizon's cost as residuals: all controls in one parameter block (one Jet pass).
struct HorizonCost {
  const NmpcTracker::Tables* t;
  const NmpcOptions* o;
  double x0[7];
  double prev[2];

  template <typename T>
  bool operator()(const T* const u, T* res) const {
    using Tab = NmpcTracker::Tables;
    T x[7];
    for (int i = 0; i < 7; ++i) x[i] = T(x0[i]);
    T last[2] = {T(prev[0]), T(prev[1])};
    for (int k = 0; k < kN; ++k) {
      const T* uk = u + 2 * k;
      Integrate(*t, *o, x, uk, o->interval_s, o->substeps);
      T* r = res + kPerStage * k;
      const T& s = x[0];
      r[0] = o->w_offset * (x[1] - Lookup(*t, Tab::kL, s));
      r[1] = o->w_heading * (x[2] - Lookup(*t, Tab::kDpsi, s));
      r[2] = o->w_speed * (x[3] - Lookup(*t, Tab::kV, s));
      r[3] = o->w_sideslip * (x[4] - Lookup(*t, Tab::kBeta, s));
      r[4] = o->w_yaw_rate * (x[5] - Lookup(*t, Tab::kR, s));
      r[5] = o->w_steer * (uk[0] - Lookup(*t, Tab::kDelta, s));
      r[6] = o->w_slip * (uk[1] - Lookup(*t, Tab::kLambda, s));
      r[7] = o->w_steer_rate * (uk[0] - last[0]);
      r[8] = o->w_slip_rate * (uk[1] - last[1]);
      const T left = x[1] - (Lookup(*t, Tab::kLeft, s) - o->boundary_margin_m);
      const T right = -x[1] - (Lookup(*t, Tab::kRight, s) - o->boundary_margin_m);
      r[9] = T(0.0);
      if (Val(left) > 0) r[9] += o->w_boundary * left;
      if (Val(right) > 0) r[9] += o->w_boundary * right;
      last[0] = uk[0];
      last[1] = uk[1];
    }
    return true;
  }
};

}  // namespace

Status NmpcOptions::IsValid() const {
  if (!(interval_s > 0.005 && interval_s <= 1.0)) {
    return OutOfRange("NmpcOptions", "interval_s", interval_s, "(0.005, 1] s");
  }
  if (substeps < 1 || substeps > 20) {
    return OutOfRange("NmpcOptions", "substeps", substeps, "[1, 20]");
  }
  if (max_iterations < 1 || max_iterations > 100) {
    return OutOfRange("NmpcOptions", "max_iterations", max_iterations, "[1, 100]");
  }
  if (!(max_steer_rad > 0 && max_steer_rad < 1.5)) {
    return OutOfRange("NmpcOptions", "max_steer_rad", max_steer_rad, "(0, 1.5) rad");
  }
  if (!(steer_time_constant_s >= 0 && max_steer_rate_radps > 0)) {
    return Status::InvalidArgument(
        "NmpcOptions: the actuator needs a time constant >= 0 and a "
        "positive rate limit");
  }
  return Status::Ok();
}

NmpcTracker::~NmpcTracker() = default;

StatusOr<std::unique_ptr<NmpcTracker>> NmpcTracker::Create(const Plan& plan,
                                                           std::shared_ptr<const Track> track,
                                                           const NmpcOptions& options) {
  if (Status s = options.IsValid(); !s.ok()) return s;
  if (!track) return Status::InvalidArgument("the NMPC tracker needs the plan's track");
  if (plan.nodes.size() < 3) {
    return Status::InvalidArgument("the plan has " + std::to_string(plan.nodes.size()) +
                                   " nodes; the NMPC tracker needs 3 or more");
  }
  std::unique_ptr<NmpcTracker> n(new NmpcTracker());
  n->options_ = options;
  n->t_ = std::make_unique<Tables>();
  Tables& t = *n->t_;
  t.vehicle = plan.options.vehicle;
  t.track = track;
  t.closed = track->closed();
  t.length_m = track->length_m();
  const SlipRatioRange slip = plan.options.slip_ratio_range();
  t.min_slip = slip.min;
  t.max_slip = slip.max;
  double last_s = -1e300;
  for (const PlanNode& p : plan.nodes) {
    if (!(p.s_m > last_s)) continue;  // Strictly increasing s (a closed plan repeats node 0).
    if (t.closed && p.s_m >= t.length_m) continue;
    last_s = p.s_m;
    t.s.push_back(p.s_m);
    t.col[Tables::kL].push_back(p.offset_m);
    t.col[Tables::kDpsi].push_back(p.heading_error_rad);
    t.col[Tables::kV].push_back(p.speed_mps);
    t.col[Tables::kBeta].push_back(p.sideslip_rad);
    t.col[Tables::kR].push_back(p.yaw_rate_radps);
    t.col[Tables::kDelta].push_back(p.steer_rad);
    t.col[Tables::kLambda].push_back(p.slip_ratio);
    t.col[Tables::kKappa].push_back(track->centreline().Evaluate(p.s_m).curvature_1pm);
    t.col[Tables::kLeft].push_back(track->WidthLeft(p.s_m));
    t.col[Tables::kRight].push_back(track->WidthRight(p.s_m));
  }
  if (t.s.size() < 3) return Status::InvalidArgument("the plan's nodes do not increase in s");
  return n;
}

const VehicleParams& NmpcTracker::vehicle() const { return t_->vehicle; }
double NmpcTracker::min_slip_ratio() const { return t_->min_slip; }
double NmpcTracker::max_slip_ratio() const { return t_->max_slip; }

void NmpcTracker::Reset() { warm_.clear(); }

PlanNode NmpcTracker::PlanAt(double s_m) const {
  PlanNode p;
  p.s_m = s_m;
  p.offset_m = Lookup(*t_, Tables::kL, s_m);
  p.heading_error_rad = Lookup(*t_, Tables::kDpsi, s_m);
  p.speed_mps = Lookup(*t_, Tables::kV, s_m);
  p.sideslip_rad = Lookup(*t_, Tables::kBeta, s_m);
  p.yaw_rate_radps = Lookup(*t_, Tables::kR, s_m);
  p.steer_rad = Lookup(*t_, Tables::kDelta, s_m);
  p.slip_ratio = Lookup(*t_, Tables::kLambda, s_m);
  return p;
}

NmpcState NmpcTracker::Predict(const NmpcState& x, const PlanningControls& u, double dt_s) const {
  double s[7] = {x.s_m, x.l_m, x.dpsi_rad, x.v_mps, x.beta_rad, x.r_radps, x.steer_rad};
  const double uu[2] = {u.steer_rad, u.slip_ratio};
  const int steps =
      std::max(1, static_cast<int>(std::ceil(dt_s / (options_.interval_s / options_.substeps))));
  Integrate(*t_, options_, s, uu, dt_s, steps);
  return {s[0], s[1], s[2], s[3], s[4], s[5], s[6]};
}

StatusOr<NmpcSolution> NmpcTracker::Solve(const NmpcState& x, const PlanningControls& previous,
                                          double elapsed_s) {
  const auto start = std::chrono::steady_clock::now();
  const double cpu_start = ThreadCpuSeconds();
  const NmpcOptions& o = options_;
  double steer_bound = o.max_steer_rad;
  std::vector<double> u(2 * kN);
  if (warm_.size() == u.size()) {
    // The previous solution, moved on by the time since it was made.
    const double shift = elapsed_s / o.interval_s;
    for (int k = 0; k < kN; ++k) {
      const double pos = std::min<double>(kN - 1, k + shift);
      const int a = static_cast<int>(std::floor(pos));
      const int b = std::min(kN - 1, a + 1);
      const double f = pos - a;
      for (int c = 0; c < 2; ++c) u[2 * k + c] = (1 - f) * warm_[2 * a + c] + f * warm_[2 * b + c];
    }
  } else {
    // The plan's controls along the plan's speed from here.
    double s = x.s_m;
    for (int k = 0; k < kN; ++k) {
      const PlanNode p = PlanAt(s);
      u[2 * k] = p.steer_rad;
      u[2 * k + 1] = p.slip_ratio;
      s += std::max(1.0, p.speed_mps) * o.interval_s;
    }
  }
  for (int k = 0; k < kN; ++k) {
    u[2 * k] = std::clamp(u[2 * k], -steer_bound, steer_bound);
    u[2 * k + 1] = std::clamp(u[2 * k + 1], t_->min_slip, t_->max_slip);
  }
  auto* functor =
      new HorizonCost{t_.get(), &options_, {}, {previous.steer_rad, previous.slip_ratio}};
  const double x0[7] = {x.s_m, x.l_m, x.dpsi_rad, x.v_mps, x.beta_rad, x.r_radps, x.steer_rad};
  std::copy(x0, x0 + 7, functor->x0);
  ceres::Problem::Options po;
  ceres::Problem problem(po);
  problem.AddResidualBlock(
      new ceres::AutoDiffCostFunction<HorizonCost, kN * kPerStage, 2 * kN>(functor), nullptr,
      u.data());
  for (int k = 0; k < kN; ++k) {
    problem.SetParameterLowerBound(u.data(), 2 * k, -steer_bound);
    problem.SetParameterUpperBound(u.data(), 2 * k, steer_bound);
    problem.SetParameterLowerBound(u.data(), 2 * k + 1, t_->min_slip);
    problem.SetParameterUpperBound(u.data(), 2 * k + 1, t_->max_slip);
  }
  ceres::Solver::Options so;
  so.linear_solver_type = ceres::DENSE_QR;
  so.trust_region_strategy_type = ceres::LEVENBERG_MARQUARDT;
  so.max_num_iterations = o.max_iterations;
  so.max_solver_time_in_seconds = o.max_solve_time_s;
  so.function_tolerance = 1e-5;
  so.gradient_tolerance = 1e-8;
  so.parameter_tolerance = 1e-6;
  so.num_threads = 1;
  so.logging_type = ceres::SILENT;
  so.minimizer_progress_to_stdout = false;
  ceres::Solver::Summary summary;
  ceres::Solve(so, &problem, &summary);
  if (!std::isfinite(summary.final_cost)) {
    return Status::Internal("the NMPC solve diverged (" + summary.message + ")");
  }
  warm_ = u;
  NmpcSolution sol;
  sol.iterations = static_cast<int>(summary.iterations.size()) - 1;
  sol.cost = summary.final_cost;
  double xs[7];
  std::copy(x0, x0 + 7, xs);
  for (int k = 0; k < kN; ++k) {
    sol.controls[k] = {u[2 * k], u[2 * k + 1]};
    Integrate(*t_, o, xs, &u[2 * k], o.interval_s, o.substeps);
    sol.predicted[k] = {xs[0], xs[1], xs[2], xs[3], xs[4], xs[5], xs[6]};
  }
  sol.solve_time_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  sol.solve_cpu_time_s = ThreadCpuSeconds() - cpu_start;
  return sol;
}

}  // namespace driftlab
