// Dispatch from a runtime effect set to its instantiation, the scalar reference path,
// and the whole pair phase used by tests and benchmarks.
#include "kernels/pair_kernel.hpp"

namespace dempack::kernels {

PairKernelFn pair_kernel_none(const PairKernelKey& k);
PairKernelFn pair_kernel_gamma(const PairKernelKey& k);
PairKernelFn pair_kernel_restitution(const PairKernelKey& k);

namespace {
PairKernelKey normalized(PairKernelKey k) {
  if (!k.friction) k.rotation = false;  // without tangential forces there is no torque
  return k;
}
}  // namespace

PairKernelFn select_pair_kernel(const PairKernelKey& key) {
  const PairKernelKey k = normalized(key);
  switch (k.damping) {
    case Damping::None: return pair_kernel_none(k);
    case Damping::Gamma: return pair_kernel_gamma(k);
    case Damping::Restitution: return pair_kernel_restitution(k);
  }
  return nullptr;
}

namespace {
// The far kernel's loop, on locals: the parameters by value and the arrays through plain
// pointers, so that the result stores cannot make the compiler reload them (or retest the
// shift) for every batch; the shift's test, per batch in the law, was a sixth of the
// kernel's samples.
template <bool Shift>
void far_batches(const ParticleStore& s, NeighborList& list, const LawParams& p, std::size_t b0, std::size_t b1) {
  using simd::Vd;
  constexpr std::size_t W = simd::W;
  LawParams lp = p;
  if constexpr (!Shift) lp.shift_k = 0.0;  // the law skips the shift's term on 0 (it is 0 here)
  const std::int32_t* const pi = list.pi.data();
  const std::int32_t* const pj = list.pj.data();
  double* const res = list.pres.data() + 3 * list.far_q0;  // pair q's two doubles at 2 (q - far_q0)
  const std::size_t q0 = list.far_q0;
#if defined(__AVX512F__)
  const double* const rec = s.rec.data();
#else
  const double *const X = s.x.data(), *const Y = s.y.data(), *const R = s.r.data();
#endif
  for (std::size_t b = b0; b < b1; ++b) {
    const std::size_t k = b * W;
    const std::int32_t* ii = pi + k;
    const std::int32_t* jj = pj + k;
#if defined(__AVX512F__)
    // The packed records' first halves, which hold x, y and R.
    static_assert(ParticleStore::kRecX < 4 && ParticleStore::kRecY < 4 && ParticleStore::kRecR < 4);
    Vd a[4], c[4];
    simd::load_transpose4(rec, ii, a);
    simd::load_transpose4(rec, jj, c);
    const Vd dx = c[ParticleStore::kRecX] - a[ParticleStore::kRecX];
    const Vd dy = c[ParticleStore::kRecY] - a[ParticleStore::kRecY];
    const Vd rs = a[ParticleStore::kRecR] + c[ParticleStore::kRecR];
#else
    const Vd dx = simd::gather(X, jj) - simd::gather(X, ii);
    const Vd dy = simd::gather(Y, jj) - simd::gather(Y, ii);
    const Vd rs = simd::gather(R, ii) + simd::gather(R, jj);
#endif
    const auto f = apart_attraction_force(lp, dx, dy, rs);
    simd::store_interleaved2(res + 2 * (k - q0), f.fx, f.fy);  // two doubles per far pair (f.ft is +0.0)
  }
}
}  // namespace

bool far_pair_kernel(const ParticleStore& s, NeighborList& list, const LawParams& p, std::size_t b0, std::size_t b1) {
  if (b0 >= b1) return false;
  if (p.shift_k != 0.0) far_batches<true>(s, list, p, b0, b1);
  else far_batches<false>(s, list, p, b0, b1);
  return false;
}

namespace {
template <class E>
void scalar_loop(const ParticleStore& s, NeighborList& l, const LawParams& p, std::size_t p0, std::size_t p1) {
  for (std::size_t q = p0; q < p1; ++q) {
    const auto i = static_cast<std::size_t>(l.pi[q]), j = static_cast<std::size_t>(l.pj[q]);
    const double wsum = E::rotation ? s.r[i] * s.omega[i] + s.r[j] * s.omega[j] : 0.0;
    const double meff = s.m[i] * s.m[j] / (s.m[i] + s.m[j]);
    double delta = E::friction ? l.delta[q] : 0.0;
    const auto f = pair_force<E>(p, s.x[j] - s.x[i], s.y[j] - s.y[i], s.vx[i] - s.vx[j], s.vy[i] - s.vy[j],
                                 s.r[i] + s.r[j], wsum, meff, delta);
    if (E::friction) l.delta[q] = delta;
    const std::size_t at = l.res_of(q);
    l.pres[at] = f.fx;
    l.pres[at + 1] = f.fy;
    if (!l.far_pair(q)) l.pres[at + 2] = f.ft;  // a far pair's is +0.0 and not stored
  }
}

template <Damping D, bool F, bool Rt>
void scalar_att(bool att, const ParticleStore& s, NeighborList& l, const LawParams& p, std::size_t b, std::size_t e) {
  if (att) scalar_loop<PairEffects<D, F, Rt, true>>(s, l, p, b, e);
  else scalar_loop<PairEffects<D, F, Rt, false>>(s, l, p, b, e);
}
template <Damping D>
void scalar_damp(const PairKernelKey& k, const ParticleStore& s, NeighborList& l, const LawParams& p, std::size_t b,
                 std::size_t e) {
  if (k.friction && k.rotation) scalar_att<D, true, true>(k.attraction, s, l, p, b, e);
  else if (k.friction) scalar_att<D, true, false>(k.attraction, s, l, p, b, e);
  else scalar_att<D, false, false>(k.attraction, s, l, p, b, e);
}
}  // namespace

void pair_forces_scalar(const ParticleStore& s, NeighborList& list, const LawParams& p, const PairKernelKey& key,
                        std::size_t p0, std::size_t p1) {
  const PairKernelKey k = normalized(key);
  switch (k.damping) {
    case Damping::None: scalar_damp<Damping::None>(k, s, list, p, p0, p1); break;
    case Damping::Gamma: scalar_damp<Damping::Gamma>(k, s, list, p, p0, p1); break;
    case Damping::Restitution: scalar_damp<Damping::Restitution>(k, s, list, p, p0, p1); break;
  }
}

void evaluate_pair_forces(ParticleStore& s, NeighborList& list, const LawParams& p, const PairKernelKey& key,
                          bool scalar) {
  s.refresh_records();  // the caller may have changed the arrays since the last rebuild
  if (scalar) pair_forces_scalar(s, list, p, key, 0, list.pi.size());
  else {
    select_pair_kernel(key)(s, list, p, 0, list.near_batches());
    far_pair_kernel(s, list, p, list.near_batches(), list.pair_batches());
  }
  const bool rot = key.friction && key.rotation;
  for (auto* v : {&s.fx, &s.fy, &s.tq}) v->assign(s.n + 1, 0.0);
  for (std::size_t i = 0; i < s.n; ++i) {
    const PairSum f = scalar ? sum_pairs_of_scalar(PairSumView(list), i) : sum_pairs_of(list, i);
    s.fx[i] = f.fx;
    s.fy[i] = f.fy;
    s.tq[i] = rot ? s.r[i] * f.ft : 0.0;
  }
}

}  // namespace dempack::kernels
