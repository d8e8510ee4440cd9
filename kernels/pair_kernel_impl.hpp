// Body of the SIMD pair kernel, included only by the pair_kernel_*.cpp instantiation units.
#pragma once

#include "kernels/pair_kernel.hpp"

namespace dempack::kernels {

template <class E, bool Canonical>
void pair_kernel(ParticleStore& s, NeighborList& list, const LawParams& p, std::size_t begin,
                 std::size_t end) {
  using simd::Vd;
  constexpr std::size_t W = simd::W;
  const double* X = s.x.data();
  const double* Y = s.y.data();
  const double* VX = s.vx.data();
  const double* VY = s.vy.data();
  const double* OM = s.omega.data();
  const double* R = s.r.data();
  const double* M = s.m.data();
  for (std::size_t i = begin; i < end; ++i) {
    const Vd xi(X[i]), yi(Y[i]), vxi(VX[i]), vyi(VY[i]), ri(R[i]);
    const Vd rwi(E::rotation ? R[i] * OM[i] : 0.0);
    const Vd mi(M[i]);
    Vd afx(0.0), afy(0.0), aft(0.0);
    double cfx = 0.0, cfy = 0.0, cft = 0.0;
    const auto kb = static_cast<std::size_t>(list.start[i]);
    const auto ke = static_cast<std::size_t>(list.start[i + 1]);
    for (std::size_t k = kb; k < ke; k += W) {
      const std::int32_t* idx = list.j.data() + k;
      const Vd dx = simd::gather(X, idx) - xi;
      const Vd dy = simd::gather(Y, idx) - yi;
      const Vd dvx = vxi - simd::gather(VX, idx);
      const Vd dvy = vyi - simd::gather(VY, idx);
      const Vd rj = simd::gather(R, idx);
      Vd wsum(0.0), meff(0.0), delta(0.0);
      if constexpr (E::rotation) wsum = rwi + rj * simd::gather(OM, idx);
      if constexpr (E::damping == Damping::Restitution) {
        const Vd mj = simd::gather(M, idx);
        meff = mi * mj / (mi + mj);
      }
      if constexpr (E::friction) delta = Vd::load_aligned(list.delta.data() + k);
      const auto f = pair_force<E>(p, dx, dy, dvx, dvy, ri + rj, wsum, meff, delta);
      if constexpr (E::friction) delta.store_aligned(list.delta.data() + k);
      if constexpr (Canonical) {
        alignas(64) double tx[W], ty[W], tt[W];
        f.fx.store_aligned(tx);
        f.fy.store_aligned(ty);
        f.ft.store_aligned(tt);
        for (std::size_t l = 0; l < W; ++l) {
          cfx += tx[l];
          cfy += ty[l];
          cft += tt[l];
        }
      } else {
        afx += f.fx;
        afy += f.fy;
        aft += f.ft;
      }
    }
    if constexpr (!Canonical) {
      cfx = xsimd::hadd(afx);
      cfy = xsimd::hadd(afy);
      cft = xsimd::hadd(aft);
    }
    s.fx[i] = cfx;
    s.fy[i] = cfy;
    s.tq[i] = E::rotation ? R[i] * cft : 0.0;
  }
}

// Table of instantiations for one damping mode: index = friction*8 + rotation*4 + attraction*2 + canonical.
template <Damping D>
PairKernelFn pair_kernel_for(const PairKernelKey& k) {
  const int idx = (k.friction ? 8 : 0) + (k.rotation ? 4 : 0) + (k.attraction ? 2 : 0) + (k.canonical ? 1 : 0);
#define DEMPACK_PK(F, Rt, A, C) &pair_kernel<PairEffects<D, F, Rt, A>, C>
  static constexpr PairKernelFn table[16] = {
      DEMPACK_PK(false, false, false, false), DEMPACK_PK(false, false, false, true),
      DEMPACK_PK(false, false, true, false),  DEMPACK_PK(false, false, true, true),
      DEMPACK_PK(false, true, false, false),  DEMPACK_PK(false, true, false, true),
      DEMPACK_PK(false, true, true, false),   DEMPACK_PK(false, true, true, true),
      DEMPACK_PK(true, false, false, false),  DEMPACK_PK(true, false, false, true),
      DEMPACK_PK(true, false, true, false),   DEMPACK_PK(true, false, true, true),
      DEMPACK_PK(true, true, false, false),   DEMPACK_PK(true, true, false, true),
      DEMPACK_PK(true, true, true, false),    DEMPACK_PK(true, true, true, true)};
#undef DEMPACK_PK
  return table[idx];
}

}  // namespace dempack::kernels
