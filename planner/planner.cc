#include "planner/planner.h"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cmath>
#include <iomanip>
#include <memory>
#include <sstream>

#include <ceres/ceres.h>

#include "sim/angles.h"
#include "sim/reference.h"

namespace driftlab {
namespace {

// Node variables z = [v, beta, r, l, dpsi, delta, lambda]; four slacks per node for the corner
// inequalities.
constexpr int kNz = 7;
constexpr int kNs = 4;
enum { kV = 0, kBeta, kR, kL, kDpsi, kDelta, kLambda };
// Defect scales: a defect of one scale unit is "large". Scaled defects are dimensionless.
constexpr double kDefectScale[5] = {10.0, 0.5, 1.0, 1.0, 0.5};
constexpr double kCornerScale = 1.0;  // m.
// dt/ds evaluations with s_dot below this are rejected (the step is refused by Ceres).
constexpr double kMinSDot = 0.2;

double Value(double x) { return x; }
template <int N>
double Value(const ceres::Jet<double, N>& x) { return x.a; }

// The track data at the nodes of one grid.
struct Grid {
  int n = 0;            // Nodes.
  bool closed = true;
  double ds = 1.0;
  std::vector<double> s, kappa, width_left, width_right;
  int intervals() const { return closed ? n : n - 1; }
};

Grid MakeGrid(const Track& track, double ds_target) {
  Grid g;
  g.closed = track.closed();
  const double length = track.length_m();
  const int intervals = std::max(8, static_cast<int>(std::lround(length / ds_target)));
  g.n = g.closed ? intervals : intervals + 1;
  g.ds = length / intervals;
  for (int k = 0; k < g.n; ++k) {
    const double s = k * g.ds;
    g.s.push_back(s);
    g.kappa.push_back(track.centreline().Curvature(s));
    g.width_left.push_back(track.WidthLeft(s));
    g.width_right.push_back(track.WidthRight(s));
  }
  return g;
}

// Shared augmented-Lagrangian state read by every cost function.
struct Multipliers {
  double rho = 10.0;
  std::vector<double> defect;  // 5 per interval.
  std::vector<double> corner;  // 4 per node.
};

// Trapezoidal collocation defect of interval k (paper Eq. state_equ, in the spatial form):
// x_{k+1} - x_k - ds/2 (f(z_k) + f(z_{k+1})), scaled, as AL residuals sqrt(rho) (c + mu / rho).
struct DefectCost {
  const VehicleParams* p;
  double kappa0, kappa1, ds;
  const Multipliers* m;
  int index;  // First multiplier.

  template <typename T>
  bool Rates(const T* z, double kappa, model::SpatialRates<T>* out) const {
    using std::cos;
    const T s_dot_num = z[kV] * cos(z[kDpsi] + z[kBeta]);
    if (Value(s_dot_num) / (1.0 - Value(z[kL]) * kappa) < kMinSDot) return false;
    *out = model::SpatialDynamics<T>(*p, z[kV], z[kBeta], z[kR], z[kL], z[kDpsi], T(kappa),
                                     z[kDelta], z[kLambda]);
    return true;
  }

  template <typename T>
  bool operator()(const T* z0, const T* z1, T* res) const {
    model::SpatialRates<T> f0, f1;
    if (!Rates(z0, kappa0, &f0) || !Rates(z1, kappa1, &f1)) return false;
    const T h(0.5 * ds);
    const T d[5] = {z1[kV] - z0[kV] - h * (f0.dv + f1.dv),
                    z1[kBeta] - z0[kBeta] - h * (f0.dbeta + f1.dbeta),
                    z1[kR] - z0[kR] - h * (f0.dr + f1.dr),
                    z1[kL] - z0[kL] - h * (f0.dl + f1.dl),
                    z1[kDpsi] - z0[kDpsi] - h * (f0.ddpsi + f1.ddpsi)};
    const double sr = std::sqrt(m->rho);
    for (int i = 0; i < 5; ++i) {
      res[i] = sr * (d[i] / kDefectScale[i]) + T(m->defect[index + i] / sr);
    }
    return true;
  }
};

// Objective of interval k as a least-squares term: sqrt(2 w ds (T_k + T_{k+1}) / 2) squared
// over 2 is w times the trapezoidal lap-time integral; w normalises the lap time to ~1.
struct TimeCost {
  double kappa0, kappa1, ds, weight;

  template <typename T>
  static bool DtDs(const T* z, double kappa, T* out) {
    using std::cos;
    const T s_dot_num = z[kV] * cos(z[kDpsi] + z[kBeta]);
    const T num = T(1.0) - z[kL] * kappa;
    if (Value(s_dot_num) / Value(num) < kMinSDot) return false;
    *out = num / s_dot_num;
    return true;
  }

  template <typename T>
  bool operator()(const T* z0, const T* z1, T* res) const {
    using std::sqrt;
    T t0, t1;
    if (!DtDs(z0, kappa0, &t0) || !DtDs(z1, kappa1, &t1)) return false;
    res[0] = sqrt(T(weight * ds) * (t0 + t1));
    return true;
  }
};

// Control-rate regularisation of interval k: sqrt(w ds) (u_{k+1} - u_k) / (ds u_scale). Gives the
// Gauss-Newton model curvature in the directions the lap time alone leaves flat (chattering
// controls); its weight is small against the lap time.
struct ControlRateCost {
  double ds, sqrt_weight;
  template <typename T>
  bool operator()(const T* z0, const T* z1, T* res) const {
    const double k = sqrt_weight / std::sqrt(ds);
    res[0] = T(k / 0.1) * (z1[kDelta] - z0[kDelta]);
    res[1] = T(k / 0.1) * (z1[kLambda] - z0[kLambda]);
    return true;
  }
};

// Lateral positions of the four body corners (paper Eq. drivable roads, generalised from the
// front-left and rear-right corners to all four): l + x_c sin(dpsi) + y_c cos(dpsi).
template <typename T>
void CornerLaterals(const VehicleParams& p, const T& l, const T& dpsi, T out[4]) {
  using std::cos;
  using std::sin;
  const T sn = sin(dpsi), cs = cos(dpsi);
  const double half_w = 0.5 * p.width_m;
  out[0] = l + p.cg_to_front_m * sn + half_w * cs;  // Front left.
  out[1] = l - p.cg_to_rear_m * sn + half_w * cs;   // Rear left.
  out[2] = l + p.cg_to_front_m * sn - half_w * cs;  // Front right.
  out[3] = l - p.cg_to_rear_m * sn - half_w * cs;   // Rear right.
}

// Corner inequalities g <= 0. With a slack, g + slack = 0, slack >= 0, the AL term
// (rho/2) (g + slack + mu/rho)^2 is minimised over the slack in closed form by
// slack = max(0, -g - mu/rho), leaving the residual sqrt(rho) max(0, g + mu/rho) (the PHR form).
// Eliminating the slack this way, rather than as a Ceres-bounded variable, keeps projected
// Levenberg-Marquardt steps from stalling on active corners (docs/planner.md).
struct CornerCost {
  const VehicleParams* p;
  double width_left, width_right, margin;
  const Multipliers* m;
  int index;

  template <typename T>
  bool operator()(const T* z, T* res) const {
    T lat[4];
    CornerLaterals(*p, z[kL], z[kDpsi], lat);
    const T g[4] = {lat[0] - (width_left - margin), lat[1] - (width_left - margin),
                    -(width_right - margin) - lat[2], -(width_right - margin) - lat[3]};
    const double sr = std::sqrt(m->rho);
    for (int j = 0; j < 4; ++j) {
      const T shifted = g[j] / kCornerScale + T(m->corner[index + j] / m->rho);
      res[j] = Value(shifted) > 0.0 ? sr * shifted : T(0.0);
    }
    return true;
  }
};

// Aborts Ceres when the caller cancels.
class CancelCallback : public ceres::IterationCallback {
 public:
  explicit CancelCallback(const std::atomic<bool>* cancel) : cancel_(cancel) {}
  ceres::CallbackReturnType operator()(const ceres::IterationSummary&) override {
    return cancel_ && cancel_->load() ? ceres::SOLVER_ABORT : ceres::SOLVER_CONTINUE;
  }

 private:
  const std::atomic<bool>* cancel_;
};

// Constraint residuals and lap time of a candidate, evaluated in double.
struct Evaluation {
  double max_scaled_defect = 0.0;
  double max_boundary_violation_m = 0.0;
  double lap_time_s = 0.0;
  bool valid = true;
};

class Ocp {
 public:
  Ocp(const Grid& grid, const PlannerOptions& o) : g_(grid), o_(o) {
    z_.assign(static_cast<size_t>(g_.n) * kNz, 0.0);
    m_.defect.assign(static_cast<size_t>(g_.intervals()) * 5, 0.0);
    m_.corner.assign(static_cast<size_t>(g_.n) * kNs, 0.0);
    m_.rho = o.initial_penalty;
  }

  double* z(int k) { return &z_[static_cast<size_t>(k) * kNz]; }
  const double* z(int k) const { return &z_[static_cast<size_t>(k) * kNz]; }
  const Grid& grid() const { return g_; }
  Multipliers& multipliers() { return m_; }

  void CornerResiduals(int k, double g[4]) const {
    double lat[4];
    CornerLaterals(o_.vehicle, z(k)[kL], z(k)[kDpsi], lat);
    const double wl = g_.width_left[k] - o_.boundary_margin_m;
    const double wr = g_.width_right[k] - o_.boundary_margin_m;
    g[0] = lat[0] - wl;
    g[1] = lat[1] - wl;
    g[2] = -wr - lat[2];
    g[3] = -wr - lat[3];
  }

  // Builds the Ceres problem once; costs read the multipliers and penalty through m_.
  void Build(double time_weight) {
    ceres::Problem::Options po;
    po.cost_function_ownership = ceres::TAKE_OWNERSHIP;
    problem_ = std::make_unique<ceres::Problem>(po);
    for (int k = 0; k < g_.intervals(); ++k) {
      const int j = (k + 1) % g_.n;
      auto* defect = new ceres::AutoDiffCostFunction<DefectCost, 5, kNz, kNz>(
          new DefectCost{&o_.vehicle, g_.kappa[k], g_.kappa[j], g_.ds, &m_, 5 * k});
      problem_->AddResidualBlock(defect, nullptr, z(k), z(j));
      auto* time = new ceres::AutoDiffCostFunction<TimeCost, 1, kNz, kNz>(
          new TimeCost{g_.kappa[k], g_.kappa[j], g_.ds, time_weight});
      problem_->AddResidualBlock(time, nullptr, z(k), z(j));
      if (o_.control_rate_weight > 0) {
        auto* rate = new ceres::AutoDiffCostFunction<ControlRateCost, 2, kNz, kNz>(
            new ControlRateCost{g_.ds, std::sqrt(2.0 * o_.control_rate_weight)});
        problem_->AddResidualBlock(rate, nullptr, z(k), z(j));
      }
    }
    for (int k = 0; k < g_.n; ++k) {
      auto* corner = new ceres::AutoDiffCostFunction<CornerCost, 4, kNz>(
          new CornerCost{&o_.vehicle, g_.width_left[k], g_.width_right[k], o_.boundary_margin_m,
                         &m_, kNs * k});
      problem_->AddResidualBlock(corner, nullptr, z(k));
      const double lo[kNz] = {o_.min_speed_mps, -o_.max_sideslip_rad, -o_.max_yaw_rate_radps,
                              -g_.width_right[k], -o_.max_heading_error_rad, -o_.max_steer_rad,
                              o_.min_slip_ratio};
      const double hi[kNz] = {o_.max_speed_mps, o_.max_sideslip_rad, o_.max_yaw_rate_radps,
                              g_.width_left[k], o_.max_heading_error_rad, o_.max_steer_rad,
                              o_.max_slip_ratio};
      for (int i = 0; i < kNz; ++i) {
        problem_->SetParameterLowerBound(z(k), i, lo[i]);
        problem_->SetParameterUpperBound(z(k), i, hi[i]);
      }
    }
    // Open segments: beta, r and dpsi are zero at both ends (paper Table endpoint_const).
    if (!g_.closed) {
      for (int k : {0, g_.n - 1}) {
        z(k)[kBeta] = z(k)[kR] = z(k)[kDpsi] = 0.0;
        problem_->SetManifold(z(k), new ceres::SubsetManifold(kNz, {kBeta, kR, kDpsi}));
      }
    }
  }

  // One inner solve at the current multipliers and penalty.
  ceres::Solver::Summary Solve(int max_iterations, double tolerance,
                               const std::atomic<bool>* cancel) {
    ceres::Solver::Options so;
    so.linear_solver_type = ceres::SPARSE_NORMAL_CHOLESKY;
    so.sparse_linear_algebra_library_type = ceres::SUITE_SPARSE;
    so.max_num_iterations = max_iterations;
    so.function_tolerance = tolerance;
    so.gradient_tolerance = 1e-14;
    so.parameter_tolerance = 1e-12;
    so.num_threads = o_.num_threads;
    so.logging_type = ceres::SILENT;
    so.minimizer_progress_to_stdout = false;
    CancelCallback cb(cancel);
    so.callbacks.push_back(&cb);
    ceres::Solver::Summary summary;
    ceres::Solve(so, problem_.get(), &summary);
    return summary;
  }

  // Scaled defects (5 per interval) and corner residuals, in double. The corner residual is the
  // AL measure of an inequality, max(g, -mu/rho): zero when satisfied or inactive.
  void Constraints(std::vector<double>* defect, std::vector<double>* corner, Evaluation* e) const {
    defect->assign(static_cast<size_t>(g_.intervals()) * 5, 0.0);
    corner->assign(static_cast<size_t>(g_.n) * kNs, 0.0);
    Multipliers zero;
    zero.rho = 1.0;
    zero.defect.assign(defect->size(), 0.0);
    zero.corner.assign(corner->size(), 0.0);
    e->max_scaled_defect = 0.0;
    e->max_boundary_violation_m = 0.0;
    e->lap_time_s = 0.0;
    e->valid = true;
    for (int k = 0; k < g_.intervals(); ++k) {
      const int j = (k + 1) % g_.n;
      DefectCost dc{&o_.vehicle, g_.kappa[k], g_.kappa[j], g_.ds, &zero, 5 * k};
      if (!dc(z(k), z(j), &(*defect)[5 * k])) e->valid = false;
      for (int i = 0; i < 5; ++i) {
        e->max_scaled_defect = std::max(e->max_scaled_defect, std::abs((*defect)[5 * k + i]));
      }
      double t0 = 0, t1 = 0;
      if (!TimeCost::DtDs(z(k), g_.kappa[k], &t0) || !TimeCost::DtDs(z(j), g_.kappa[j], &t1)) {
        e->valid = false;
      }
      e->lap_time_s += 0.5 * g_.ds * (t0 + t1);
    }
    for (int k = 0; k < g_.n; ++k) {
      double g[4];
      CornerResiduals(k, g);
      for (int jj = 0; jj < 4; ++jj) {
        (*corner)[kNs * k + jj] =
            std::max(g[jj] / kCornerScale, -m_.corner[kNs * k + jj] / m_.rho);
        e->max_boundary_violation_m = std::max(e->max_boundary_violation_m, g[jj]);
      }
    }
  }

  std::vector<double>& raw_z() { return z_; }

 private:
  Grid g_;
  const PlannerOptions& o_;
  std::vector<double> z_;
  Multipliers m_;
  std::unique_ptr<ceres::Problem> problem_;
};

// Initial guess on a grid: centreline, quasi-steady speed profile, kinematic steering.
void InitialGuess(const Track& track, const PlannerOptions& o, Ocp* ocp) {
  const Grid& g = ocp->grid();
  SpeedProfileOptions sp;
  sp.mu = o.vehicle.mu;
  sp.gravity_mps2 = o.vehicle.gravity_mps2;
  sp.max_speed_mps = o.max_speed_mps;
  sp.min_speed_mps = std::max(o.min_speed_mps, 2.0);
  sp.max_accel_mps2 = sp.max_decel_mps2 =
      o.vehicle.mu * o.vehicle.gravity_mps2 * o.vehicle.cg_to_front_m / o.vehicle.wheelbase_m();
  // A little below the friction limit, so that the start is feasible for the tyres.
  sp.mu *= 0.9;
  const std::vector<double> v = QuasiSteadySpeedProfile(g.kappa, g.ds, g.closed, sp);
  for (int k = 0; k < g.n; ++k) {
    double* z = ocp->z(k);
    z[kV] = v[k];
    z[kBeta] = 0.0;
    z[kR] = v[k] * g.kappa[k];
    z[kL] = 0.0;
    z[kDpsi] = 0.0;
    z[kDelta] = std::clamp(std::atan(o.vehicle.wheelbase_m() * g.kappa[k]), -o.max_steer_rad,
                           o.max_steer_rad);
    z[kLambda] = 0.01;
  }
  if (!g.closed) {
    ocp->z(0)[kR] = ocp->z(g.n - 1)[kR] = 0.0;
  }
}

// Interpolates a solution from a coarser grid (linear in s, periodic when closed).
void Interpolate(const Ocp& from, Ocp* to) {
  const Grid& a = from.grid();
  const Grid& b = to->grid();
  const double length = a.ds * a.intervals();
  for (int k = 0; k < b.n; ++k) {
    double u = b.s[k] / a.ds;
    int i = std::min(static_cast<int>(std::floor(u)), a.intervals() - 1);
    const double f = u - i;
    const int j = a.closed ? (i + 1) % a.n : std::min(i + 1, a.n - 1);
    (void)length;
    for (int c = 0; c < kNz; ++c) to->z(k)[c] = (1 - f) * from.z(i)[c] + f * from.z(j)[c];
  }
}

std::string Fmt(double v) {
  std::ostringstream os;
  os << v;
  return os.str();
}

}  // namespace

Status PlannerOptions::IsValid() const {
  if (Status s = vehicle.IsValid(); !s.ok()) return s;
  auto bad = [](const char* f, double v, const char* range) {
    return Status::InvalidArgument(std::string("PlannerOptions.") + f + " = " + Fmt(v) +
                                   " is out of range " + range);
  };
  if (!(ds_m >= 0.1 && ds_m <= 20)) return bad("ds_m", ds_m, "[0.1, 20] m");
  if (coarse_levels < 0 || coarse_levels > 5) return bad("coarse_levels", coarse_levels, "[0, 5]");
  if (!(min_speed_mps > 0 && min_speed_mps < max_speed_mps)) {
    return bad("min_speed_mps", min_speed_mps, "(0, max_speed_mps)");
  }
  if (!(max_speed_mps <= 150)) return bad("max_speed_mps", max_speed_mps, "(min_speed_mps, 150] m/s");
  if (!(max_sideslip_rad > 0 && max_sideslip_rad < 1.5)) {
    return bad("max_sideslip_rad", max_sideslip_rad, "(0, 1.5) rad");
  }
  if (!(max_yaw_rate_radps > 0 && max_yaw_rate_radps <= 10)) {
    return bad("max_yaw_rate_radps", max_yaw_rate_radps, "(0, 10] rad/s");
  }
  if (!(max_heading_error_rad > 0 && max_heading_error_rad <= 1.5707963267948966)) {
    return bad("max_heading_error_rad", max_heading_error_rad, "(0, pi/2] rad");
  }
  if (!(max_steer_rad > 0 && max_steer_rad < 1.5)) {
    return bad("max_steer_rad", max_steer_rad, "(0, 1.5) rad");
  }
  if (!(min_slip_ratio > -1 && min_slip_ratio < max_slip_ratio && max_slip_ratio <= 10)) {
    return bad("min_slip_ratio", min_slip_ratio, "(-1, max_slip_ratio) with max_slip_ratio <= 10");
  }
  if (!(boundary_margin_m >= 0 && boundary_margin_m < 5)) {
    return bad("boundary_margin_m", boundary_margin_m, "[0, 5) m");
  }
  if (!(defect_tolerance > 0 && defect_tolerance < 1)) {
    return bad("defect_tolerance", defect_tolerance, "(0, 1)");
  }
  if (!(boundary_tolerance_m > 0)) return bad("boundary_tolerance_m", boundary_tolerance_m, "(0, inf) m");
  if (!(lap_time_tolerance > 0)) return bad("lap_time_tolerance", lap_time_tolerance, "(0, inf)");
  if (max_outer_iterations < 1) return bad("max_outer_iterations", max_outer_iterations, "[1, inf)");
  if (max_inner_iterations < 1) return bad("max_inner_iterations", max_inner_iterations, "[1, inf)");
  if (!(initial_penalty > 0 && initial_penalty <= max_penalty)) {
    return bad("initial_penalty", initial_penalty, "(0, max_penalty]");
  }
  if (num_threads < 1 || num_threads > 64) return bad("num_threads", num_threads, "[1, 64]");
  return Status::Ok();
}

StatusOr<Plan> PlanMinimumLapTime(const Track& track, const PlannerOptions& o,
                                  const PlannerControl& control) {
  if (Status s = o.IsValid(); !s.ok()) return s;
  // The car must fit: free width on each side at least half the body width plus the margin.
  const double need = 0.5 * o.vehicle.width_m + o.boundary_margin_m;
  for (int i = 0; i < track.centreline().num_nodes(); ++i) {
    const double s = track.centreline().node_s(i);
    if (track.WidthLeft(s) + track.WidthRight(s) < 2 * need) {
      return Status::InvalidArgument(
          "track '" + track.name() + "' is narrower than the car at s = " + Fmt(s) +
          " m: total width " + Fmt(track.WidthLeft(s) + track.WidthRight(s)) + " m, the car needs " +
          Fmt(2 * need) + " m (width " + Fmt(o.vehicle.width_m) + " m plus margins)");
    }
  }
  const auto t_start = std::chrono::steady_clock::now();
  Plan plan;
  plan.track_name = track.name();
  plan.closed = track.closed();
  plan.options = o;
  PlannerSummary& sum = plan.summary;

  const int levels = o.coarse_levels + 1;
  std::unique_ptr<Ocp> prev;
  std::unique_ptr<Ocp> ocp;
  Evaluation eval;
  for (int level = 0; level < levels; ++level) {
    const double ds = o.ds_m * std::pow(2.0, levels - 1 - level);
    Grid grid = MakeGrid(track, ds);
    ocp = std::make_unique<Ocp>(grid, o);
    if (prev) {
      Interpolate(*prev, ocp.get());
    } else {
      InitialGuess(track, o, ocp.get());
    }
    std::vector<double> defect, corner;
    ocp->Constraints(&defect, &corner, &eval);
    const double time_weight = 1.0 / std::max(eval.lap_time_s, 1.0);
    ocp->Build(time_weight);
    Multipliers& m = ocp->multipliers();
    const bool final_level = level == levels - 1;
    // Coarse levels only need a good start for the next: looser tolerances.
    const double defect_tol = final_level ? o.defect_tolerance : 1e-4;
    const double boundary_tol = final_level ? o.boundary_tolerance_m : 1e-2;
    const double time_tol = final_level ? o.lap_time_tolerance : 1e-4;
    double eta = 1.0 / std::pow(m.rho, 0.1);  // Violation target for a multiplier update.
    double last_time = eval.lap_time_s;
    bool converged = false;
    for (int outer = 0; outer < o.max_outer_iterations; ++outer) {
      const ceres::Solver::Summary inner =
          ocp->Solve(o.max_inner_iterations, final_level ? 1e-12 : 1e-9, control.cancel);
      if (std::getenv("DRIFTLAB_PLANNER_DEBUG_FULL")) fprintf(stderr, "%s\n", inner.FullReport().c_str());
      sum.inner_iterations += static_cast<int>(inner.iterations.size());
      ++sum.outer_iterations;
      if (control.cancel && control.cancel->load()) {
        return Status::Cancelled("planning on '" + track.name() + "' was cancelled");
      }
      ocp->Constraints(&defect, &corner, &eval);
      const double change = std::abs(eval.lap_time_s - last_time) / std::max(eval.lap_time_s, 1e-9);
      last_time = eval.lap_time_s;
      sum.lap_time_change = change;
      double viol = 0.0;
      for (double d : defect) viol = std::max(viol, std::abs(d));
      for (double c : corner) viol = std::max(viol, std::abs(c));
      if (std::getenv("DRIFTLAB_PLANNER_DEBUG")) {
        int worst = 0;
        for (size_t i = 0; i < defect.size(); ++i) if (std::abs(defect[i]) > std::abs(defect[worst])) worst = i;
        const double* zz = ocp->z(worst / 5);
        fprintf(stderr, "  worst defect comp %d at node %d: %.3g  z=[%.3f %.3f %.3f %.3f %.3f %.3f %.3f] kappa=%.4f\n", worst % 5, worst / 5, defect[worst],
          zz[0], zz[1], zz[2], zz[3], zz[4], zz[5], zz[6], ocp->grid().kappa[worst / 5]);
        int wc = 0;
        for (size_t i = 0; i < corner.size(); ++i) if (std::abs(corner[i]) > std::abs(corner[wc])) wc = i;
        const double* zc = ocp->z(wc / 4);
        fprintf(stderr, "  worst corner %d at node %d: %.3g z=[%.3f %.3f %.3f %.3f %.3f %.3f %.3f] wl=%.3f wr=%.3f\n", wc % 4, wc / 4, corner[wc],
          zc[0], zc[1], zc[2], zc[3], zc[4], zc[5], zc[6], ocp->grid().width_left[wc/4], ocp->grid().width_right[wc/4]);
        fprintf(stderr, "L%d it%d rho=%.3g eta=%.3g viol=%.3g defect=%.3g bnd=%.3g lap=%.6f inner=%d %s cost=%.6g\n",
                level, outer, m.rho, eta, viol, eval.max_scaled_defect, eval.max_boundary_violation_m,
                eval.lap_time_s, (int)inner.iterations.size(),
                ceres::TerminationTypeToString(inner.termination_type), inner.final_cost);
      }
      if (control.on_progress) {
        control.on_progress({level, levels, outer, eval.lap_time_s, eval.max_scaled_defect});
      }
      if (eval.valid && eval.max_scaled_defect <= defect_tol &&
          eval.max_boundary_violation_m <= boundary_tol && change <= time_tol && outer > 0) {
        converged = true;
        break;
      }
      if (viol <= eta) {
        // Good progress on feasibility: first-order multiplier update, tighter target.
        for (size_t i = 0; i < defect.size(); ++i) m.defect[i] += m.rho * defect[i];
        for (size_t i = 0; i < corner.size(); ++i) {
          m.corner[i] = std::max(0.0, m.corner[i] + m.rho * corner[i]);
        }
        eta = std::max(eta / std::pow(m.rho, 0.9), 0.1 * defect_tol);
      } else {
        m.rho = std::min(10.0 * m.rho, o.max_penalty);
        eta = std::max(1.0 / std::pow(m.rho, 0.1), 0.1 * defect_tol);
      }
    }
    sum.converged = converged;
    sum.final_penalty = m.rho;
    prev = std::move(ocp);
  }
  ocp = std::move(prev);
  const Grid& g = ocp->grid();
  sum.max_scaled_defect = eval.max_scaled_defect;
  sum.max_boundary_violation_m = std::max(0.0, eval.max_boundary_violation_m);
  sum.nodes = g.n;
  sum.termination = sum.converged
                        ? "converged: scaled defect, boundary violation and lap-time change within tolerance"
                        : "not converged after " + std::to_string(o.max_outer_iterations) +
                              " outer iterations: max scaled defect " + Fmt(sum.max_scaled_defect) +
                              ", boundary violation " + Fmt(sum.max_boundary_violation_m) +
                              " m, lap-time change " + Fmt(sum.lap_time_change);

  // The plan: states with positions and times.
  double t = 0.0;
  for (int k = 0; k < g.n; ++k) {
    const double* z = ocp->z(k);
    if (k > 0) {
      double a = 0, b = 0;
      TimeCost::DtDs(ocp->z(k - 1), g.kappa[k - 1], &a);
      TimeCost::DtDs(z, g.kappa[k], &b);
      t += 0.5 * g.ds * (a + b);
    }
    PlanNode node;
    node.s_m = g.s[k];
    const Eigen::Vector2d p = track.centreline().FromFrenet(g.s[k], z[kL]);
    node.x_m = p.x();
    node.y_m = p.y();
    node.heading_error_rad = z[kDpsi];
    node.yaw_rad = track.centreline().Heading(g.s[k]) + z[kDpsi];
    node.speed_mps = z[kV];
    node.sideslip_rad = z[kBeta];
    node.yaw_rate_radps = z[kR];
    node.lateral_m = z[kL];
    node.steer_rad = z[kDelta];
    node.slip_ratio = z[kLambda];
    node.time_s = t;
    plan.nodes.push_back(node);
  }
  plan.lap_time_s = eval.lap_time_s;
  sum.solve_time_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  return plan;
}

double PointMassLapTime(const Track& track, double mu, double gravity, double max_speed) {
  const Grid g = MakeGrid(track, 0.5);
  SpeedProfileOptions sp;
  sp.mu = mu;
  sp.gravity_mps2 = gravity;
  sp.max_speed_mps = max_speed;
  sp.max_accel_mps2 = sp.max_decel_mps2 = mu * gravity;
  sp.min_speed_mps = 0.1;
  const std::vector<double> v = QuasiSteadySpeedProfile(g.kappa, g.ds, g.closed, sp);
  double t = 0.0;
  for (int k = 0; k < g.intervals(); ++k) t += 2 * g.ds / (v[k] + v[(k + 1) % g.n]);
  return t;
}

std::string PlanToCsv(const Plan& plan) {
  std::ostringstream os;
  os << std::setprecision(10);
  os << "# driftlab plan: track " << plan.track_name << ", " << (plan.closed ? "closed" : "open")
     << ", lap time " << plan.lap_time_s << " s\n";
  os << "# summary: " << PlanSummaryJson(plan) << "\n";
  os << "# s_m,x_m,y_m,yaw_rad,speed_mps,sideslip_rad,yaw_rate_radps,lateral_m,heading_error_rad,"
        "steer_rad,slip_ratio,time_s\n";
  for (const PlanNode& n : plan.nodes) {
    os << n.s_m << "," << n.x_m << "," << n.y_m << "," << n.yaw_rad << "," << n.speed_mps << ","
       << n.sideslip_rad << "," << n.yaw_rate_radps << "," << n.lateral_m << ","
       << n.heading_error_rad << "," << n.steer_rad << "," << n.slip_ratio << "," << n.time_s
       << "\n";
  }
  return os.str();
}

std::string PlanSummaryJson(const Plan& plan) {
  const PlannerSummary& s = plan.summary;
  const PlannerOptions& o = plan.options;
  const VehicleParams& v = o.vehicle;
  double max_beta = 0.0, sum_abs_beta = 0.0, max_v = 0.0;
  for (const PlanNode& n : plan.nodes) {
    max_beta = std::max(max_beta, std::abs(n.sideslip_rad));
    sum_abs_beta += std::abs(n.sideslip_rad);
    max_v = std::max(max_v, n.speed_mps);
  }
  const double mean_beta = plan.nodes.empty() ? 0.0 : sum_abs_beta / plan.nodes.size();
  std::ostringstream os;
  os << std::setprecision(10);
  os << "{\"track\":\"" << plan.track_name << "\",\"closed\":" << (plan.closed ? "true" : "false")
     << ",\"lap_time_s\":" << plan.lap_time_s << ",\"converged\":" << (s.converged ? "true" : "false")
     << ",\"termination\":\"" << s.termination << "\",\"outer_iterations\":" << s.outer_iterations
     << ",\"inner_iterations\":" << s.inner_iterations << ",\"solve_time_s\":" << s.solve_time_s
     << ",\"max_scaled_defect\":" << s.max_scaled_defect
     << ",\"max_boundary_violation_m\":" << s.max_boundary_violation_m
     << ",\"lap_time_change\":" << s.lap_time_change << ",\"nodes\":" << s.nodes
     << ",\"max_sideslip_deg\":" << RadToDeg(max_beta) << ",\"mean_abs_sideslip_deg\":"
     << RadToDeg(mean_beta) << ",\"max_speed_mps\":" << max_v
     << ",\"options\":{\"ds_m\":" << o.ds_m << ",\"coarse_levels\":" << o.coarse_levels
     << ",\"min_speed_mps\":" << o.min_speed_mps << ",\"max_speed_mps\":" << o.max_speed_mps
     << ",\"max_sideslip_rad\":" << o.max_sideslip_rad << ",\"max_yaw_rate_radps\":"
     << o.max_yaw_rate_radps << ",\"max_heading_error_rad\":" << o.max_heading_error_rad
     << ",\"max_steer_rad\":" << o.max_steer_rad << ",\"min_slip_ratio\":" << o.min_slip_ratio
     << ",\"max_slip_ratio\":" << o.max_slip_ratio << ",\"boundary_margin_m\":"
     << o.boundary_margin_m << ",\"defect_tolerance\":" << o.defect_tolerance
     << ",\"boundary_tolerance_m\":" << o.boundary_tolerance_m << ",\"lap_time_tolerance\":"
     << o.lap_time_tolerance << "},\"vehicle\":{\"mass_kg\":" << v.mass_kg
     << ",\"cg_to_front_m\":" << v.cg_to_front_m << ",\"cg_to_rear_m\":" << v.cg_to_rear_m
     << ",\"yaw_inertia_kgm2\":" << v.yaw_inertia_kgm2 << ",\"wheel_radius_m\":"
     << v.wheel_radius_m << ",\"width_m\":" << v.width_m << ",\"mu\":" << v.mu
     << ",\"gravity_mps2\":" << v.gravity_mps2 << ",\"tyre_b\":" << v.tyre.stiffness_b
     << ",\"tyre_c\":" << v.tyre.shape_c << ",\"tyre_e\":" << v.tyre.curvature_e << "}}";
  return os.str();
}

}  // namespace driftlab
