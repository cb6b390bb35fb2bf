// Internals of the planner that its tests check directly (planner_test.cc checks the interval
// cost's hand-assembled Jacobian against numerical derivatives). Not part of the planner's API:
// include it only from planner.cc and planner's tests.
#ifndef DRIFTLAB_PLANNER_PLANNER_INTERNAL_H_
#define DRIFTLAB_PLANNER_PLANNER_INTERNAL_H_

#include <ceres/ceres.h>

#include <cmath>
#include <vector>

#include "sim/vehicle.h"

namespace driftlab {
namespace planner_internal {

// Node variables z = [v, beta, r, l, dpsi, delta, lambda].
constexpr int kNz = 7;
enum NodeVariable { kV = 0, kBeta, kR, kL, kDpsi, kDelta, kLambda };
// Defect scales: a defect of one scale unit is "large". Scaled defects are dimensionless.
constexpr double kDefectScale[5] = {10.0, 0.5, 1.0, 1.0, 0.5};

// Shared augmented-Lagrangian state read by every cost function.
struct Multipliers {
  double rho = 10.0;
  std::vector<double> defect;  // 5 per interval.
  std::vector<double> corner;  // 11 per node: the four corners, then the AL-handled bounds.
};

// The planning model at every node, evaluated once per Ceres evaluation (with 7-dimensional
// Jets for the Jacobians) and shared by the interval costs: each node's dynamics would otherwise
// be differentiated three times, with 14-dimensional Jets.
struct NodeRates {
  double f[5];        // d/ds of [v, beta, r, l, dpsi].
  double df[5][kNz];  // Their derivatives w.r.t. the node's variables.
  double dtds;        // dt/ds, the objective's integrand.
  double ddtds[kNz];
  bool valid;  // s_dot large enough.
};

// The NodeRates of every node at the variables `z` (kNz per node) on a grid with curvatures
// `kappa` (1/m, one per node). Ceres refreshes it before each evaluation; the pointers must
// outlive it.
class NodeCache : public ceres::EvaluationCallback {
 public:
  NodeCache(const VehicleParams* p, const std::vector<double>* kappa, std::vector<double>* z)
      : p_(p), kappa_(kappa), z_(z), nodes_(kappa->size()) {}

  void PrepareForEvaluation(bool evaluate_jacobians, bool new_evaluation_point) override {
    if (!new_evaluation_point && (!evaluate_jacobians || have_jacobians_)) return;
    Refresh(evaluate_jacobians);
  }

  // Recomputes every node at the current variables, with their derivatives when `jacobians`.
  void Refresh(bool jacobians);

  const NodeRates& node(int k) const { return nodes_[k]; }

 private:
  const VehicleParams* p_;
  const std::vector<double>* kappa_;
  std::vector<double>* z_;
  std::vector<NodeRates> nodes_;
  bool have_jacobians_ = false;
};

// Everything of interval k (nodes k and j) in one residual block (fewer blocks: Ceres' per-block
// overhead was a third of the evaluation time):
// - residuals 0..4, the trapezoidal collocation defect (paper Eq. state_equ in the spatial
//   form) x_{k+1} - x_k - ds/2 (f(z_k) + f(z_{k+1})), scaled, as AL terms sqrt(rho) (c + mu/rho);
// - residual 5, the objective: sqrt(w ds (T_k + T_{k+1})) squared over 2 is w times the
//   trapezoidal lap-time integral (w normalises the lap time to ~1);
// - residuals 6, 7, the control-rate regularisation sqrt(2 w_u / ds) (u_{k+1} - u_k) / 0.1, which
//   gives the Gauss-Newton model curvature where the lap time alone leaves it flat (chattering
//   controls).
// The rates f and T come from `cache` (refreshed at the parameters), and the Jacobians are
// assembled by hand from the cache's derivatives.
class IntervalCost : public ceres::SizedCostFunction<8, kNz, kNz> {
 public:
  IntervalCost(const NodeCache* cache, int k, int j, double ds, double time_weight,
               double rate_weight, const Multipliers* m)
      : cache_(cache),
        k_(k),
        j_(j),
        ds_(ds),
        time_weight_(time_weight),
        rate_scale_(std::sqrt(2.0 * rate_weight / ds) / 0.1),
        m_(m) {}

  bool Evaluate(const double* const* x, double* res, double** jac) const override;

 private:
  const NodeCache* cache_;
  int k_, j_;
  double ds_, time_weight_, rate_scale_;
  const Multipliers* m_;
};

}  // namespace planner_internal
}  // namespace driftlab

#endif  // DRIFTLAB_PLANNER_PLANNER_INTERNAL_H_
