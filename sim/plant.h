// Plant: the simulated car the RL agent drives. Higher fidelity than the planning model
// (sim/vehicle.h), so that a controller trained on it faces a model gap as the paper's CARLA car
// did: a driven rear wheel with its own spin dynamics (throttle -> torque -> wheel speed -> slip),
// steering actuator lag and rate limit, longitudinal load transfer, drag and rolling resistance,
// an optional one-step action latency, and per-episode randomisation of friction and mass.
// Integrated with fixed substeps; deterministic for a seed. See docs/plant.md.
#ifndef DRIFTLAB_SIM_PLANT_H_
#define DRIFTLAB_SIM_PLANT_H_

#include <cstdint>

#include "base/status.h"
#include "sim/vehicle.h"

namespace driftlab {

struct PlantParams {
  VehicleParams vehicle;                // Mass, geometry, tyre (same Magic Formula), mu.
  double cg_height_m = 0.55;            // For load transfer and the rollover proxy.
  double axle_track_m = 1.55;           // Left-right wheel distance, for the rollover proxy.
  double wheel_inertia_kgm2 = 1.2;      // Rear axle: both wheels plus driveline, reflected.
  double max_drive_torque_nm = 2400.0;  // At the rear axle, after gearing.
  double max_power_w = 100e3;           // Engine power at full throttle.
  // Pedal map: the drive torque is throttle^exponent of what the engine can give (a progressive
  // pedal), less engine braking (1 - throttle) * engine_brake_nmps * omega. Together they give
  // the throttle a speed-setting character: steady speed on a straight ~17 m/s at throttle 0.6,
  // ~30 m/s at 0.8 (docs/plant.md).
  double throttle_exponent = 2.0;
  double engine_brake_nmps = 20.0;            // N m per rad/s of rear wheel speed.
  double max_wheel_speed_radps = 125.0;       // Rev limiter (~40 m/s at r_e 0.32 m).
  double max_steer_rad = 0.5235987755982988;  // Full lock at the front wheels (30 deg).
  double steer_time_constant_s = 0.08;        // First-order steering actuator lag.
  double max_steer_rate_radps = 1.5;          // Steering actuator rate limit (86 deg/s).
  double drag_area_m2 = 0.7;                  // C_d * A.
  double air_density_kgpm3 = 1.2;
  double rolling_resistance = 0.012;    // Coefficient times weight, opposing travel.
  double min_slip_speed_mps = 1.0;      // Slip denominators never fall below this speed.
  double substep_s = 0.005;             // Fixed integration substep.
  int action_latency_steps = 0;         // 0, or 1: a command acts one control step late.
  double friction_randomisation = 0.0;  // Per episode mu ~ U[mu (1 - f), mu (1 + f)].
  double mass_randomisation = 0.0;      // Per episode mass ~ U[m (1 - f), m (1 + f)].
  double rollover_load_transfer = 1.0;  // Lateral load-transfer ratio that counts as rollover.

  // OK, or the first invalid field with its value and allowed range.
  Status IsValid() const;
};

// Full state of the plant. Body frame: x forward, y left.
struct PlantState {
  double x_m = 0.0;
  double y_m = 0.0;
  double yaw_rad = 0.0;
  double vx_mps = 0.0;  // Body-frame longitudinal velocity of the CG.
  double vy_mps = 0.0;  // Body-frame lateral velocity of the CG.
  double yaw_rate_radps = 0.0;
  double wheel_speed_radps = 0.0;  // Rear wheel spin rate (omega).
  double steer_rad = 0.0;          // Actual front wheel angle (after the actuator).
  double ax_mps2 = 0.0;            // Body-frame accelerations of the CG at the last substep.
  double ay_mps2 = 0.0;
  double time_s = 0.0;

  double speed_mps() const;
  double sideslip_rad() const;  // atan2(v_y, v_x).
};

// The control input: front wheel angle command and throttle.
struct PlantCommand {
  double steer_rad = 0.0;  // Commanded front wheel angle, clamped to +-max_steer_rad.
  double throttle = 0.0;   // [0, 1], clamped.
};

class Plant {
 public:
  explicit Plant(const PlantParams& params);

  // Starts an episode at `initial`, drawing this episode's friction and mass from `seed`.
  // Resets the latency buffer to a zero command.
  void Reset(const PlantState& initial, uint64_t seed);
  // Advances by dt_s (rounded to a whole number of substeps, at least one) under `command`.
  void Step(const PlantCommand& command, double dt_s);

  const PlantState& state() const { return state_; }
  const PlantParams& params() const { return params_; }
  double episode_mu() const { return mu_; }
  double episode_mass_kg() const { return mass_kg_; }
  // Lateral load-transfer ratio 2 a_y h / (g t): |value| >= rollover_load_transfer is rollover.
  double load_transfer_ratio() const;
  // Slip of the rear tyre at the current state (drive-positive).
  double rear_slip_ratio() const;

 private:
  void Substep(const PlantCommand& command, double h);

  PlantParams params_;
  PlantState state_;
  PlantCommand pending_;  // The command waiting out the latency.
  double mu_ = 0.0;
  double mass_kg_ = 0.0;
  double yaw_inertia_kgm2_ = 0.0;
};

}  // namespace driftlab

#endif  // DRIFTLAB_SIM_PLANT_H_
