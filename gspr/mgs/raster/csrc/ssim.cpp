// Fused photometric loss of 3D-GS, (1 - lambda) L1 + lambda (1 - SSIM), and its gradient w.r.t. the render, in
// one call. SSIM is that of 3D-GS (gaussian window, zero padding, C1 = 0.01^2, C2 = 0.03^2, mean over pixels and
// channels) with the 2D window applied as two 1D passes, which is exact for a separable window and zero padding.
// The torch version in gspr/mgs/loss.py is the reference the tests compare against.
// FMA contraction would round mathematically equal expressions differently (2 mx my vs mx^2 + my^2 at mx == my)
// and break the exact-zero gradient of identical windows that the loss detach relies on.
#pragma GCC optimize("fp-contract=off")

#include <ATen/ATen.h>
#include <ATen/Parallel.h>

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "kernels.h"

namespace {

// out = w (*) in along rows (horizontal) with zero padding; w has 2r + 1 taps.
void filter_rows(const float* in, float* out, int H, int W, const std::vector<float>& w) {
  const int r = static_cast<int>(w.size()) / 2;
  for (int i = 0; i < H; ++i) {
    const float* src = in + static_cast<int64_t>(i) * W;
    float* dst = out + static_cast<int64_t>(i) * W;
    std::fill(dst, dst + W, 0.f);
    for (int k = 0; k < static_cast<int>(w.size()); ++k) {
      const int shift = k - r;
      const int j0 = std::max(0, -shift), j1 = std::min(W, W - shift);
      const float wk = w[k];
      for (int j = j0; j < j1; ++j) dst[j] += wk * src[j + shift];
    }
  }
}

// out = w (*) in along columns (vertical) with zero padding.
void filter_cols(const float* in, float* out, int H, int W, const std::vector<float>& w) {
  const int r = static_cast<int>(w.size()) / 2;
  for (int i = 0; i < H; ++i) {
    float* dst = out + static_cast<int64_t>(i) * W;
    std::fill(dst, dst + W, 0.f);
    for (int k = 0; k < static_cast<int>(w.size()); ++k) {
      const int row = i + k - r;
      if (row < 0 || row >= H) continue;
      const float* src = in + static_cast<int64_t>(row) * W;
      const float wk = w[k];
      for (int j = 0; j < W; ++j) dst[j] += wk * src[j];
    }
  }
}

void filter2d(const float* in, float* tmp, float* out, int H, int W, const std::vector<float>& w) {
  filter_rows(in, tmp, H, W, w);
  filter_cols(tmp, out, H, W, w);
}

}  // namespace

// render, target: (H, W, 3) float32. Returns {loss (scalar), grad of loss w.r.t. render (H, W, 3), l1, ssim}.
std::vector<at::Tensor> photometric_loss(at::Tensor render, at::Tensor target, at::Tensor window, double lambda_dssim) {
  TORCH_CHECK(render.dim() == 3 && render.size(2) == 3 && render.sizes() == target.sizes(),
              "render and target must both be (H, W, 3)");
  render = render.to(at::kFloat).contiguous();
  target = target.to(at::kFloat).contiguous();
  window = window.to(at::kFloat).contiguous();
  const int H = static_cast<int>(render.size(0)), W = static_cast<int>(render.size(1));
  const int64_t P = static_cast<int64_t>(H) * W;
  std::vector<float> w(window.data_ptr<float>(), window.data_ptr<float>() + window.numel());
  const float C1 = 0.01f * 0.01f, C2 = 0.03f * 0.03f;
  const float* x = render.data_ptr<float>();
  const float* y = target.data_ptr<float>();
  const int nthreads = at::get_num_threads();

  // planar products per channel: x, y, x^2, y^2, xy  ->  filtered means
  constexpr int kMaps = 5;
  std::vector<float> raw(3 * kMaps * P), mean(3 * kMaps * P), tmp(static_cast<size_t>(nthreads) * P);
  for (int64_t p = 0; p < P; ++p) {
    for (int c = 0; c < 3; ++c) {
      const float xv = x[3 * p + c], yv = y[3 * p + c];
      float* base = raw.data() + static_cast<int64_t>(c) * kMaps * P;
      base[p] = xv;
      base[P + p] = yv;
      base[2 * P + p] = xv * xv;
      base[3 * P + p] = yv * yv;
      base[4 * P + p] = xv * yv;
    }
  }
#pragma omp parallel for schedule(dynamic, 1) num_threads(nthreads)
  for (int m = 0; m < 3 * kMaps; ++m)
    filter2d(raw.data() + m * P, tmp.data() + omp_get_thread_num() * P, mean.data() + m * P, H, W, w);

  // per-pixel SSIM and its partial derivatives w.r.t. mu_x, E[x^2], E[xy]
  constexpr int kGrads = 3;
  std::vector<float> dmap(3 * kGrads * P), dfilt(3 * kGrads * P);
  double ssim_sum = 0.0;
#pragma omp parallel for reduction(+ : ssim_sum) num_threads(nthreads)
  for (int c = 0; c < 3; ++c) {
    const float* mu = mean.data() + static_cast<int64_t>(c) * kMaps * P;
    float* d = dmap.data() + static_cast<int64_t>(c) * kGrads * P;
    double acc = 0.0;
    for (int64_t p = 0; p < P; ++p) {
      const float mx = mu[p], my = mu[P + p];
      const float sxx = mu[2 * P + p] - mx * mx, syy = mu[3 * P + p] - my * my, sxy = mu[4 * P + p] - mx * my;
      const float n1 = 2.f * mx * my + C1, n2 = 2.f * sxy + C2;
      const float d1 = mx * mx + my * my + C1, d2 = sxx + syy + C2;
      const float s = (n1 * n2) / (d1 * d2);
      acc += s;
      // d s / d mu_x = 2 s (my (1/n1 - 1/n2) - mx (1/d1 - 1/d2)), grouped as (my - mx) q + mx (q - r): where
      // render and target are identical over the window (a fully masked one, target := render) every factor is
      // exactly 0, with or without FMA contraction, instead of rounding noise that Adam's 1e-15 epsilon would
      // turn into a full step.
      const float q = 1.f / n1 - 1.f / n2, r = 1.f / d1 - 1.f / d2;
      d[p] = 2.f * s * ((my - mx) * q + mx * (q - r));
      d[P + p] = -s / d2;                                                          // d s / d E[x^2]
      d[2 * P + p] = 2.f * s / n2;                                                 // d s / d E[xy]
    }
    ssim_sum += acc;
  }
  // the adjoint of a zero-padded symmetric filter is the same filter
#pragma omp parallel for schedule(dynamic, 1) num_threads(nthreads)
  for (int m = 0; m < 3 * kGrads; ++m)
    filter2d(dmap.data() + m * P, tmp.data() + omp_get_thread_num() * P, dfilt.data() + m * P, H, W, w);

  const double n = 3.0 * static_cast<double>(P);
  const float l1_scale = static_cast<float>((1.0 - lambda_dssim) / n);
  const float ssim_scale = static_cast<float>(-lambda_dssim / n);
  at::Tensor grad = at::empty_like(render);
  float* g = grad.data_ptr<float>();
  double l1_sum = 0.0;
  for (int64_t p = 0; p < P; ++p) {
    for (int c = 0; c < 3; ++c) {
      const float xv = x[3 * p + c], yv = y[3 * p + c];
      const float* df = dfilt.data() + static_cast<int64_t>(c) * kGrads * P;
      const float diff = xv - yv;
      l1_sum += std::fabs(diff);
      const float sign = diff > 0.f ? 1.f : (diff < 0.f ? -1.f : 0.f);
      // df[p] + 2 x dE[x^2] + y dE[xy], grouped to vanish exactly where x == y and dE[xy] == -2 dE[x^2]
      const float dssim = df[p] + xv * (2.f * df[P + p] + df[2 * P + p]) + (yv - xv) * df[2 * P + p];
      g[3 * p + c] = l1_scale * sign + ssim_scale * dssim;
    }
  }
  const double l1 = l1_sum / n, ssim = ssim_sum / n;
  const double loss = (1.0 - lambda_dssim) * l1 + lambda_dssim * (1.0 - ssim);
  auto scalar = [](double v) { return at::scalar_tensor(v, at::TensorOptions().dtype(at::kFloat)); };
  return {scalar(loss), grad, scalar(l1), scalar(ssim)};
}
