// Fused photometric loss of 3D-GS, (1 - lambda) L1 + lambda (1 - SSIM), and its gradient w.r.t. the render, in
// one call. SSIM is that of 3D-GS (gaussian window, zero padding, C1 = 0.01^2, C2 = 0.03^2, mean over pixels and
// channels) with the 2D window applied as two 1D passes, which is exact for a separable window and zero padding.
// The torch version in gspr/mgs/loss.py is the reference the tests compare against.
//
// Exactness that the loss detach relies on: where render and target are identical over a whole window (a fully
// masked region, target := render.detach()), the gradient is exactly 0, not rounding noise that Adam's 1e-15
// epsilon would turn into full-size steps. The per-pixel stages are therefore compiled without FMA contraction
// (which would round 2 mx my and mx^2 + my^2 differently at mx == my) and grouped so that each term vanishes.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <memory>
#include <vector>

#include "kernels.h"
#include "simd.h"

namespace {

constexpr int kLanes = gspr_simd::kNativeLanes;
using VF = gspr_simd::Vec<kLanes>::f;
constexpr float kC1 = 0.01f * 0.01f;
constexpr float kC2 = 0.03f * 0.03f;

inline VF load(const float* p) {
  VF v;
  std::memcpy(&v, p, sizeof(VF));
  return v;
}
inline void store(float* p, VF v) { std::memcpy(p, &v, sizeof(VF)); }

std::unique_ptr<float[]> buffer(int64_t n) { return std::unique_ptr<float[]>(new float[n]); }

// out = w (*) in along rows with zero padding; pad holds W + 2r + kLanes floats.
void filter_rows(const float* in, float* out, int H, int W, const std::vector<float>& w, float* pad) {
  const int taps = static_cast<int>(w.size()), r = taps / 2;
  std::fill(pad, pad + W + 2 * r + kLanes, 0.f);
  for (int i = 0; i < H; ++i) {
    std::memcpy(pad + r, in + static_cast<int64_t>(i) * W, sizeof(float) * W);
    float* dst = out + static_cast<int64_t>(i) * W;
    int j = 0;
    for (; j + kLanes <= W; j += kLanes) {
      VF acc = VF{};
      for (int k = 0; k < taps; ++k) acc += w[k] * load(pad + j + k);
      store(dst + j, acc);
    }
    for (; j < W; ++j) {
      float acc = 0.f;
      for (int k = 0; k < taps; ++k) acc += w[k] * pad[j + k];
      dst[j] = acc;
    }
  }
}

// out = w (*) in along columns with zero padding.
void filter_cols(const float* in, float* out, int H, int W, const std::vector<float>& w) {
  const int taps = static_cast<int>(w.size()), r = taps / 2;
  for (int i = 0; i < H; ++i) {
    const int k0 = std::max(0, r - i), k1 = std::min(taps, H + r - i);
    float* dst = out + static_cast<int64_t>(i) * W;
    int j = 0;
    for (; j + kLanes <= W; j += kLanes) {
      VF acc = VF{};
      for (int k = k0; k < k1; ++k) acc += w[k] * load(in + static_cast<int64_t>(i + k - r) * W + j);
      store(dst + j, acc);
    }
    for (; j < W; ++j) {
      float acc = 0.f;
      for (int k = k0; k < k1; ++k) acc += w[k] * in[static_cast<int64_t>(i + k - r) * W + j];
      dst[j] = acc;
    }
  }
}

#pragma GCC push_options
#pragma GCC optimize("fp-contract=off")

// Per pixel of one channel: the SSIM value and its partials w.r.t. mu_x, E[x^2], E[xy] (d maps).
template <class T>
inline void ssim_pixel(T mx, T my, T exx, T eyy, T exy, T& s, T& d_mu, T& d_exx, T& d_exy) {
  const T sxx = exx - mx * mx, syy = eyy - my * my, sxy = exy - mx * my;
  const T n1 = 2.f * mx * my + kC1, n2 = 2.f * sxy + kC2;
  const T d1 = mx * mx + my * my + kC1, d2 = sxx + syy + kC2;
  // Only the denominators d1, d2 are positive: n2 = 2 sxy + C2 crosses zero for anti-correlated windows, so
  // nothing divides by n1 or n2 (an earlier 1/n2 form gave 0 * inf = NaN gradients on real renders).
  const T D = d1 * d2;
  s = (n1 * n2) / D;
  // d s / d mu_x = 2 (my (n2 - n1) - mx s (d2 - d1)) / D; where x == y over the window n1 == d1, n2 == d2 and
  // s == 1 exactly (no FMA), so it vanishes exactly.
  d_mu = 2.f * (my * (n2 - n1) - mx * s * (d2 - d1)) / D;
  // d s / d E[xy] = 2 n1 / D and d s / d E[x^2] = -n1 n2 / (D d2), written with one k so that where x == y
  // (n2 / d2 == 1 exactly) d_exy == -2 d_exx exactly.
  const T k = n1 / D;
  d_exx = -k * (n2 / d2);
  d_exy = 2.f * k;
}

void ssim_stage(const float* mean, float* dmap, float* smap, int64_t P) {
  const float* mx = mean;
  const float* my = mean + P;
  const float* exx = mean + 2 * P;
  const float* eyy = mean + 3 * P;
  const float* exy = mean + 4 * P;
  int64_t p = 0;
  for (; p + kLanes <= P; p += kLanes) {
    VF s, a, b, c;
    ssim_pixel(load(mx + p), load(my + p), load(exx + p), load(eyy + p), load(exy + p), s, a, b, c);
    store(smap + p, s);
    store(dmap + p, a);
    store(dmap + P + p, b);
    store(dmap + 2 * P + p, c);
  }
  for (; p < P; ++p) ssim_pixel(mx[p], my[p], exx[p], eyy[p], exy[p], smap[p], dmap[p], dmap[P + p], dmap[2 * P + p]);
}

// grad = l1_scale sign(x - y) + ssim_scale (G*d_mu + 2 x G*d_exx + y G*d_exy), the last two grouped to vanish
// exactly where x == y and G*d_exy == -2 G*d_exx.
template <class T>
inline T grad_pixel(T x, T y, T f_mu, T f_exx, T f_exy, T sign, float l1_scale, float ssim_scale) {
  const T dssim = f_mu + x * (2.f * f_exx + f_exy) + (y - x) * f_exy;
  return l1_scale * sign + ssim_scale * dssim;
}

void grad_stage(const float* xs, const float* ys, const float* dfilt, int64_t P, float l1_scale, float ssim_scale,
                float* grad, float* absdiff) {
  int64_t p = 0;
  for (; p + kLanes <= P; p += kLanes) {
    const VF x = load(xs + p), y = load(ys + p), diff = x - y;
    const VF sign = diff > 0.f ? gspr_simd::splat<VF>(1.f) : (diff < 0.f ? gspr_simd::splat<VF>(-1.f) : VF{});
    store(absdiff + p, diff < 0.f ? -diff : diff);
    store(grad + p, grad_pixel(x, y, load(dfilt + p), load(dfilt + P + p), load(dfilt + 2 * P + p), sign,
                               l1_scale, ssim_scale));
  }
  for (; p < P; ++p) {
    const float diff = xs[p] - ys[p];
    const float sign = diff > 0.f ? 1.f : (diff < 0.f ? -1.f : 0.f);
    absdiff[p] = std::fabs(diff);
    grad[p] = grad_pixel(xs[p], ys[p], dfilt[p], dfilt[P + p], dfilt[2 * P + p], sign, l1_scale, ssim_scale);
  }
}

#pragma GCC pop_options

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
  const std::vector<float> w(window.data_ptr<float>(), window.data_ptr<float>() + window.numel());
  const int r = static_cast<int>(w.size()) / 2;
  const float* x = render.data_ptr<float>();
  const float* y = target.data_ptr<float>();
  const int nthreads = at::get_num_threads();

  // Planar maps per channel: x, y, x^2, y^2, xy (raw) and their filtered means.
  constexpr int kMaps = 5, kGrads = 3;
  auto raw = buffer(3 * kMaps * P), mean = buffer(3 * kMaps * P), rows = buffer(nthreads * P);
  auto pads = buffer(nthreads * (W + 2 * r + kLanes));
  for (int c = 0; c < 3; ++c) {
    float* base = raw.get() + c * kMaps * P;
    for (int64_t p = 0; p < P; ++p) {
      base[p] = x[3 * p + c];
      base[P + p] = y[3 * p + c];
    }
    for (int64_t p = 0; p < P; ++p) {
      base[2 * P + p] = base[p] * base[p];
      base[3 * P + p] = base[P + p] * base[P + p];
      base[4 * P + p] = base[p] * base[P + p];
    }
  }
  auto filter_maps = [&](const float* in, float* out, int count) {
#pragma omp parallel for schedule(dynamic, 1) num_threads(nthreads)
    for (int m = 0; m < count; ++m) {
      const int t = omp_get_thread_num();
      filter_rows(in + m * P, rows.get() + t * P, H, W, w, pads.get() + t * (W + 2 * r + kLanes));
      filter_cols(rows.get() + t * P, out + m * P, H, W, w);
    }
  };
  filter_maps(raw.get(), mean.get(), 3 * kMaps);

  auto dmap = buffer(3 * kGrads * P), dfilt = buffer(3 * kGrads * P), smap = buffer(3 * P);
  for (int c = 0; c < 3; ++c) ssim_stage(mean.get() + c * kMaps * P, dmap.get() + c * kGrads * P, smap.get() + c * P, P);
  filter_maps(dmap.get(), dfilt.get(), 3 * kGrads);  // the adjoint of a zero-padded symmetric filter is itself

  const double n = 3.0 * static_cast<double>(P);
  const float l1_scale = static_cast<float>((1.0 - lambda_dssim) / n);
  const float ssim_scale = static_cast<float>(-lambda_dssim / n);
  auto gplanar = buffer(3 * P), absdiff = buffer(3 * P);
  for (int c = 0; c < 3; ++c) {
    const float* xs = raw.get() + c * kMaps * P;
    grad_stage(xs, xs + P, dfilt.get() + c * kGrads * P, P, l1_scale, ssim_scale, gplanar.get() + c * P,
               absdiff.get() + c * P);
  }
  at::Tensor grad = at::empty_like(render);
  float* g = grad.data_ptr<float>();
  for (int c = 0; c < 3; ++c)
    for (int64_t p = 0; p < P; ++p) g[3 * p + c] = gplanar[c * P + p];
  double ssim_sum = 0.0, l1_sum = 0.0;
  for (int64_t k = 0; k < 3 * P; ++k) {
    ssim_sum += smap[k];
    l1_sum += absdiff[k];
  }
  const double l1 = l1_sum / n, ssim = ssim_sum / n;
  const double loss = (1.0 - lambda_dssim) * l1 + lambda_dssim * (1.0 - ssim);
  auto scalar = [](double v) { return at::scalar_tensor(v, at::TensorOptions().dtype(at::kFloat)); };
  return {scalar(loss), grad, scalar(l1), scalar(ssim)};
}
