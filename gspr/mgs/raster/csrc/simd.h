// Portable SIMD helpers on GCC vector extensions.
//
// A vector holds one tile row (8 or 16 floats). GCC lowers the generic operations to AVX-512, AVX2 or SSE,
// whichever -march allows, and to scalar code elsewhere, so there is a single code path; the few intrinsics
// below are fast paths selected by the preprocessor, each with the generic fallback beside it.
#pragma once

#include <cstdint>
#include <cstring>

#if defined(__AVX512F__) || defined(__AVX__)
#include <immintrin.h>
#endif

namespace gspr_simd {

template <int W>
struct Vec {
  typedef float f __attribute__((vector_size(W * sizeof(float))));
  typedef int32_t i __attribute__((vector_size(W * sizeof(int32_t))));
};

template <class VF>
static inline VF splat(float x) {
  return VF{} + x;
}

template <class VF>
static inline VF vmin(VF a, VF b) {
  return a < b ? a : b;
}

template <class VF>
static inline VF vmax(VF a, VF b) {
  return a > b ? a : b;
}

// true if any lane of a comparison mask is set.
template <class VI>
static inline bool any(VI m) {
#if defined(__AVX512F__)
  if constexpr (sizeof(VI) == 64) {
    __m512i x;
    std::memcpy(&x, &m, 64);
    return _mm512_test_epi32_mask(x, x) != 0;
  }
#endif
#if defined(__AVX__)
  if constexpr (sizeof(VI) == 32) {
    __m256i x;
    std::memcpy(&x, &m, 32);
    return !_mm256_testz_si256(x, x);
  }
#endif
  constexpr int words = sizeof(VI) / sizeof(uint64_t);
  uint64_t w[words];
  std::memcpy(w, &m, sizeof(VI));
  uint64_t acc = 0;
  for (int k = 0; k < words; ++k) acc |= w[k];
  return acc != 0;
}

// horizontal sum by halving (a tree: log2(lanes) vector adds instead of a scalar loop)
template <class VF>
static inline float hsum(VF v) {
  constexpr int n = sizeof(VF) / sizeof(float);
  if constexpr (n > 4) {
    using half = typename Vec<n / 2>::f;
    half lo, hi;
    std::memcpy(&lo, &v, sizeof(half));
    std::memcpy(&hi, reinterpret_cast<const char*>(&v) + sizeof(half), sizeof(half));
    return hsum<half>(lo + hi);
  } else {
    float s = 0.f;
    for (int k = 0; k < n; ++k) s += v[k];
    return s;
  }
}

// 1 / x for x in (0.01, 1]: the 14-bit hardware estimate refined by one Newton step (about 1e-8 relative) where
// AVX-512 has it, exact division elsewhere.
template <class VF>
static inline VF vrecip(VF x) {
#if defined(__AVX512F__)
  if constexpr (sizeof(VF) == 64) {
    __m512 xv;
    std::memcpy(&xv, &x, 64);
    const __m512 r0 = _mm512_rcp14_ps(xv);
    VF r;
    std::memcpy(&r, &r0, 64);
    return r * (2.f - x * r);
  }
#endif
#if defined(__AVX512VL__)
  if constexpr (sizeof(VF) == 32) {
    __m256 xv;
    std::memcpy(&xv, &x, 32);
    const __m256 r0 = _mm256_rcp14_ps(xv);
    VF r;
    std::memcpy(&r, &r0, 32);
    return r * (2.f - x * r);
  }
#endif
  return 1.f / x;
}

// exp(x) for x <= 0, Cephes-style: x = n ln2 + r with |r| <= ln2 / 2, a degree-6 polynomial for e^r and 2^n built
// in the exponent bits. Relative error about 2e-7 on [-87, 0]; arguments below -87 return about 1e-38.
template <class VF>
static inline VF vexp(VF x) {
  using VI = decltype(x < x);
  x = vmax(x, splat<VF>(-87.0f));
  x = vmin(x, splat<VF>(88.0f));
  VF fx = x * 1.44269504088896341f + 0.5f;
  VI n = __builtin_convertvector(fx, VI);
  VF nf = __builtin_convertvector(n, VF);
  VI too_big = nf > fx;  // truncation rounded a negative value up: step down to the floor
  nf = too_big ? nf - 1.0f : nf;
  n = n + too_big;  // mask lanes are -1
  VF r = x - nf * 0.693359375f;
  r = r - nf * -2.12194440e-4f;
  VF y = splat<VF>(1.9875691500e-4f);
  y = y * r + 1.3981999507e-3f;
  y = y * r + 8.3334519073e-3f;
  y = y * r + 4.1665795894e-2f;
  y = y * r + 1.6666665459e-1f;
  y = y * r + 5.0000001201e-1f;
  y = y * (r * r) + r + 1.0f;
  VI bits = (n + 127) << 23;
  VF scale;
  std::memcpy(&scale, &bits, sizeof(VF));
  return y * scale;
}

}  // namespace gspr_simd
