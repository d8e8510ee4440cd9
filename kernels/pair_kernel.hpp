// Pair-force kernels: one specialized instantiation per set of effects in use.
//
// `select_pair_kernel` maps the scene's runtime effect set to a function pointer once
// per run; inside, the effect flags are template parameters, so an effect that is off
// is not compiled into the loop at all. The instantiations are spread over several
// translation units (pair_kernel_*.cpp) to keep the build parallel and light.
//
// A step evaluates every pair once, in SIMD batches of W pairs, into the pair's own
// result slots (NeighborList::pres), then each particle sums its pairs in the
// order of its full list (ascending partner id): see `sum_pairs_of`. The sum is part of
// the finish kernel's pass over the particles.
#pragma once

#include <cstddef>
#if defined(__AVX2__)
#include <immintrin.h>
#endif

#include "kernels/force_law.hpp"
#include "runtime/neighbor.hpp"
#include "runtime/store.hpp"

namespace dempack::kernels {

// Evaluates pair batches [b0, b1) (each of simd::W pairs) and advances their history.
// Returns true if some pair overlaps beyond p.overlap_bound x its smaller radius.
using PairKernelFn = bool (*)(const ParticleStore& s, NeighborList& list, const LawParams& p,
                              std::size_t b0, std::size_t b1);

struct PairKernelKey {
  Damping damping = Damping::None;
  bool friction = false, rotation = false, attraction = false;
};

PairKernelFn select_pair_kernel(const PairKernelKey& key);

// The far part of a split list (NeighborList::far_q0; ListPolicy::split_far): batches of
// pairs that stay apart until the next build, so the law reduces to the attraction along
// n, with no elongation and no tangential force: the pair law's result for them, to the
// bit. Reads positions and radii only and writes only results; never flags an overlap.
// A PairKernelFn, for the fused sweep.
bool far_pair_kernel(const ParticleStore& s, NeighborList& list, const LawParams& p, std::size_t b0, std::size_t b1);

// Scalar reference of the same evaluation over pairs [p0, p1) (tests compare the SIMD
// path against it bit for bit).
void pair_forces_scalar(const ParticleStore& s, NeighborList& list, const LawParams& p,
                        const PairKernelKey& key, std::size_t p0, std::size_t p1);

struct PairSum {
  double fx = 0, fy = 0, ft = 0;  // force on the particle, sum of tangential components
};

// Sum of particle i's pair results, in partner-id order. The pi side of a pair (the
// smaller id) receives +f, the pj side -f (exact negation: Newton's third law to the
// bit); both receive the same tangential component, whose torque is R ft on each
// (SPEC 3). x - y is x + (-y) to the bit, so the bits are those of a signed sum.
// - Owner by slot: every entry goes through inc, whose low bit says the side.
// - Owner by id: the list is first the pairs its partners own (partner id below its own:
//   -f, found through inc), then the pairs it owns (+f), which are contiguous in pres
//   from pair_start[i]: no index to load and no sign per entry. This was 7% faster than
//   summing through inc on the monosized bed, and 17% with the attraction's ~30 entries
//   (docs/performance.md, session 6).
// The arrays sum_pairs_of reads, as plain pointers: the finish pass takes them once, so
// that its stores cannot make the compiler reload them for every particle.
inline constexpr std::size_t kNotSplit = static_cast<std::size_t>(-1);
struct PairSumView {
  const double* pres = nullptr;
  const std::int32_t *inc = nullptr, *start = nullptr, *count = nullptr, *pair_start = nullptr;
  // Every entry through inc (the slot rule's sums), also for a split list or one with a
  // loose part under the id rule, whose owned pairs are in two parts: the same order and
  // signs, so the same bits.
  bool by_slot = false;
  // The lane tables (NeighborList::lane_off), or null where they are not current.
  const std::int32_t *lane_off = nullptr, *lane_start = nullptr;
  const std::uint8_t* lane_side = nullptr;
  const std::uint8_t* lane_far = nullptr;  // split lists: the far entries of each step
  // Split lists: pairs from far_q0 on have two-double results (NeighborList::res_of);
  // kNotSplit otherwise.
  std::size_t far_q0 = kNotSplit;
  std::size_t lane_blocks = 0;  // aligned blocks of 8 slots that have them
  PairSumView() = default;
  explicit PairSumView(const NeighborList& l)
      : pres(l.pres.data()), inc(l.inc.data()), start(l.start.data()), count(l.count.data()),
        pair_start(l.pair_start.data()), by_slot(l.by_slot || l.split() || l.has_loose()),
        far_q0(l.split() ? l.far_q0 : kNotSplit) {
    if (l.lanes_for == l.builds && !l.lane_start.empty()) {
      lane_off = l.lane_off.data();
      lane_start = l.lane_start.data();
      lane_side = l.lane_side.data();
      lane_far = l.split() ? l.lane_far.data() : nullptr;
      lane_blocks = l.lane_start.size() - 1;
    }
  }
};

// Particle i's entries: [b, e) of the full list through inc, then (owner by id) the
// pairs it owns, [q0, q1) of pres.
struct PairRanges {
  std::size_t b, e, q0, q1;
};
inline PairRanges pair_ranges(const PairSumView& l, std::size_t i) {
  const auto b = static_cast<std::size_t>(l.start[i]);
  if (l.by_slot) return {b, b + static_cast<std::size_t>(l.count[i]), 0, 0};
  const auto q0 = static_cast<std::size_t>(l.pair_start[i]), q1 = static_cast<std::size_t>(l.pair_start[i + 1]);
  return {b, b + static_cast<std::size_t>(l.count[i]) - (q1 - q0), q0, q1};
}

// Where pair q's results begin in pres: three doubles per pair, or where the list is split
// (far_q0 set), two from far_q0 on (NeighborList::res_of).
inline std::size_t res_at(const PairSumView& l, std::size_t q) {
  return q >= l.far_q0 ? 2 * q + l.far_q0 : 3 * q;  // 3 far_q0 + 2 (q - far_q0)
}

// The plain loop: the reference the vector path below must match bit for bit (tests).
// Split: a far pair adds no tangential term (its +0.0 would change no sum, which starts
// at +0.0 and so is never -0.0).
template <bool Split>
inline PairSum sum_pairs_of_scalar_t(const PairSumView& l, std::size_t i) {
  const double* pres = l.pres;
  const auto [b, e, q0, q1] = pair_ranges(l, i);
  double fx = 0, fy = 0, ft = 0;
  for (std::size_t k = b; k < e; ++k) {
    const auto q = static_cast<std::size_t>(l.inc[k] >> 1);
    const double* r = pres + (Split ? res_at(l, q) : 3 * q);
    if (l.inc[k] & 1) {
      fx -= r[0];
      fy -= r[1];
    } else {
      fx += r[0];
      fy += r[1];
    }
    if (!Split || q < l.far_q0) ft += r[2];
  }
  for (std::size_t q = q0; q < q1; ++q) {  // owner by id, never split
    const double* r = pres + 3 * q;
    fx += r[0];
    fy += r[1];
    ft += r[2];
  }
  return PairSum{fx, fy, ft};
}
inline PairSum sum_pairs_of_scalar(const PairSumView& l, std::size_t i) {
  return l.far_q0 != kNotSplit ? sum_pairs_of_scalar_t<true>(l, i) : sum_pairs_of_scalar_t<false>(l, i);
}

// The same sum with the three components side by side in one vector (fx, fy, ft, and an
// unused lane): one lane-wise addition per entry, each lane the scalar loop's operation,
// so the same bits. A pj-side entry adds (-fx, -fy, +ft), its sign bits flipped by an
// xor. Each load also reads the double after the entry's three (the next pair's, or the
// slot of slack at the end of pres) into the unused lane. 12% off the finish pass of
// paper-mono-soft (docs/performance.md, session 7). One function per owner rule, so
// that the finish pass chooses once per block of particles, not per entry.
#if defined(__AVX2__)
inline PairSum sum_out(__m256d acc) {
  alignas(32) double out[4];
  _mm256_store_pd(out, acc);
  return PairSum{out[0], out[1], out[2]};
}
inline __m256d sign_flip(std::size_t side) {
  const auto sign = static_cast<long long>(0x8000000000000000ull);
  alignas(32) static constexpr long long flips[2][4] = {{0, 0, 0, 0}, {sign, sign, 0, 0}};
  return _mm256_castsi256_pd(_mm256_load_si256(reinterpret_cast<const __m256i*>(flips[side])));
}
#endif

// Owner by id: the partner-owned entries through inc (all pj-side), then the owned
// pairs, contiguous.
inline PairSum sum_pairs_by_id(const PairSumView& l, std::size_t i) {
#if defined(__AVX2__)
  const double* pres = l.pres;
  const auto b = static_cast<std::size_t>(l.start[i]);
  const auto q0 = static_cast<std::size_t>(l.pair_start[i]), q1 = static_cast<std::size_t>(l.pair_start[i + 1]);
  const std::size_t e = b + static_cast<std::size_t>(l.count[i]) - (q1 - q0);
  const __m256d flip = sign_flip(1);
  __m256d acc = _mm256_setzero_pd();
  for (std::size_t k = b; k < e; ++k)
    acc = _mm256_add_pd(acc, _mm256_xor_pd(_mm256_loadu_pd(pres + 3 * static_cast<std::size_t>(l.inc[k] >> 1)), flip));
  for (std::size_t q = q0; q < q1; ++q) acc = _mm256_add_pd(acc, _mm256_loadu_pd(pres + 3 * q));
  return sum_out(acc);
#else
  return sum_pairs_of_scalar(l, i);
#endif
}

// Owner by slot (and every split list): every entry through inc, the sign by its low
// bit. Split: a far pair's two doubles, its tangential lane (the next pair's x) cleared.
// One instantiation per layout, so that the contact beds' finish pass has the loop it
// had before the split.
template <bool Split>
inline PairSum sum_pairs_by_slot_t(const PairSumView& l, std::size_t i) {
#if defined(__AVX2__)
  const double* pres = l.pres;
  const auto b = static_cast<std::size_t>(l.start[i]), e = b + static_cast<std::size_t>(l.count[i]);
  __m256d acc = _mm256_setzero_pd();
  for (std::size_t k = b; k < e; ++k) {
    const auto c = static_cast<std::size_t>(l.inc[k]);
    const std::size_t q = c >> 1;
    __m256d r;
    if constexpr (Split) {
      const __m256d v = _mm256_loadu_pd(pres + res_at(l, q));
      r = q >= l.far_q0 ? _mm256_blend_pd(v, _mm256_setzero_pd(), 0xC) : v;
    } else {
      r = _mm256_loadu_pd(pres + 3 * q);
    }
    acc = _mm256_add_pd(acc, _mm256_xor_pd(r, sign_flip(c & 1)));
  }
  return sum_out(acc);
#else
  return sum_pairs_of_scalar_t<Split>(l, i);
#endif
}
inline PairSum sum_pairs_by_slot(const PairSumView& l, std::size_t i) {
  return l.far_q0 != kNotSplit ? sum_pairs_by_slot_t<true>(l, i) : sum_pairs_by_slot_t<false>(l, i);
}

#if defined(__AVX512F__)
// The sums of the 8 slots 8 b .. 8 b + 7 at once, one slot per lane: step k adds each
// lane's k-th entry, so every lane adds its entries in its own list's order, the order
// of sum_pairs_of, and gets its bits (a lane past its last entry adds -0.0, which
// changes no sum). The eight 4-wide entries of a step are loaded as four pairs and
// transposed into fx, fy and ft vectors; the pj-side lanes' fx and fy are negated by
// their sign bits. Against eight sums one after the other, no loop exit depends on a
// particle's count, and three 8-lane chains replace eight 1-lane chains.
template <bool Split>
inline void sum_pairs_lanes_t(const PairSumView& l, std::size_t b, double* fx, double* fy, double* ft) {
  const double* pres = l.pres;
  const auto k0 = static_cast<std::size_t>(l.lane_start[b]), k1 = static_cast<std::size_t>(l.lane_start[b + 1]);
  const __m512i ix = _mm512_setr_epi64(0, 4, 1, 5, 8, 12, 9, 13), it = _mm512_setr_epi64(2, 6, 3, 7, 10, 14, 11, 15);
  const __m512i sign = _mm512_set1_epi64(static_cast<long long>(0x8000000000000000ull));
  __m512d ax = _mm512_setzero_pd(), ay = _mm512_setzero_pd(), at = _mm512_setzero_pd();
  const std::int32_t* o = l.lane_off + 8 * k0;
  for (std::size_t k = k0; k < k1; ++k, o += 8) {
    auto pair_of = [&](int a) __attribute__((always_inline)) {
      return _mm512_insertf64x4(_mm512_castpd256_pd512(_mm256_loadu_pd(pres + o[a])), _mm256_loadu_pd(pres + o[a + 1]), 1);
    };
    const __m512d z0 = pair_of(0), z1 = pair_of(2), z2 = pair_of(4), z3 = pair_of(6);
    const __m512d u0 = _mm512_unpacklo_pd(z0, z1), u1 = _mm512_unpackhi_pd(z0, z1);
    const __m512d u2 = _mm512_unpacklo_pd(z2, z3), u3 = _mm512_unpackhi_pd(z2, z3);
    const auto m = static_cast<__mmask8>(l.lane_side[k]);
    const __m512i ex = _mm512_castpd_si512(_mm512_permutex2var_pd(u0, ix, u2));
    const __m512i ey = _mm512_castpd_si512(_mm512_permutex2var_pd(u1, ix, u3));
    ax = _mm512_add_pd(ax, _mm512_castsi512_pd(_mm512_mask_xor_epi64(ex, m, ex, sign)));
    ay = _mm512_add_pd(ay, _mm512_castsi512_pd(_mm512_mask_xor_epi64(ey, m, ey, sign)));
    // A far entry's tangential lane is the next pair's x (two-double results): skipped,
    // as its +0.0 would change nothing.
    if constexpr (Split) at = _mm512_mask_add_pd(at, static_cast<__mmask8>(~l.lane_far[k]), at, _mm512_permutex2var_pd(u0, it, u2));
    else at = _mm512_add_pd(at, _mm512_permutex2var_pd(u0, it, u2));
  }
  _mm512_store_pd(fx, ax);
  _mm512_store_pd(fy, ay);
  _mm512_store_pd(ft, at);
}
inline void sum_pairs_lanes(const PairSumView& l, std::size_t b, double* fx, double* fy, double* ft) {
  if (l.lane_far) sum_pairs_lanes_t<true>(l, b, fx, fy, ft);
  else sum_pairs_lanes_t<false>(l, b, fx, fy, ft);
}
#endif

inline PairSum sum_pairs_of(const PairSumView& l, std::size_t i) {
  return l.by_slot ? sum_pairs_by_slot(l, i) : sum_pairs_by_id(l, i);
}

inline PairSum sum_pairs_of(const NeighborList& l, std::size_t i) { return sum_pairs_of(PairSumView(l), i); }

// Whole pair phase for tests and benchmarks: evaluate all pairs (SIMD or scalar), then
// write every particle's sums into s.fx, s.fy and s.tq (scalar: with the plain loop).
void evaluate_pair_forces(ParticleStore& s, NeighborList& list, const LawParams& p, const PairKernelKey& key,
                          bool scalar = false);

}  // namespace dempack::kernels
