// NmpcController: the NMPC tracker (planner/nmpc.h) driving a DriftEnv's plant as a Controller
// (sim/controller.h). Each step it reads the plant's state (pose to Frenet on the track, speed,
// sideslip, yaw rate, the front wheel's actual angle), solves the horizon, and sends the first
// interval's controls: the steer command as the normalised steer action, and the slip ratio
// through a rear-wheel-speed loop that inverts the plant's pedal map (the plant is driven by
// throttle, not slip: the torque that holds the commanded slip's tyre force, plus a correction
// of the wheel speed toward the commanded slip over 50 ms).
#ifndef DRIFTLAB_PLANNER_NMPC_CONTROLLER_H_
#define DRIFTLAB_PLANNER_NMPC_CONTROLLER_H_

#include <memory>
#include <string>
#include <vector>

#include "planner/nmpc.h"
#include "sim/controller.h"
#include "sim/env.h"

namespace driftlab {

class NmpcController final : public Controller {
 public:
  // Tracks `plan` on the env's track; the steer bound is the env's steer action limit of the
  // plant's lock, the actuator the plant's.
  static StatusOr<std::unique_ptr<NmpcController>> Create(const Plan& plan, const DriftEnv& env,
                                                          NmpcOptions options = {});
  std::string name() const override { return "nmpc"; }
  void Reset(const DriftEnv& env) override;
  Status Act(const DriftEnv& env, const std::vector<double>& observation, double* action) override;
  // The solve time of every Act since Reset, s: wall clock, and this thread's CPU time.
  const std::vector<double>& solve_times_s() const { return solve_times_; }
  const std::vector<double>& solve_cpu_times_s() const { return solve_cpu_times_; }
  const NmpcTracker& tracker() const { return *nmpc_; }

  // The throttle at which the plant's rear axle gives `torque_nm` at wheel speed `omega`
  // (its pedal map inverted; 0 or 1 beyond its range).
  static double ThrottleForTorque(const PlantParams& p, double torque_nm, double omega_radps);

 private:
  std::unique_ptr<NmpcTracker> nmpc_;
  PlanningControls applied_;
  double s_hint_ = 0.0;
  bool first_ = true;
  std::vector<double> solve_times_, solve_cpu_times_;
};

}  // namespace driftlab

#endif  // DRIFTLAB_PLANNER_NMPC_CONTROLLER_H_
