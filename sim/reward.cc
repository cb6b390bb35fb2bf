#include "sim/reward.h"

#include <cmath>
#include <sstream>

#include "base/angles.h"

namespace driftlab {

const char* EndReasonName(EndReason reason) {
  switch (reason) {
    case EndReason::kNone:
      return "none";
    case EndReason::kCollision:
      return "collision";
    case EndReason::kRollover:
      return "rollover";
    case EndReason::kUTurn:
      return "u_turn";
    case EndReason::kGoal:
      return "goal";
    case EndReason::kMaxSteps:
      return "max_steps";
  }
  return "unknown";
}

RewardConfig RewardConfig::ForPreset(Preset preset) {
  RewardConfig c;
  c.preset = preset;
  if (preset == Preset::kCai2020) c.end_reward = false;
  return c;
}

StatusOr<RewardConfig::Preset> RewardConfig::ParsePreset(const std::string& name) {
  if (name == "paper") return Preset::kPaper;
  if (name == "cai2020") return Preset::kCai2020;
  return Status::InvalidArgument("unknown reward preset '" + name + "' (known: paper, cai2020)");
}

Status RewardConfig::IsValid() const {
  auto bad = [](const char* f, double v, const char* range) {
    std::ostringstream os;
    os << "RewardConfig." << f << " = " << v << " is out of range " << range;
    return Status::InvalidArgument(os.str());
  };
  if (!(k1_m2 > 0)) return bad("k1_m2", k1_m2, "(0, inf)");
  if (!(k2_deg2 > 0)) return bad("k2_deg2", k2_deg2, "(0, inf)");
  if (!(k3_m2ps2 > 0)) return bad("k3_m2ps2", k3_m2ps2, "(0, inf)");
  if (!(speed_discount >= 0 && speed_discount <= 1)) {
    return bad("speed_discount", speed_discount, "[0, 1]");
  }
  for (double w : {weight_lateral, weight_heading, weight_sideslip, weight_speed, k4, k6,
                   speed_threshold_mps, cai_half_speed_mps}) {
    if (!std::isfinite(w)) return Status::InvalidArgument("RewardConfig has a non-finite weight");
  }
  if (!std::isfinite(k5_per_s) || !std::isfinite(k7_per_s)) {
    return Status::InvalidArgument("RewardConfig.k5_per_s and k7_per_s must be finite");
  }
  return Status::Ok();
}

namespace {
// Cai et al. 2020's weights of the lateral, heading and sideslip terms.
constexpr double kCaiWeights[3] = {40.0, 40.0, 20.0};
}  // namespace

const char* const kRewardPartNames[kRewardParts] = {"lateral", "heading", "sideslip", "speed",
                                                    "end"};

void RewardParts(const RewardConfig& c, const RewardTerms& t, double* parts) {
  if (c.preset == RewardConfig::Preset::kCai2020) {
    parts[0] = t.scale * kCaiWeights[0] * t.lateral;
    parts[1] = t.scale * kCaiWeights[1] * t.heading;
    parts[2] = t.scale * kCaiWeights[2] * t.sideslip;
    parts[3] = 0.0;
  } else {
    parts[0] = t.scale * c.weight_lateral * t.lateral;
    parts[1] = t.scale * c.weight_heading * t.heading;
    parts[2] = t.scale * c.weight_sideslip * t.sideslip;
    parts[3] = t.scale * c.weight_speed * t.speed;
  }
  parts[4] = t.end;
}

RewardTerms InstantReward(const RewardConfig& c, double e_y, double e_psi, double e_beta,
                          double e_v, double speed) {
  RewardTerms t;
  const double psi_deg = RadToDeg(WrapAngle(e_psi));
  const double beta_deg = RadToDeg(WrapAngle(e_beta));
  if (c.preset == RewardConfig::Preset::kCai2020) {
    t.lateral = std::exp(-0.5 * std::abs(e_y));
    t.heading = std::exp(-0.1 * std::abs(psi_deg));
    t.sideslip = std::exp(-0.1 * std::abs(beta_deg));
    t.instant = speed * (kCaiWeights[0] * t.lateral + kCaiWeights[1] * t.heading +
                         kCaiWeights[2] * t.sideslip);
    t.scale = speed;
    if (speed < c.cai_half_speed_mps) {
      t.instant *= 0.5;
      t.scale *= 0.5;
    }
  } else {
    t.lateral = std::exp(-e_y * e_y / c.k1_m2);
    t.heading = 2 * std::exp(-psi_deg * psi_deg / c.k2_deg2) - 1;
    t.sideslip = 2 * std::exp(-beta_deg * beta_deg / c.k2_deg2) - 1;
    t.speed = std::exp(-e_v * e_v / c.k3_m2ps2);
    t.instant = c.weight_lateral * t.lateral + c.weight_heading * t.heading +
                c.weight_sideslip * t.sideslip + c.weight_speed * t.speed;
    if (std::abs(speed) < c.speed_threshold_mps) {
      t.instant *= c.speed_discount;
      t.scale = c.speed_discount;
    }
  }
  t.total = t.instant;
  return t;
}

double EndReward(const RewardConfig& c, EndReason reason, double time_s, double reference_time_s) {
  if (!c.end_reward) return 0.0;
  switch (reason) {
    case EndReason::kCollision:
    case EndReason::kRollover:
      return -c.k4 * std::exp(c.k5_per_s * time_s);
    case EndReason::kUTurn:
      return c.penalise_u_turn ? -c.k4 * std::exp(c.k5_per_s * time_s) : 0.0;
    case EndReason::kGoal:
      return c.k6 * std::exp(c.k7_per_s * (time_s - reference_time_s));
    default:
      return 0.0;
  }
}

}  // namespace driftlab
