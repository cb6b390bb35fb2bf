// ClassicalController: a path-tracking steering law with a speed controller on the same
// reference the learned controllers get, needing no learning — the floor of every results
// table. Pure pursuit with a speed-scheduled look-ahead, yaw-rate damping, and a speed
// controller on the reference's speed profile previewed ahead, with traction control.
#ifndef DRIFTLAB_TRAINER_CLASSICAL_CONTROLLER_H_
#define DRIFTLAB_TRAINER_CLASSICAL_CONTROLLER_H_

#include <limits>
#include <string>
#include <vector>

#include "base/status.h"
#include "sim/controller.h"
#include "sim/env.h"
#include "sim/surface.h"

namespace driftlab {

struct ClassicalControllerConfig {
  double lookahead_min_m = 5.0;  // Pure-pursuit look-ahead: max(min, time * speed).
  double lookahead_time_s = 0.55;
  double yaw_rate_damping_s = 0.05;  // Steer correction per rad/s of yaw-rate error.
  double speed_scale = 1.0;          // Multiplies the reference speed.
  double speed_preview_s = 1.2;      // The target is the slowest reference speed this far ahead.
  double speed_gain = 0.25;          // Throttle per m/s of speed error.
  double slip_limit_rad = 0.12;      // Throttle fades out as |beta| grows to this (tarmac).
  // The pursued point keeps half the car's width plus this from either track edge where the
  // track is wide enough (else it takes the middle): a centreline near one edge (senato at
  // 220 m has 1.0 m of free width on the left) is tracked with room to spare.
  double edge_clearance_m = 0.35;
  // Engine braking (the plant's pedal map) is held to this fraction of the rear axle's grip,
  // mu * static rear load: lifting off at speed on a loose surface otherwise locks the driven
  // axle and spins the car (snow, nelson_ledges at 22 m/s).
  double engine_brake_grip_fraction = 0.5;
  Status IsValid() const;
  // The defaults with the traction limit scaled by the surface's peak slip against tarmac's: a
  // loose surface's tyre works at larger slip angles (gravel 0.40 rad, snow 0.21 rad).
  static ClassicalControllerConfig ForSurface(const Surface& surface);
};

class ClassicalController final : public Controller {
 public:
  // `config` must be valid (a programmer error otherwise).
  explicit ClassicalController(const ClassicalControllerConfig& config = {});
  const ClassicalControllerConfig& config() const { return c_; }
  // "classical".
  std::string name() const override;
  // Resets the reference hint; RunEvaluationLaps calls it at every episode start.
  void Reset(const DriftEnv& env) override;
  // The action for the env's current state (read from the plant, not from `observation`),
  // inside its action spec. Always OK.
  Status Act(const DriftEnv& env, const std::vector<double>& observation, double* action) override;

 private:
  ClassicalControllerConfig c_;
  double sigma_hint_ = std::numeric_limits<double>::quiet_NaN();
  double target_hint_ = std::numeric_limits<double>::quiet_NaN();  // On the track centreline.
};

}  // namespace driftlab

#endif  // DRIFTLAB_TRAINER_CLASSICAL_CONTROLLER_H_
