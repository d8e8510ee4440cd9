// The SIMD vocabulary of dempack's kernels: one place that knows about xsimd.
//
// Kernels are written once against `Vd` (a batch of doubles of the widest width the
// build targets) and the helpers below. Lanes never talk to each other inside a pair
// evaluation, so the wide path produces, lane by lane, exactly the bits the scalar
// reference path (`dempack::kernels::scalar`) produces for the same pair; only the
// order in which per-pair results are *summed* differs between the fast and the
// canonical (deterministic) reduction, and that is chosen by the caller.
#pragma once

#include <cstdint>
#include <xsimd/xsimd.hpp>
#if defined(__AVX2__) || defined(__AVX512F__)
#include <immintrin.h>
#endif

namespace dempack::simd {

using Vd = xsimd::batch<double>;
using Md = xsimd::batch_bool<double>;
inline constexpr std::size_t W = Vd::size;
inline constexpr std::size_t kAlign = Vd::arch_type::alignment();

// Gathers W doubles src[idx[0..W)] with 32-bit indices (neighbour lists are int32).
inline Vd gather(const double* src, const std::int32_t* idx) {
#if defined(__AVX512F__)
  static_assert(W == 8);
  __m256i vi = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(idx));
  return Vd(_mm512_i32gather_pd(vi, src, 8));
#elif defined(__AVX2__)
  static_assert(W == 4);
  __m128i vi = _mm_loadu_si128(reinterpret_cast<const __m128i*>(idx));
  return Vd(_mm256_i32gather_pd(src, vi, 8));
#else
  alignas(64) double tmp[W];
  for (std::size_t l = 0; l < W; ++l) tmp[l] = src[idx[l]];
  return Vd::load_aligned(tmp);
#endif
}

inline Vd select(const Md& m, const Vd& a, const Vd& b) { return xsimd::select(m, a, b); }

#if defined(__AVX512F__)
// The fields of 8 records of 8 doubles each (rec + 8 idx[l], 64-byte aligned), as 8
// vectors: out[f] lane l = rec[8 idx[l] + f]. Eight aligned loads and a three-stage
// 8 x 8 transpose (8 unpacks, 16 128-bit shuffles), where gathering the same fields
// would take 8 gathers of 8 scattered elements.
// The 8 x 8 transpose itself: out[f] lane l = r[l] lane f (its own inverse).
inline void transpose8(const __m512d r[8], __m512d out[8]) {
  // a[2k] = (r[2k].f, r[2k+1].f) for even f, a[2k+1] for odd f, per 128-bit chunk.
  __m512d a[8];
  for (int k = 0; k < 4; ++k) {
    a[2 * k] = _mm512_unpacklo_pd(r[2 * k], r[2 * k + 1]);
    a[2 * k + 1] = _mm512_unpackhi_pd(r[2 * k], r[2 * k + 1]);
  }
  for (int odd = 0; odd < 2; ++odd) {
    const __m512d b0 = _mm512_shuffle_f64x2(a[odd], a[2 + odd], 0x88);
    const __m512d b1 = _mm512_shuffle_f64x2(a[odd], a[2 + odd], 0xDD);
    const __m512d b2 = _mm512_shuffle_f64x2(a[4 + odd], a[6 + odd], 0x88);
    const __m512d b3 = _mm512_shuffle_f64x2(a[4 + odd], a[6 + odd], 0xDD);
    out[0 + odd] = _mm512_shuffle_f64x2(b0, b2, 0x88);
    out[4 + odd] = _mm512_shuffle_f64x2(b0, b2, 0xDD);
    out[2 + odd] = _mm512_shuffle_f64x2(b1, b3, 0x88);
    out[6 + odd] = _mm512_shuffle_f64x2(b1, b3, 0xDD);
  }
}

inline void load_transpose8(const double* rec, const std::int32_t* idx, Vd out[8]) {
  __m512d r[8], t[8];
  for (int l = 0; l < 8; ++l) r[l] = _mm512_load_pd(rec + 8 * static_cast<std::ptrdiff_t>(idx[l]));
  transpose8(r, t);
  for (int f = 0; f < 8; ++f) out[f] = Vd(t[f]);
}

// The first 4 fields of 8 records (rec + 8 idx[l], 64-byte aligned): out[f] lane l =
// rec[8 idx[l] + f] for f < 4. Eight 256-bit loads, four inserts, four unpacks and up to
// four two-source permutes (a caller that uses 3 fields gets 3), where the 8 x 8
// transpose takes 8 unpacks and 16 shuffles before the compiler drops what is unused.
inline void load_transpose4(const double* rec, const std::int32_t* idx, Vd out[4]) {
  __m512d z[4];
  for (int k = 0; k < 4; ++k)  // z[k] = record k's half | record k + 4's half
    z[k] = _mm512_insertf64x4(_mm512_castpd256_pd512(_mm256_load_pd(rec + 8 * static_cast<std::ptrdiff_t>(idx[k]))),
                              _mm256_load_pd(rec + 8 * static_cast<std::ptrdiff_t>(idx[k + 4])), 1);
  // u0 = (f0 of 0 1, f2 of 0 1 | f0 of 4 5, f2 of 4 5), u1 the same for f1, f3; u2, u3
  // for records 2 3 | 6 7.
  const __m512d u0 = _mm512_unpacklo_pd(z[0], z[1]), u1 = _mm512_unpackhi_pd(z[0], z[1]);
  const __m512d u2 = _mm512_unpacklo_pd(z[2], z[3]), u3 = _mm512_unpackhi_pd(z[2], z[3]);
  const __m512i lo = _mm512_setr_epi64(0, 1, 8, 9, 4, 5, 12, 13), hi = _mm512_setr_epi64(2, 3, 10, 11, 6, 7, 14, 15);
  out[0] = Vd(_mm512_permutex2var_pd(u0, lo, u2));
  out[1] = Vd(_mm512_permutex2var_pd(u1, lo, u3));
  out[2] = Vd(_mm512_permutex2var_pd(u0, hi, u2));
  out[3] = Vd(_mm512_permutex2var_pd(u1, hi, u3));
}

// The inverse: 8 field vectors written as the 8 consecutive records at rec (64-byte
// aligned), record l = lanes l of f[0..8), one full cache line each.
inline void transpose_store8(double* rec, const __m512d f[8]) {
  __m512d r[8];
  transpose8(f, r);
  for (int l = 0; l < 8; ++l) _mm512_store_pd(rec + 8 * l, r[l]);
}
#endif

// Stores a, b, c interleaved: out[3l] = a[l], out[3l + 1] = b[l], out[3l + 2] = c[l] for
// every lane l (3 W doubles; out needs no alignment). On AVX-512 this is six two-source
// permutes and three full stores; elsewhere a lane loop through the stack.
inline void store_interleaved3(double* out, const Vd& a, const Vd& b, const Vd& c) {
#if defined(__AVX512F__)
  static_assert(W == 8);
  // Indices 0-7 take the first source, 8-15 the second. Step 1 places a and b, step 2
  // fills the c slots; "0" marks a slot the next step overwrites.
  alignas(64) static constexpr std::int64_t k1[3][8] = {
      {0, 8, 0, 1, 9, 0, 2, 10}, {0, 3, 11, 0, 4, 12, 0, 5}, {13, 0, 6, 14, 0, 7, 15, 0}};
  alignas(64) static constexpr std::int64_t k2[3][8] = {
      {0, 1, 8, 3, 4, 9, 6, 7}, {10, 1, 2, 11, 4, 5, 12, 7}, {0, 13, 2, 3, 14, 5, 6, 15}};
  const __m512d va = a, vb = b, vc = c;
  for (int v = 0; v < 3; ++v) {
    const __m512i i1 = _mm512_load_si512(k1[v]), i2 = _mm512_load_si512(k2[v]);
    const __m512d ab = _mm512_permutex2var_pd(va, i1, vb);
    _mm512_storeu_pd(out + 8 * v, _mm512_permutex2var_pd(ab, i2, vc));
  }
#else
  alignas(64) double ta[W], tb[W], tc[W];
  a.store_aligned(ta);
  b.store_aligned(tb);
  c.store_aligned(tc);
  for (std::size_t l = 0; l < W; ++l) {
    out[3 * l] = ta[l];
    out[3 * l + 1] = tb[l];
    out[3 * l + 2] = tc[l];
  }
#endif
}

// Stores a and b interleaved: out[2l] = a[l], out[2l + 1] = b[l] (2 W doubles, no
// alignment needed): two two-source permutes and two stores on AVX-512.
inline void store_interleaved2(double* out, const Vd& a, const Vd& b) {
#if defined(__AVX512F__)
  static_assert(W == 8);
  const __m512d va = a, vb = b;
  _mm512_storeu_pd(out, _mm512_permutex2var_pd(va, _mm512_setr_epi64(0, 8, 1, 9, 2, 10, 3, 11), vb));
  _mm512_storeu_pd(out + 8, _mm512_permutex2var_pd(va, _mm512_setr_epi64(4, 12, 5, 13, 6, 14, 7, 15), vb));
#else
  alignas(64) double ta[W], tb[W];
  a.store_aligned(ta);
  b.store_aligned(tb);
  for (std::size_t l = 0; l < W; ++l) {
    out[2 * l] = ta[l];
    out[2 * l + 1] = tb[l];
  }
#endif
}

}  // namespace dempack::simd
