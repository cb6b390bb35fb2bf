// Rewards of the drift environment: the paper's instant reward (Eq. reward, with the
// speed-threshold discount K) and end reward (Eq. rend), and the Cai et al. (2020) preset.
// Every coefficient of the paper's Table 3 lives in RewardConfig. Decisions where the paper is
// loose are in docs/paper-notes.md.
#ifndef DRIFTLAB_SIM_REWARD_H_
#define DRIFTLAB_SIM_REWARD_H_

#include <string>

#include "base/status.h"

namespace driftlab {

// Why an episode ended.
enum class EndReason {
  kNone = 0,   // Still running.
  kCollision,  // A vehicle corner left the track.
  kRollover,   // Lateral load transfer beyond the rollover proxy.
  kUTurn,      // Heading error reached the U-turn threshold (180 deg).
  kGoal,       // Reached the end of the track (a full lap on a closed track).
  kMaxSteps,   // Truncated: the step limit, not a terminal state.
};

// "collision", "rollover", "u_turn", "goal", "max_steps" or "none".
const char* EndReasonName(EndReason reason);

struct RewardConfig {
  enum class Preset { kPaper, kCai2020 };
  Preset preset = Preset::kPaper;

  // Paper Eq. (reward): r_ey = exp(-e_y^2 / k1) with e_y in m; r_epsi = r_ebeta =
  // 2 exp(-x^2 / k2) - 1 with x in degrees, wrapped to [-180, 180]; r_ev = exp(-e_v^2 / k3)
  // with e_v in m/s.
  double k1_m2 = 8.0;
  double k2_deg2 = 3200.0;
  double k3_m2ps2 = 5.0;
  // Instant reward weights [k_ey, k_epsi, k_ebeta, k_ev].
  double weight_lateral = 20.0;
  double weight_heading = 40.0;
  double weight_sideslip = 20.0;
  double weight_speed = 40.0;
  // Below speed_threshold_mps the instant reward is multiplied by speed_discount (K).
  double speed_discount = 0.5;
  double speed_threshold_mps = 5.0;

  // Paper Eq. (rend). Failure: -k4 exp(k5 t); goal: k6 exp(k7 (t - T_total)), t the episode time
  // and T_total the reference's time over the same distance (the MLT lap time on a lap).
  bool end_reward = true;
  double k4 = 1e5;
  double k5_per_s = -0.05;
  double k6 = 1e5;
  double k7_per_s = -0.2;
  // The paper penalises collision and rollover; a U-turn (spin) ends the episode too and gets
  // the same failure penalty, so that spinning out is never better than crashing.
  bool penalise_u_turn = true;

  // Cai et al. 2020: v (40 exp(-0.5 e_dis) + 40 exp(-0.1 |e_psi deg|) + 20 exp(-0.1 |e_beta deg|)),
  // halved below cai_half_speed_mps.
  double cai_half_speed_mps = 6.0;

  // The preset's coefficients: kPaper as above; kCai2020 with its instant reward and no end
  // reward (its episodes simply end on collision).
  static RewardConfig ForPreset(Preset preset);
  // Parses "paper" or "cai2020".
  static StatusOr<Preset> ParsePreset(const std::string& name);

  Status IsValid() const;
};

// The terms of one step's instant reward.
struct RewardTerms {
  double lateral = 0.0;   // r_ey.
  double heading = 0.0;   // r_epsi.
  double sideslip = 0.0;  // r_ebeta.
  double speed = 0.0;     // r_ev.
  double instant = 0.0;   // R*_instant after the speed discount (or Cai's reward).
  double end = 0.0;       // R_end, non-zero on the last step only.
  double total = 0.0;     // instant + end.
  // The factor on the weighted terms: K below the speed threshold, else 1 (paper); the speed v,
  // halved below cai_half_speed_mps (Cai).
  double scale = 1.0;
};

// A step's reward in parts, in reward units, that sum to RewardTerms::total (up to rounding):
// each instant term times its weight and RewardTerms::scale, then the end reward. Names, in
// order, are kRewardPartNames (Cai's reward has no speed term: its part is 0).
constexpr int kRewardParts = 5;
extern const char* const kRewardPartNames[kRewardParts];  // lateral heading sideslip speed end
void RewardParts(const RewardConfig& config, const RewardTerms& terms, double* parts);

// Instant reward for tracking errors e_y (m), e_psi, e_beta (rad, any range: wrapped), e_v (m/s)
// at `speed_mps`.
RewardTerms InstantReward(const RewardConfig& config, double e_y_m, double e_psi_rad,
                          double e_beta_rad, double e_v_mps, double speed_mps);

// End reward for an episode that ended for `reason` after `time_s`, against the reference time
// `reference_time_s` over the same distance. Zero for kNone and kMaxSteps.
double EndReward(const RewardConfig& config, EndReason reason, double time_s,
                 double reference_time_s);

}  // namespace driftlab

#endif  // DRIFTLAB_SIM_REWARD_H_
