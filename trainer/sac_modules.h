// LibTorch modules of the SAC networks, shared by trainer/sac.cc (which keeps its parameters in
// them for checkpoints) and the autograd reference the fast update is tested against
// (trainer/sac_autograd_reference.cc). Internal: includes Torch, so only those .cc files include
// it. The module and parameter names are the checkpoint format; do not rename them.
#ifndef DRIFTLAB_TRAINER_SAC_MODULES_H_
#define DRIFTLAB_TRAINER_SAC_MODULES_H_

#include <torch/torch.h>

#include <cmath>
#include <utility>

#include "trainer/sac.h"

namespace driftlab::sac_internal {

inline torch::nn::Sequential TorchMlp(int in, int out, int hidden, int layers) {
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
inline torch::Tensor LogProb(const torch::Tensor& mean, const torch::Tensor& log_std,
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
      : trunk(TorchMlp(obs_dim, 2 * act_dim, c.hidden_units, c.hidden_layers)),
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
      : q(TorchMlp(obs_dim + act_dim, 1, c.hidden_units, c.hidden_layers)) {
    register_module("q", q);
  }
  torch::Tensor Forward(const torch::Tensor& obs, const torch::Tensor& act) {
    return q->forward(torch::cat({obs, act}, -1)).squeeze(-1);
  }
  torch::nn::Sequential q;
};
TORCH_MODULE(Critic);

}  // namespace driftlab::sac_internal

#endif  // DRIFTLAB_TRAINER_SAC_MODULES_H_
