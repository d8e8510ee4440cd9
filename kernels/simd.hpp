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

}  // namespace dempack::simd
