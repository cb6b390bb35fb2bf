// The SAC update's hot path: a fully connected ReLU network whose forward and backward passes are
// written out by hand over preallocated buffers, one BLAS sgemm per layer and direction, with no
// autograd graph and no allocation per call (docs/trainer.md, "The fast update"). LibTorch keeps
// the networks' checkpoints and is the reference the gradients are tested against
// (trainer/mlp_test.cc: autograd and finite differences).
#ifndef DRIFTLAB_TRAINER_MLP_H_
#define DRIFTLAB_TRAINER_MLP_H_

#include <cstdint>
#include <vector>

namespace driftlab {

// Layers in -> hidden (ReLU) x layers -> out (linear). Parameters live in one flat float array,
// each layer as LibTorch's Linear stores it: weight [out, in] row-major, then bias [out].
// Activations are row-major [rows, width].
class Mlp {
 public:
  Mlp() = default;
  Mlp(int in, int out, int hidden, int layers);

  // Buffers for one pass of up to `max_rows` rows; each thread uses its own.
  struct Workspace {
    int max_rows = 0;
    std::vector<std::vector<float>> act;  // act[l]: layer l's output (post-ReLU for hidden).
    std::vector<float> delta_a, delta_b;  // Backward ping-pong, [max_rows, widest layer].
  };
  Workspace MakeWorkspace(int max_rows) const;

  // out = f(x) for `rows` rows of x [rows, in()]; returns a pointer to [rows, out()] inside ws.
  const float* Forward(const float* x, int rows, Workspace* ws) const;

  // After Forward(x, rows, ws): back-propagates d_out [rows, out()] (dLoss/dOutput).
  // - `grad` (nullable, same layout as params()): receives dLoss/dParams, overwritten.
  // - `d_in` (nullable): receives dLoss/dx for the input columns [d_in_col, d_in_col + d_in_cols)
  //   only, as [rows, d_in_cols] (the critic needs its action columns, not its observation's).
  void Backward(const float* x, int rows, Workspace* ws, const float* d_out, float* grad,
                float* d_in, int d_in_col, int d_in_cols) const;

  int in() const { return in_; }
  int out() const { return out_; }
  int num_layers() const { return static_cast<int>(dims_.size()) - 1; }
  int layer_in(int l) const { return dims_[l]; }
  int layer_out(int l) const { return dims_[l + 1]; }
  int64_t size() const { return static_cast<int64_t>(params_.size()); }
  float* params() { return params_.data(); }
  const float* params() const { return params_.data(); }
  // Offsets into params() of layer l's weight and bias.
  int64_t weight_offset(int l) const { return offsets_[l]; }
  int64_t bias_offset(int l) const { return offsets_[l] + int64_t{dims_[l]} * dims_[l + 1]; }

 private:
  int in_ = 0, out_ = 0, widest_ = 0;
  std::vector<int> dims_;         // in, hidden..., out.
  std::vector<int64_t> offsets_;  // Per layer, its weight's offset.
  std::vector<float> params_;
};

// Adam as LibTorch 1.13 computes it (betas 0.9/0.999, eps 1e-8, no weight decay), fused into one
// pass over a flat parameter range. `step` counts the steps taken, this one included (the bias
// corrections use it); the caller advances it once per optimiser step, so that a network may be
// stepped in several ranges (one per thread).
struct AdamState {
  std::vector<float> m, v;
  int64_t step = 0;
  void Resize(int64_t n) {
    m.assign(n, 0.0f);
    v.assign(n, 0.0f);
    step = 0;
  }
};
void AdamStep(double lr, int64_t step, const float* grad, float* param, float* m, float* v,
              int64_t n);

// target = (1 - tau) target + tau source, elementwise over n values.
void PolyakAverage(double tau, const float* source, float* target, int64_t n);

}  // namespace driftlab

#endif  // DRIFTLAB_TRAINER_MLP_H_
