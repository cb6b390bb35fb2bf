#include "planner/planner.h"

#include <ceres/ceres.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <iomanip>
#include <limits>
#include <memory>
#include <sstream>

#include "base/angles.h"
#include "base/json.h"
#include "planner/planner_internal.h"
#include "sim/reference.h"

namespace driftlab {
namespace {

using planner_internal::IntervalCost;
using planner_internal::kBeta;
using planner_internal::kDefectScale;
using planner_internal::kDelta;
using planner_internal::kDpsi;
using planner_internal::kL;
using planner_internal::kLambda;
using planner_internal::kNz;
using planner_internal::kR;
using planner_internal::kV;
using planner_internal::Multipliers;
using planner_internal::NodeCache;
using planner_internal::NodeRates;

// Node variables z = [v, beta, r, l, dpsi, delta, lambda] (planner_internal.h) and, per node, 11
// inequalities g <= 0: the four body corners, then the bounds v <= v_max, +-beta, +-delta,
// lambda_min <= lambda <= lambda_max. The bounds that optimal laps hit are AL inequalities rather
// than Ceres bounds, whose projected steps stall when a variable sits on its bound
// (docs/planner.md); Ceres keeps a slightly wider box as a hard safety limit.
constexpr int kNs = 11;
constexpr int kNumCorners = 4;
constexpr double kCornerScale = 1.0;  // m.
// dt/ds evaluations with s_dot below this are rejected (the step is refused by Ceres).
constexpr double kMinSDot = 0.2;

double Value(double x) { return x; }
template <int N>
double Value(const ceres::Jet<double, N>& x) {
  return x.a;
}

// The track data at the nodes of one grid.
struct Grid {
  int n = 0;  // Nodes.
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

template <typename T>
bool EvalNode(const VehicleParams& p, const T* z, double kappa, T f[5], T* dtds) {
  using std::cos;
  const T s_dot_num = z[kV] * cos(z[kDpsi] + z[kBeta]);
  const T num = T(1.0) - z[kL] * kappa;
  if (!(Value(num) > 0.0) || !(Value(s_dot_num) > 0.0) ||
      Value(s_dot_num) / Value(num) < kMinSDot) {
    return false;
  }
  const model::SpatialRates<T> r = model::SpatialDynamics<T>(
      p, z[kV], z[kBeta], z[kR], z[kL], z[kDpsi], T(kappa), z[kDelta], z[kLambda]);
  f[0] = r.dv;
  f[1] = r.dbeta;
  f[2] = r.dr;
  f[3] = r.dl;
  f[4] = r.ddpsi;
  *dtds = r.dt;
  return true;
}

}  // namespace

namespace planner_internal {

void NodeCache::Refresh(bool jacobians) {
  using Jet = ceres::Jet<double, kNz>;
  for (size_t k = 0; k < nodes_.size(); ++k) {
    const double* z = &(*z_)[k * kNz];
    NodeRates& n = nodes_[k];
    if (jacobians) {
      Jet zj[kNz], f[5], t;
      for (int i = 0; i < kNz; ++i) zj[i] = Jet(z[i], i);
      n.valid = EvalNode(*p_, zj, (*kappa_)[k], f, &t);
      if (!n.valid) continue;
      for (int i = 0; i < 5; ++i) {
        n.f[i] = f[i].a;
        for (int c = 0; c < kNz; ++c) n.df[i][c] = f[i].v[c];
      }
      n.dtds = t.a;
      for (int c = 0; c < kNz; ++c) n.ddtds[c] = t.v[c];
    } else {
      n.valid = EvalNode(*p_, z, (*kappa_)[k], n.f, &n.dtds);
    }
  }
  have_jacobians_ = jacobians;
}

bool IntervalCost::Evaluate(const double* const* x, double* res, double** jac) const {
  const NodeRates& a = cache_->node(k_);
  const NodeRates& b = cache_->node(j_);
  if (!a.valid || !b.valid) return false;
  const double h = 0.5 * ds_, sr = std::sqrt(m_->rho), wd = time_weight_ * ds_;
  for (int i = 0; i < 5; ++i) {
    const double d = x[1][i] - x[0][i] - h * (a.f[i] + b.f[i]);
    res[i] = sr * d / kDefectScale[i] + m_->defect[5 * k_ + i] / sr;
  }
  res[5] = std::sqrt(wd * (a.dtds + b.dtds));
  res[6] = rate_scale_ * (x[1][kDelta] - x[0][kDelta]);
  res[7] = rate_scale_ * (x[1][kLambda] - x[0][kLambda]);
  for (int side = 0; side < 2; ++side) {
    if (!jac || !jac[side]) continue;
    double* J = jac[side];
    const NodeRates& n = side == 0 ? a : b;
    const double sign = side == 0 ? -1.0 : 1.0;
    for (int i = 0; i < 5; ++i) {
      const double w = sr / kDefectScale[i];
      for (int c = 0; c < kNz; ++c) J[i * kNz + c] = w * ((c == i ? sign : 0.0) - h * n.df[i][c]);
    }
    for (int c = 0; c < kNz; ++c) J[5 * kNz + c] = wd * n.ddtds[c] / (2.0 * res[5]);
    for (int c = 0; c < kNz; ++c) {
      J[6 * kNz + c] = c == kDelta ? sign * rate_scale_ : 0.0;
      J[7 * kNz + c] = c == kLambda ? sign * rate_scale_ : 0.0;
    }
  }
  return true;
}

}  // namespace planner_internal

namespace {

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

// The inequalities of one node, g <= 0, each divided by its scale.
template <typename T>
void NodeInequalities(const VehicleParams& p, const PlannerOptions& o, double width_left,
                      double width_right, const T* z, T g[kNs]) {
  T lat[4];
  CornerLaterals(p, z[kL], z[kDpsi], lat);
  const double wl = width_left - o.boundary_margin_m, wr = width_right - o.boundary_margin_m;
  g[0] = (lat[0] - wl) / kCornerScale;
  g[1] = (lat[1] - wl) / kCornerScale;
  g[2] = (-wr - lat[2]) / kCornerScale;
  g[3] = (-wr - lat[3]) / kCornerScale;
  g[4] = (z[kV] - o.max_speed_mps) / kDefectScale[kV];
  g[5] = (z[kBeta] - o.max_sideslip_rad) / kDefectScale[kBeta];
  g[6] = (-z[kBeta] - o.max_sideslip_rad) / kDefectScale[kBeta];
  g[7] = (z[kDelta] - o.max_steer_rad) / 0.5;
  g[8] = (-z[kDelta] - o.max_steer_rad) / 0.5;
  g[9] = (z[kLambda] - *o.max_slip_ratio) / 0.1;
  g[10] = (*o.min_slip_ratio - z[kLambda]) / 0.1;
}

// dt/ds at a node, in double (for evaluations outside Ceres).
bool NodeDtDs(const VehicleParams& p, const double* z, double kappa, double* out) {
  double f[5];
  return EvalNode(p, z, kappa, f, out);
}

// Inequalities g <= 0. With a slack, g + slack = 0, slack >= 0, the AL term
// (rho/2) (g + slack + mu/rho)^2 is minimised over the slack in closed form by
// slack = max(0, -g - mu/rho), leaving the residual sqrt(rho) max(0, g + mu/rho) (the PHR form).
// Eliminating the slack this way, rather than as a Ceres-bounded variable, keeps projected
// trust-region steps from stalling on active constraints (docs/planner.md).
struct InequalityCost {
  const VehicleParams* p;
  const PlannerOptions* o;
  double width_left, width_right;
  const Multipliers* m;
  int index;

  template <typename T>
  bool operator()(const T* z, T* res) const {
    T g[kNs];
    NodeInequalities(*p, *o, width_left, width_right, z, g);
    const double sr = std::sqrt(m->rho);
    for (int j = 0; j < kNs; ++j) {
      const T shifted = g[j] + T(m->corner[index + j] / m->rho);
      res[j] = Value(shifted) > 0.0 ? sr * shifted : T(0.0);
    }
    return true;
  }
};

// Reports each inner iteration and aborts Ceres when the caller cancels.
class ControlCallback : public ceres::IterationCallback {
 public:
  explicit ControlCallback(const PlannerControl& control) : control_(control) {}
  ceres::CallbackReturnType operator()(const ceres::IterationSummary& it) override {
    if (control_.on_inner_iteration && it.iteration > 0) control_.on_inner_iteration(it.iteration);
    return control_.cancel && control_.cancel->load() ? ceres::SOLVER_ABORT
                                                      : ceres::SOLVER_CONTINUE;
  }

 private:
  const PlannerControl& control_;
};

// Constraint residuals and lap time of a candidate, evaluated in double.
struct Evaluation {
  double max_scaled_defect = 0.0;
  double max_boundary_violation_m = 0.0;
  double max_bound_violation = 0.0;  // Scaled, of the AL-handled variable bounds.
  double lap_time_s = 0.0;
  // First-order optimality (Ocp::Optimality); infinite until measured.
  double optimality = std::numeric_limits<double>::infinity();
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

  // Builds the Ceres problem once; costs read the multipliers and penalty through m_.
  void Build(double time_weight) {
    time_weight_ = time_weight;
    lower_.assign(z_.size(), 0.0);
    upper_.assign(z_.size(), 0.0);
    cache_ = std::make_unique<NodeCache>(&o_.vehicle, &g_.kappa, &z_);
    ceres::Problem::Options po;
    po.cost_function_ownership = ceres::TAKE_OWNERSHIP;
    po.evaluation_callback = cache_.get();
    problem_ = std::make_unique<ceres::Problem>(po);
    for (int k = 0; k < g_.intervals(); ++k) {
      const int j = (k + 1) % g_.n;
      problem_->AddResidualBlock(
          new IntervalCost(cache_.get(), k, j, g_.ds, time_weight, o_.control_rate_weight, &m_),
          nullptr, z(k), z(j));
    }
    for (int k = 0; k < g_.n; ++k) {
      auto* ineq = new ceres::AutoDiffCostFunction<InequalityCost, kNs, kNz>(
          new InequalityCost{&o_.vehicle, &o_, g_.width_left[k], g_.width_right[k], &m_, kNs * k});
      problem_->AddResidualBlock(ineq, nullptr, z(k));
      // The hard box: the AL-handled bounds widened, so that they never bind at a solution.
      const double lo[kNz] = {o_.min_speed_mps,
                              -o_.max_sideslip_rad - 0.1,
                              -o_.max_yaw_rate_radps,
                              -g_.width_right[k],
                              -o_.max_heading_error_rad,
                              -o_.max_steer_rad - 0.1,
                              std::max(-0.95, *o_.min_slip_ratio - 0.2)};
      const double hi[kNz] = {o_.max_speed_mps + 2.0,   o_.max_sideslip_rad + 0.1,
                              o_.max_yaw_rate_radps,    g_.width_left[k],
                              o_.max_heading_error_rad, o_.max_steer_rad + 0.1,
                              *o_.max_slip_ratio + 0.2};
      for (int i = 0; i < kNz; ++i) {
        problem_->SetParameterLowerBound(z(k), i, lo[i]);
        problem_->SetParameterUpperBound(z(k), i, hi[i]);
        lower_[k * kNz + i] = lo[i];
        upper_[k * kNz + i] = hi[i];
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
                               const PlannerControl& control) {
    ceres::Solver::Options so;
    so.linear_solver_type = ceres::SPARSE_NORMAL_CHOLESKY;
    switch (o_.sparse_backend) {
      case PlannerOptions::SparseBackend::kSuiteSparse:
        so.sparse_linear_algebra_library_type = ceres::SUITE_SPARSE;
        break;
      case PlannerOptions::SparseBackend::kEigen:
        so.sparse_linear_algebra_library_type = ceres::EIGEN_SPARSE;
        break;
      case PlannerOptions::SparseBackend::kCxSparse:
        so.sparse_linear_algebra_library_type = ceres::CX_SPARSE;
        break;
    }
    if (o_.use_dogleg) so.trust_region_strategy_type = ceres::DOGLEG;
    so.max_num_iterations = max_iterations;
    so.function_tolerance = tolerance;
    so.gradient_tolerance = 1e-14;
    so.parameter_tolerance = 1e-12;
    so.num_threads = o_.num_threads;
    so.logging_type = ceres::SILENT;
    so.minimizer_progress_to_stdout = false;
    ControlCallback cb(control);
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
    e->max_scaled_defect = 0.0;
    e->max_boundary_violation_m = 0.0;
    e->lap_time_s = 0.0;
    e->valid = true;
    std::vector<NodeRates> nodes(g_.n);
    for (int k = 0; k < g_.n; ++k) {
      nodes[k].valid = EvalNode(o_.vehicle, z(k), g_.kappa[k], nodes[k].f, &nodes[k].dtds);
      if (!nodes[k].valid) e->valid = false;
    }
    for (int k = 0; k < g_.intervals(); ++k) {
      const int j = (k + 1) % g_.n;
      if (!nodes[k].valid || !nodes[j].valid) continue;
      for (int i = 0; i < 5; ++i) {
        const double d =
            (z(j)[i] - z(k)[i] - 0.5 * g_.ds * (nodes[k].f[i] + nodes[j].f[i])) / kDefectScale[i];
        (*defect)[5 * k + i] = d;
        e->max_scaled_defect = std::max(e->max_scaled_defect, std::abs(d));
      }
      e->lap_time_s += 0.5 * g_.ds * (nodes[k].dtds + nodes[j].dtds);
    }
    e->max_bound_violation = 0.0;
    for (int k = 0; k < g_.n; ++k) {
      double g[kNs];
      NodeInequalities(o_.vehicle, o_, g_.width_left[k], g_.width_right[k], z(k), g);
      for (int jj = 0; jj < kNs; ++jj) {
        (*corner)[kNs * k + jj] = std::max(g[jj], -m_.corner[kNs * k + jj] / m_.rho);
        if (jj < kNumCorners) {
          e->max_boundary_violation_m = std::max(e->max_boundary_violation_m, g[jj] * kCornerScale);
        } else {
          e->max_bound_violation = std::max(e->max_bound_violation, g[jj]);
        }
      }
    }
  }

  // First-order optimality at the current iterate (PlannerSummary::optimality). The gradient of
  // the AL function (the Ceres cost) is the Lagrangian's gradient with the first-order multiplier
  // estimates: d/dz (rho/2)(c + mu/rho)^2 = (mu + rho c) dc/dz, and likewise
  // max(0, mu + rho g) dg/dz for the inequalities. It is projected onto the hard box (a variable
  // on a bound may keep a gradient pointing out of it), taken in variables divided by their
  // scales, and divided by the largest scaled entry of the objective's gradient (lap time and
  // regularisation), so that it reads the same on every grid and track. Infinite when the
  // model cannot be evaluated at the iterate.
  double Optimality() {
    ceres::Problem::EvaluateOptions eo;
    for (int k = 0; k < g_.n; ++k) eo.parameter_blocks.push_back(z(k));
    eo.num_threads = o_.num_threads;
    double cost = 0.0;
    std::vector<double> gradient;
    if (!problem_->Evaluate(eo, &cost, nullptr, &gradient, nullptr)) {
      return std::numeric_limits<double>::infinity();
    }
    // The Evaluate refreshed the node cache with derivatives: the objective's gradient from it.
    std::vector<double> objective(z_.size(), 0.0);
    const double rate_curvature = 2.0 * o_.control_rate_weight / g_.ds / (0.1 * 0.1);
    for (int k = 0; k < g_.intervals(); ++k) {
      const int j = (k + 1) % g_.n;
      for (int c = 0; c < kNz; ++c) {
        objective[k * kNz + c] += 0.5 * time_weight_ * g_.ds * cache_->node(k).ddtds[c];
        objective[j * kNz + c] += 0.5 * time_weight_ * g_.ds * cache_->node(j).ddtds[c];
      }
      for (int c : {kDelta, kLambda}) {
        const double d = rate_curvature * (z(j)[c] - z(k)[c]);
        objective[j * kNz + c] += d;
        objective[k * kNz + c] -= d;
      }
    }
    constexpr double kScale[kNz] = {kDefectScale[kV],
                                    kDefectScale[kBeta],
                                    kDefectScale[kR],
                                    kDefectScale[kL],
                                    kDefectScale[kDpsi],
                                    0.5,
                                    0.1};
    double largest = 0.0, objective_largest = 0.0;
    size_t tangent = 0;  // Index into `gradient`, which omits the components held constant.
    for (int k = 0; k < g_.n; ++k) {
      const bool endpoint = !g_.closed && (k == 0 || k == g_.n - 1);
      for (int c = 0; c < kNz; ++c) {
        if (endpoint && (c == kBeta || c == kR || c == kDpsi)) continue;
        const size_t i = static_cast<size_t>(k) * kNz + c;
        // y - P(y - grad_y) in the scaled variables y = z / scale, P the projection onto the
        // box: grad_y = scale grad_z.
        const double step = kScale[c] * kScale[c] * gradient[tangent++];
        const double projected = z_[i] - std::clamp(z_[i] - step, lower_[i], upper_[i]);
        largest = std::max(largest, std::abs(projected) / kScale[c]);
        objective_largest = std::max(objective_largest, kScale[c] * std::abs(objective[i]));
      }
    }
    return largest / std::max(objective_largest, std::numeric_limits<double>::min());
  }

  std::vector<double>& raw_z() { return z_; }

 private:
  Grid g_;
  const PlannerOptions& o_;
  std::vector<double> z_;
  std::vector<double> lower_, upper_;  // The hard box, kNz per node.
  double time_weight_ = 1.0;
  Multipliers m_;
  std::unique_ptr<NodeCache> cache_;
  std::unique_ptr<ceres::Problem> problem_;
};

// Initial guess on a grid: centreline, quasi-steady speed profile, kinematic steering.
void InitialGuess(const Track& track, const PlannerOptions& o, Ocp* ocp) {
  const Grid& g = ocp->grid();
  SpeedProfileOptions sp;
  sp.mu = o.vehicle.surface.mu;
  sp.gravity_mps2 = o.vehicle.gravity_mps2;
  sp.max_speed_mps = o.max_speed_mps;
  sp.min_speed_mps = std::max(o.min_speed_mps, 2.0);
  sp.max_accel_mps2 = sp.max_decel_mps2 = o.vehicle.surface.mu * o.vehicle.gravity_mps2 *
                                          o.vehicle.cg_to_front_m / o.vehicle.wheelbase_m();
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

// OK when the car fits everywhere: free width on each side at least half the body width plus
// the margin; else INVALID_ARGUMENT naming where it does not.
Status CheckTheCarFits(const Track& track, const PlannerOptions& o) {
  const double need = 0.5 * o.vehicle.width_m + o.boundary_margin_m;
  for (int i = 0; i < track.centreline().num_nodes(); ++i) {
    const double s = track.centreline().node_s(i);
    if (track.WidthLeft(s) + track.WidthRight(s) < 2 * need) {
      return Status::InvalidArgument(
          "track '" + track.name() + "' is narrower than the car at s = " + FormatNumber(s) +
          " m: total width " + FormatNumber(track.WidthLeft(s) + track.WidthRight(s)) +
          " m, the car needs " + FormatNumber(2 * need) + " m (width " +
          FormatNumber(o.vehicle.width_m) + " m plus margins)");
    }
  }
  return Status::Ok();
}

// The OCP of mesh level `level` (0 = coarsest) of `levels`, built on its grid and started from
// `prev`, the previous level's solution (interpolated), or from the initial guess when null.
// *start gets the residuals of the start.
std::unique_ptr<Ocp> BuildLevel(const Track& track, const PlannerOptions& o, int level, int levels,
                                const Ocp* prev, Evaluation* start) {
  const double ds = o.ds_m * std::pow(2.0, levels - 1 - level);
  Grid grid = MakeGrid(track, ds);
  auto ocp = std::make_unique<Ocp>(grid, o);
  if (prev) {
    Interpolate(*prev, ocp.get());
  } else {
    InitialGuess(track, o, ocp.get());
  }
  std::vector<double> defect, corner;
  ocp->Constraints(&defect, &corner, start);
  // The objective is normalised by the start's lap time.
  const double time_weight = 1.0 / std::max(start->lap_time_s, 1.0);
  ocp->Build(time_weight);
  return ocp;
}

// How one mesh level ended.
struct LevelOutcome {
  bool converged = false;
  std::string failure;  // Why Ceres failed, in words; empty when it did not.
  Evaluation eval;      // Residuals of the iterate left in the OCP.
};

// The augmented-Lagrangian outer loop on one mesh level: inner Ceres solves at fixed
// multipliers and penalty, then a multiplier update (good progress on feasibility) or a penalty
// increase, until the level's tolerances on feasibility and first-order optimality hold, Ceres
// fails or max_outer_iterations. A level that
// does not converge is left at its best iterate (smallest constraint violation). Counts the
// iterations into *sum; fails with CANCELLED when the caller cancels.
StatusOr<LevelOutcome> RunAugmentedLagrangian(const Track& track, const PlannerOptions& o,
                                              const PlannerControl& control, int level, int levels,
                                              const Evaluation& start, Ocp* ocp,
                                              PlannerSummary* sum) {
  Multipliers& m = ocp->multipliers();
  const bool final_level = level == levels - 1;
  // Coarse levels only need a good start for the next: looser tolerances.
  const double defect_tol = final_level ? o.defect_tolerance : 1e-4;
  const double boundary_tol = final_level ? o.boundary_tolerance_m : 1e-2;
  // They stop on the lap-time change instead of optimality: on brandshatch at 2 m the coarsest
  // grid (8 m) reached feasibility but its optimality stayed ~5e2 through 30 outer iterations
  // (inner solves at their iteration cap, penalty 1e6).
  const double coarse_time_tol = 1e-4;
  double eta = 1.0 / std::pow(m.rho, 0.1);  // Violation target for a multiplier update.
  LevelOutcome outcome;
  Evaluation& eval = outcome.eval;
  eval = start;
  double last_time = eval.lap_time_s;
  // The best iterate so far, returned if the solve does not converge: among the iterates
  // feasible within the tolerances the most nearly stationary (smallest optimality measure),
  // else the one with the smallest constraint violation.
  std::vector<double> best_z = ocp->raw_z();
  double best_violation = std::numeric_limits<double>::infinity();
  bool best_feasible = false;
  Evaluation best_eval = eval;
  std::vector<double> defect, corner;
  for (int outer = 0; outer < o.max_outer_iterations; ++outer) {
    const ceres::Solver::Summary inner =
        ocp->Solve(o.max_inner_iterations, final_level ? 1e-12 : 1e-9, control);
    // Ceres counts the starting point as iteration 0.
    sum->inner_iterations += std::max(0, static_cast<int>(inner.iterations.size()) - 1);
    ++sum->outer_iterations;
    if (control.cancel && control.cancel->load()) {
      return Status::Cancelled("planning on '" + track.name() + "' was cancelled");
    }
    if (!inner.IsSolutionUsable()) {
      outcome.failure = "Ceres failed at level " + std::to_string(level + 1) +
                        ", outer iteration " + std::to_string(outer + 1) + ": " + inner.message;
      break;
    }
    ocp->Constraints(&defect, &corner, &eval);
    eval.optimality = ocp->Optimality();
    const double change = std::abs(eval.lap_time_s - last_time) / std::max(eval.lap_time_s, 1e-9);
    last_time = eval.lap_time_s;
    sum->lap_time_change = change;
    double viol = 0.0;
    for (double d : defect) viol = std::max(viol, std::abs(d));
    for (double c : corner) viol = std::max(viol, std::abs(c));
    const double merit = std::max({eval.max_scaled_defect, eval.max_bound_violation,
                                   std::max(0.0, eval.max_boundary_violation_m)});
    // Feasible within the level's tolerances: what convergence, the best iterate and the
    // multiplier update below all ask first.
    const bool feasible = eval.valid && eval.max_scaled_defect <= defect_tol &&
                          eval.max_bound_violation <= defect_tol &&
                          eval.max_boundary_violation_m <= boundary_tol;
    const bool better = feasible ? !best_feasible || eval.optimality < best_eval.optimality
                                 : !best_feasible && eval.valid && merit < best_violation;
    if (better) {
      best_violation = merit;
      best_feasible = feasible;
      best_z = ocp->raw_z();
      best_eval = eval;
    }
    if (control.on_progress) {
      control.on_progress({level, levels, outer, eval.lap_time_s, eval.max_scaled_defect});
    }
    if (feasible && (final_level ? eval.optimality <= o.optimality_tolerance
                                 : change <= coarse_time_tol && outer > 0)) {
      outcome.converged = true;
      break;
    }
    // Feasible within the tolerances but not yet stationary: what is missing is the multipliers,
    // and a larger penalty would only worsen the inner problem's conditioning (on norisring on
    // snow it drove rho to 1e10 and the optimality measure to 2e3 with the lap settled).
    if (viol <= eta || feasible) {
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
  if (!outcome.converged) {
    ocp->raw_z() = best_z;  // Continue (or return) from the best iterate, not the last.
    eval = best_eval;
  }
  return outcome;
}

// The OCP of the last mesh level solved and the residuals of its iterate.
struct MeshSolution {
  std::unique_ptr<Ocp> ocp;
  Evaluation eval;
};

// Mesh continuation: solves on grids coarse_levels times coarser first, each level started from
// the previous one's solution, down to ds_m; stops early when Ceres fails. Fills *sum but for the
// residuals (FinishSummary) and the solve time; fails with CANCELLED when the caller cancels.
StatusOr<MeshSolution> SolveOnMeshLevels(const Track& track, const PlannerOptions& o,
                                         const PlannerControl& control, PlannerSummary* sum) {
  const int levels = o.coarse_levels + 1;
  MeshSolution solution;
  for (int level = 0; level < levels; ++level) {
    Evaluation start;
    std::unique_ptr<Ocp> ocp = BuildLevel(track, o, level, levels, solution.ocp.get(), &start);
    StatusOr<LevelOutcome> outcome =
        RunAugmentedLagrangian(track, o, control, level, levels, start, ocp.get(), sum);
    if (!outcome.ok()) return outcome.status();
    sum->converged = outcome->converged && outcome->failure.empty();
    sum->final_penalty = ocp->multipliers().rho;
    sum->grid_spacing_m = ocp->grid().ds;
    if (!outcome->failure.empty()) sum->termination = outcome->failure;
    solution.ocp = std::move(ocp);
    solution.eval = outcome->eval;
    if (!outcome->failure.empty()) break;
  }
  return solution;
}

// The residuals of the returned iterate, the node count and, unless a failure set it, the
// termination message.
void FinishSummary(const Evaluation& eval, const Grid& g, const PlannerOptions& o,
                   PlannerSummary* sum) {
  sum->max_scaled_defect = eval.max_scaled_defect;
  sum->max_boundary_violation_m = std::max(0.0, eval.max_boundary_violation_m);
  sum->max_bound_violation = std::max(0.0, eval.max_bound_violation);
  sum->optimality = eval.optimality;
  sum->nodes = g.n;
  if (sum->termination.empty()) {
    sum->termination =
        sum->converged
            ? "converged: scaled defect, boundary and bound violations, and optimality within "
              "tolerance"
            : "not converged after " + std::to_string(o.max_outer_iterations) +
                  " outer iterations: max scaled defect " + FormatNumber(sum->max_scaled_defect) +
                  ", boundary violation " + FormatNumber(sum->max_boundary_violation_m) +
                  " m, bound violation " + FormatNumber(sum->max_bound_violation) +
                  ", optimality " + FormatNumber(sum->optimality) + ", lap-time change " +
                  FormatNumber(sum->lap_time_change) + "; returning the best iterate";
  }
}

// The plan's nodes from the solved OCP: states with world positions and times (trapezoidal in
// dt/ds). Fails with INTERNAL, quoting `termination`, at a state that does not move along the
// track.
StatusOr<std::vector<PlanNode>> ExtractPlanNodes(const Track& track, const PlannerOptions& o,
                                                 const Ocp& ocp, const std::string& termination) {
  const Grid& g = ocp.grid();
  std::vector<PlanNode> nodes;
  double t = 0.0;
  for (int k = 0; k < g.n; ++k) {
    const double* z = ocp.z(k);
    if (k > 0) {
      double a = 0, b = 0;
      if (!NodeDtDs(o.vehicle, ocp.z(k - 1), g.kappa[k - 1], &a) ||
          !NodeDtDs(o.vehicle, z, g.kappa[k], &b)) {
        return Status::Internal("planning on '" + track.name() + "' ended at a state that " +
                                "does not move along the track (s = " + FormatNumber(g.s[k]) +
                                " m): " + termination);
      }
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
    node.offset_m = z[kL];
    node.steer_rad = z[kDelta];
    node.slip_ratio = z[kLambda];
    node.time_s = t;
    nodes.push_back(node);
  }
  return nodes;
}

}  // namespace

SlipRatioRange PlannerOptions::slip_ratio_range() const {
  SlipRatioRange r;
  if (!min_slip_ratio || !max_slip_ratio) {
    r = RisingSideSlipRatios(vehicle.surface.tyre, slip_bound_fraction);
  }
  if (min_slip_ratio) r.min = *min_slip_ratio;
  if (max_slip_ratio) r.max = *max_slip_ratio;
  return r;
}

Status PlannerOptions::IsValid() const {
  if (Status s = vehicle.IsValid(); !s.ok()) return s;
  auto bad = [](const char* f, double v, const char* range) {
    return OutOfRange("PlannerOptions", f, v, range);
  };
  if (!(ds_m >= 0.1 && ds_m <= 20)) return bad("ds_m", ds_m, "[0.1, 20] m");
  if (coarse_levels < 0 || coarse_levels > 5) return bad("coarse_levels", coarse_levels, "[0, 5]");
  if (!(min_speed_mps > 0 && min_speed_mps < max_speed_mps)) {
    return bad("min_speed_mps", min_speed_mps, "(0, max_speed_mps)");
  }
  if (!(max_speed_mps <= 150))
    return bad("max_speed_mps", max_speed_mps, "(min_speed_mps, 150] m/s");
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
  if (!(slip_bound_fraction > 0.5 && slip_bound_fraction <= 1)) {
    return bad("slip_bound_fraction", slip_bound_fraction, "(0.5, 1]");
  }
  const SlipRatioRange slip = slip_ratio_range();
  // The bound that was set is the one named (the other comes from the surface's curve).
  const bool name_max = max_slip_ratio.has_value() && !min_slip_ratio.has_value();
  if (!(slip.min > -1 && slip.min < slip.max && slip.max <= 10)) {
    return name_max ? bad("max_slip_ratio", slip.max, "(min_slip_ratio, 10]")
                    : bad("min_slip_ratio", slip.min, "(-1, max_slip_ratio)");
  }
  if (!(boundary_margin_m >= 0 && boundary_margin_m < 5)) {
    return bad("boundary_margin_m", boundary_margin_m, "[0, 5) m");
  }
  if (!(defect_tolerance > 0 && defect_tolerance < 1)) {
    return bad("defect_tolerance", defect_tolerance, "(0, 1)");
  }
  if (!(boundary_tolerance_m > 0))
    return bad("boundary_tolerance_m", boundary_tolerance_m, "(0, inf) m");
  if (!(optimality_tolerance > 0 && optimality_tolerance < 1)) {
    return bad("optimality_tolerance", optimality_tolerance, "(0, 1)");
  }
  if (max_outer_iterations < 1)
    return bad("max_outer_iterations", max_outer_iterations, "[1, inf)");
  if (max_inner_iterations < 1)
    return bad("max_inner_iterations", max_inner_iterations, "[1, inf)");
  if (!(initial_penalty > 0 && initial_penalty <= max_penalty)) {
    return bad("initial_penalty", initial_penalty, "(0, max_penalty]");
  }
  if (num_threads < 1 || num_threads > 64) return bad("num_threads", num_threads, "[1, 64]");
  if (!(std::isfinite(max_penalty) && max_penalty <= 1e15)) {
    return bad("max_penalty", max_penalty, "[initial_penalty, 1e15]");
  }
  if (!(control_rate_weight >= 0 && control_rate_weight <= 1)) {
    return bad("control_rate_weight", control_rate_weight, "[0, 1]");
  }
  return Status::Ok();
}

StatusOr<Plan> PlanMinimumLapTime(const Track& track, const PlannerOptions& requested,
                                  const PlannerControl& control) {
  if (Status s = requested.IsValid(); !s.ok()) return s;
  // The solve and the plan's record use the slip-ratio bounds resolved from the surface.
  PlannerOptions o = requested;
  const SlipRatioRange slip = requested.slip_ratio_range();
  o.min_slip_ratio = slip.min;
  o.max_slip_ratio = slip.max;
  if (Status s = CheckTheCarFits(track, o); !s.ok()) return s;
  const auto t_start = std::chrono::steady_clock::now();
  Plan plan;
  plan.track_name = track.name();
  plan.closed = track.closed();
  plan.options = o;
  StatusOr<MeshSolution> solution = SolveOnMeshLevels(track, o, control, &plan.summary);
  if (!solution.ok()) return solution.status();
  FinishSummary(solution->eval, solution->ocp->grid(), o, &plan.summary);
  StatusOr<std::vector<PlanNode>> nodes =
      ExtractPlanNodes(track, o, *solution->ocp, plan.summary.termination);
  if (!nodes.ok()) return nodes.status();
  plan.nodes = std::move(*nodes);
  plan.lap_time_s = solution->eval.lap_time_s;
  plan.summary.solve_time_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  return plan;
}

double PointMassLapTime(const std::vector<Eigen::Vector2d>& points, bool closed, double ds_m,
                        double mu, double gravity, double max_speed) {
  StatusOr<Path> path = Path::FromPoints(points, closed, ds_m);
  if (!path.ok()) return 0.0;
  const int n = path->num_nodes();
  std::vector<double> kappa(n);
  for (int i = 0; i < n; ++i) kappa[i] = path->Curvature(path->node_s(i));
  SpeedProfileOptions sp;
  sp.mu = mu;
  sp.gravity_mps2 = gravity;
  sp.max_speed_mps = max_speed;
  sp.max_accel_mps2 = sp.max_decel_mps2 = mu * gravity;
  sp.min_speed_mps = 0.1;
  const std::vector<double> v = QuasiSteadySpeedProfile(kappa, path->node_spacing_m(), closed, sp);
  double t = 0.0;
  const int intervals = closed ? n : n - 1;
  for (int k = 0; k < intervals; ++k) {
    t += 2 * path->node_spacing_m() / (v[k] + v[(k + 1) % n]);
  }
  return t;
}

double PointMassLapTime(const Plan& plan) {
  std::vector<Eigen::Vector2d> pts;
  for (const PlanNode& n : plan.nodes) pts.push_back({n.x_m, n.y_m});
  const double ds =
      plan.summary.grid_spacing_m > 0 ? plan.summary.grid_spacing_m : plan.options.ds_m;
  return PointMassLapTime(pts, plan.closed, std::min(ds, 1.0), plan.options.vehicle.surface.mu,
                          plan.options.vehicle.gravity_mps2, plan.options.max_speed_mps);
}

std::string PlanToCsv(const Plan& plan) {
  std::ostringstream os;
  os << std::setprecision(10);
  os << "# driftlab plan: track " << plan.track_name << ", " << (plan.closed ? "closed" : "open")
     << ", lap time " << plan.lap_time_s << " s\n";
  os << "# summary: " << PlanSummaryJson(plan) << "\n";
  os << "# s_m,x_m,y_m,yaw_rad,speed_mps,sideslip_rad,yaw_rate_radps,offset_m,heading_error_rad,"
        "steer_rad,slip_ratio,time_s\n";
  for (const PlanNode& n : plan.nodes) {
    os << n.s_m << "," << n.x_m << "," << n.y_m << "," << n.yaw_rad << "," << n.speed_mps << ","
       << n.sideslip_rad << "," << n.yaw_rate_radps << "," << n.offset_m << ","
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
  os << "{\"track\":" << JsonString(plan.track_name)
     << ",\"closed\":" << (plan.closed ? "true" : "false") << ",\"lap_time_s\":" << plan.lap_time_s
     << ",\"converged\":" << (s.converged ? "true" : "false")
     << ",\"termination\":" << JsonString(s.termination)
     << ",\"outer_iterations\":" << s.outer_iterations
     << ",\"inner_iterations\":" << s.inner_iterations << ",\"solve_time_s\":" << s.solve_time_s
     << ",\"final_penalty\":" << s.final_penalty << ",\"max_scaled_defect\":" << s.max_scaled_defect
     << ",\"max_boundary_violation_m\":" << s.max_boundary_violation_m
     << ",\"max_bound_violation\":" << s.max_bound_violation
     << ",\"lap_time_change\":" << s.lap_time_change << ",\"optimality\":";
  // Not measured when Ceres failed on the first inner solve; JSON has no infinity.
  if (std::isfinite(s.optimality)) {
    os << s.optimality;
  } else {
    os << "null";
  }
  os << ",\"nodes\":" << s.nodes << ",\"max_sideslip_deg\":" << RadToDeg(max_beta)
     << ",\"mean_abs_sideslip_deg\":" << RadToDeg(mean_beta) << ",\"max_speed_mps\":" << max_v
     << ",\"point_mass_lap_time_s\":" << PointMassLapTime(plan)
     << ",\"options\":{\"ds_m\":" << o.ds_m << ",\"coarse_levels\":" << o.coarse_levels
     << ",\"min_speed_mps\":" << o.min_speed_mps << ",\"max_speed_mps\":" << o.max_speed_mps
     << ",\"max_sideslip_rad\":" << o.max_sideslip_rad
     << ",\"max_yaw_rate_radps\":" << o.max_yaw_rate_radps
     << ",\"max_heading_error_rad\":" << o.max_heading_error_rad
     << ",\"max_steer_rad\":" << o.max_steer_rad
     << ",\"min_slip_ratio\":" << o.slip_ratio_range().min
     << ",\"control_rate_weight\":" << o.control_rate_weight
     << ",\"grid_spacing_m\":" << s.grid_spacing_m
     << ",\"max_outer_iterations\":" << o.max_outer_iterations
     << ",\"max_inner_iterations\":" << o.max_inner_iterations
     << ",\"initial_penalty\":" << o.initial_penalty << ",\"max_penalty\":" << o.max_penalty
     << ",\"num_threads\":" << o.num_threads
     << ",\"sparse_backend\":" << static_cast<int>(o.sparse_backend)
     << ",\"use_dogleg\":" << (o.use_dogleg ? "true" : "false")
     << ",\"max_slip_ratio\":" << o.slip_ratio_range().max
     << ",\"slip_bound_fraction\":" << o.slip_bound_fraction
     << ",\"boundary_margin_m\":" << o.boundary_margin_m
     << ",\"defect_tolerance\":" << o.defect_tolerance
     << ",\"boundary_tolerance_m\":" << o.boundary_tolerance_m
     << ",\"optimality_tolerance\":" << o.optimality_tolerance
     << "},\"vehicle\":{\"mass_kg\":" << v.mass_kg << ",\"cg_to_front_m\":" << v.cg_to_front_m
     << ",\"cg_to_rear_m\":" << v.cg_to_rear_m << ",\"yaw_inertia_kgm2\":" << v.yaw_inertia_kgm2
     << ",\"wheel_radius_m\":" << v.wheel_radius_m << ",\"width_m\":" << v.width_m
     << ",\"gravity_mps2\":" << v.gravity_mps2 << ",\"surface\":" << JsonString(v.surface.name)
     << ",\"mu\":" << v.surface.mu << ",\"tyre_b\":" << v.surface.tyre.stiffness_b
     << ",\"tyre_c\":" << v.surface.tyre.shape_c << ",\"tyre_e\":" << v.surface.tyre.curvature_e
     << "}}";
  return os.str();
}

}  // namespace driftlab
