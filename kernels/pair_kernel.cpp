// Dispatch from a runtime effect set to its instantiation, and the scalar reference path.
#include "kernels/pair_kernel.hpp"

namespace dempack::kernels {

PairKernelFn pair_kernel_none(const PairKernelKey& k);
PairKernelFn pair_kernel_gamma(const PairKernelKey& k);
PairKernelFn pair_kernel_restitution(const PairKernelKey& k);

PairKernelFn select_pair_kernel(const PairKernelKey& key) {
  PairKernelKey k = key;
  if (!k.friction) k.rotation = false;  // without tangential forces there is no torque
  switch (k.damping) {
    case Damping::None: return pair_kernel_none(k);
    case Damping::Gamma: return pair_kernel_gamma(k);
    case Damping::Restitution: return pair_kernel_restitution(k);
  }
  return nullptr;
}

namespace {
template <class E>
void scalar_loop(ParticleStore& s, NeighborList& list, const LawParams& p, std::size_t begin, std::size_t end) {
  for (std::size_t i = begin; i < end; ++i) {
    double fx = 0, fy = 0, ft = 0;
    const double rwi = E::rotation ? s.r[i] * s.omega[i] : 0.0;
    for (auto k = static_cast<std::size_t>(list.start[i]); k < static_cast<std::size_t>(list.start[i + 1]); ++k) {
      const auto j = static_cast<std::size_t>(list.j[k]);
      const double wsum = E::rotation ? rwi + s.r[j] * s.omega[j] : 0.0;
      const double meff = s.m[i] * s.m[j] / (s.m[i] + s.m[j]);
      double delta = E::friction ? list.delta[k] : 0.0;
      const auto f = pair_force<E>(p, s.x[j] - s.x[i], s.y[j] - s.y[i], s.vx[i] - s.vx[j],
                                   s.vy[i] - s.vy[j], s.r[i] + s.r[j], wsum, meff, delta);
      if (E::friction) list.delta[k] = delta;
      fx += f.fx;
      fy += f.fy;
      ft += f.ft;
    }
    s.fx[i] = fx;
    s.fy[i] = fy;
    s.tq[i] = E::rotation ? s.r[i] * ft : 0.0;
  }
}

template <Damping D, bool F, bool Rt>
void scalar_att(bool att, ParticleStore& s, NeighborList& l, const LawParams& p, std::size_t b, std::size_t e) {
  if (att) scalar_loop<PairEffects<D, F, Rt, true>>(s, l, p, b, e);
  else scalar_loop<PairEffects<D, F, Rt, false>>(s, l, p, b, e);
}
template <Damping D>
void scalar_damp(const PairKernelKey& k, ParticleStore& s, NeighborList& l, const LawParams& p, std::size_t b, std::size_t e) {
  if (k.friction && k.rotation) scalar_att<D, true, true>(k.attraction, s, l, p, b, e);
  else if (k.friction) scalar_att<D, true, false>(k.attraction, s, l, p, b, e);
  else scalar_att<D, false, false>(k.attraction, s, l, p, b, e);
}
}  // namespace

void pair_forces_scalar(ParticleStore& s, NeighborList& list, const LawParams& p,
                        const PairKernelKey& key, std::size_t begin, std::size_t end) {
  switch (key.damping) {
    case Damping::None: scalar_damp<Damping::None>(key, s, list, p, begin, end); break;
    case Damping::Gamma: scalar_damp<Damping::Gamma>(key, s, list, p, begin, end); break;
    case Damping::Restitution: scalar_damp<Damping::Restitution>(key, s, list, p, begin, end); break;
  }
}

}  // namespace dempack::kernels
