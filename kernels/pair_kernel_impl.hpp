// Body of the SIMD pair kernel, included only by the pair_kernel_*.cpp instantiation units.
#pragma once

#include <stdexcept>
#include <string>

#include "kernels/pair_kernel.hpp"

namespace dempack::kernels {

template <class E>
bool pair_kernel(const ParticleStore& s, NeighborList& list, const LawParams& p, std::size_t b0, std::size_t b1) {
  using simd::Vd;
  constexpr std::size_t W = simd::W;
  const double* X = s.x.data();
  const double* Y = s.y.data();
  const double* VX = s.vx.data();
  const double* VY = s.vy.data();
  const double* OM = s.omega.data();
  const double* R = s.r.data();
  const double* M = s.m.data();
  const double* REC = s.rec.data();
  (void)X, (void)Y, (void)VX, (void)VY, (void)OM, (void)R, (void)M, (void)REC;  // one of the two load paths uses them
  // Guard, without a square root: overlap > bound r_min  <=>  d < rsum - bound r_min,
  // and the right side is positive for any bound < 2.
  // A split list's far part has two-double results (NeighborList::res_of): only
  // far_pair_kernel evaluates it; this kernel would write past them.
  if (list.split() && b1 > list.near_batches())
    throw std::logic_error("pair kernel: called on the far part of a split list (batches " + std::to_string(list.near_batches()) +
                           " .. " + std::to_string(b1) + "); use kernels::far_pair_kernel there");
  const Vd bound(p.overlap_bound);
  simd::Md deep(false);
  for (std::size_t b = b0; b < b1; ++b) {
    const std::size_t k = b * W;
    const std::int32_t* ii = list.pi.data() + k;
    const std::int32_t* jj = list.pj.data() + k;
#if defined(__AVX512F__)
    // Both sides from the packed records (ParticleStore::rec): the same values as the
    // arrays hold, so the same bits as the gathers below.
    Vd a[8], c[8];
    simd::load_transpose8(REC, ii, a);
    simd::load_transpose8(REC, jj, c);
    const Vd dx = c[ParticleStore::kRecX] - a[ParticleStore::kRecX];
    const Vd dy = c[ParticleStore::kRecY] - a[ParticleStore::kRecY];
    const Vd dvx = a[ParticleStore::kRecVx] - c[ParticleStore::kRecVx];
    const Vd dvy = a[ParticleStore::kRecVy] - c[ParticleStore::kRecVy];
    const Vd ri = a[ParticleStore::kRecR], rj = c[ParticleStore::kRecR];
    Vd wsum(0.0), meff(0.0), delta(0.0);
    if constexpr (E::rotation) wsum = ri * a[ParticleStore::kRecOmega] + rj * c[ParticleStore::kRecOmega];
    if constexpr (E::damping == Damping::Restitution) {
      const Vd mi = a[ParticleStore::kRecM], mj = c[ParticleStore::kRecM];
      meff = mi * mj / (mi + mj);
    }
#else
    const Vd dx = simd::gather(X, jj) - simd::gather(X, ii);
    const Vd dy = simd::gather(Y, jj) - simd::gather(Y, ii);
    const Vd dvx = simd::gather(VX, ii) - simd::gather(VX, jj);
    const Vd dvy = simd::gather(VY, ii) - simd::gather(VY, jj);
    const Vd ri = simd::gather(R, ii), rj = simd::gather(R, jj);
    Vd wsum(0.0), meff(0.0), delta(0.0);
    if constexpr (E::rotation) wsum = ri * simd::gather(OM, ii) + rj * simd::gather(OM, jj);
    if constexpr (E::damping == Damping::Restitution) {
      const Vd mi = simd::gather(M, ii), mj = simd::gather(M, jj);
      meff = mi * mj / (mi + mj);
    }
#endif
    {
      // A batch whose 8 pairs are all apart (d^2 beyond (R_i + R_j)^2 with a margin that
      // covers the rounding of both sides, so that d >= R_i + R_j in the law too) gets
      // the law's result without the contact law: no elongation, and no force unless
      // the attraction is on. A third to a half of the batches are such in the paper's
      // beds without it. Without the attraction the zeros carry the law's signs:
      // fx = (+0) nx - (+0) ny is -0 exactly when dx < 0 <= dy (by sign bit), and
      // fy = (+0) ny + (+0) nx is -0 when both are negative (nx has dx's sign, ny dy's).
      const Vd rs = ri + rj;
      if (xsimd::all(dx * dx + dy * dy > rs * rs * Vd(1.0 + 1e-12))) {
        if constexpr (E::friction) Vd(0.0).store_aligned(list.delta.data() + k);
        if constexpr (E::attraction) {
          const auto f = apart_attraction_force(p, dx, dy, rs);
          simd::store_interleaved3(list.pres.data() + 3 * k, f.fx, f.fy, f.ft);
        } else {
          const Vd sign(-0.0);
          const Vd sx = dx & sign, sy = dy & sign;
          simd::store_interleaved3(list.pres.data() + 3 * k, sx & (sy ^ sign), sx & sy, Vd(0.0));
        }
        continue;
      }
    }
    if constexpr (E::friction) delta = Vd::load_aligned(list.delta.data() + k);
    const Vd lim = (ri + rj) - bound * xsimd::min(ri, rj);
    deep = deep || (dx * dx + dy * dy < lim * lim);
    const auto f = pair_force<E>(p, dx, dy, dvx, dvy, ri + rj, wsum, meff, delta);
    if constexpr (E::friction) delta.store_aligned(list.delta.data() + k);
    // The three results of the batch, interleaved into pres (3 per pair).
    simd::store_interleaved3(list.pres.data() + 3 * k, f.fx, f.fy, f.ft);
  }
  return xsimd::any(deep);
}

// Table of instantiations for one damping mode: index = friction*4 + rotation*2 + attraction.
template <Damping D>
PairKernelFn pair_kernel_for(const PairKernelKey& k) {
  const int idx = (k.friction ? 4 : 0) + (k.rotation ? 2 : 0) + (k.attraction ? 1 : 0);
#define DEMPACK_PK(F, Rt, A) &pair_kernel<PairEffects<D, F, Rt, A>>
  static constexpr PairKernelFn table[8] = {
      DEMPACK_PK(false, false, false), DEMPACK_PK(false, false, true), DEMPACK_PK(false, true, false),
      DEMPACK_PK(false, true, true),   DEMPACK_PK(true, false, false), DEMPACK_PK(true, false, true),
      DEMPACK_PK(true, true, false),   DEMPACK_PK(true, true, true)};
#undef DEMPACK_PK
  return table[idx];
}

}  // namespace dempack::kernels
