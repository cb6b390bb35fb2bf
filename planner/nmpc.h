// NmpcTracker: a nonlinear model-predictive controller that tracks a minimum-lap-time plan
// (its states and its controls) with the planning model (sim/vehicle.h), solved on Ceres at
// every control step over a receding horizon, warm-started from the previous solution.
//
// State (Frenet, on the track centreline): s, l, dpsi, v, beta, r, and the front wheel's
// actual angle (a first-order steering actuator with the plant's time constant and rate limit,
// which the planning model lacks; off: the angle is the command). Controls: the steer command
// and the rear slip ratio, piecewise constant over kIntervals intervals of interval_s. The cost
// sums, at each interval's end, the squared weighted errors to the plan at the predicted s
// (l, dpsi, v, beta, r), the controls' distance to the plan's and their change from the
// previous interval, and a hinge on the track's edges (less a margin). Controls are bounded
// (steer within the plant's lock, slip ratio within the plan's bounds). docs/nmpc.md.
#ifndef DRIFTLAB_PLANNER_NMPC_H_
#define DRIFTLAB_PLANNER_NMPC_H_

#include <array>
#include <memory>
#include <vector>

#include "base/status.h"
#include "planner/planner.h"
#include "sim/track.h"
#include "sim/vehicle.h"

namespace driftlab {

struct NmpcOptions {
  static constexpr int kIntervals = 15;  // Horizon intervals (the Jacobian's size is fixed).
  double interval_s = 0.1;               // Horizon: kIntervals * interval_s = 1.5 s.
  int substeps = 2;                      // RK4 steps per interval.
  // Weights (each residual is weight * error; errors in m, rad, m/s, rad/s).
  double w_offset = 3.0, w_heading = 4.0, w_speed = 1.0, w_sideslip = 3.0, w_yaw_rate = 0.5;
  double w_steer = 2.0, w_slip = 2.0;            // Distance to the plan's controls.
  double w_steer_rate = 6.0, w_slip_rate = 3.0;  // Change between intervals, per interval.
  double w_boundary = 30.0;                      // Per metre beyond edge - margin.
  double boundary_margin_m = 1.0;                // Half the body (0.9 m) and some room.
  // The plant's steering actuator; time constant 0: none (the planning model as it is).
  double steer_time_constant_s = 0.08;
  double max_steer_rate_radps = 1.5;
  double max_steer_rad = 0.5235987755982988;
  int max_iterations = 8;           // Levenberg-Marquardt iterations per solve.
  double max_solve_time_s = 0.035;  // Wall-clock cap per solve (the step is 50 ms).
  Status IsValid() const;
};

// The tracker's state (Frenet on the track's centreline).
struct NmpcState {
  double s_m = 0, l_m = 0, dpsi_rad = 0, v_mps = 0, beta_rad = 0, r_radps = 0;
  double steer_rad = 0;  // The front wheel's actual angle.
};

struct NmpcSolution {
  std::array<PlanningControls, NmpcOptions::kIntervals> controls;  // Per interval.
  std::array<NmpcState, NmpcOptions::kIntervals> predicted;        // At each interval's end.
  int iterations = 0;
  double solve_time_s = 0.0;      // Wall clock.
  double solve_cpu_time_s = 0.0;  // This thread's CPU time (unaffected by a busy machine).
  double cost = 0.0;
};

class NmpcTracker {
 public:
  // `plan`'s nodes and its vehicle (options.vehicle, slip-ratio bounds) on `track`.
  static StatusOr<std::unique_ptr<NmpcTracker>> Create(const Plan& plan,
                                                       std::shared_ptr<const Track> track,
                                                       const NmpcOptions& options = {});
  ~NmpcTracker();
  // Forgets the warm start (a new episode).
  void Reset();
  // Solves from `x` (the previous solution, shifted by `elapsed_s`, as the initial guess; the
  // plan's controls at the first solve). `previous` is the command applied last (rate cost).
  StatusOr<NmpcSolution> Solve(const NmpcState& x, const PlanningControls& previous,
                               double elapsed_s);
  // The planning model with the actuator, integrated over dt_s under constant `u` (RK4, the
  // same as the horizon's rollout): the tracker's own prediction.
  NmpcState Predict(const NmpcState& x, const PlanningControls& u, double dt_s) const;
  // The plan at arc length s (wrapped on a closed track): its states and controls.
  PlanNode PlanAt(double s_m) const;
  const NmpcOptions& options() const { return options_; }
  const VehicleParams& vehicle() const;
  double min_slip_ratio() const;
  double max_slip_ratio() const;

  struct Tables;

 private:
  NmpcTracker() = default;
  NmpcOptions options_;
  std::unique_ptr<Tables> t_;
  std::vector<double> warm_;  // 2 * kIntervals controls of the last solution.
};

}  // namespace driftlab

#endif  // DRIFTLAB_PLANNER_NMPC_H_
