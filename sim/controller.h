// Controller: what drives a DriftEnv lap by lap: the classical path tracker
// (trainer/classical_controller.h), a trained policy (trainer/evaluation.cc) and the NMPC
// tracker (planner/nmpc.h) share it, so that evaluation, the server's evaluate job, studies
// and the Python env drive any of them the same way.
#ifndef DRIFTLAB_SIM_CONTROLLER_H_
#define DRIFTLAB_SIM_CONTROLLER_H_

#include <string>
#include <vector>

#include "base/status.h"
#include "sim/env.h"

namespace driftlab {

class Controller {
 public:
  virtual ~Controller() = default;
  // The method's name as laps store it ("classical", "nmpc", a preset's name).
  virtual std::string name() const = 0;
  // Called after every env.Reset, before the episode's first Act.
  virtual void Reset(const DriftEnv& env) = 0;
  // The action for the env's current state, inside env.action_spec(); `action` has
  // env.action_spec().size() elements, `observation` is the env's latest one. A failure ends
  // the evaluation: RunEvaluationLaps (trainer/evaluation.h) returns the status as it is.
  virtual Status Act(const DriftEnv& env, const std::vector<double>& observation,
                     double* action) = 0;
};

}  // namespace driftlab

#endif  // DRIFTLAB_SIM_CONTROLLER_H_
