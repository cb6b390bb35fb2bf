#include "trainer/sac_autograd_reference.h"

#include <torch/torch.h>

#include <algorithm>
#include <cmath>

#include "trainer/sac_modules.h"

namespace driftlab {

using sac_internal::Actor;
using sac_internal::Critic;
using sac_internal::LogProb;

namespace {

void PolyakUpdate(torch::nn::Module& target, const torch::nn::Module& source, double tau) {
  torch::NoGradGuard no_grad;
  auto t = target.parameters();
  auto s = source.parameters();
  for (size_t i = 0; i < t.size(); ++i) t[i].mul_(1.0 - tau).add_(s[i], tau);
}

void ReadModule(torch::serialize::InputArchive& ar, const char* key, torch::nn::Module& mod) {
  torch::serialize::InputArchive sub;
  ar.read(key, sub);
  mod.load(sub);
}

}  // namespace

struct SacAutogradReference::Impl {
  SacConfig c;
  int obs_dim, act_dim;
  torch::Tensor scale, offset, log_scale, inv_obs_scale;
  Actor actor{nullptr};
  Critic q1{nullptr}, q2{nullptr}, q1_target{nullptr}, q2_target{nullptr};
  torch::Tensor log_alpha;
  std::unique_ptr<torch::optim::Adam> actor_opt, critic_opt, alpha_opt;
  double target_entropy = 0.0;
  int64_t critic_updates = 0;
  SacUpdateInfo last;
  torch::Generator gen = at::detail::createCPUGenerator();

  std::pair<torch::Tensor, torch::Tensor> Sample(const torch::Tensor& obs) {
    auto [mean, log_std] = actor->Forward(obs);
    const torch::Tensor noise = at::normal(0.0, 1.0, mean.sizes(), gen);
    const torch::Tensor u = mean + torch::exp(log_std) * noise;  // Reparameterised.
    return {offset + scale * torch::tanh(u), LogProb(mean, log_std, u, log_scale)};
  }
};

SacAutogradReference::SacAutogradReference(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
SacAutogradReference::~SacAutogradReference() = default;

StatusOr<std::unique_ptr<SacAutogradReference>> SacAutogradReference::FromFreshCheckpoint(
    const std::string& path, int obs_dim, const std::vector<double>& low,
    const std::vector<double>& high, const SacConfig& config) {
  auto impl = std::make_unique<Impl>();
  Impl& m = *impl;
  m.c = config;
  m.obs_dim = obs_dim;
  m.act_dim = static_cast<int>(low.size());
  std::vector<float> sc, off;
  for (size_t i = 0; i < low.size(); ++i) {
    sc.push_back(static_cast<float>(0.5 * (high[i] - low[i])));
    off.push_back(static_cast<float>(0.5 * (high[i] + low[i])));
  }
  m.scale = torch::tensor(sc);
  m.offset = torch::tensor(off);
  m.log_scale = torch::log(m.scale);
  std::vector<float> inv(obs_dim, 1.0f);
  for (size_t i = 0; i < config.observation_scale.size(); ++i) {
    inv[i] = static_cast<float>(1.0 / config.observation_scale[i]);
  }
  m.inv_obs_scale = torch::tensor(inv);
  m.actor = Actor(obs_dim, m.act_dim, config);
  m.q1 = Critic(obs_dim, m.act_dim, config);
  m.q2 = Critic(obs_dim, m.act_dim, config);
  m.q1_target = Critic(obs_dim, m.act_dim, config);
  m.q2_target = Critic(obs_dim, m.act_dim, config);
  try {
    torch::serialize::InputArchive ar;
    ar.load_from(path);
    ReadModule(ar, "actor", *m.actor);
    ReadModule(ar, "q1", *m.q1);
    ReadModule(ar, "q2", *m.q2);
    ReadModule(ar, "q1_target", *m.q1_target);
    ReadModule(ar, "q2_target", *m.q2_target);
    torch::Tensor log_alpha, gen_state, updates;
    ar.read("log_alpha", log_alpha);
    ar.read("generator", gen_state);
    ar.read("critic_updates", updates);
    if (updates[0].item<int64_t>() != 0) {
      return Status::InvalidArgument(path + ": the reference starts from an agent's first update");
    }
    m.log_alpha = log_alpha.to(torch::kFloat32).clone().set_requires_grad(true);
    m.gen.set_state(gen_state);
  } catch (const c10::Error& e) {
    return Status::InvalidArgument(path + ": " + e.what_without_backtrace());
  }
  m.target_entropy = config.target_entropy != 0.0 ? config.target_entropy : -m.act_dim;
  m.actor_opt = std::make_unique<torch::optim::Adam>(m.actor->parameters(),
                                                     torch::optim::AdamOptions(config.actor_lr));
  std::vector<torch::Tensor> critic_params = m.q1->parameters();
  for (const auto& p : m.q2->parameters()) critic_params.push_back(p);
  m.critic_opt = std::make_unique<torch::optim::Adam>(critic_params,
                                                      torch::optim::AdamOptions(config.critic_lr));
  m.alpha_opt = std::make_unique<torch::optim::Adam>(std::vector<torch::Tensor>{m.log_alpha},
                                                     torch::optim::AdamOptions(config.alpha_lr));
  m.last.alpha = m.log_alpha.exp().item<double>();
  return std::unique_ptr<SacAutogradReference>(new SacAutogradReference(std::move(impl)));
}

SacUpdateInfo SacAutogradReference::Update(const TransitionBatch& b) {
  Impl& m = *impl_;
  const int64_t n = b.size;
  auto as_tensor = [n](const std::vector<float>& v, int64_t cols) {
    return torch::from_blob(const_cast<float*>(v.data()), {n, cols}, torch::kFloat32).clone();
  };
  const torch::Tensor obs = as_tensor(b.obs, m.obs_dim) * m.inv_obs_scale;
  const torch::Tensor act = as_tensor(b.action, m.act_dim);
  const torch::Tensor next_obs = as_tensor(b.next_obs, m.obs_dim) * m.inv_obs_scale;
  const torch::Tensor reward = as_tensor(b.reward, 1).squeeze(-1);
  const torch::Tensor terminated = as_tensor(b.terminated, 1).squeeze(-1);
  const double alpha = m.log_alpha.exp().item<double>();

  torch::Tensor target;
  {
    torch::NoGradGuard no_grad;
    auto [next_act, next_logp] = m.Sample(next_obs);
    const torch::Tensor q_next = torch::min(m.q1_target->Forward(next_obs, next_act),
                                            m.q2_target->Forward(next_obs, next_act)) -
                                 alpha * next_logp;
    target = reward + m.c.gamma * (1.0 - terminated) * q_next;
  }
  const torch::Tensor q1 = m.q1->Forward(obs, act);
  const torch::Tensor q2 = m.q2->Forward(obs, act);
  const torch::Tensor critic_loss = torch::mse_loss(q1, target) + torch::mse_loss(q2, target);
  m.critic_opt->zero_grad();
  critic_loss.backward();
  m.critic_opt->step();
  ++m.critic_updates;

  SacUpdateInfo info = m.last;
  info.critic_loss = critic_loss.item<double>();
  info.q_mean = q1.mean().item<double>();
  info.actor_updated = false;
  if (m.critic_updates % m.c.actor_update_interval == 0) {
    auto [pi, logp] = m.Sample(obs);
    const torch::Tensor q_pi = torch::min(m.q1->Forward(obs, pi), m.q2->Forward(obs, pi));
    const torch::Tensor actor_loss = (alpha * logp - q_pi).mean();
    m.actor_opt->zero_grad();
    actor_loss.backward();
    m.actor_opt->step();
    info.actor_updated = true;
    info.actor_loss = actor_loss.item<double>();
    info.entropy = -logp.mean().item<double>();
    if (m.c.auto_entropy) {
      const torch::Tensor alpha_loss = -(m.log_alpha * (logp.detach() + m.target_entropy)).mean();
      m.alpha_opt->zero_grad();
      alpha_loss.backward();
      m.alpha_opt->step();
      info.alpha_loss = alpha_loss.item<double>();
    }
  }
  info.alpha = m.log_alpha.exp().item<double>();
  PolyakUpdate(*m.q1_target, *m.q1, m.c.tau);
  PolyakUpdate(*m.q2_target, *m.q2, m.c.tau);
  m.last = info;
  return info;
}

StatusOr<double> SacAutogradReference::MaxParameterDifference(const std::string& path) const {
  const Impl& m = *impl_;
  double worst = 0.0;
  try {
    torch::serialize::InputArchive ar;
    ar.load_from(path);
    auto compare = [&](const char* key, const torch::nn::Module& mine, torch::nn::Module& theirs) {
      ReadModule(ar, key, theirs);
      const auto a = mine.parameters(), b = theirs.parameters();
      for (size_t i = 0; i < a.size(); ++i) {
        worst = std::max(worst, (b[i] - a[i].detach()).abs().max().item<double>());
      }
    };
    auto critic = [&m] { return Critic(m.obs_dim, m.act_dim, m.c); };
    Actor actor(m.obs_dim, m.act_dim, m.c);
    Critic q[4] = {critic(), critic(), critic(), critic()};
    compare("actor", *m.actor, *actor);
    compare("q1", *m.q1, *q[0]);
    compare("q2", *m.q2, *q[1]);
    compare("q1_target", *m.q1_target, *q[2]);
    compare("q2_target", *m.q2_target, *q[3]);
    torch::Tensor log_alpha;
    ar.read("log_alpha", log_alpha);
    worst = std::max(worst, (log_alpha - m.log_alpha.detach()).abs().max().item<double>());
  } catch (const c10::Error& e) {
    return Status::InvalidArgument(path + ": " + e.what_without_backtrace());
  }
  return worst;
}

}  // namespace driftlab
