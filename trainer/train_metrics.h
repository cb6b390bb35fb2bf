// The one translation of the trainer's callbacks into metric points with stable names, for every
// caller (the server's train jobs, driftlabd train). The names are listed in docs/server.md:
//   per episode (step = episode):      episode_return, episode_length, progress_m, stage,
//                                      env_steps, lap_time_s (goal only)
//   per SAC update (step = update):    critic_loss, actor_loss, alpha, entropy, q_mean
//   per stage change (step = episode): stage_change
//   per evaluation (step = episodes done): eval_return, eval_progress_m, eval_lap_time_s
//                                      (goal only; these of its first lap), eval_laps_completed,
//                                      eval_progress_mean_m, eval_lap_time_mean_s (when a lap
//                                      completed), eval_best (1 at a new best evaluation),
//                                      and at the first lap that reaches the goal
//                                      first_lap_time_s, first_lap_wall_time_s, first_lap_env_steps
#ifndef DRIFTLAB_TRAINER_TRAIN_METRICS_H_
#define DRIFTLAB_TRAINER_TRAIN_METRICS_H_

#include <functional>
#include <vector>

#include "base/metric.h"
#include "trainer/trainer.h"

namespace driftlab {

class TrainMetrics : public MetricsSink {
 public:
  // Receives each callback's points, with the kind of callback ("episode", "update", "stage",
  // "evaluation"), and the wall time of updates and stage changes (seconds since the run began).
  using PointsFn = std::function<void(const char* kind, std::vector<MetricPoint> points)>;
  TrainMetrics(PointsFn points, std::function<double()> wall_time_s);

  // Optional hooks after the points of an episode or an evaluation lap were delivered.
  std::function<void(const EpisodeMetrics&)> after_episode;
  std::function<void(const EvaluationMetrics&)> after_evaluation;

  void OnEpisode(const EpisodeMetrics& m) override;
  void OnUpdate(const UpdateMetrics& u) override;
  void OnStageChange(int episode, int stage) override;
  void OnEvaluation(const EvaluationMetrics& m) override;

  // The first evaluation lap that reached the goal, once there is one.
  bool has_first_lap() const { return has_first_lap_; }
  const EvaluationMetrics& first_lap() const { return first_lap_; }
  // The fastest evaluation lap that reached the goal (0 until one did).
  double best_eval_lap_time_s() const { return best_eval_lap_time_s_; }

 private:
  PointsFn points_;
  std::function<double()> wall_time_s_;
  bool has_first_lap_ = false;
  EvaluationMetrics first_lap_;
  double best_eval_lap_time_s_ = 0.0;
};

}  // namespace driftlab

#endif  // DRIFTLAB_TRAINER_TRAIN_METRICS_H_
