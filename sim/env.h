// DriftEnv: the RL environment of the paper's Sec. 4 on the plant (sim/plant.h).
//
// Observation (paper Eq. statespace), 8 + 3N values:
//   [e_y, de_y, e_psi, de_psi, e_beta, de_beta, e_v, de_v,   errors to the reference and rates
//    beta_ref_1 .. beta_ref_N,                              reference sideslip ahead
//    x_1, y_1, .., x_N, y_N]                                reference points ahead, vehicle frame
// then, when EnvConfig asks for them (tuned presets), the vehicle state (6) and the reference's
// speed and steer ahead (2N).
// Action (paper Eq. actionspace): [steer in [-0.8, 0.8], throttle in [0.6, 1]] (normalised;
// steer 1 = full lock), smoothed by Adaptive Action Smoothing before it reaches the plant.
// Reward: sim/reward.h. Termination: collision, rollover, U-turn, goal; truncation at max_steps
// is reported apart. See docs/env.md.
#ifndef DRIFTLAB_SIM_ENV_H_
#define DRIFTLAB_SIM_ENV_H_

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "base/status.h"
#include "sim/plant.h"
#include "sim/reference.h"
#include "sim/reward.h"
#include "sim/track.h"

namespace driftlab {

// Names, shape and bounds of a flat vector (EnvPool style).
struct BoxSpec {
  std::vector<std::string> names;
  std::vector<double> low, high;
  // Typical magnitude of each element (observations only; empty for actions): what a learner
  // divides by to bring its inputs to O(1). Not a bound: values may exceed it several times.
  std::vector<double> scale;
  int size() const { return static_cast<int>(names.size()); }
  // Whether `value` is an acceptable element k: finite and inside [low, high] up to a float32
  // rounding of the bound (relative 1e-6), so that a policy's float32 0.8 (0.800000012) is the
  // bound 0.8. Accepted values are clamped to the bounds before use.
  bool Accepts(int k, double value) const;
  // "<value> is outside [low, high]" for element k, the value printed with enough digits to
  // differ from the bound it exceeds (0.800001, not 0.8).
  std::string OutsideMessage(int k, double value) const;
};

// Adaptive Action Smoothing (paper Eq. action): a_t = L a_{t-1} + (I - L) a_net with
// L = diag(lambda_steer(v), lambda_throttle), lambda_steer rising linearly from
// steer_lambda_min at v_min_mps to steer_lambda_max at v_max_mps (clamped outside).
struct ActionSmoothingConfig {
  bool enabled = true;
  double steer_lambda_min = 0.3;
  double steer_lambda_max = 0.7;
  double v_min_mps = 16.67;  // Paper Table 3 "[16.67, 20] km/h": read as m/s (60 and 72 km/h).
  double v_max_mps = 20.0;
  double throttle_lambda = 0.2;
};

struct EnvConfig {
  PlantParams plant;
  RewardConfig reward;
  ActionSmoothingConfig smoothing;
  double control_dt_s = 0.05;        // 20 Hz.
  int lookahead_points = 10;         // N.
  double lookahead_spacing_m = 3.0;  // Reference points every this many metres ahead.
  // Action bounds (paper: steer [-0.8, 0.8] of full lock, throttle [0.6, 1]).
  double steer_action_limit = 0.8;
  double throttle_min = 0.6;
  double throttle_max = 1.0;
  // Steps before truncation; 0 = automatic: 3 x the reference time over the episode + 10 s.
  int max_steps = 0;
  double u_turn_heading_error_rad = 3.14159265358979323846;
  // Start: at the reference's start (s = 0) or, when random_start on a closed reference, at a
  // point drawn from the seed. The car starts with the reference's speed, sideslip and yaw rate,
  // capped at max_start_speed_mps.
  bool random_start = false;
  double max_start_speed_mps = 1e9;
  // Laps to the goal on a closed track.
  int goal_laps = 1;
  // Accept a reference planned on another surface than the plant's (Reference::surface()).
  bool allow_surface_mismatch = false;

  // Beyond the paper (the tuned presets; docs/env.md, "Beyond the paper"). The defaults are the
  // paper's: every one of these off.
  // Observe the car's own state after the paper's 8 + 3N values (6 values): speed (m/s), yaw
  // rate (rad/s), front wheel angle on the actuator (rad), rear slip ratio, and the previous
  // applied action (the AAS memory: steer, throttle). With them the state is Markov for the
  // smoothing and the actuator.
  bool observe_vehicle_state = false;
  // Observe at each look-ahead point the reference's speed less the car's (m/s) and its front
  // wheel angle (rad; 0 on a reference without controls): what the car must do there (2N values,
  // after the vehicle state).
  bool observe_reference_ahead = false;
  // Start in the reference's state: its front wheel angle on the actuator and (normalised) in the
  // AAS memory, its rear slip ratio on the wheel, the throttle memory mid-range. Otherwise the
  // wheel rolls, the steer is 0 and the memory [0, throttle_min].
  bool start_in_reference_state = false;
  // The steer action is a residual on the reference's front wheel angle `steer_feedforward_s`
  // ahead of the car (a feed-forward): applied = clamp(action + delta_ref / max_steer, the steer
  // bounds), before AAS. Needs a reference with controls (a plan).
  bool steer_feedforward = false;
  double steer_feedforward_s = 0.1;  // Look-ahead of the feed-forward, s of the car's speed.

  Status IsValid() const;
};

// What one step reports beside the observation.
struct StepInfo {
  double time_s = 0.0;               // Episode time.
  double track_s_m = 0.0;            // Arc length of the CG on the track centreline.
  double progress_m = 0.0;           // Distance along the track since the start.
  double centreline_offset_m = 0.0;  // Lateral offset from the centreline, left positive.
  double speed_mps = 0.0;
  double sideslip_rad = 0.0;
  double yaw_rate_radps = 0.0;
  double lateral_error_m = 0.0;     // e_y to the reference path.
  double heading_error_rad = 0.0;   // e_psi, wrapped.
  double sideslip_error_rad = 0.0;  // e_beta.
  double speed_error_mps = 0.0;     // e_v.
  double steer_rad = 0.0;           // Front wheel angle applied (after the actuator).
  double steer_action = 0.0;        // Smoothed normalised action sent to the plant.
  double throttle_action = 0.0;
  double x_m = 0.0, y_m = 0.0, yaw_rad = 0.0;
  double lap_time_s = 0.0;  // Time at the goal line (interpolated), on kGoal.
  RewardTerms reward;
};

// Where one episode starts (DriftEnv::Reset): at most one of the three; none set starts as
// EnvConfig::random_start says.
struct EpisodeStart {
  // On the reference, at its point nearest the track's centreline at this arc length, in
  // [0, track length) m.
  std::optional<double> track_s_m;
  // The same at lap_fraction x the track's length, lap_fraction in [0, 1).
  std::optional<double> lap_fraction;
  // true: at a point of a closed reference drawn from the seed; false: at the reference's start.
  std::optional<bool> random_start;

  // INVALID_ARGUMENT naming the field ("start_s_m", "start_fraction", "random_start") for a
  // value out of range, more than one given, or a random start on an open reference.
  Status IsValid(const Track& track, const Reference& reference) const;
};

struct StepResult {
  std::vector<double> observation;
  double reward = 0.0;
  bool terminated = false;  // Collision, rollover, U-turn or goal.
  bool truncated = false;   // max_steps reached without termination.
  EndReason end_reason = EndReason::kNone;
  StepInfo info;
};

class DriftEnv {
 public:
  // Validates the config and that the reference lies on the track.
  static StatusOr<std::unique_ptr<DriftEnv>> Create(std::shared_ptr<const Track> track,
                                                    std::shared_ptr<const Reference> reference,
                                                    const EnvConfig& config);

  const BoxSpec& observation_spec() const { return obs_spec_; }
  const BoxSpec& action_spec() const { return action_spec_; }
  const EnvConfig& config() const { return config_; }
  const Track& track() const { return *track_; }
  const Reference& reference() const { return *reference_; }
  int max_steps() const { return max_steps_; }

  // Starts an episode; `seed` draws the plant's friction and mass (and the start point when
  // random_start). Writes the first observation.
  void Reset(uint64_t seed, std::vector<double>* observation, StepInfo* info = nullptr);
  // The same, starting where `start` says; `start` must be valid (EpisodeStart::IsValid).
  void Reset(uint64_t seed, const EpisodeStart& start, std::vector<double>* observation,
             StepInfo* info = nullptr);
  // Advances one control step. Fails with INVALID_ARGUMENT (naming the element, its value and
  // the allowed range) for a wrong size, NaN or out-of-range action, and FAILED_PRECONDITION
  // before Reset or after the episode ended.
  Status Step(const double* action, int size, StepResult* result);

  bool episode_done() const { return done_; }
  const Plant& plant() const { return plant_; }

 private:
  DriftEnv(std::shared_ptr<const Track> track, std::shared_ptr<const Reference> reference,
           const EnvConfig& config);
  // Tracking errors at the current plant state; updates the reference hint.
  void ComputeErrors(double* e_y, double* e_psi, double* e_beta, double* e_v);
  void WriteObservation(double e_y, double e_psi, double e_beta, double e_v,
                        std::vector<double>* obs) const;
  bool CornersInside(double cg_s) const;
  void FillInfo(StepInfo* info) const;
  // The reference's front wheel angle at the feed-forward's look-ahead, normalised to full lock.
  double FeedforwardSteer() const;

  std::shared_ptr<const Track> track_;
  std::shared_ptr<const Reference> reference_;
  EnvConfig config_;
  BoxSpec obs_spec_, action_spec_;
  Plant plant_;
  int max_steps_ = 0;

  // Episode state.
  bool started_ = false, done_ = false;
  int steps_ = 0;
  double track_s_ = 0.0, track_l_ = 0.0, progress_ = 0.0, distance_prev_ = 0.0,
         goal_progress_ = 0.0, reference_time_ = 0.0;
  double ref_sigma_ = 0.0, start_sigma_ = 0.0;
  double prev_e_[4] = {0, 0, 0, 0};  // e_y, e_psi, e_beta, e_v of the last step.
  double rate_e_[4] = {0, 0, 0, 0};
  double heading_error_unwrapped_ = 0.0;
  double action_[2] = {0.0, 0.6};  // Last smoothed action.
  double lap_time_ = 0.0;
};

}  // namespace driftlab

#endif  // DRIFTLAB_SIM_ENV_H_
