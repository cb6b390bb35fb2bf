#include "trainer/mlp.h"

#include <algorithm>
#include <cmath>

#include "base/status.h"

// The Fortran BLAS interface, as LibTorch calls it: the same library (the system libblas.so.3,
// OpenBLAS on our machines) serves both.
extern "C" void sgemm_(const char* transa, const char* transb, const int* m, const int* n,
                       const int* k, const float* alpha, const float* a, const int* lda,
                       const float* b, const int* ldb, const float* beta, float* c, const int* ldc);

namespace driftlab {
namespace {

// C = alpha op(A) op(B) + beta C in column-major terms. A row-major [r, c] array is the
// column-major [c, r] one, so the row-major products below read transposed.
void Gemm(char ta, char tb, int m, int n, int k, const float* a, int lda, const float* b, int ldb,
          float beta, float* c, int ldc) {
  const float one = 1.0f;
  sgemm_(&ta, &tb, &m, &n, &k, &one, a, &lda, b, &ldb, &beta, c, &ldc);
}

}  // namespace

Mlp::Mlp(int in, int out, int hidden, int layers) : in_(in), out_(out) {
  DRIFTLAB_CHECK(in > 0 && out > 0 && hidden > 0 && layers >= 0);
  dims_.push_back(in);
  for (int l = 0; l < layers; ++l) dims_.push_back(hidden);
  dims_.push_back(out);
  int64_t n = 0;
  for (int l = 0; l + 1 < static_cast<int>(dims_.size()); ++l) {
    offsets_.push_back(n);
    n += int64_t{dims_[l]} * dims_[l + 1] + dims_[l + 1];
  }
  params_.assign(n, 0.0f);
  widest_ = *std::max_element(dims_.begin(), dims_.end());
}

Mlp::Workspace Mlp::MakeWorkspace(int max_rows) const {
  Workspace ws;
  ws.max_rows = max_rows;
  for (int l = 0; l < num_layers(); ++l) ws.act.emplace_back(size_t(max_rows) * layer_out(l));
  ws.delta_a.resize(size_t(max_rows) * widest_);
  ws.delta_b.resize(size_t(max_rows) * widest_);
  return ws;
}

const float* Mlp::Forward(const float* x, int rows, Workspace* ws) const {
  DRIFTLAB_CHECK(rows >= 1 && rows <= ws->max_rows);
  const float* input = x;
  for (int l = 0; l < num_layers(); ++l) {
    const int ni = layer_in(l), no = layer_out(l);
    float* y = ws->act[l].data();
    // y [rows, no] = input [rows, ni] W^T: column-major y^T = W (W^T stored) input^T.
    Gemm('T', 'N', no, rows, ni, params_.data() + weight_offset(l), ni, input, ni, 0.0f, y, no);
    const float* b = params_.data() + bias_offset(l);
    const bool relu = l + 1 < num_layers();
    for (int r = 0; r < rows; ++r) {
      float* row = y + int64_t{r} * no;
      if (relu) {
        for (int j = 0; j < no; ++j) row[j] = std::max(row[j] + b[j], 0.0f);
      } else {
        for (int j = 0; j < no; ++j) row[j] += b[j];
      }
    }
    input = y;
  }
  return input;
}

void Mlp::Backward(const float* x, int rows, Workspace* ws, const float* d_out, float* grad,
                   float* d_in, int d_in_col, int d_in_cols) const {
  DRIFTLAB_CHECK(rows >= 1 && rows <= ws->max_rows);
  DRIFTLAB_CHECK(d_in == nullptr ||
                 (d_in_col >= 0 && d_in_cols >= 1 && d_in_col + d_in_cols <= in_));
  const float* delta = d_out;  // dLoss/d(layer l's pre-activation output), [rows, no].
  for (int l = num_layers() - 1; l >= 0; --l) {
    const int ni = layer_in(l), no = layer_out(l);
    const float* input = l == 0 ? x : ws->act[l - 1].data();
    const float* w = params_.data() + weight_offset(l);
    if (grad != nullptr) {
      // dW [no, ni] = delta^T input: column-major dW^T [ni, no] = input^T delta.
      Gemm('N', 'T', ni, no, rows, input, ni, delta, no, 0.0f, grad + weight_offset(l), ni);
      float* db = grad + bias_offset(l);
      std::fill(db, db + no, 0.0f);
      for (int r = 0; r < rows; ++r) {
        const float* row = delta + int64_t{r} * no;
        for (int j = 0; j < no; ++j) db[j] += row[j];
      }
    }
    if (l > 0) {
      // d input [rows, ni] = delta W, then through the ReLU of layer l - 1 (its output > 0).
      float* next = delta == ws->delta_a.data() ? ws->delta_b.data() : ws->delta_a.data();
      Gemm('N', 'N', ni, rows, no, w, ni, delta, no, 0.0f, next, ni);
      const float* a = ws->act[l - 1].data();
      const int64_t n = int64_t{rows} * ni;
      for (int64_t i = 0; i < n; ++i) next[i] = a[i] > 0.0f ? next[i] : 0.0f;
      delta = next;
    } else if (d_in != nullptr) {
      // Only the requested input columns: rows d_in_col.. of column-major W^T.
      Gemm('N', 'N', d_in_cols, rows, no, w + d_in_col, ni, delta, no, 0.0f, d_in, d_in_cols);
    }
  }
}

void AdamStep(double lr, int64_t step, const float* grad, float* param, float* m, float* v,
              int64_t n) {
  constexpr double kBeta1 = 0.9, kBeta2 = 0.999, kEps = 1e-8;
  const double bias1 = 1.0 - std::pow(kBeta1, static_cast<double>(step));
  const double bias2 = 1.0 - std::pow(kBeta2, static_cast<double>(step));
  const float b1 = kBeta1, c1 = 1.0 - kBeta1, b2 = kBeta2, c2 = 1.0 - kBeta2;
  const float inv_sqrt_bias2 = static_cast<float>(1.0 / std::sqrt(bias2));
  const float step_size = static_cast<float>(lr / bias1);
  const float eps = kEps;
  for (int64_t i = 0; i < n; ++i) {
    const float g = grad[i];
    m[i] = b1 * m[i] + c1 * g;
    v[i] = b2 * v[i] + c2 * g * g;
    param[i] -= step_size * m[i] / (std::sqrt(v[i]) * inv_sqrt_bias2 + eps);
  }
}

void PolyakAverage(double tau, const float* source, float* target, int64_t n) {
  const float keep = static_cast<float>(1.0 - tau), take = static_cast<float>(tau);
  for (int64_t i = 0; i < n; ++i) target[i] = keep * target[i] + take * source[i];
}

}  // namespace driftlab
