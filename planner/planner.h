// Minimum-lap-time drift planner (MLTDP, paper Sec. 3) on Ceres.
//
// The optimal control problem in the spatial domain: states [v, beta, r, l, dpsi] and controls
// [delta_f, lambda_r] at nodes along the track's arc length; objective the lap time
// integral (1 - l kappa) / (v cos(dpsi + beta)) ds; dynamics as trapezoidal collocation defects of
// the sim's planning model (sim/vehicle.h, instantiated with ceres::Jet); the paper's state and
// control bounds as Ceres parameter bounds; road-boundary constraints on the four body corners.
// Equality and inequality constraints are handled by an augmented-Lagrangian outer loop around
// Ceres (multipliers, a penalty schedule, slack variables bounded by Ceres). See docs/planner.md.
#ifndef DRIFTLAB_PLANNER_PLANNER_H_
#define DRIFTLAB_PLANNER_PLANNER_H_

#include <atomic>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "base/status.h"
#include "sim/track.h"
#include "sim/vehicle.h"

namespace driftlab {

struct PlannerOptions {
  VehicleParams vehicle;  // Paper Table 1 (plus width).
  double ds_m = 1.0;      // Grid spacing along the track.
  // Mesh continuation: solve first on grids this many times coarser (each level halves the
  // spacing down to ds_m). 0 = solve on the final grid only.
  int coarse_levels = 2;

  // Bounds (paper Sec. 3.3).
  double min_speed_mps = 1.0;  // The paper's 0, raised so that dt/ds stays finite.
  double max_speed_mps = 30.0;
  double max_sideslip_rad = 0.5235987755982988;    // pi/6.
  double max_yaw_rate_radps = 1.5707963267948966;  // pi/2.
  double max_heading_error_rad = 1.5707963267948966;
  double max_steer_rad = 0.5235987755982988;  // pi/6.
  // The paper bounds lambda_r >= -1 (a locked wheel, where s_x is infinite) and gives no upper
  // bound. Past the tyre's peak the force only falls, and the Magic Formula's top is so flat that
  // the gradient vanishes and Gauss-Newton stalls there (seen on norisring and nelson_ledges with
  // [-0.9, 1] on tarmac). So lambda_r stays on the rising side of the surface's curve, up to
  // `slip_bound_fraction` of the peak force (RisingSideSlipRatios, sim/surface.h): tarmac
  // [-0.114, 0.148], gravel [-0.307, 0.795], snow [-0.187, 0.299]. Either bound may be set
  // instead; PlanMinimumLapTime records the bounds it used in Plan::options.
  double slip_bound_fraction = 0.988;
  std::optional<double> min_slip_ratio;
  std::optional<double> max_slip_ratio;
  double boundary_margin_m = 0.05;  // Body corners stay this far inside the boundaries.
  // Weight of the control-rate regularisation, relative to the (normalised) lap time:
  // w * sum(((d delta/ds)^2 + (d lambda/ds)^2) / 0.1^2 * ds). Conditions the solve; its cost in
  // lap time is tabled in docs/planner.md.
  double control_rate_weight = 1e-3;

  // Convergence (all four must hold on the final grid): feasibility (defects, corners, bounds)
  // and first-order optimality (PlannerSummary::optimality).
  double defect_tolerance = 1e-6;  // Max |defect| / state scale; also the bounds' scaled excess.
  double boundary_tolerance_m = 1e-3;  // Max corner violation.
  // Max PlannerSummary::optimality on the final grid (coarse levels stop on feasibility and a
  // lap-time change of 1e-4). The lap-time change is reported but is no stopping rule there:
  // it can fall below 1e-6 while the objective is still moving (docs/planner.md).
  double optimality_tolerance = 1e-2;
  int max_outer_iterations = 30;
  // Ceres iterations per outer iteration. 60 left inner solves unfinished on long tracks, and the
  // penalty then grew until the optimality measure could not be met (docs/planner.md).
  int max_inner_iterations = 200;
  double initial_penalty = 10.0;
  double max_penalty = 1e10;
  int num_threads = 1;  // Ceres residual evaluation threads.
  // Sparse Cholesky library for Ceres' SPARSE_NORMAL_CHOLESKY (docs/benchmarks.md compares them).
  enum class SparseBackend { kSuiteSparse, kEigen, kCxSparse };
  SparseBackend sparse_backend = SparseBackend::kSuiteSparse;
  bool use_dogleg = true;  // Trust region: dogleg (measured faster) or LM.

  Status IsValid() const;
  // The slip-ratio bounds: the ones set, else those of the surface's curve.
  SlipRatioRange slip_ratio_range() const;
};

// One node of a plan.
struct PlanNode {
  double s_m = 0.0;                // Track arc length.
  double x_m = 0.0, y_m = 0.0;     // CG position.
  double yaw_rad = 0.0;            // Body heading psi = track heading + dpsi.
  double speed_mps = 0.0;          // v.
  double sideslip_rad = 0.0;       // beta.
  double yaw_rate_radps = 0.0;     // r.
  double offset_m = 0.0;           // l, left positive.
  double heading_error_rad = 0.0;  // dpsi.
  double steer_rad = 0.0;          // delta_f.
  double slip_ratio = 0.0;         // lambda_r.
  double time_s = 0.0;             // Time at this node from the start.
};

struct PlannerSummary {
  bool converged = false;
  std::string termination;  // Why the solve stopped, in words.
  int outer_iterations = 0;
  int inner_iterations = 0;  // Ceres iterations, all levels together.
  double solve_time_s = 0.0;
  double max_scaled_defect = 0.0;
  double max_boundary_violation_m = 0.0;
  double max_bound_violation = 0.0;  // Scaled excess over the speed, sideslip, steer, slip bounds.
  double lap_time_change = 0.0;      // Relative, last outer iteration.
  // First-order optimality of the returned iterate: the largest entry of the Lagrangian's
  // gradient (objective plus multipliers times constraint gradients, the multipliers at their
  // first-order estimates mu + rho c), projected onto the hard box, in scaled variables,
  // divided by the largest entry of the objective's gradient. 0 at a KKT point.
  double optimality = 0.0;
  double final_penalty = 0.0;
  int nodes = 0;
  double grid_spacing_m = 0.0;  // The spacing actually used (the track length / intervals).
};

struct Plan {
  std::string track_name;
  bool closed = true;
  double lap_time_s = 0.0;  // Closed: one lap; open: start to end.
  std::vector<PlanNode> nodes;
  PlannerSummary summary;
  PlannerOptions options;  // Model and solver parameters used.
};

// Progress of a solve: level (0 = coarsest), outer iteration, current lap time and violation.
struct PlannerProgress {
  int level = 0, levels = 1;
  int outer_iteration = 0;
  double lap_time_s = 0.0;
  double max_scaled_defect = 0.0;
};

// Cooperative cancellation and progress for long solves; both optional.
struct PlannerControl {
  const std::atomic<bool>* cancel = nullptr;
  // After each outer iteration.
  std::function<void(const PlannerProgress&)> on_progress;
  // After each inner (Ceres) iteration, with its number within the current inner solve (from
  // 1): a long inner solve still reports.
  std::function<void(int inner_iteration)> on_inner_iteration;
};

// Solves the minimum-lap-time problem on `track`. Fails with INVALID_ARGUMENT for invalid options
// or a track narrower than the car (naming where). A solve that does not converge still returns
// its best iterate, with summary.converged = false and the residuals in the summary. A cancelled
// solve fails with CANCELLED.
StatusOr<Plan> PlanMinimumLapTime(const Track& track, const PlannerOptions& options,
                                  const PlannerControl& control = {});

// Lap time of a point mass on the path through `points` whose total acceleration is at most
// mu g and whose speed is capped: its time-optimal speed profile on that path (quasi-steady,
// forward and backward passes in the friction circle). On a plan's own path it is a lower bound
// of the plan's lap time, since the single-track model's tyre forces sum to at most mu m g.
double PointMassLapTime(const std::vector<Eigen::Vector2d>& points, bool closed, double ds_m,
                        double mu, double gravity_mps2, double max_speed_mps);
// The same on the plan's own path, with the plan's friction, gravity and speed cap.
double PointMassLapTime(const Plan& plan);

// Writes the plan as CSV: a '#' header with the summary and parameters, then one row per node
// (s_m,x_m,y_m,yaw_rad,speed_mps,sideslip_rad,yaw_rate_radps,offset_m,heading_error_rad,
// steer_rad,slip_ratio,time_s).
std::string PlanToCsv(const Plan& plan);
// The summary and the parameters as one JSON object.
std::string PlanSummaryJson(const Plan& plan);

}  // namespace driftlab

#endif  // DRIFTLAB_PLANNER_PLANNER_H_
