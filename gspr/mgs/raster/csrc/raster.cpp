// Tile-based 3D Gaussian rasteriser for the CPU: projection, depth sort, tile binning, front-to-back compositing
// and the backward of all of it. It follows gspr/mgs/raster/reference.py step for step (read that first); the
// differences are the order of floating-point operations, a polynomial exp, and exact shortcuts that skip work
// whose contribution is provably zero (rows of a tile the alpha >= alpha_min ellipse cannot reach).
#include <ATen/ATen.h>
#include <ATen/Parallel.h>

#include <omp.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <vector>

#include "kernels.h"
#include "simd.h"

namespace {

using Clock = std::chrono::steady_clock;

double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

struct Settings {
  int width, height, tile, tiles_x, tiles_y;
  float near, eps2d, alpha_min, alpha_max, t_min, sigma_extent, jacobian_margin;
  float bg[3];
};

struct Camera {
  float R[9], t[3];
  float fx, fy, cx, cy;
  float u_lo, u_hi, v_lo, v_hi;  // Jacobian clamp on x/z and y/z
};

Camera make_camera(const at::Tensor& viewmat, const at::Tensor& K, const Settings& s) {
  Camera c;
  auto V = viewmat.accessor<float, 2>();
  auto k = K.accessor<float, 2>();
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) c.R[3 * i + j] = V[i][j];
    c.t[i] = V[i][3];
  }
  c.fx = k[0][0];
  c.fy = k[1][1];
  c.cx = k[0][2];
  c.cy = k[1][2];
  const float mx = s.jacobian_margin * 0.5f * s.width / c.fx;
  const float my = s.jacobian_margin * 0.5f * s.height / c.fy;
  c.u_lo = -(c.cx + 0.5f) / c.fx - mx;
  c.u_hi = (s.width - 0.5f - c.cx) / c.fx + mx;
  c.v_lo = -(c.cy + 0.5f) / c.fy - my;
  c.v_hi = (s.height - 0.5f - c.cy) / c.fy + my;
  return c;
}

// Per-Gaussian screen-space record shared by the forward and the backward compositing.
struct Splat {
  float mx, my;     // projected centre, pixels
  float ca, cb, cc; // conic [[ca, cb], [cb, cc]]
  float opacity;
  float rgb[3];
  float reach_y;    // |dy| beyond which alpha < alpha_min for sure; < 0: never contributes
  float skip_power; // a row whose powers are all below this has alpha < alpha_min everywhere (with margin)
};
constexpr int kSplatFloats = sizeof(Splat) / sizeof(float);
static_assert(kSplatFloats == 11, "Splat must be 11 packed floats");

// Intermediates of the EWA projection of one Gaussian, recomputed by the backward.
struct ProjectionState {
  float pc[3];       // camera-frame centre
  float qn[4];       // normalised quaternion
  float qnorm;
  float Rq[9];       // rotation of the Gaussian
  float M[9];        // Rq diag(scale)
  float Sc[9];       // camera-frame 3D covariance
  float u, v;        // clamped x/z, y/z
  bool u_free, v_free;
  float J[6];        // 2x3 Jacobian, row-major
  float a, b, c;     // dilated 2D covariance
  float det;
};

inline void matmul3(const float* A, const float* B, float* C) {
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) C[3 * i + j] = A[3 * i] * B[j] + A[3 * i + 1] * B[3 + j] + A[3 * i + 2] * B[6 + j];
}
inline void matmul3_bt(const float* A, const float* B, float* C) {  // A B^T
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      C[3 * i + j] = A[3 * i] * B[3 * j] + A[3 * i + 1] * B[3 * j + 1] + A[3 * i + 2] * B[3 * j + 2];
}
inline void matmul3_at(const float* A, const float* B, float* C) {  // A^T B
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) C[3 * i + j] = A[i] * B[j] + A[3 + i] * B[3 + j] + A[6 + i] * B[6 + j];
}

// Returns false when the Gaussian is behind the near plane or degenerate.
inline bool project_one(const float* mean, const float* quat, const float* scale, const Camera& cam,
                        const Settings& s, ProjectionState& st) {
  const float* R = cam.R;
  for (int i = 0; i < 3; ++i) st.pc[i] = R[3 * i] * mean[0] + R[3 * i + 1] * mean[1] + R[3 * i + 2] * mean[2] + cam.t[i];
  const float x = st.pc[0], y = st.pc[1], z = st.pc[2];
  if (!(z > s.near)) return false;

  const float qn2 = quat[0] * quat[0] + quat[1] * quat[1] + quat[2] * quat[2] + quat[3] * quat[3];
  st.qnorm = std::sqrt(qn2);
  if (!(st.qnorm > 0.f)) return false;
  for (int i = 0; i < 4; ++i) st.qn[i] = quat[i] / st.qnorm;
  const float w = st.qn[0], qx = st.qn[1], qy = st.qn[2], qz = st.qn[3];
  float* Rq = st.Rq;
  Rq[0] = 1.f - 2.f * (qy * qy + qz * qz);
  Rq[1] = 2.f * (qx * qy - w * qz);
  Rq[2] = 2.f * (qx * qz + w * qy);
  Rq[3] = 2.f * (qx * qy + w * qz);
  Rq[4] = 1.f - 2.f * (qx * qx + qz * qz);
  Rq[5] = 2.f * (qy * qz - w * qx);
  Rq[6] = 2.f * (qx * qz - w * qy);
  Rq[7] = 2.f * (qy * qz + w * qx);
  Rq[8] = 1.f - 2.f * (qx * qx + qy * qy);
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) st.M[3 * i + j] = Rq[3 * i + j] * scale[j];
  float S[9], WS[9];
  matmul3_bt(st.M, st.M, S);   // Sigma = M M^T
  matmul3(R, S, WS);
  matmul3_bt(WS, R, st.Sc);    // W Sigma W^T

  const float ur = x / z, vr = y / z;
  st.u = std::min(std::max(ur, cam.u_lo), cam.u_hi);
  st.v = std::min(std::max(vr, cam.v_lo), cam.v_hi);
  st.u_free = ur >= cam.u_lo && ur <= cam.u_hi;
  st.v_free = vr >= cam.v_lo && vr <= cam.v_hi;
  float* J = st.J;
  J[0] = cam.fx / z; J[1] = 0.f; J[2] = -cam.fx * st.u / z;
  J[3] = 0.f; J[4] = cam.fy / z; J[5] = -cam.fy * st.v / z;
  // T = J Sc (2x3); cov2d = T J^T
  float T[6];
  for (int i = 0; i < 2; ++i)
    for (int j = 0; j < 3; ++j)
      T[3 * i + j] = J[3 * i] * st.Sc[j] + J[3 * i + 1] * st.Sc[3 + j] + J[3 * i + 2] * st.Sc[6 + j];
  st.a = T[0] * J[0] + T[1] * J[1] + T[2] * J[2] + s.eps2d;
  st.b = T[0] * J[3] + T[1] * J[4] + T[2] * J[5];
  st.c = T[3] * J[3] + T[4] * J[4] + T[5] * J[5] + s.eps2d;
  st.det = st.a * st.c - st.b * st.b;
  return st.det > 0.f;
}

// Cheap conservative test run before the covariance: false only if the Gaussian's tile rect is surely empty.
// lambda_max(J Sc J^T) <= |J|_F^2 max(scale)^2, and the 3D-GS radius adds at most sqrt(0.1) for its eigenvalue
// floor, so a rect built from that bound (widened for rounding) contains the exact one.
inline bool may_touch_image(const float* mean, const float* scale, const Camera& cam, const Settings& s) {
  const float* R = cam.R;
  float pc[3];
  for (int i = 0; i < 3; ++i) pc[i] = R[3 * i] * mean[0] + R[3 * i + 1] * mean[1] + R[3 * i + 2] * mean[2] + cam.t[i];
  const float z = pc[2];
  if (!(z > s.near)) return false;
  const float u = std::min(std::max(pc[0] / z, cam.u_lo), cam.u_hi);
  const float v = std::min(std::max(pc[1] / z, cam.v_lo), cam.v_hi);
  const float smax = std::max(std::max(std::fabs(scale[0]), std::fabs(scale[1])), std::fabs(scale[2]));
  const float jf2 = (cam.fx * cam.fx * (1.f + u * u) + cam.fy * cam.fy * (1.f + v * v)) / (z * z);
  const float lambda_bound = jf2 * smax * smax + s.eps2d + 0.3163f;
  const float radius = (std::ceil(s.sigma_extent * std::sqrt(lambda_bound)) + 1.f) * 1.01f;
  const float mx = cam.fx * pc[0] / z + cam.cx, my = cam.fy * pc[1] / z + cam.cy;
  return mx + radius >= 0.f && mx - radius < static_cast<float>(s.tiles_x * s.tile) && my + radius >= 0.f &&
         my - radius < static_cast<float>(s.tiles_y * s.tile);
}

// ---------------------------------------------------------------------------------------------------------------
// Forward: projection and binning

struct Binned {
  at::Tensor splats;        // (N, 10) float
  at::Tensor rects;         // (N, 4) int32 tile rect, empty when culled
  at::Tensor depths;        // (N,) float
  at::Tensor tile_offsets;  // (tiles + 1,) int32
  at::Tensor tile_ids;      // (n_isect,) int32 Gaussian ids, per tile in (depth, id) order
};

// Stable LSD radix sort of positive float keys (their bit patterns order like unsigned ints).
void radix_sort_by_depth(std::vector<int32_t>& ids, const float* depth) {
  const size_t n = ids.size();
  std::vector<int32_t> tmp(n);
  std::vector<uint32_t> keys(n), keys_tmp(n);
  for (size_t k = 0; k < n; ++k) std::memcpy(&keys[k], &depth[ids[k]], 4);
  for (int shift = 0; shift < 32; shift += 8) {
    size_t count[257] = {0};
    for (size_t k = 0; k < n; ++k) ++count[((keys[k] >> shift) & 255u) + 1];
    for (int b = 0; b < 256; ++b) count[b + 1] += count[b];
    for (size_t k = 0; k < n; ++k) {
      const size_t dst = count[(keys[k] >> shift) & 255u]++;
      tmp[dst] = ids[k];
      keys_tmp[dst] = keys[k];
    }
    ids.swap(tmp);
    keys.swap(keys_tmp);
  }
}

Binned project_and_bin(const at::Tensor& means, const at::Tensor& quats, const at::Tensor& scales,
                       const at::Tensor& opacities, const at::Tensor& colors, const Camera& cam, const Settings& s,
                       int nthreads) {
  const int64_t N = means.size(0);
  Binned out;
  out.splats = at::zeros({N, kSplatFloats}, means.options());
  out.rects = at::zeros({N, 4}, means.options().dtype(at::kInt));
  out.depths = at::empty({N}, means.options());
  const float* mp = means.data_ptr<float>();
  const float* qp = quats.data_ptr<float>();
  const float* sp = scales.data_ptr<float>();
  const float* op = opacities.data_ptr<float>();
  const float* cp = colors.data_ptr<float>();
  Splat* splats = reinterpret_cast<Splat*>(out.splats.data_ptr<float>());
  int32_t* rects = out.rects.data_ptr<int32_t>();
  float* depths = out.depths.data_ptr<float>();
  const float log_alpha_min = std::log(s.alpha_min);

#pragma omp parallel for schedule(static) num_threads(nthreads)
  for (int64_t g = 0; g < N; ++g) {
    ProjectionState st;
    Splat& sp_out = splats[g];
    depths[g] = 0.f;
    if (!may_touch_image(mp + 3 * g, sp + 3 * g, cam, s)) continue;
    if (!project_one(mp + 3 * g, qp + 4 * g, sp + 3 * g, cam, s, st)) continue;
    const float x = st.pc[0], y = st.pc[1], z = st.pc[2];
    const float mx = cam.fx * x / z + cam.cx, my = cam.fy * y / z + cam.cy;
    const float mid = 0.5f * (st.a + st.c);
    const float lambda_max = mid + std::sqrt(std::max(mid * mid - st.det, 0.1f));
    const float radius = std::ceil(s.sigma_extent * std::sqrt(lambda_max));
    const float T = static_cast<float>(s.tile);
    const int x0 = static_cast<int>(std::min(std::max(std::floor((mx - radius) / T), 0.f), float(s.tiles_x)));
    const int x1 = static_cast<int>(std::min(std::max(std::floor((mx + radius) / T) + 1.f, 0.f), float(s.tiles_x)));
    const int y0 = static_cast<int>(std::min(std::max(std::floor((my - radius) / T), 0.f), float(s.tiles_y)));
    const int y1 = static_cast<int>(std::min(std::max(std::floor((my + radius) / T) + 1.f, 0.f), float(s.tiles_y)));
    if (x1 <= x0 || y1 <= y0) continue;
    rects[4 * g] = x0; rects[4 * g + 1] = y0; rects[4 * g + 2] = x1; rects[4 * g + 3] = y1;
    depths[g] = z;
    sp_out.mx = mx;
    sp_out.my = my;
    sp_out.ca = st.c / st.det;
    sp_out.cb = -st.b / st.det;
    sp_out.cc = st.a / st.det;
    const float o = op[g];
    sp_out.opacity = o;
    for (int k = 0; k < 3; ++k) sp_out.rgb[k] = cp[3 * g + k];
    // alpha >= alpha_min  <=>  d^T conic d <= 2 ln(o / alpha_min); that ellipse spans |dy| <= r sqrt(cov_yy).
    // The 1e-3 widening keeps the cull strictly outside what the float comparison can accept.
    const float r2 = 2.f * (std::log(o) - log_alpha_min);
    sp_out.reach_y = o >= s.alpha_min ? std::sqrt(std::max(r2, 0.f) * st.c) * 1.001f + 1e-3f : -1.f;
    // alpha >= alpha_min  <=>  power >= ln(alpha_min / o); the margin covers the polynomial exp's error
    sp_out.skip_power = -0.5f * r2 - 1e-3f;
  }

  // Visible Gaussians in (depth, id) order, then a counting sort into tiles keeps that order within each tile.
  std::vector<int32_t> order;
  order.reserve(N);
  for (int64_t g = 0; g < N; ++g)
    if (rects[4 * g + 2] > rects[4 * g]) order.push_back(static_cast<int32_t>(g));
  radix_sort_by_depth(order, depths);

  const int n_tiles = s.tiles_x * s.tiles_y;
  out.tile_offsets = at::zeros({n_tiles + 1}, means.options().dtype(at::kInt));
  int32_t* offsets = out.tile_offsets.data_ptr<int32_t>();
  for (int32_t g : order) {
    const int32_t* r = rects + 4 * g;
    for (int ty = r[1]; ty < r[3]; ++ty)
      for (int tx = r[0]; tx < r[2]; ++tx) ++offsets[ty * s.tiles_x + tx + 1];
  }
  for (int t = 0; t < n_tiles; ++t) offsets[t + 1] += offsets[t];
  out.tile_ids = at::empty({offsets[n_tiles]}, means.options().dtype(at::kInt));
  int32_t* ids = out.tile_ids.data_ptr<int32_t>();
  std::vector<int32_t> cursor(offsets, offsets + n_tiles);
  for (int32_t g : order) {
    const int32_t* r = rects + 4 * g;
    for (int ty = r[1]; ty < r[3]; ++ty)
      for (int tx = r[0]; tx < r[2]; ++tx) ids[cursor[ty * s.tiles_x + tx]++] = g;
  }
  return out;
}

// ---------------------------------------------------------------------------------------------------------------
// Compositing. One SIMD vector is one tile row; TILE lanes.

template <int TILE>
struct TileGeometry {
  using VF = typename gspr_simd::Vec<TILE>::f;
  using VI = typename gspr_simd::Vec<TILE>::i;
  int x0, y0, rows, cols;
  VF px;         // pixel x coordinates of the lanes
  VI lane_ok;    // lanes inside the image
  TileGeometry(int tile_index, const Settings& s) {
    const int tx = tile_index % s.tiles_x, ty = tile_index / s.tiles_x;
    x0 = tx * TILE;
    y0 = ty * TILE;
    rows = std::min(TILE, s.height - y0);
    cols = std::min(TILE, s.width - x0);
    for (int l = 0; l < TILE; ++l) {
      px[l] = static_cast<float>(x0 + l);
      lane_ok[l] = l < cols ? -1 : 0;
    }
  }
  // rows [r0, r1) of the tile that the splat's alpha >= alpha_min ellipse can reach
  inline bool row_span(const Splat& g, int& r0, int& r1) const {
    if (g.reach_y < 0.f) return false;
    r0 = std::max(0, static_cast<int>(std::ceil(g.my - g.reach_y)) - y0);
    r1 = std::min(rows, static_cast<int>(std::floor(g.my + g.reach_y)) - y0 + 1);
    return r1 > r0;
  }
};

// power and alpha of one splat over one row, shared by forward and backward so that both take identical
// decisions. Returns false (and skips the exp) when no lane can reach alpha_min.
template <class VF>
static inline bool splat_alpha(const Splat& g, VF px, float py, float alpha_max, VF& dx, float& dy, VF& e,
                               VF& alpha_raw, VF& alpha, VF& power) {
  dx = px - g.mx;
  dy = py - g.my;
  const float row_term = -0.5f * g.cc * dy * dy;
  power = row_term + dx * (-0.5f * g.ca * dx - g.cb * dy);
  if (!gspr_simd::any(power >= g.skip_power)) return false;
  e = gspr_simd::vexp(power);
  alpha_raw = g.opacity * e;
  alpha = gspr_simd::vmin(alpha_raw, gspr_simd::splat<VF>(alpha_max));
  return true;
}

template <int TILE>
void composite_forward(const Binned& bins, const Settings& s, float* fg, float* trans, int nthreads) {
  using VF = typename gspr_simd::Vec<TILE>::f;
  using VI = typename gspr_simd::Vec<TILE>::i;
  const Splat* splats = reinterpret_cast<const Splat*>(bins.splats.data_ptr<float>());
  const int32_t* offsets = bins.tile_offsets.data_ptr<int32_t>();
  const int32_t* ids = bins.tile_ids.data_ptr<int32_t>();
  const int n_tiles = s.tiles_x * s.tiles_y;

#pragma omp parallel for schedule(dynamic, 1) num_threads(nthreads)
  for (int t = 0; t < n_tiles; ++t) {
    const TileGeometry<TILE> geo(t, s);
    VF T[TILE], C[3][TILE];
    VI active[TILE];
    int alive_rows = geo.rows;
    for (int r = 0; r < TILE; ++r) {
      T[r] = gspr_simd::splat<VF>(1.f);
      C[0][r] = C[1][r] = C[2][r] = VF{};
      active[r] = r < geo.rows ? geo.lane_ok : VI{};
    }
    if (geo.cols <= 0) alive_rows = 0;
    for (int k = offsets[t]; k < offsets[t + 1] && alive_rows > 0; ++k) {
      const Splat& g = splats[ids[k]];
      int r0, r1;
      if (!geo.row_span(g, r0, r1)) continue;
      for (int r = r0; r < r1; ++r) {
        VF dx, e, alpha_raw, alpha, power;
        float dy;
        if (!splat_alpha(g, geo.px, static_cast<float>(geo.y0 + r), s.alpha_max, dx, dy, e, alpha_raw, alpha, power))
          continue;
        VI ok = (power <= 0.f) & (alpha >= s.alpha_min) & active[r];
        const VF test_t = T[r] * (1.f - alpha);
        const VI stop = ok & (test_t < s.t_min);
        if (gspr_simd::any(stop)) {
          ok = ok & ~stop;
          active[r] = active[r] & ~stop;
          if (!gspr_simd::any(active[r])) --alive_rows;
        }
        const VF w = ok ? alpha * T[r] : VF{};
        C[0][r] += w * g.rgb[0];
        C[1][r] += w * g.rgb[1];
        C[2][r] += w * g.rgb[2];
        T[r] = ok ? test_t : T[r];
      }
    }
    for (int r = 0; r < geo.rows; ++r) {
      const int row = (geo.y0 + r) * s.width + geo.x0;
      for (int l = 0; l < geo.cols; ++l) {
        trans[row + l] = T[r][l];
        for (int ch = 0; ch < 3; ++ch) fg[3 * (row + l) + ch] = C[ch][r][l];
      }
    }
  }
}

// Gradients with respect to a splat's screen-space parameters, one row per intersection:
// mx, my, conic a, b, c, opacity, r, g, b.
constexpr int kGrad2D = 9;

template <int TILE>
void composite_backward(const Binned& bins, const Settings& s, const float* fg, const float* trans,
                        const float* grad_image, const float* grad_alpha, float* isect_grads, int nthreads) {
  using VF = typename gspr_simd::Vec<TILE>::f;
  using VI = typename gspr_simd::Vec<TILE>::i;
  const Splat* splats = reinterpret_cast<const Splat*>(bins.splats.data_ptr<float>());
  const int32_t* offsets = bins.tile_offsets.data_ptr<int32_t>();
  const int32_t* ids = bins.tile_ids.data_ptr<int32_t>();
  const int n_tiles = s.tiles_x * s.tiles_y;

#pragma omp parallel for schedule(dynamic, 1) num_threads(nthreads)
  for (int t = 0; t < n_tiles; ++t) {
    const TileGeometry<TILE> geo(t, s);
    // Per pixel: G = dL/dimage, CG = (final colour without background) . G, and K = T_final (bg . G - dL/dalpha)
    // (d image / d T_final = bg, d alpha_out / d T_final = -1). S accumulates w_j (c_j . G) in compositing order,
    // so CG - S is the colour still to come behind the current Gaussian, dotted with G.
    VF T[TILE], S[TILE], G[3][TILE], CG[TILE], K[TILE];
    VI active[TILE];
    int alive_rows = geo.cols > 0 ? geo.rows : 0;
    for (int r = 0; r < TILE; ++r) {
      T[r] = gspr_simd::splat<VF>(1.f);
      active[r] = r < geo.rows ? geo.lane_ok : VI{};
      S[r] = CG[r] = K[r] = VF{};
      for (int ch = 0; ch < 3; ++ch) G[ch][r] = VF{};
      if (r >= geo.rows) continue;
      const int row = (geo.y0 + r) * s.width + geo.x0;
      for (int l = 0; l < geo.cols; ++l) {
        float bg_dot = 0.f, cg = 0.f;
        for (int ch = 0; ch < 3; ++ch) {
          const float gc = grad_image[3 * (row + l) + ch];
          G[ch][r][l] = gc;
          cg += fg[3 * (row + l) + ch] * gc;
          bg_dot += s.bg[ch] * gc;
        }
        CG[r][l] = cg;
        K[r][l] = trans[row + l] * (bg_dot - grad_alpha[row + l]);
      }
    }
    for (int k = offsets[t]; k < offsets[t + 1]; ++k) {
      float* out = isect_grads + static_cast<int64_t>(k) * kGrad2D;
      for (int q = 0; q < kGrad2D; ++q) out[q] = 0.f;
      if (alive_rows == 0) continue;
      const Splat& g = splats[ids[k]];
      int r0, r1;
      if (!geo.row_span(g, r0, r1)) continue;
      // accumulators of g_pow, g_pow dx, ... from which the conic and mean gradients follow per Gaussian:
      // d power / d mx = ca dx + cb dy, d / d my = cc dy + cb dx, d / d (ca, cb, cc) = (-dx^2 / 2, -dx dy, -dy^2 / 2)
      VF s_gpdx{}, s_gpdy{}, s_gpdxdx{}, s_gpdxdy{}, s_gpdydy{}, g_op{}, g_rgb[3] = {VF{}, VF{}, VF{}};
      bool touched = false;
      for (int r = r0; r < r1; ++r) {
        if (!gspr_simd::any(active[r])) continue;
        VF dx, e, alpha_raw, alpha, power;
        float dy;
        if (!splat_alpha(g, geo.px, static_cast<float>(geo.y0 + r), s.alpha_max, dx, dy, e, alpha_raw, alpha, power))
          continue;
        VI ok = (power <= 0.f) & (alpha >= s.alpha_min) & active[r];
        if (!gspr_simd::any(ok)) continue;
        const VF one_minus = 1.f - alpha;
        const VF test_t = T[r] * one_minus;
        const VI stop = ok & (test_t < s.t_min);
        if (gspr_simd::any(stop)) {
          ok = ok & ~stop;
          active[r] = active[r] & ~stop;
          if (!gspr_simd::any(active[r])) --alive_rows;
        }
        touched = true;
        const VF w = ok ? alpha * T[r] : VF{};
        const VF dot = g.rgb[0] * G[0][r] + g.rgb[1] * G[1][r] + g.rgb[2] * G[2][r];
        for (int ch = 0; ch < 3; ++ch) g_rgb[ch] += w * G[ch][r];
        S[r] += w * dot;
        // dL/dalpha = T c.G - ((CG - S) + K) / (1 - alpha)
        const VF g_alpha = T[r] * dot - ((CG[r] - S[r]) + K[r]) * gspr_simd::vrecip(one_minus);
        const VI free = ok & (alpha_raw < s.alpha_max);
        const VF ga = free ? g_alpha : VF{};
        g_op += ga * e;
        const VF g_pow = ga * alpha;
        const VF gpdx = g_pow * dx;
        s_gpdx += gpdx;
        s_gpdy += g_pow * dy;
        s_gpdxdx += gpdx * dx;
        s_gpdxdy += gpdx * dy;
        s_gpdydy += g_pow * (dy * dy);
        T[r] = ok ? test_t : T[r];
      }
      if (!touched) continue;
      const float a_dx = gspr_simd::hsum(s_gpdx), a_dy = gspr_simd::hsum(s_gpdy);
      out[0] = g.ca * a_dx + g.cb * a_dy;
      out[1] = g.cc * a_dy + g.cb * a_dx;
      out[2] = -0.5f * gspr_simd::hsum(s_gpdxdx);
      out[3] = -gspr_simd::hsum(s_gpdxdy);
      out[4] = -0.5f * gspr_simd::hsum(s_gpdydy);
      out[5] = gspr_simd::hsum(g_op);
      for (int ch = 0; ch < 3; ++ch) out[6 + ch] = gspr_simd::hsum(g_rgb[ch]);
    }
  }
}

// ---------------------------------------------------------------------------------------------------------------
// Backward of the projection: screen-space gradients -> means, quats, scales.

void project_backward_one(const float* mean, const float* quat, const float* scale, const Camera& cam,
                          const Settings& s, const float* g2d, float* g_mean, float* g_quat, float* g_scale) {
  ProjectionState st;
  if (!project_one(mean, quat, scale, cam, s, st)) return;
  const float x = st.pc[0], y = st.pc[1], z = st.pc[2];
  const float fx = cam.fx, fy = cam.fy;
  const float det = st.det, a = st.a, b = st.b, c = st.c;
  const float gA = g2d[2], gB = g2d[3], gC = g2d[4];
  // conic = (c, -b, a) / det
  const float id = 1.f / det, id2 = id * id;
  const float g_a = gA * (-c * c * id2) + gB * (b * c * id2) + gC * (id - a * c * id2);
  const float g_b = gA * (2.f * b * c * id2) + gB * (-id - 2.f * b * b * id2) + gC * (2.f * a * b * id2);
  const float g_c = gA * (id - a * c * id2) + gB * (a * b * id2) + gC * (-a * a * id2);
  // symmetric gradient of cov2d = J Sc J^T (+ eps I)
  const float G[4] = {g_a, 0.5f * g_b, 0.5f * g_b, g_c};
  const float* J = st.J;
  // g_Sc = J^T G J (3x3)
  float GJ[6];  // G J (2x3)
  for (int i = 0; i < 2; ++i)
    for (int j = 0; j < 3; ++j) GJ[3 * i + j] = G[2 * i] * J[j] + G[2 * i + 1] * J[3 + j];
  float gSc[9];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) gSc[3 * i + j] = J[i] * GJ[j] + J[3 + i] * GJ[3 + j];
  // g_J = 2 G J Sc
  float gJ[6];
  for (int i = 0; i < 2; ++i)
    for (int j = 0; j < 3; ++j)
      gJ[3 * i + j] = 2.f * (GJ[3 * i] * st.Sc[j] + GJ[3 * i + 1] * st.Sc[3 + j] + GJ[3 * i + 2] * st.Sc[6 + j]);

  float gpc[3];
  gpc[0] = g2d[0] * fx / z;
  gpc[1] = g2d[1] * fy / z;
  gpc[2] = -(g2d[0] * fx * x + g2d[1] * fy * y) / (z * z);
  gpc[2] += gJ[0] * (-fx / (z * z)) + gJ[2] * (fx * st.u / (z * z)) + gJ[4] * (-fy / (z * z)) +
            gJ[5] * (fy * st.v / (z * z));
  const float g_u = gJ[2] * (-fx / z), g_v = gJ[5] * (-fy / z);
  if (st.u_free) {
    gpc[0] += g_u / z;
    gpc[2] += g_u * (-x / (z * z));
  }
  if (st.v_free) {
    gpc[1] += g_v / z;
    gpc[2] += g_v * (-y / (z * z));
  }
  const float* R = cam.R;
  for (int j = 0; j < 3; ++j) g_mean[j] = R[j] * gpc[0] + R[3 + j] * gpc[1] + R[6 + j] * gpc[2];

  // Sc = W Sigma W^T -> g_Sigma = W^T gSc W; Sigma = M M^T -> g_M = 2 g_Sigma M (g_Sigma symmetric)
  float tmp[9], gS[9], gM[9];
  matmul3_at(R, gSc, tmp);
  matmul3(tmp, R, gS);
  matmul3(gS, st.M, gM);
  for (int k = 0; k < 9; ++k) gM[k] *= 2.f;
  float gR[9];
  for (int j = 0; j < 3; ++j) {
    g_scale[j] = gM[j] * st.Rq[j] + gM[3 + j] * st.Rq[3 + j] + gM[6 + j] * st.Rq[6 + j];
    for (int i = 0; i < 3; ++i) gR[3 * i + j] = gM[3 * i + j] * scale[j];
  }
  const float w = st.qn[0], qx = st.qn[1], qy = st.qn[2], qz = st.qn[3];
  float gq[4];
  gq[0] = 2.f * (-qz * gR[1] + qy * gR[2] + qz * gR[3] - qx * gR[5] - qy * gR[6] + qx * gR[7]);
  gq[1] = 2.f * (qy * gR[1] + qz * gR[2] + qy * gR[3] - 2.f * qx * gR[4] - w * gR[5] + qz * gR[6] + w * gR[7] -
                 2.f * qx * gR[8]);
  gq[2] = 2.f * (-2.f * qy * gR[0] + qx * gR[1] + w * gR[2] + qx * gR[3] + qz * gR[5] - w * gR[6] + qz * gR[7] -
                 2.f * qy * gR[8]);
  gq[3] = 2.f * (-2.f * qz * gR[0] - w * gR[1] + qx * gR[2] + w * gR[3] - 2.f * qz * gR[4] + qy * gR[5] +
                 qx * gR[6] + qy * gR[7]);
  const float dot = gq[0] * st.qn[0] + gq[1] * st.qn[1] + gq[2] * st.qn[2] + gq[3] * st.qn[3];
  for (int k = 0; k < 4; ++k) g_quat[k] = (gq[k] - st.qn[k] * dot) / st.qnorm;
}

Settings make_settings(int64_t width, int64_t height, const at::Tensor& background, int64_t tile, double near,
                       double eps2d, double alpha_min, double alpha_max, double t_min, double sigma_extent,
                       double jacobian_margin) {
  Settings s;
  s.width = static_cast<int>(width);
  s.height = static_cast<int>(height);
  s.tile = static_cast<int>(tile);
  s.tiles_x = (s.width + s.tile - 1) / s.tile;
  s.tiles_y = (s.height + s.tile - 1) / s.tile;
  s.near = near;
  s.eps2d = eps2d;
  s.alpha_min = alpha_min;
  s.alpha_max = alpha_max;
  s.t_min = t_min;
  s.sigma_extent = sigma_extent;
  s.jacobian_margin = jacobian_margin;
  auto bg = background.accessor<float, 1>();
  for (int k = 0; k < 3; ++k) s.bg[k] = bg[k];
  return s;
}

void check_inputs(const at::Tensor& means, const at::Tensor& quats, const at::Tensor& scales,
                  const at::Tensor& opacities, const at::Tensor& colors) {
  for (const at::Tensor* t : {&means, &quats, &scales, &opacities, &colors}) {
    TORCH_CHECK(t->device().is_cpu() && t->scalar_type() == at::kFloat && t->is_contiguous(),
                "rasterizer inputs must be contiguous float32 CPU tensors");
  }
}

}  // namespace

// Returns image, alpha, fg, transmittance, splats, rects, tile_offsets, tile_ids, timings (project+sort+bin,
// composite), in that order; the middle five are what backward needs.
std::vector<at::Tensor> rasterize_forward(at::Tensor means, at::Tensor quats, at::Tensor scales, at::Tensor opacities,
                                          at::Tensor colors, at::Tensor viewmat, at::Tensor K, int64_t width,
                                          int64_t height, at::Tensor background, int64_t tile, double near,
                                          double eps2d, double alpha_min, double alpha_max, double t_min,
                                          double sigma_extent, double jacobian_margin) {
  check_inputs(means, quats, scales, opacities, colors);
  const Settings s = make_settings(width, height, background, tile, near, eps2d, alpha_min, alpha_max, t_min,
                                   sigma_extent, jacobian_margin);
  const Camera cam = make_camera(viewmat, K, s);
  const int nthreads = at::get_num_threads();
  auto t0 = Clock::now();
  Binned bins = project_and_bin(means, quats, scales, opacities, colors, cam, s, nthreads);
  const double t_bin = ms_since(t0);
  t0 = Clock::now();
  at::Tensor fg = at::empty({height, width, 3}, means.options());
  at::Tensor trans = at::empty({height, width}, means.options());
  if (s.tile == 16)
    composite_forward<16>(bins, s, fg.data_ptr<float>(), trans.data_ptr<float>(), nthreads);
  else
    composite_forward<8>(bins, s, fg.data_ptr<float>(), trans.data_ptr<float>(), nthreads);
  at::Tensor image = fg + trans.unsqueeze(-1) * background;
  at::Tensor alpha = 1.f - trans;
  const double t_comp = ms_since(t0);
  at::Tensor timings = at::tensor({t_bin, t_comp}, at::TensorOptions().dtype(at::kDouble));
  return {image, alpha, fg, trans, bins.splats, bins.rects, bins.tile_offsets, bins.tile_ids, timings};
}

// Returns grad means, quats, scales, opacities, colors, timings (composite, reduce+project).
std::vector<at::Tensor> rasterize_backward(at::Tensor means, at::Tensor quats, at::Tensor scales,
                                           at::Tensor opacities, at::Tensor colors, at::Tensor viewmat, at::Tensor K,
                                           int64_t width, int64_t height, at::Tensor background, int64_t tile,
                                           double near, double eps2d, double alpha_min, double alpha_max,
                                           double t_min, double sigma_extent, double jacobian_margin, at::Tensor fg,
                                           at::Tensor trans, at::Tensor splats, at::Tensor rects,
                                           at::Tensor tile_offsets, at::Tensor tile_ids, at::Tensor grad_image,
                                           at::Tensor grad_alpha) {
  check_inputs(means, quats, scales, opacities, colors);
  grad_image = grad_image.contiguous().to(at::kFloat);
  grad_alpha = grad_alpha.contiguous().to(at::kFloat);
  const Settings s = make_settings(width, height, background, tile, near, eps2d, alpha_min, alpha_max, t_min,
                                   sigma_extent, jacobian_margin);
  const Camera cam = make_camera(viewmat, K, s);
  const int nthreads = at::get_num_threads();
  Binned bins{splats, rects, at::Tensor(), tile_offsets, tile_ids};
  const int64_t N = means.size(0);
  const int64_t n_isect = tile_ids.size(0);

  auto t0 = Clock::now();
  std::vector<float> isect_grads(static_cast<size_t>(n_isect) * kGrad2D);
  if (s.tile == 16)
    composite_backward<16>(bins, s, fg.data_ptr<float>(), trans.data_ptr<float>(), grad_image.data_ptr<float>(),
                           grad_alpha.data_ptr<float>(), isect_grads.data(), nthreads);
  else
    composite_backward<8>(bins, s, fg.data_ptr<float>(), trans.data_ptr<float>(), grad_image.data_ptr<float>(),
                          grad_alpha.data_ptr<float>(), isect_grads.data(), nthreads);
  const double t_comp = ms_since(t0);
  t0 = Clock::now();

  // Sum intersections per Gaussian in tile order: deterministic whatever the thread schedule was.
  std::vector<float> g2d(static_cast<size_t>(N) * kGrad2D, 0.f);
  const int32_t* ids = tile_ids.data_ptr<int32_t>();
  for (int64_t k = 0; k < n_isect; ++k) {
    float* dst = g2d.data() + static_cast<int64_t>(ids[k]) * kGrad2D;
    const float* src = isect_grads.data() + k * kGrad2D;
    for (int q = 0; q < kGrad2D; ++q) dst[q] += src[q];
  }
  at::Tensor g_means = at::zeros({N, 3}, means.options());
  at::Tensor g_quats = at::zeros({N, 4}, means.options());
  at::Tensor g_scales = at::zeros({N, 3}, means.options());
  at::Tensor g_opac = at::zeros({N}, means.options());
  at::Tensor g_colors = at::zeros({N, 3}, means.options());
  const float* mp = means.data_ptr<float>();
  const float* qp = quats.data_ptr<float>();
  const float* sp = scales.data_ptr<float>();
  const int32_t* rp = rects.data_ptr<int32_t>();
  float* gm = g_means.data_ptr<float>();
  float* gq = g_quats.data_ptr<float>();
  float* gs = g_scales.data_ptr<float>();
  float* go = g_opac.data_ptr<float>();
  float* gc = g_colors.data_ptr<float>();
#pragma omp parallel for schedule(static) num_threads(nthreads)
  for (int64_t g = 0; g < N; ++g) {
    if (rp[4 * g + 2] <= rp[4 * g]) continue;
    const float* gg = g2d.data() + g * kGrad2D;
    go[g] = gg[5];
    for (int ch = 0; ch < 3; ++ch) gc[3 * g + ch] = gg[6 + ch];
    project_backward_one(mp + 3 * g, qp + 4 * g, sp + 3 * g, cam, s, gg, gm + 3 * g, gq + 4 * g, gs + 3 * g);
  }
  const double t_proj = ms_since(t0);
  at::Tensor timings = at::tensor({t_comp, t_proj}, at::TensorOptions().dtype(at::kDouble));
  return {g_means, g_quats, g_scales, g_opac, g_colors, timings};
}
