#include "trainer/sac.h"

#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <sstream>
#include <thread>

// OpenBLAS's thread control, when OpenBLAS is the BLAS in the process (weak: absent otherwise).
extern "C" void openblas_set_num_threads(int) __attribute__((weak));

namespace driftlab {
namespace {

torch::nn::Sequential Mlp(int in, int out, int hidden, int layers) {
  torch::nn::Sequential net;
  int width = in;
  for (int i = 0; i < layers; ++i) {
    net->push_back(torch::nn::Linear(width, hidden));
    net->push_back(torch::nn::ReLU());
    width = hidden;
  }
  net->push_back(torch::nn::Linear(width, out));
  return net;
}

// log N(u; mean, std) - sum log(1 - tanh(u)^2) - sum log(scale), summed over the last dim.
torch::Tensor LogProb(const torch::Tensor& mean, const torch::Tensor& log_std,
                      const torch::Tensor& u, const torch::Tensor& log_scale) {
  const double half_log_2pi = 0.5 * std::log(2.0 * M_PI);
  const torch::Tensor z = (u - mean) * torch::exp(-log_std);
  const torch::Tensor gauss = -0.5 * z * z - log_std - half_log_2pi;
  // log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), stable for large |u|.
  const torch::Tensor log_det = 2.0 * (std::log(2.0) - u - torch::softplus(-2.0 * u));
  return (gauss - log_det - log_scale).sum(-1);
}

struct ActorImpl : torch::nn::Module {
  ActorImpl(int obs_dim, int act_dim, const SacConfig& c)
      : trunk(Mlp(obs_dim, 2 * act_dim, c.hidden_units, c.hidden_layers)),
        act_dim(act_dim),
        log_std_min(c.log_std_min),
        log_std_max(c.log_std_max) {
    register_module("trunk", trunk);
  }
  // Mean and log-std of the pre-squash Gaussian.
  std::pair<torch::Tensor, torch::Tensor> Forward(const torch::Tensor& obs) {
    const torch::Tensor out = trunk->forward(obs);
    const torch::Tensor mean = out.narrow(-1, 0, act_dim);
    const torch::Tensor raw = torch::tanh(out.narrow(-1, act_dim, act_dim));
    const torch::Tensor log_std = log_std_min + 0.5 * (log_std_max - log_std_min) * (raw + 1.0);
    return {mean, log_std};
  }
  torch::nn::Sequential trunk;
  int act_dim;
  double log_std_min, log_std_max;
};
TORCH_MODULE(Actor);

struct CriticImpl : torch::nn::Module {
  CriticImpl(int obs_dim, int act_dim, const SacConfig& c)
      : q(Mlp(obs_dim + act_dim, 1, c.hidden_units, c.hidden_layers)) {
    register_module("q", q);
  }
  torch::Tensor Forward(const torch::Tensor& obs, const torch::Tensor& act) {
    return q->forward(torch::cat({obs, act}, -1)).squeeze(-1);
  }
  torch::nn::Sequential q;
};
TORCH_MODULE(Critic);

void PolyakUpdate(torch::nn::Module& target, const torch::nn::Module& source, double tau) {
  torch::NoGradGuard no_grad;
  auto t = target.parameters();
  auto s = source.parameters();
  for (size_t i = 0; i < t.size(); ++i) t[i].mul_(1.0 - tau).add_(s[i], tau);
}

void CopyParameters(torch::nn::Module& target, const torch::nn::Module& source) {
  PolyakUpdate(target, source, 1.0);
}

}  // namespace

Status SacConfig::IsValid() const {
  auto bad = [](const char* f, double v, const char* range) {
    std::ostringstream os;
    os << "SacConfig." << f << " = " << v << " is out of range " << range;
    return Status::InvalidArgument(os.str());
  };
  if (hidden_units < 1 || hidden_units > 4096)
    return bad("hidden_units", hidden_units, "[1, 4096]");
  if (hidden_layers < 1 || hidden_layers > 8) return bad("hidden_layers", hidden_layers, "[1, 8]");
  if (batch_size < 1 || batch_size > 65536) return bad("batch_size", batch_size, "[1, 65536]");
  if (buffer_capacity < 1) return bad("buffer_capacity", buffer_capacity, "[1, inf)");
  if (!(gamma > 0 && gamma < 1)) return bad("gamma", gamma, "(0, 1)");
  if (actor_update_interval < 1)
    return bad("actor_update_interval", actor_update_interval, "[1, inf)");
  if (!(tau > 0 && tau <= 1)) return bad("tau", tau, "(0, 1]");
  if (!(actor_lr > 0 && actor_lr < 1)) return bad("actor_lr", actor_lr, "(0, 1)");
  if (!(critic_lr > 0 && critic_lr < 1)) return bad("critic_lr", critic_lr, "(0, 1)");
  if (!(alpha_lr > 0 && alpha_lr < 1)) return bad("alpha_lr", alpha_lr, "(0, 1)");
  if (!(initial_alpha > 0)) return bad("initial_alpha", initial_alpha, "(0, inf)");
  if (!(log_std_min < log_std_max)) return bad("log_std_min", log_std_min, "(-inf, log_std_max)");
  if (torch_threads < 1 || torch_threads > 64)
    return bad("torch_threads", torch_threads, "[1, 64]");
  if (blas_threads < 0 || blas_threads > 64) return bad("blas_threads", blas_threads, "[0, 64]");
  for (size_t i = 0; i < observation_scale.size(); ++i) {
    if (!(observation_scale[i] > 0 && std::isfinite(observation_scale[i]))) {
      std::ostringstream os;
      os << "SacConfig.observation_scale[" << i << "] = " << observation_scale[i]
         << " must be positive and finite";
      return Status::InvalidArgument(os.str());
    }
  }
  return Status::Ok();
}

struct SacAgent::Impl {
  SacConfig c;
  int obs_dim, act_dim;
  torch::Tensor scale, offset, log_scale;  // a = offset + scale * tanh(u).
  torch::Tensor inv_obs_scale;             // [obs_dim]: observations are multiplied by it.
  std::vector<double> low, high;           // The action bounds, exactly.
  Actor actor{nullptr};
  Critic q1{nullptr}, q2{nullptr}, q1_target{nullptr}, q2_target{nullptr};
  torch::Tensor log_alpha;
  std::unique_ptr<torch::optim::Adam> actor_opt, critic_opt, alpha_opt;
  double target_entropy = 0.0;
  int64_t critic_updates = 0;
  SacUpdateInfo last;
  torch::Generator gen = at::detail::createCPUGenerator();

  // Samples actions (with their log-probabilities) for a batch of observations.
  std::pair<torch::Tensor, torch::Tensor> Sample(const torch::Tensor& obs) {
    auto [mean, log_std] = actor->Forward(obs);
    const torch::Tensor noise = at::normal(0.0, 1.0, mean.sizes(), gen);
    const torch::Tensor u = mean + torch::exp(log_std) * noise;  // Reparameterised.
    return {offset + scale * torch::tanh(u), LogProb(mean, log_std, u, log_scale)};
  }
};

SacAgent::SacAgent(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
SacAgent::~SacAgent() = default;

StatusOr<std::unique_ptr<SacAgent>> SacAgent::Create(int obs_dim, const std::vector<double>& low,
                                                     const std::vector<double>& high,
                                                     const SacConfig& config) {
  if (Status s = config.IsValid(); !s.ok()) return s;
  if (obs_dim < 1) return Status::InvalidArgument("SAC needs at least one observation value");
  if (!config.observation_scale.empty() &&
      static_cast<int>(config.observation_scale.size()) != obs_dim) {
    return Status::InvalidArgument("SacConfig.observation_scale has " +
                                   std::to_string(config.observation_scale.size()) +
                                   " values; the observation has " + std::to_string(obs_dim));
  }
  if (low.empty() || low.size() != high.size()) {
    return Status::InvalidArgument("SAC action bounds: low and high must be non-empty, same size");
  }
  for (size_t i = 0; i < low.size(); ++i) {
    if (!(std::isfinite(low[i]) && std::isfinite(high[i]) && low[i] < high[i])) {
      return Status::InvalidArgument("SAC action bound " + std::to_string(i) +
                                     ": need finite low < high");
    }
  }
  torch::set_num_threads(config.torch_threads);
  if (openblas_set_num_threads != nullptr) {
    const int cores = std::max(1, static_cast<int>(std::thread::hardware_concurrency()));
    openblas_set_num_threads(config.blas_threads > 0 ? config.blas_threads : cores);
  }
  torch::manual_seed(config.seed);
  auto impl = std::make_unique<Impl>();
  Impl& m = *impl;
  m.c = config;
  m.obs_dim = obs_dim;
  m.act_dim = static_cast<int>(low.size());
  m.gen.set_current_seed(config.seed + 1);
  std::vector<float> sc, off;
  for (size_t i = 0; i < low.size(); ++i) {
    sc.push_back(static_cast<float>(0.5 * (high[i] - low[i])));
    off.push_back(static_cast<float>(0.5 * (high[i] + low[i])));
  }
  m.low = low;
  m.high = high;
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
  CopyParameters(*m.q1_target, *m.q1);
  CopyParameters(*m.q2_target, *m.q2);
  m.log_alpha = torch::full({1}, std::log(config.initial_alpha), torch::requires_grad());
  m.target_entropy = config.target_entropy != 0.0 ? config.target_entropy : -m.act_dim;
  m.actor_opt = std::make_unique<torch::optim::Adam>(m.actor->parameters(),
                                                     torch::optim::AdamOptions(config.actor_lr));
  std::vector<torch::Tensor> critic_params = m.q1->parameters();
  for (const auto& p : m.q2->parameters()) critic_params.push_back(p);
  m.critic_opt = std::make_unique<torch::optim::Adam>(critic_params,
                                                      torch::optim::AdamOptions(config.critic_lr));
  m.alpha_opt = std::make_unique<torch::optim::Adam>(std::vector<torch::Tensor>{m.log_alpha},
                                                     torch::optim::AdamOptions(config.alpha_lr));
  m.last.alpha = config.initial_alpha;
  return std::unique_ptr<SacAgent>(new SacAgent(std::move(impl)));
}

void SacAgent::Act(const std::vector<double>& obs, bool deterministic, double* action) {
  Impl& m = *impl_;
  DRIFTLAB_CHECK(static_cast<int>(obs.size()) == m.obs_dim);
  torch::NoGradGuard no_grad;
  std::vector<float> o(obs.begin(), obs.end());
  const torch::Tensor t =
      torch::from_blob(o.data(), {1, m.obs_dim}, torch::kFloat32) * m.inv_obs_scale;
  torch::Tensor a;
  if (deterministic) {
    a = m.offset + m.scale * torch::tanh(m.actor->Forward(t).first);
  } else {
    a = m.Sample(t).first;
  }
  // Clamp in double: a saturated tanh in float32 lands a rounding error outside the bounds
  // (0.8f > 0.8), which the env rightly rejects.
  const float* p = a.data_ptr<float>();
  for (int i = 0; i < m.act_dim; ++i) action[i] = std::clamp<double>(p[i], m.low[i], m.high[i]);
}

SacUpdateInfo SacAgent::Update(const TransitionBatch& b) {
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

  // 1. Soft Bellman target: bootstrap unless the episode terminated (truncation bootstraps).
  torch::Tensor target;
  {
    torch::NoGradGuard no_grad;
    auto [next_act, next_logp] = m.Sample(next_obs);
    const torch::Tensor q_next = torch::min(m.q1_target->Forward(next_obs, next_act),
                                            m.q2_target->Forward(next_obs, next_act)) -
                                 alpha * next_logp;
    target = reward + m.c.gamma * (1.0 - terminated) * q_next;
  }

  // 2. Twin critics regress onto the target.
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

  // 3. Every actor_update_interval critic updates: the actor maximises Q - alpha log pi, and
  //    alpha moves the policy's entropy towards the target.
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

  // 4. Targets follow the critics (Polyak averaging).
  PolyakUpdate(*m.q1_target, *m.q1, m.c.tau);
  PolyakUpdate(*m.q2_target, *m.q2, m.c.tau);
  m.last = info;
  return info;
}

Status SacAgent::Save(const std::string& path) const {
  const Impl& m = *impl_;
  try {
    torch::serialize::OutputArchive ar;
    auto module = [&ar](const char* key, const torch::nn::Module& mod) {
      torch::serialize::OutputArchive sub;
      mod.save(sub);
      ar.write(key, sub);
    };
    module("actor", *m.actor);
    module("q1", *m.q1);
    module("q2", *m.q2);
    module("q1_target", *m.q1_target);
    module("q2_target", *m.q2_target);
    auto optimiser = [&ar](const char* key, const torch::optim::Optimizer& opt) {
      torch::serialize::OutputArchive sub;
      opt.save(sub);
      ar.write(key, sub);
    };
    optimiser("actor_opt", *m.actor_opt);
    optimiser("critic_opt", *m.critic_opt);
    optimiser("alpha_opt", *m.alpha_opt);
    ar.write("log_alpha", m.log_alpha.detach().clone());
    ar.write("dims",
             torch::tensor({static_cast<int64_t>(m.obs_dim), static_cast<int64_t>(m.act_dim)}));
    ar.write("arch", torch::tensor({static_cast<int64_t>(m.c.hidden_units),
                                    static_cast<int64_t>(m.c.hidden_layers)}));
    ar.write("critic_updates", torch::tensor({m.critic_updates}));
    ar.write("observation_scale",
             torch::tensor(m.c.observation_scale.empty() ? std::vector<double>(m.obs_dim, 1.0)
                                                         : m.c.observation_scale,
                           torch::kFloat64));
    ar.write("generator", m.gen.get_state());
    ar.write("last_info", torch::tensor({m.last.actor_loss, m.last.alpha_loss, m.last.entropy},
                                        torch::kFloat64));
    ar.save_to(path);
  } catch (const c10::Error& e) {
    return Status::Internal(path + ": cannot write checkpoint: " + e.what_without_backtrace());
  }
  return Status::Ok();
}

Status SacAgent::Load(const std::string& path) {
  Impl& m = *impl_;
  try {
    torch::serialize::InputArchive ar;
    ar.load_from(path);
    torch::Tensor dims;
    ar.read("dims", dims);
    if (dims.numel() != 2 || dims[0].item<int64_t>() != m.obs_dim ||
        dims[1].item<int64_t>() != m.act_dim) {
      return Status::InvalidArgument(
          path + ": checkpoint is for " + std::to_string(dims[0].item<int64_t>()) +
          " observations and " + std::to_string(dims[1].item<int64_t>()) +
          " actions; this agent has " + std::to_string(m.obs_dim) + " and " +
          std::to_string(m.act_dim));
    }
    torch::Tensor arch;
    ar.read("arch", arch);
    if (arch[0].item<int64_t>() != m.c.hidden_units ||
        arch[1].item<int64_t>() != m.c.hidden_layers) {
      return Status::InvalidArgument(
          path + ": checkpoint networks have " + std::to_string(arch[1].item<int64_t>()) + " x " +
          std::to_string(arch[0].item<int64_t>()) + " hidden units; this agent has " +
          std::to_string(m.c.hidden_layers) + " x " + std::to_string(m.c.hidden_units));
    }
    // Checkpoints from before observation scaling have none: scale 1.
    std::vector<double> stored(m.obs_dim, 1.0);
    torch::Tensor obs_scale;
    if (ar.try_read("observation_scale", obs_scale)) {
      obs_scale = obs_scale.to(torch::kFloat64).contiguous();
      stored.assign(obs_scale.data_ptr<double>(), obs_scale.data_ptr<double>() + obs_scale.numel());
    }
    const std::vector<double> mine =
        m.c.observation_scale.empty() ? std::vector<double>(m.obs_dim, 1.0) : m.c.observation_scale;
    if (stored != mine) {
      return Status::InvalidArgument(path +
                                     ": the checkpoint's observation scales differ from this "
                                     "agent's (SacConfig.observation_scale)");
    }
    auto module = [&ar](const char* key, torch::nn::Module& mod) {
      torch::serialize::InputArchive sub;
      ar.read(key, sub);
      mod.load(sub);
    };
    module("actor", *m.actor);
    module("q1", *m.q1);
    module("q2", *m.q2);
    module("q1_target", *m.q1_target);
    module("q2_target", *m.q2_target);
    auto optimiser = [&ar](const char* key, torch::optim::Optimizer& opt) {
      torch::serialize::InputArchive sub;
      ar.read(key, sub);
      opt.load(sub);
    };
    optimiser("actor_opt", *m.actor_opt);
    optimiser("critic_opt", *m.critic_opt);
    optimiser("alpha_opt", *m.alpha_opt);
    torch::Tensor log_alpha, updates, gen_state;
    ar.read("log_alpha", log_alpha);
    {
      torch::NoGradGuard no_grad;
      m.log_alpha.copy_(log_alpha);
    }
    ar.read("critic_updates", updates);
    m.critic_updates = updates[0].item<int64_t>();
    ar.read("generator", gen_state);
    m.gen.set_state(gen_state);
    torch::Tensor last;
    ar.read("last_info", last);
    m.last.actor_loss = last[0].item<double>();
    m.last.alpha_loss = last[1].item<double>();
    m.last.entropy = last[2].item<double>();
    m.last.alpha = m.log_alpha.exp().item<double>();
  } catch (const c10::Error& e) {
    return Status::InvalidArgument(
        path + ": not a readable SAC checkpoint: " + e.what_without_backtrace());
  }
  return Status::Ok();
}

StatusOr<std::unique_ptr<SacAgent>> SacAgent::FromCheckpoint(const std::string& path,
                                                             const std::vector<double>& low,
                                                             const std::vector<double>& high) {
  SacConfig c;
  int obs_dim = 0;
  try {
    torch::serialize::InputArchive ar;
    ar.load_from(path);
    torch::Tensor dims, arch;
    ar.read("dims", dims);
    ar.read("arch", arch);
    obs_dim = static_cast<int>(dims[0].item<int64_t>());
    c.hidden_units = static_cast<int>(arch[0].item<int64_t>());
    c.hidden_layers = static_cast<int>(arch[1].item<int64_t>());
    torch::Tensor obs_scale;
    if (ar.try_read("observation_scale", obs_scale)) {
      obs_scale = obs_scale.to(torch::kFloat64).contiguous();
      c.observation_scale.assign(obs_scale.data_ptr<double>(),
                                 obs_scale.data_ptr<double>() + obs_scale.numel());
    }
  } catch (const c10::Error& e) {
    return Status::InvalidArgument(
        path + ": not a readable SAC checkpoint: " + e.what_without_backtrace());
  }
  StatusOr<std::unique_ptr<SacAgent>> agent = Create(obs_dim, low, high, c);
  if (!agent.ok()) return agent.status();
  if (Status s = (*agent)->Load(path); !s.ok()) return s;
  return agent;
}

int64_t SacAgent::critic_updates() const { return impl_->critic_updates; }
int SacAgent::obs_dim() const { return impl_->obs_dim; }
double SacAgent::alpha() const { return impl_->log_alpha.exp().item<double>(); }
const SacConfig& SacAgent::config() const { return impl_->c; }

std::vector<double> SquashedGaussianLogProb(const std::vector<double>& mean,
                                            const std::vector<double>& log_std,
                                            const std::vector<double>& u, int dim,
                                            const std::vector<double>& action_scale) {
  const int64_t n = static_cast<int64_t>(mean.size()) / dim;
  auto t = [&](const std::vector<double>& v) {
    return torch::tensor(v, torch::kFloat64).reshape({n, dim});
  };
  const torch::Tensor lp =
      LogProb(t(mean), t(log_std), t(u), torch::log(torch::tensor(action_scale, torch::kFloat64)));
  std::vector<double> out(n);
  for (int64_t i = 0; i < n; ++i) out[i] = lp[i].item<double>();
  return out;
}

}  // namespace driftlab
