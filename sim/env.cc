#include "sim/env.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <sstream>

#include "base/angles.h"
#include "base/random.h"

namespace driftlab {
namespace {

constexpr double kRateBound = 100.0;

}  // namespace

Status EnvConfig::IsValid() const {
  if (Status s = plant.IsValid(); !s.ok()) return s;
  if (Status s = reward.IsValid(); !s.ok()) return s;
  auto bad = [](const char* f, double v, const char* range) {
    return OutOfRange("EnvConfig", f, v, range);
  };
  if (!(control_dt_s >= 0.001 && control_dt_s <= 1.0)) {
    return bad("control_dt_s", control_dt_s, "[0.001, 1] s");
  }
  if (!(lookahead_points >= 1 && lookahead_points <= 100)) {
    return bad("lookahead_points", lookahead_points, "[1, 100]");
  }
  if (!(lookahead_spacing_m > 0 && lookahead_spacing_m <= 100)) {
    return bad("lookahead_spacing_m", lookahead_spacing_m, "(0, 100] m");
  }
  if (!(steer_action_limit > 0 && steer_action_limit <= 1)) {
    return bad("steer_action_limit", steer_action_limit, "(0, 1]");
  }
  if (!(throttle_min >= 0 && throttle_min < throttle_max && throttle_max <= 1)) {
    return bad("throttle_min", throttle_min, "[0, throttle_max) with throttle_max <= 1");
  }
  if (max_steps < 0) return bad("max_steps", max_steps, "[0, inf) (0 = automatic)");
  if (!(u_turn_heading_error_rad > 0)) {
    return bad("u_turn_heading_error_rad", u_turn_heading_error_rad, "(0, inf)");
  }
  if (goal_laps < 1) return bad("goal_laps", goal_laps, "[1, inf)");
  if (!(steer_feedforward_s >= 0 && steer_feedforward_s <= 2)) {
    return bad("steer_feedforward_s", steer_feedforward_s, "[0, 2] s");
  }
  if (!(max_start_speed_mps > 0))
    return bad("max_start_speed_mps", max_start_speed_mps, "(0, inf)");
  const ActionSmoothingConfig& a = smoothing;
  for (double l : {a.steer_lambda_min, a.steer_lambda_max, a.throttle_lambda}) {
    if (!(l >= 0 && l < 1)) return bad("smoothing lambda", l, "[0, 1)");
  }
  if (!(a.v_max_mps > a.v_min_mps)) {
    return bad("smoothing.v_max_mps", a.v_max_mps, "(v_min_mps, inf)");
  }
  return Status::Ok();
}

DriftEnv::DriftEnv(std::shared_ptr<const Track> track, std::shared_ptr<const Reference> reference,
                   const EnvConfig& config)
    : track_(std::move(track)),
      reference_(std::move(reference)),
      config_(config),
      plant_(config.plant) {}

StatusOr<std::unique_ptr<DriftEnv>> DriftEnv::Create(std::shared_ptr<const Track> track,
                                                     std::shared_ptr<const Reference> reference,
                                                     const EnvConfig& config) {
  if (!track || !reference)
    return Status::InvalidArgument("DriftEnv needs a track and a reference");
  if (Status s = config.IsValid(); !s.ok()) return s;
  const Surface& plant_surface = config.plant.vehicle.surface;
  const std::string& surface = plant_surface.name;
  const bool other_name = !reference->surface().empty() && reference->surface() != surface;
  const bool other_mu = !reference->surface().empty() && reference->surface_mu() > 0 &&
                        std::abs(reference->surface_mu() - plant_surface.mu) > 1e-9;
  if ((other_name || other_mu) && !config.allow_surface_mismatch) {
    const std::string planned =
        other_name ? reference->surface()
                   : reference->surface() + " at mu " + FormatNumber(reference->surface_mu());
    const std::string driven =
        other_name ? surface : surface + " at mu " + FormatNumber(plant_surface.mu);
    return Status::InvalidArgument("the reference '" + reference->name() + "' was planned on " +
                                   planned + " but the car drives on " + driven +
                                   "; plan the track for it, or allow the mismatch "
                                   "(allow_surface_mismatch, --allow-surface-mismatch)")
        .WithField("surface");
  }
  // The reference must run on the track.
  const Path& rp = reference->path();
  double hint = std::numeric_limits<double>::quiet_NaN();
  for (int i = 0; i < rp.num_nodes(); i += std::max(1, rp.num_nodes() / 200)) {
    const FrenetPoint f = track->centreline().Project(rp.node_position(i), hint);
    hint = f.s_m;
    if (f.l_m > track->WidthLeft(f.s_m) + 0.5 || -f.l_m > track->WidthRight(f.s_m) + 0.5) {
      return Status::InvalidArgument("reference '" + reference->name() + "' leaves track '" +
                                     track->name() + "' at s = " + FormatNumber(f.s_m) +
                                     " m (offset " + FormatNumber(f.l_m) + " m)");
    }
  }
  std::unique_ptr<DriftEnv> env(new DriftEnv(std::move(track), std::move(reference), config));
  const int n = config.lookahead_points;
  BoxSpec& o = env->obs_spec_;
  // Bounds (wide: clipping only guards against nonsense) and typical magnitudes (docs/env.md).
  auto add = [&](const std::string& name, double lo, double hi, double scale) {
    o.names.push_back(name);
    o.low.push_back(lo);
    o.high.push_back(hi);
    o.scale.push_back(scale);
  };
  add("e_y_m", -50, 50, 2.0);
  add("de_y_mps", -kRateBound, kRateBound, 5.0);
  add("e_psi_rad", -kPi, kPi, 0.5);
  add("de_psi_radps", -kRateBound, kRateBound, 2.0);
  add("e_beta_rad", -kPi, kPi, 0.5);
  add("de_beta_radps", -kRateBound, kRateBound, 2.0);
  add("e_v_mps", -100, 100, 5.0);
  add("de_v_mps2", -kRateBound, kRateBound, 10.0);
  for (int k = 1; k <= n; ++k) add("beta_ref_" + std::to_string(k) + "_rad", -kPi, kPi, 0.5);
  const double reach = n * config.lookahead_spacing_m + 60.0;
  // The look-ahead points by the look-ahead's length / 3 (10 m for the default 10 x 3 m).
  const double point_scale = n * config.lookahead_spacing_m / 3.0;
  for (int k = 1; k <= n; ++k) {
    add("x_ref_" + std::to_string(k) + "_m", -reach, reach, point_scale);
    add("y_ref_" + std::to_string(k) + "_m", -reach, reach, point_scale);
  }
  if (config.observe_vehicle_state) {
    add("speed_mps", -100, 100, 10.0);
    add("yaw_rate_radps", -kRateBound, kRateBound, 1.0);
    add("steer_rad", -kPi, kPi, 0.3);
    add("rear_slip_ratio", -10, 10, 0.2);
    add("prev_steer_action", -1, 1, 0.5);
    add("prev_throttle_action", 0, 1, 0.5);
  }
  if (config.observe_reference_ahead) {
    for (int k = 1; k <= n; ++k) add("v_ref_" + std::to_string(k) + "_minus_v_mps", -100, 100, 5.0);
    for (int k = 1; k <= n; ++k) add("steer_ref_" + std::to_string(k) + "_rad", -kPi, kPi, 0.2);
  }
  BoxSpec& a = env->action_spec_;
  a.names = {"steer", "throttle"};
  a.low = {-config.steer_action_limit, config.throttle_min};
  a.high = {config.steer_action_limit, config.throttle_max};
  return env;
}

void DriftEnv::ComputeErrors(double* e_y, double* e_psi, double* e_beta, double* e_v) {
  const PlantState& x = plant_.state();
  const FrenetPoint f = reference_->path().Project({x.x_m, x.y_m}, ref_sigma_);
  ref_sigma_ = f.s_m;
  const ReferenceSample r = reference_->At(f.s_m);
  *e_y = f.l_m;
  *e_psi = WrapAngle(x.yaw_rad - r.yaw_rad);
  *e_beta = WrapAngle(x.sideslip_rad() - r.sideslip_rad);
  *e_v = x.speed_mps() - r.speed_mps;
}

void DriftEnv::WriteObservation(double e_y, double e_psi, double e_beta, double e_v,
                                std::vector<double>* obs) const {
  const int n = config_.lookahead_points;
  obs->resize(obs_spec_.names.size());
  double* o = obs->data();
  o[0] = e_y;
  o[1] = rate_e_[0];
  o[2] = e_psi;
  o[3] = rate_e_[1];
  o[4] = e_beta;
  o[5] = rate_e_[2];
  o[6] = e_v;
  o[7] = rate_e_[3];
  const PlantState& x = plant_.state();
  const double c = std::cos(x.yaw_rad), s = std::sin(x.yaw_rad);
  // The vehicle state's block comes first after the paper's values, then the reference ahead's.
  const int ahead = 8 + 3 * n + (config_.observe_vehicle_state ? 6 : 0);
  for (int k = 0; k < n; ++k) {
    const ReferenceSample r = reference_->At(ref_sigma_ + (k + 1) * config_.lookahead_spacing_m);
    o[8 + k] = r.sideslip_rad;
    const double dx = r.position_m.x() - x.x_m, dy = r.position_m.y() - x.y_m;
    o[8 + n + 2 * k] = c * dx + s * dy;
    o[8 + n + 2 * k + 1] = -s * dx + c * dy;
    if (config_.observe_reference_ahead) {
      o[ahead + k] = r.speed_mps - x.speed_mps();
      o[ahead + n + k] = r.steer_rad;
    }
  }
  int at = 8 + 3 * n;
  if (config_.observe_vehicle_state) {
    o[at++] = x.speed_mps();
    o[at++] = x.yaw_rate_radps;
    o[at++] = x.steer_rad;
    o[at++] = plant_.rear_slip_ratio();
    o[at++] = action_[0];
    o[at++] = action_[1];
  }
  for (int i = 0; i < obs_spec_.size(); ++i) {
    o[i] = std::clamp(o[i], obs_spec_.low[i], obs_spec_.high[i]);
  }
}

bool DriftEnv::CornersInside(double cg_s) const {
  const PlantState& x = plant_.state();
  const VehicleParams& v = config_.plant.vehicle;
  const double c = std::cos(x.yaw_rad), s = std::sin(x.yaw_rad);
  const double half_w = 0.5 * v.width_m;
  const double longi[2] = {v.cg_to_front_m, -v.cg_to_rear_m};
  const Path& centre = track_->centreline();
  for (double lx : longi) {
    for (double ly : {half_w, -half_w}) {
      const Eigen::Vector2d p(x.x_m + c * lx - s * ly, x.y_m + s * lx + c * ly);
      // Beyond the ends of an open track the projection extends the end tangents: the run-off
      // past the start and finish lines is not a wall.
      const FrenetPoint f = centre.Project(p, cg_s);
      if (f.l_m > track_->WidthLeft(f.s_m) || -f.l_m > track_->WidthRight(f.s_m)) return false;
    }
  }
  return true;
}

void DriftEnv::FillInfo(StepInfo* info) const {
  const PlantState& x = plant_.state();
  info->time_s = x.time_s;
  info->track_s_m = track_s_;
  info->progress_m = progress_;
  info->centreline_offset_m = track_l_;
  info->speed_mps = x.speed_mps();
  info->sideslip_rad = x.sideslip_rad();
  info->yaw_rate_radps = x.yaw_rate_radps;
  info->lateral_error_m = prev_e_[0];
  info->heading_error_rad = prev_e_[1];
  info->sideslip_error_rad = prev_e_[2];
  info->speed_error_mps = prev_e_[3];
  info->steer_rad = x.steer_rad;
  info->steer_action = action_[0];
  info->throttle_action = action_[1];
  info->x_m = x.x_m;
  info->y_m = x.y_m;
  info->yaw_rad = x.yaw_rad;
  info->lap_time_s = lap_time_;
}

double DriftEnv::FeedforwardSteer() const {
  const ReferenceSample r =
      reference_->At(ref_sigma_ + config_.steer_feedforward_s * plant_.state().speed_mps());
  return r.steer_rad / config_.plant.max_steer_rad;
}

Status EpisodeStart::IsValid(const Track& track, const Reference& reference) const {
  const int given = track_s_m.has_value() + lap_fraction.has_value() +
                    (random_start.has_value() && *random_start);
  if (given > 1) {
    return Status::InvalidArgument(
               "give one start: start_s_m, start_fraction or random_start, not several")
        .WithField(random_start.value_or(false) ? "random_start" : "start_fraction");
  }
  const double length = track.length_m();
  if (track_s_m && !(*track_s_m >= 0.0 && *track_s_m < length)) {
    const std::string range = "[0, " + FormatNumber(length) + ") m";
    return Status::InvalidArgument(
               *track_s_m >= length
                   ? "start_s_m = " + FormatNumber(*track_s_m) + " is beyond the track's " +
                         FormatNumber(length) + " m (" + track.name() + "); give " + range
                   : "start_s_m = " + FormatNumber(*track_s_m) + " is out of range " + range)
        .WithField("start_s_m");
  }
  if (lap_fraction && !(*lap_fraction >= 0.0 && *lap_fraction < 1.0)) {
    return OutOfRange("EpisodeStart", "start_fraction", *lap_fraction, "[0, 1)");
  }
  if (random_start.value_or(false) && !reference.closed()) {
    return Status::InvalidArgument("the reference on track '" + track.name() +
                                   "' is open, and random starts need a closed one; give "
                                   "start_s_m or start_fraction instead")
        .WithField("random_start");
  }
  return Status::Ok();
}

void DriftEnv::Reset(uint64_t seed, std::vector<double>* observation, StepInfo* info) {
  Reset(seed, EpisodeStart(), observation, info);
}

void DriftEnv::Reset(uint64_t seed, const EpisodeStart& start, std::vector<double>* observation,
                     StepInfo* info) {
  const Reference& ref = *reference_;
  start_sigma_ = 0.0;
  if (start.track_s_m || start.lap_fraction) {
    // The reference's point nearest the centreline's point at that arc length.
    const double s = start.track_s_m ? *start.track_s_m : *start.lap_fraction * track_->length_m();
    start_sigma_ = ref.path().Project(track_->centreline().Position(s)).s_m;
  } else if (start.random_start.value_or(config_.random_start) && ref.closed()) {
    Rng rng(seed ^ 0xA5A5A5A5DEADBEEFULL);
    start_sigma_ = rng.Uniform(0.0, ref.path().length_m());
  }
  const ReferenceSample r = ref.At(start_sigma_);
  const double speed = std::min(r.speed_mps, config_.max_start_speed_mps);
  PlantState x;
  x.x_m = r.position_m.x();
  x.y_m = r.position_m.y();
  x.yaw_rad = r.yaw_rad;
  x.vx_mps = speed * std::cos(r.sideslip_rad);
  x.vy_mps = speed * std::sin(r.sideslip_rad);
  x.yaw_rate_radps = r.yaw_rate_radps * speed / r.speed_mps;
  x.wheel_speed_radps = x.vx_mps / config_.plant.vehicle.wheel_radius_m;
  if (config_.start_in_reference_state) {
    x.steer_rad =
        std::clamp(r.steer_rad, -config_.plant.max_steer_rad, config_.plant.max_steer_rad);
    x.wheel_speed_radps *= std::max(0.0, 1.0 + r.slip_ratio);
  }
  plant_.Reset(x, seed);

  ref_sigma_ = start_sigma_;
  const FrenetPoint on_track = track_->centreline().Project(r.position_m);
  track_s_ = on_track.s_m;
  track_l_ = on_track.l_m;
  progress_ = 0.0;
  distance_prev_ = 0.0;
  if (track_->closed()) {
    goal_progress_ = config_.goal_laps * track_->length_m();
    reference_time_ = config_.goal_laps * ref.total_time_s();
  } else {
    goal_progress_ = track_->length_m() - track_s_;
    reference_time_ = ref.total_time_s() - r.time_s;
  }
  max_steps_ =
      config_.max_steps > 0
          ? config_.max_steps
          : static_cast<int>(std::ceil((3.0 * reference_time_ + 10.0) / config_.control_dt_s));
  steps_ = 0;
  started_ = true;
  done_ = false;
  lap_time_ = 0.0;
  action_[0] = 0.0;
  action_[1] = config_.throttle_min;
  if (config_.start_in_reference_state) {
    action_[0] = std::clamp(r.steer_rad / config_.plant.max_steer_rad, -config_.steer_action_limit,
                            config_.steer_action_limit);
    action_[1] = 0.5 * (config_.throttle_min + config_.throttle_max);
  }
  ComputeErrors(&prev_e_[0], &prev_e_[1], &prev_e_[2], &prev_e_[3]);
  std::fill(rate_e_, rate_e_ + 4, 0.0);
  heading_error_unwrapped_ = prev_e_[1];
  WriteObservation(prev_e_[0], prev_e_[1], prev_e_[2], prev_e_[3], observation);
  if (info) {
    *info = StepInfo();
    FillInfo(info);
  }
}

bool BoxSpec::Accepts(int k, double value) const {
  const double lo = low[k], hi = high[k];
  const double slack_lo = 1e-6 * std::max(1.0, std::abs(lo));
  const double slack_hi = 1e-6 * std::max(1.0, std::abs(hi));
  return std::isfinite(value) && value >= lo - slack_lo && value <= hi + slack_hi;
}

std::string BoxSpec::OutsideMessage(int k, double value) const {
  std::string shown = FormatNumber(value);
  if (shown == FormatNumber(low[k]) || shown == FormatNumber(high[k])) {
    char buf[32];
    std::snprintf(buf, sizeof buf, "%.9g", value);
    shown = buf;
  }
  return shown + " is outside [" + FormatNumber(low[k]) + ", " + FormatNumber(high[k]) + "]";
}

Status DriftEnv::Step(const double* action, int size, StepResult* out) {
  if (!started_) return Status::FailedPrecondition("step before reset: call Reset first");
  if (done_)
    return Status::FailedPrecondition("the episode has ended: call Reset to start another");
  if (size != action_spec_.size()) {
    return Status::InvalidArgument("action has " + std::to_string(size) + " elements; expected " +
                                   std::to_string(action_spec_.size()) + " (steer, throttle)");
  }
  for (int i = 0; i < size; ++i) {
    if (!action_spec_.Accepts(i, action[i])) {
      return Status::InvalidArgument("action[" + std::to_string(i) + "] (" + action_spec_.names[i] +
                                     ") = " + action_spec_.OutsideMessage(i, action[i]));
    }
  }
  const double dt = config_.control_dt_s;
  const PlantState& x = plant_.state();

  // Adaptive Action Smoothing.
  const ActionSmoothingConfig& aas = config_.smoothing;
  double steer = std::clamp(action[0], action_spec_.low[0], action_spec_.high[0]);
  if (config_.steer_feedforward) {
    steer = std::clamp(steer + FeedforwardSteer(), action_spec_.low[0], action_spec_.high[0]);
  }
  double throttle = std::clamp(action[1], action_spec_.low[1], action_spec_.high[1]);
  if (aas.enabled) {
    const double f =
        std::clamp((x.speed_mps() - aas.v_min_mps) / (aas.v_max_mps - aas.v_min_mps), 0.0, 1.0);
    const double lambda_steer =
        aas.steer_lambda_min + (aas.steer_lambda_max - aas.steer_lambda_min) * f;
    steer = lambda_steer * action_[0] + (1 - lambda_steer) * steer;
    throttle = aas.throttle_lambda * action_[1] + (1 - aas.throttle_lambda) * throttle;
  }
  action_[0] = steer;
  action_[1] = throttle;
  const double t_prev = x.time_s;
  plant_.Step({steer * config_.plant.max_steer_rad, throttle}, dt);
  ++steps_;

  // Where the car is now. Past the ends of an open track the distance continues along the end
  // tangents, so that the goal line is crossed between steps and the lap time interpolates.
  const Path& centre = track_->centreline();
  const FrenetPoint f = centre.Project({x.x_m, x.y_m}, track_s_);
  progress_ += centre.DeltaS(track_s_, f.s_m);
  track_s_ = f.s_m;
  track_l_ = f.l_m;
  double beyond = 0.0;
  if (!track_->closed() && (f.s_m <= 0.0 || f.s_m >= track_->length_m())) {
    const PathPose end = centre.Evaluate(f.s_m);
    beyond = (Eigen::Vector2d(x.x_m, x.y_m) - end.position_m)
                 .dot(Eigen::Vector2d(std::cos(end.heading_rad), std::sin(end.heading_rad)));
  }
  const double distance = progress_ + beyond;
  double e[4];
  ComputeErrors(&e[0], &e[1], &e[2], &e[3]);
  rate_e_[0] = (e[0] - prev_e_[0]) / dt;
  rate_e_[1] = WrapAngle(e[1] - prev_e_[1]) / dt;
  rate_e_[2] = WrapAngle(e[2] - prev_e_[2]) / dt;
  rate_e_[3] = (e[3] - prev_e_[3]) / dt;
  heading_error_unwrapped_ += WrapAngle(e[1] - prev_e_[1]);
  std::copy(e, e + 4, prev_e_);

  // Why the episode ends, if it does; the failures take precedence over the goal.
  EndReason reason = EndReason::kNone;
  if (!CornersInside(track_s_)) {
    reason = EndReason::kCollision;
  } else if (std::abs(plant_.load_transfer_ratio()) >= config_.plant.rollover_load_transfer) {
    reason = EndReason::kRollover;
  } else if (std::abs(heading_error_unwrapped_) >= config_.u_turn_heading_error_rad) {
    reason = EndReason::kUTurn;
  } else if (distance >= goal_progress_) {
    reason = EndReason::kGoal;
    const double frac = (goal_progress_ - distance_prev_) / (distance - distance_prev_);
    lap_time_ = t_prev + std::clamp(frac, 0.0, 1.0) * dt;
  }
  distance_prev_ = distance;
  out->terminated = reason != EndReason::kNone;
  out->truncated = !out->terminated && steps_ >= max_steps_;
  if (out->truncated) reason = EndReason::kMaxSteps;
  out->end_reason = reason;
  done_ = out->terminated || out->truncated;

  RewardTerms terms = InstantReward(config_.reward, e[0], e[1], e[2], e[3], x.speed_mps());
  terms.end = EndReward(config_.reward, reason, reason == EndReason::kGoal ? lap_time_ : x.time_s,
                        reference_time_);
  terms.total = terms.instant + terms.end;
  out->reward = terms.total;
  WriteObservation(e[0], e[1], e[2], e[3], &out->observation);
  FillInfo(&out->info);
  out->info.reward = terms;
  return Status::Ok();
}

}  // namespace driftlab
