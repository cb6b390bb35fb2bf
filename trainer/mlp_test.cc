#include "trainer/mlp.h"

#include <gtest/gtest.h>

#include <cmath>

#include "base/random.h"

namespace driftlab {
namespace {

// loss = sum_ij c_ij out_ij for fixed random c, so dLoss/dout = c. `active` gets which hidden
// units are on, so that a difference across a ReLU's kink can be told apart.
double Loss(const Mlp& net, const std::vector<float>& x, int rows, const std::vector<float>& c,
            std::vector<bool>* active) {
  Mlp::Workspace ws = net.MakeWorkspace(rows);
  const float* out = net.Forward(x.data(), rows, &ws);
  double s = 0;
  for (size_t i = 0; i < c.size(); ++i) s += double(c[i]) * out[i];
  active->clear();
  for (int l = 0; l + 1 < net.num_layers(); ++l) {
    for (float a : ws.act[l]) active->push_back(a > 0);
  }
  return s;
}

TEST(MlpTest, GradientsMatchCentralDifferences) {
  const int rows = 6, in = 4, out = 3;
  Mlp net(in, out, /*hidden=*/5, /*layers=*/2);
  Rng rng(2);
  for (int64_t i = 0; i < net.size(); ++i) net.params()[i] = rng.Uniform(-0.8, 0.8);
  std::vector<float> x(rows * in), c(rows * out);
  for (float& v : x) v = rng.Uniform(-1, 1);
  for (float& v : c) v = rng.Uniform(-1, 1);

  Mlp::Workspace ws = net.MakeWorkspace(rows);
  net.Forward(x.data(), rows, &ws);
  std::vector<float> grad(net.size()), d_in(rows * 2);
  net.Backward(x.data(), rows, &ws, c.data(), grad.data(), d_in.data(), /*d_in_col=*/1, 2);

  // ReLU networks are piecewise linear: central differences are exact away from a kink, up to
  // float rounding (~1e-7 / h).
  const float h = 1e-2f;
  int checked = 0, total = 0;
  std::vector<bool> on_up, on_down;
  for (int64_t i = 0; i < net.size(); ++i) {
    const float keep = net.params()[i];
    net.params()[i] = keep + h;
    const double up = Loss(net, x, rows, c, &on_up);
    net.params()[i] = keep - h;
    const double down = Loss(net, x, rows, c, &on_down);
    net.params()[i] = keep;
    ++total;
    if (on_up != on_down) continue;  // Across a kink: the difference is no derivative.
    ++checked;
    EXPECT_NEAR(grad[i], (up - down) / (2 * h), 2e-4) << "parameter " << i;
  }
  for (int r = 0; r < rows; ++r) {
    for (int j = 0; j < 2; ++j) {
      std::vector<float> xp = x, xm = x;
      xp[r * in + 1 + j] += h;
      xm[r * in + 1 + j] -= h;
      const double up = Loss(net, xp, rows, c, &on_up), down = Loss(net, xm, rows, c, &on_down);
      ++total;
      if (on_up != on_down) continue;
      ++checked;
      EXPECT_NEAR(d_in[r * 2 + j], (up - down) / (2 * h), 2e-4)
          << "row " << r << " input " << 1 + j;
    }
  }
  EXPECT_GT(checked, total * 9 / 10) << "too many kinks: the test checks little";
}

TEST(MlpTest, LayoutIsLibTorchLinears) {
  // weight [out, in] row-major, then bias: y = W x + b for one linear layer.
  Mlp net(2, 2, /*hidden=*/1, /*layers=*/0);
  ASSERT_EQ(net.size(), 6);
  const float p[6] = {1, 2, 3, 4, 10, 20};  // W = [[1, 2], [3, 4]], b = [10, 20].
  std::copy(p, p + 6, net.params());
  Mlp::Workspace ws = net.MakeWorkspace(1);
  const float x[2] = {1, -1};
  const float* y = net.Forward(x, 1, &ws);
  EXPECT_EQ(y[0], 1 - 2 + 10);
  EXPECT_EQ(y[1], 3 - 4 + 20);
}

TEST(MlpTest, AdamStepMatchesTheFormula) {
  // Two steps by hand (Kingma & Ba with LibTorch's bias corrections).
  float p = 1.0f, m = 0.0f, v = 0.0f;
  double pd = 1.0, md = 0.0, vd = 0.0;
  const float g[2] = {0.5f, -2.0f};
  for (int t = 1; t <= 2; ++t) {
    AdamStep(0.1, t, &g[t - 1], &p, &m, &v, 1);
    md = 0.9 * md + 0.1 * g[t - 1];
    vd = 0.999 * vd + 0.001 * g[t - 1] * g[t - 1];
    pd -= 0.1 / (1 - std::pow(0.9, t)) * md /
          (std::sqrt(vd) / std::sqrt(1 - std::pow(0.999, t)) + 1e-8);
    EXPECT_NEAR(p, pd, 1e-6) << "step " << t;
  }
  float t = 2.0f;
  const float s = 4.0f;
  PolyakAverage(0.25, &s, &t, 1);
  EXPECT_FLOAT_EQ(t, 2.5f);
}

}  // namespace
}  // namespace driftlab
