#include "trainer/sac.h"

#include <torch/torch.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <mutex>
#include <sstream>
#include <thread>

#include "base/parallel.h"
#include "trainer/mlp.h"
#include "trainer/sac_modules.h"

// OpenBLAS's thread control, when OpenBLAS is the BLAS in the process (weak: absent otherwise).
extern "C" void openblas_set_num_threads(int) __attribute__((weak));

namespace driftlab {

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
  if (update_threads < 1 || update_threads > 2) {
    return bad("update_threads", update_threads, "[1, 2]");
  }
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

namespace {

using sac_internal::Actor;
using sac_internal::Critic;

// Parameters between the LibTorch modules (the checkpoint's storage) and the flat arrays the
// update computes with: a Sequential of Linear layers lists weight0, bias0, weight1, ... which is
// exactly Mlp's layout.
void ModuleToFlat(const torch::nn::Module& module, Mlp* net) {
  int64_t at = 0;
  for (const torch::Tensor& p : module.parameters()) {
    const torch::Tensor c = p.detach().to(torch::kFloat32).contiguous();
    DRIFTLAB_CHECK(at + c.numel() <= net->size());
    std::copy(c.data_ptr<float>(), c.data_ptr<float>() + c.numel(), net->params() + at);
    at += c.numel();
  }
  DRIFTLAB_CHECK(at == net->size());
}

void FlatToModule(const Mlp& net, torch::nn::Module& module) {
  torch::NoGradGuard no_grad;
  int64_t at = 0;
  for (torch::Tensor& p : module.parameters()) {
    p.copy_(torch::from_blob(const_cast<float*>(net.params() + at), p.sizes(), torch::kFloat32));
    at += p.numel();
  }
}

float Softplus(float x) { return std::max(x, 0.0f) + std::log1p(std::exp(-std::abs(x))); }

// What sampling keeps for the actor's backward pass, per row and action dimension.
struct SampleCache {
  std::vector<float> u_tanh, std_eps, raw_tanh;
};

}  // namespace

struct SacAgent::Impl {
  SacConfig c;
  int obs_dim = 0, act_dim = 0, x_dim = 0;      // x: a critic's input, observation then action.
  int batch = 0, half = 0;                      // Rows [0, half) and [half, batch).
  std::vector<float> scale, offset, log_scale;  // a = offset + scale * tanh(u).
  std::vector<float> inv_obs_scale;             // Observations are multiplied by it.
  std::vector<double> low, high;                // The action bounds, exactly.
  float log_std_min = 0, log_std_half_range = 0;
  // LibTorch modules: where the parameters live for checkpoints (synchronised at Save and Load).
  Actor actor_mod{nullptr};
  Critic q_mod[2] = {Critic{nullptr}, Critic{nullptr}},
         qt_mod[2] = {Critic{nullptr}, Critic{nullptr}};
  // The networks the update computes with, and their Adam states.
  Mlp actor, q[2], qt[2];
  AdamState actor_adam, q_adam[2], alpha_adam;
  std::vector<float> log_alpha = {0.0f};
  double target_entropy = 0.0;
  int64_t critic_updates = 0;
  SacUpdateInfo last;
  torch::Generator gen = at::detail::createCPUGenerator();
  std::unique_ptr<ParallelFor> pool;
  // Preallocated for batch_size rows (row-major).
  std::vector<float> obs, x, next_obs, next_x, pi_x, reward, term, target, next_logp, logp;
  std::vector<float> noise, d_q, d_act[2], d_actor_out, q_grad[2], actor_grad[2];
  std::vector<float> q_value[2];
  std::vector<float> act_in, act_out, act_noise;  // Act's observation, action and noise.
  SampleCache cache;
  Mlp::Workspace actor_ws[2], q_ws[2], qt_ws[2], act_ws;

  void Allocate();
  // Runs fn(0) and fn(1), on two threads when configured; each touches only its own outputs.
  template <typename Fn>
  void Both(const Fn& fn) {
    pool->Run(2, 1, [&fn](size_t i) { fn(static_cast<int>(i)); });
  }
  // Rows [r0, r0 + rows) of an actor output `out` [rows, 2A] and noise: actions into `a` (row
  // stride lda), log-probabilities into logp[r0..], what backward needs into the cache.
  void SampleRows(const float* out, const float* noise_rows, int r0, int rows, float* a, int lda,
                  float* logp_out, SampleCache* keep) const;
  void DrawNoise(int rows) { DrawNoiseInto(rows, gen, noise.data()); }
  void DrawNoiseInto(int rows, torch::Generator& g, float* into) const;
  // One action for one observation with `net` (the agent's actor or a SacPolicy's copy).
  void ActWith(const Mlp& net, Mlp::Workspace* ws, torch::Generator& g, float* in, float* a,
               float* noise_row, const std::vector<double>& obs, bool deterministic,
               double* action) const;
  SacUpdateInfo Update(const TransitionBatch& b);
};

void SacAgent::Impl::Allocate() {
  batch = c.batch_size;
  half = (batch + 1) / 2;
  x_dim = obs_dim + act_dim;
  auto rows = [this](int width) { return std::vector<float>(size_t(batch) * width); };
  obs = rows(obs_dim);
  x = rows(x_dim);
  next_obs = rows(obs_dim);
  next_x = rows(x_dim);
  pi_x = rows(x_dim);
  reward = rows(1);
  term = rows(1);
  target = rows(1);
  next_logp = rows(1);
  logp = rows(1);
  d_q = rows(1);
  noise = rows(act_dim);
  d_actor_out = rows(2 * act_dim);
  cache.u_tanh = rows(act_dim);
  cache.std_eps = rows(act_dim);
  cache.raw_tanh = rows(act_dim);
  for (int e = 0; e < 2; ++e) {
    d_act[e] = rows(act_dim);
    q_value[e] = rows(1);
    q_grad[e].assign(q[e].size(), 0.0f);
    actor_grad[e].assign(actor.size(), 0.0f);
    actor_ws[e] = actor.MakeWorkspace(half);
    q_ws[e] = q[e].MakeWorkspace(batch);
    qt_ws[e] = qt[e].MakeWorkspace(batch);
    q_adam[e].Resize(q[e].size());
  }
  actor_adam.Resize(actor.size());
  alpha_adam.Resize(1);
  act_ws = actor.MakeWorkspace(1);
  act_in.assign(obs_dim, 0.0f);
  act_out.assign(act_dim, 0.0f);
  act_noise.assign(act_dim, 0.0f);
}

void SacAgent::Impl::DrawNoiseInto(int rows, torch::Generator& g, float* into) const {
  const torch::Tensor n = at::normal(0.0, 1.0, {rows, act_dim}, g).contiguous();
  std::copy(n.data_ptr<float>(), n.data_ptr<float>() + n.numel(), into);
}

void SacAgent::Impl::SampleRows(const float* out, const float* noise_rows, int r0, int rows,
                                float* a, int lda, float* logp_out, SampleCache* keep) const {
  constexpr float kHalfLog2Pi = 0.91893853320467274f, kLog2 = 0.69314718055994531f;
  const int na = act_dim;
  for (int r = 0; r < rows; ++r) {
    float lp = 0.0f;
    for (int j = 0; j < na; ++j) {
      const float mean = out[r * 2 * na + j];
      const float raw_tanh = std::tanh(out[r * 2 * na + na + j]);
      const float log_std = log_std_min + log_std_half_range * (raw_tanh + 1.0f);
      const float eps = noise_rows[r * na + j];
      const float std_eps = std::exp(log_std) * eps;
      const float u = mean + std_eps;
      const float log_det = 2.0f * (kLog2 - u - Softplus(-2.0f * u));  // log(1 - tanh(u)^2).
      lp += -0.5f * eps * eps - log_std - kHalfLog2Pi - log_det - log_scale[j];
      const float t = std::tanh(u);
      a[int64_t{r} * lda + j] = offset[j] + scale[j] * t;
      if (keep != nullptr) {
        const size_t k = size_t(r0 + r) * na + j;
        keep->u_tanh[k] = t;
        keep->std_eps[k] = std_eps;
        keep->raw_tanh[k] = raw_tanh;
      }
    }
    logp_out[r] = lp;
  }
}

SacUpdateInfo SacAgent::Impl::Update(const TransitionBatch& b) {
  DRIFTLAB_CHECK(b.size == batch);
  const int na = act_dim, no = obs_dim;
  for (int r = 0; r < batch; ++r) {
    for (int j = 0; j < no; ++j) {
      const float o = b.obs[size_t(r) * no + j] * inv_obs_scale[j];
      const float n = b.next_obs[size_t(r) * no + j] * inv_obs_scale[j];
      obs[size_t(r) * no + j] = o;
      x[size_t(r) * x_dim + j] = o;
      pi_x[size_t(r) * x_dim + j] = o;
      next_obs[size_t(r) * no + j] = n;
      next_x[size_t(r) * x_dim + j] = n;
    }
    for (int j = 0; j < na; ++j) x[size_t(r) * x_dim + no + j] = b.action[size_t(r) * na + j];
    reward[r] = b.reward[r];
    term[r] = b.terminated[r];
  }
  const float alpha = std::exp(log_alpha[0]);
  auto rows_of = [this](int h) { return h == 0 ? half : batch - half; };
  auto row0_of = [this](int h) { return h == 0 ? 0 : half; };

  // 1. Soft Bellman target: bootstrap unless the episode terminated (truncation bootstraps).
  //    The next actions, half of the batch on each thread; then each target critic on one.
  DrawNoise(batch);
  Both([&](int h) {
    const int r0 = row0_of(h), n = rows_of(h);
    if (n == 0) return;
    const float* out = actor.Forward(next_obs.data() + size_t(r0) * no, n, &actor_ws[h]);
    SampleRows(out, noise.data() + size_t(r0) * na, r0, n, next_x.data() + size_t(r0) * x_dim + no,
               x_dim, next_logp.data() + r0, /*keep=*/nullptr);
  });
  const float* q_next[2];
  Both([&](int e) { q_next[e] = qt[e].Forward(next_x.data(), batch, &qt_ws[e]); });
  const float gamma = static_cast<float>(c.gamma);
  for (int r = 0; r < batch; ++r) {
    const float soft = std::min(q_next[0][r], q_next[1][r]) - alpha * next_logp[r];
    target[r] = reward[r] + gamma * (1.0f - term[r]) * soft;
  }

  // 2. Twin critics regress onto the target (each on its own thread: forward, backward, Adam,
  //    and its target's Polyak averaging).
  ++critic_updates;
  const int64_t critic_step = ++q_adam[0].step;
  q_adam[1].step = critic_step;
  double sq[2] = {0, 0}, q1_sum = 0;
  Both([&](int e) {
    const float* qv = q[e].Forward(x.data(), batch, &q_ws[e]);
    float* d = q_value[e].data();  // Reused as dLoss/dq.
    double s = 0;
    for (int r = 0; r < batch; ++r) {
      const float diff = qv[r] - target[r];
      s += double(diff) * diff;
      if (e == 0) q1_sum += qv[r];
      d[r] = 2.0f * diff / static_cast<float>(batch);
    }
    sq[e] = s;
    q[e].Backward(x.data(), batch, &q_ws[e], d, q_grad[e].data(), nullptr, 0, 0);
    AdamStep(c.critic_lr, critic_step, q_grad[e].data(), q[e].params(), q_adam[e].m.data(),
             q_adam[e].v.data(), q[e].size());
    PolyakAverage(c.tau, q[e].params(), qt[e].params(), qt[e].size());
  });
  SacUpdateInfo info = last;
  info.critic_loss = (sq[0] + sq[1]) / batch;
  info.q_mean = q1_sum / batch;
  info.actor_updated = false;

  // 3. Every actor_update_interval critic updates: the actor maximises min Q - alpha log pi,
  //    and alpha moves the policy's entropy towards the target.
  if (critic_updates % c.actor_update_interval == 0) {
    DrawNoise(batch);
    Both([&](int h) {
      const int r0 = row0_of(h), n = rows_of(h);
      if (n == 0) return;
      const float* out = actor.Forward(obs.data() + size_t(r0) * no, n, &actor_ws[h]);
      SampleRows(out, noise.data() + size_t(r0) * na, r0, n, pi_x.data() + size_t(r0) * x_dim + no,
                 x_dim, logp.data() + r0, &cache);
    });
    // dQ_e/d(action) of each critic, for every row: the minimum's gradient picks per row.
    const float* q_pi[2];
    std::fill(d_q.begin(), d_q.end(), -1.0f / static_cast<float>(batch));
    Both([&](int e) {
      q_pi[e] = q[e].Forward(pi_x.data(), batch, &q_ws[e]);
      q[e].Backward(pi_x.data(), batch, &q_ws[e], d_q.data(), nullptr, d_act[e].data(), no, na);
    });
    const float inv_b = 1.0f / static_cast<float>(batch), alpha_b = alpha * inv_b;
    double actor_loss = 0, logp_sum = 0;
    for (int r = 0; r < batch; ++r) {
      const float q0 = q_pi[0][r], q1 = q_pi[1][r];
      // torch.min's gradient: all to the smaller, half each on a tie.
      const float w0 = q0 < q1 ? 1.0f : (q0 == q1 ? 0.5f : 0.0f), w1 = 1.0f - w0;
      actor_loss += double(alpha) * logp[r] - std::min(q0, q1);
      logp_sum += logp[r];
      for (int j = 0; j < na; ++j) {
        const size_t k = size_t(r) * na + j;
        const float d_a = w0 * d_act[0][k] + w1 * d_act[1][k];
        const float t = cache.u_tanh[k];
        // u = mean + std eps; d log pi / du = 2 tanh(u) (the squash's log-det); a = off + s tanh u.
        const float d_u = alpha_b * 2.0f * t + d_a * scale[j] * (1.0f - t * t);
        const float d_log_std = d_u * cache.std_eps[k] - alpha_b;
        const float rt = cache.raw_tanh[k];
        d_actor_out[size_t(r) * 2 * na + j] = d_u;
        d_actor_out[size_t(r) * 2 * na + na + j] =
            d_log_std * log_std_half_range * (1.0f - rt * rt);
      }
    }
    Both([&](int h) {
      const int r0 = row0_of(h), n = rows_of(h);
      if (n == 0) {
        std::fill(actor_grad[h].begin(), actor_grad[h].end(), 0.0f);
        return;
      }
      actor.Backward(obs.data() + size_t(r0) * no, n, &actor_ws[h],
                     d_actor_out.data() + size_t(r0) * 2 * na, actor_grad[h].data(), nullptr, 0, 0);
    });
    // Sum the halves' gradients and step Adam, each thread on half of the parameters.
    const int64_t actor_step = ++actor_adam.step, np = actor.size(), split = np / 2;
    Both([&](int h) {
      const int64_t p0 = h == 0 ? 0 : split, p1 = h == 0 ? split : np;
      float* g = actor_grad[0].data();
      for (int64_t i = p0; i < p1; ++i) g[i] += actor_grad[1][i];
      AdamStep(c.actor_lr, actor_step, g + p0, actor.params() + p0, actor_adam.m.data() + p0,
               actor_adam.v.data() + p0, p1 - p0);
    });
    info.actor_updated = true;
    info.actor_loss = actor_loss / batch;
    info.entropy = -logp_sum / batch;
    if (c.auto_entropy) {
      // alpha_loss = -mean(log_alpha (log pi + target entropy)); its gradient in log_alpha:
      const double mean_term = logp_sum / batch + target_entropy;
      info.alpha_loss = -double(log_alpha[0]) * mean_term;
      const float grad = static_cast<float>(-mean_term);
      const int64_t step = ++alpha_adam.step;
      AdamStep(c.alpha_lr, step, &grad, log_alpha.data(), alpha_adam.m.data(), alpha_adam.v.data(),
               1);
    }
  }
  info.alpha = std::exp(log_alpha[0]);
  last = info;
  return info;
}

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
  for (size_t i = 0; i < low.size(); ++i) {
    m.scale.push_back(static_cast<float>(0.5 * (high[i] - low[i])));
    m.offset.push_back(static_cast<float>(0.5 * (high[i] + low[i])));
    m.log_scale.push_back(std::log(m.scale.back()));
  }
  m.low = low;
  m.high = high;
  m.log_std_min = static_cast<float>(config.log_std_min);
  m.log_std_half_range = static_cast<float>(0.5 * (config.log_std_max - config.log_std_min));
  m.inv_obs_scale.assign(obs_dim, 1.0f);
  for (size_t i = 0; i < config.observation_scale.size(); ++i) {
    m.inv_obs_scale[i] = static_cast<float>(1.0 / config.observation_scale[i]);
  }
  // LibTorch's initialisation (its Linear default) in the order the agent always drew it.
  m.actor_mod = Actor(obs_dim, m.act_dim, config);
  for (int e = 0; e < 2; ++e) m.q_mod[e] = Critic(obs_dim, m.act_dim, config);
  for (int e = 0; e < 2; ++e) m.qt_mod[e] = Critic(obs_dim, m.act_dim, config);
  const int h = config.hidden_units, l = config.hidden_layers;
  m.actor = Mlp(obs_dim, 2 * m.act_dim, h, l);
  ModuleToFlat(*m.actor_mod, &m.actor);
  for (int e = 0; e < 2; ++e) {
    m.q[e] = Mlp(obs_dim + m.act_dim, 1, h, l);
    ModuleToFlat(*m.q_mod[e], &m.q[e]);
    m.qt[e] = m.q[e];  // Targets start as copies.
  }
  m.log_alpha[0] = static_cast<float>(std::log(config.initial_alpha));
  m.target_entropy = config.target_entropy != 0.0 ? config.target_entropy : -m.act_dim;
  m.pool = std::make_unique<ParallelFor>(config.update_threads - 1);
  m.Allocate();
  m.last.alpha = std::exp(m.log_alpha[0]);
  return std::unique_ptr<SacAgent>(new SacAgent(std::move(impl)));
}

void SacAgent::Impl::ActWith(const Mlp& net, Mlp::Workspace* ws, torch::Generator& g, float* in,
                             float* a, float* noise_row, const std::vector<double>& o,
                             bool deterministic, double* action) const {
  DRIFTLAB_CHECK(static_cast<int>(o.size()) == obs_dim);
  for (int j = 0; j < obs_dim; ++j) in[j] = static_cast<float>(o[j]) * inv_obs_scale[j];
  const float* out = net.Forward(in, 1, ws);
  if (deterministic) {
    for (int j = 0; j < act_dim; ++j) a[j] = offset[j] + scale[j] * std::tanh(out[j]);
  } else {
    DrawNoiseInto(1, g, noise_row);
    float logp;
    SampleRows(out, noise_row, 0, 1, a, act_dim, &logp, nullptr);
  }
  // Clamp in double: a saturated tanh in float32 lands a rounding error outside the bounds
  // (0.8f > 0.8), which the env rightly rejects.
  for (int i = 0; i < act_dim; ++i) action[i] = std::clamp<double>(a[i], low[i], high[i]);
}

void SacAgent::Act(const std::vector<double>& obs, bool deterministic, double* action) {
  Impl& m = *impl_;
  m.ActWith(m.actor, &m.act_ws, m.gen, m.act_in.data(), m.act_out.data(), m.act_noise.data(), obs,
            deterministic, action);
}

struct SacPolicy::Impl {
  const SacAgent::Impl* agent = nullptr;  // Its constants only (bounds, scales).
  Mlp actor;
  Mlp::Workspace ws;
  std::vector<float> in, out, noise;
  torch::Generator gen = at::detail::createCPUGenerator();
  // Published weights: written by the agent's thread, taken by the next Act.
  std::mutex mu;
  std::vector<float> pending;
  std::atomic<uint64_t> published{0};
  uint64_t taken = 0;
};

SacPolicy::SacPolicy(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
SacPolicy::~SacPolicy() = default;

void SacPolicy::Act(const std::vector<double>& obs, bool deterministic, double* action) {
  Impl& p = *impl_;
  if (p.published.load(std::memory_order_acquire) != p.taken) {
    std::lock_guard<std::mutex> lock(p.mu);
    std::copy(p.pending.begin(), p.pending.end(), p.actor.params());
    p.taken = p.published.load(std::memory_order_relaxed);
  }
  p.agent->ActWith(p.actor, &p.ws, p.gen, p.in.data(), p.out.data(), p.noise.data(), obs,
                   deterministic, action);
}

std::unique_ptr<SacPolicy> SacAgent::MakePolicy(uint64_t seed) const {
  const Impl& m = *impl_;
  auto p = std::make_unique<SacPolicy::Impl>();
  p->agent = &m;
  p->actor = m.actor;
  p->ws = m.actor.MakeWorkspace(1);
  p->in.assign(m.obs_dim, 0.0f);
  p->out.assign(m.act_dim, 0.0f);
  p->noise.assign(m.act_dim, 0.0f);
  p->gen.set_current_seed(seed);
  p->pending.assign(m.actor.size(), 0.0f);
  return std::unique_ptr<SacPolicy>(new SacPolicy(std::move(p)));
}

void SacAgent::PublishPolicy(SacPolicy* policy) const {
  SacPolicy::Impl& p = *policy->impl_;
  std::lock_guard<std::mutex> lock(p.mu);
  std::copy(impl_->actor.params(), impl_->actor.params() + impl_->actor.size(), p.pending.begin());
  p.published.fetch_add(1, std::memory_order_release);
}

SacUpdateInfo SacAgent::Update(const TransitionBatch& b) { return impl_->Update(b); }

namespace {

torch::Tensor FloatTensor(const std::vector<float>& v) {
  return torch::from_blob(const_cast<float*>(v.data()), {static_cast<int64_t>(v.size())},
                          torch::kFloat32)
      .clone();
}

void ReadFloats(torch::serialize::InputArchive& ar, const std::string& key, std::vector<float>* v) {
  torch::Tensor t;
  ar.read(key, t);
  t = t.to(torch::kFloat32).contiguous();
  if (t.numel() != static_cast<int64_t>(v->size())) {
    throw c10::Error({__func__, __FILE__, static_cast<uint32_t>(__LINE__)},
                     key + " has " + std::to_string(t.numel()) + " values, expected " +
                         std::to_string(v->size()));
  }
  std::copy(t.data_ptr<float>(), t.data_ptr<float>() + t.numel(), v->data());
}

// Checkpoints written before the fast update (without "sac_format") kept LibTorch Adam
// optimisers; their moments are read back through one over the same parameters, in the order
// the agent built it.
void LegacyAdam(torch::serialize::InputArchive& ar, const char* key,
                const std::vector<torch::Tensor>& params, AdamState* state) {
  torch::optim::Adam opt(params, torch::optim::AdamOptions(1e-3));
  torch::serialize::InputArchive sub;
  ar.read(key, sub);
  opt.load(sub);
  int64_t n = 0;
  for (const torch::Tensor& p : params) n += p.numel();
  state->Resize(n);  // A parameter without saved state (never stepped) starts from zero.
  int64_t at = 0;
  for (const torch::Tensor& p : params) {
    auto it = opt.state().find(c10::guts::to_string(p.unsafeGetTensorImpl()));
    if (it != opt.state().end()) {
      auto& s = static_cast<torch::optim::AdamParamState&>(*it->second);
      const torch::Tensor m = s.exp_avg().to(torch::kFloat32).contiguous();
      const torch::Tensor v = s.exp_avg_sq().to(torch::kFloat32).contiguous();
      std::copy(m.data_ptr<float>(), m.data_ptr<float>() + m.numel(), state->m.begin() + at);
      std::copy(v.data_ptr<float>(), v.data_ptr<float>() + v.numel(), state->v.begin() + at);
      state->step = s.step();
    }
    at += p.numel();
  }
}

}  // namespace

Status SacAgent::Save(const std::string& path) const {
  const Impl& m = *impl_;
  try {
    // The modules are storage shared through their holders: writing them leaves the agent as is.
    FlatToModule(m.actor, *m.actor_mod.ptr());
    for (int e = 0; e < 2; ++e) {
      FlatToModule(m.q[e], *m.q_mod[e].ptr());
      FlatToModule(m.qt[e], *m.qt_mod[e].ptr());
    }
    torch::serialize::OutputArchive ar;
    auto module = [&ar](const char* key, const torch::nn::Module& mod) {
      torch::serialize::OutputArchive sub;
      mod.save(sub);
      ar.write(key, sub);
    };
    module("actor", *m.actor_mod);
    module("q1", *m.q_mod[0]);
    module("q2", *m.q_mod[1]);
    module("q1_target", *m.qt_mod[0]);
    module("q2_target", *m.qt_mod[1]);
    ar.write("sac_format", torch::tensor({int64_t{2}}));
    auto adam = [&ar](const std::string& key, const AdamState& s) {
      ar.write(key + "_m", FloatTensor(s.m));
      ar.write(key + "_v", FloatTensor(s.v));
      ar.write(key + "_step", torch::tensor({s.step}));
    };
    adam("adam_actor", m.actor_adam);
    adam("adam_q1", m.q_adam[0]);
    adam("adam_q2", m.q_adam[1]);
    adam("adam_log_alpha", m.alpha_adam);
    ar.write("log_alpha", FloatTensor(m.log_alpha));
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
    module("actor", *m.actor_mod);
    module("q1", *m.q_mod[0]);
    module("q2", *m.q_mod[1]);
    module("q1_target", *m.qt_mod[0]);
    module("q2_target", *m.qt_mod[1]);
    ModuleToFlat(*m.actor_mod, &m.actor);
    for (int e = 0; e < 2; ++e) {
      ModuleToFlat(*m.q_mod[e], &m.q[e]);
      ModuleToFlat(*m.qt_mod[e], &m.qt[e]);
    }
    torch::Tensor format, updates, gen_state;
    if (ar.try_read("sac_format", format)) {
      if (format[0].item<int64_t>() != 2) {
        return Status::InvalidArgument(path + ": SAC checkpoint format " +
                                       std::to_string(format[0].item<int64_t>()) +
                                       " is newer than this build reads (2)");
      }
      auto adam = [&ar](const std::string& key, AdamState* s) {
        ReadFloats(ar, key + "_m", &s->m);
        ReadFloats(ar, key + "_v", &s->v);
        torch::Tensor step;
        ar.read(key + "_step", step);
        s->step = step[0].item<int64_t>();
      };
      adam("adam_actor", &m.actor_adam);
      adam("adam_q1", &m.q_adam[0]);
      adam("adam_q2", &m.q_adam[1]);
      adam("adam_log_alpha", &m.alpha_adam);
      ReadFloats(ar, "log_alpha", &m.log_alpha);
    } else {
      LegacyAdam(ar, "actor_opt", m.actor_mod->parameters(), &m.actor_adam);
      // One optimiser held both critics, q1's parameters then q2's.
      std::vector<torch::Tensor> critics = m.q_mod[0]->parameters();
      for (const torch::Tensor& p : m.q_mod[1]->parameters()) critics.push_back(p);
      AdamState both;
      both.Resize(m.q[0].size() + m.q[1].size());
      LegacyAdam(ar, "critic_opt", critics, &both);
      for (int e = 0; e < 2; ++e) {
        const int64_t at = e == 0 ? 0 : m.q[0].size(), n = m.q[e].size();
        std::copy(both.m.begin() + at, both.m.begin() + at + n, m.q_adam[e].m.begin());
        std::copy(both.v.begin() + at, both.v.begin() + at + n, m.q_adam[e].v.begin());
        m.q_adam[e].step = both.step;
      }
      torch::Tensor log_alpha = torch::zeros({1});
      ar.read("log_alpha", log_alpha);
      log_alpha = log_alpha.to(torch::kFloat32).contiguous();
      m.log_alpha[0] = log_alpha.data_ptr<float>()[0];
      torch::Tensor alpha_param = torch::full({1}, m.log_alpha[0], torch::requires_grad());
      LegacyAdam(ar, "alpha_opt", {alpha_param}, &m.alpha_adam);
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
    m.last.alpha = std::exp(m.log_alpha[0]);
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
double SacAgent::alpha() const { return std::exp(impl_->log_alpha[0]); }
const SacConfig& SacAgent::config() const { return impl_->c; }

std::vector<double> SquashedGaussianLogProb(const std::vector<double>& mean,
                                            const std::vector<double>& log_std,
                                            const std::vector<double>& u, int dim,
                                            const std::vector<double>& action_scale) {
  const int64_t n = static_cast<int64_t>(mean.size()) / dim;
  auto t = [&](const std::vector<double>& v) {
    return torch::tensor(v, torch::kFloat64).reshape({n, dim});
  };
  const torch::Tensor lp = sac_internal::LogProb(
      t(mean), t(log_std), t(u), torch::log(torch::tensor(action_scale, torch::kFloat64)));
  std::vector<double> out(n);
  for (int64_t i = 0; i < n; ++i) out[i] = lp[i].item<double>();
  return out;
}

}  // namespace driftlab
