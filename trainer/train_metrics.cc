#include "trainer/train_metrics.h"

#include <utility>

namespace driftlab {

TrainMetrics::TrainMetrics(PointsFn points, std::function<double()> wall_time_s)
    : points_(std::move(points)), wall_time_s_(std::move(wall_time_s)) {}

void TrainMetrics::OnEpisode(const EpisodeMetrics& m) {
  const double t = m.wall_time_s;
  std::vector<MetricPoint> pts = {{"episode_return", m.episode, m.episode_return, t},
                                  {"episode_length", m.episode, static_cast<double>(m.length), t},
                                  {"progress_m", m.episode, m.progress_m, t},
                                  {"stage", m.episode, static_cast<double>(m.stage), t},
                                  {"env_steps", m.episode, static_cast<double>(m.env_steps), t}};
  if (m.end_reason == "goal") pts.push_back({"lap_time_s", m.episode, m.lap_time_s, t});
  points_("episode", std::move(pts));
  if (after_episode) after_episode(m);
}

void TrainMetrics::OnUpdate(const UpdateMetrics& u) {
  const double t = wall_time_s_();
  points_("update", {{"critic_loss", u.update, u.info.critic_loss, t},
                     {"actor_loss", u.update, u.info.actor_loss, t},
                     {"alpha", u.update, u.info.alpha, t},
                     {"entropy", u.update, u.info.entropy, t},
                     {"q_mean", u.update, u.info.q_mean, t}});
}

void TrainMetrics::OnStageChange(int episode, int stage) {
  points_("stage", {{"stage_change", episode, static_cast<double>(stage), wall_time_s_()}});
}

void TrainMetrics::OnEvaluation(const EvaluationMetrics& m) {
  const double t = m.wall_time_s;
  std::vector<MetricPoint> pts = {
      {"eval_return", m.episode, m.episode_return, t},
      {"eval_progress_m", m.episode, m.progress_m, t},
      {"eval_env_steps", m.episode, static_cast<double>(m.env_steps), t},
      {"eval_laps_completed", m.episode, static_cast<double>(m.completed), t},
      {"eval_progress_mean_m", m.episode, m.progress_mean_m, t}};
  if (m.completed > 0) pts.push_back({"eval_lap_time_mean_s", m.episode, m.lap_time_mean_s, t});
  if (m.best) pts.push_back({"eval_best", m.episode, 1.0, t});
  if (m.end_reason == "goal") {
    pts.push_back({"eval_lap_time_s", m.episode, m.lap_time_s, t});
    if (best_eval_lap_time_s_ == 0.0 || m.lap_time_s < best_eval_lap_time_s_) {
      best_eval_lap_time_s_ = m.lap_time_s;
    }
    if (!has_first_lap_) {
      has_first_lap_ = true;
      first_lap_ = m;
      pts.push_back({"first_lap_time_s", m.episode, m.lap_time_s, t});
      pts.push_back({"first_lap_wall_time_s", m.episode, t, t});
      pts.push_back({"first_lap_env_steps", m.episode, static_cast<double>(m.env_steps), t});
    }
  }
  points_("evaluation", std::move(pts));
  if (after_evaluation) after_evaluation(m);
}

}  // namespace driftlab
