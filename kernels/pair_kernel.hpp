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

// Scalar reference of the same evaluation over pairs [p0, p1) (tests compare the SIMD
// path against it bit for bit).
void pair_forces_scalar(const ParticleStore& s, NeighborList& list, const LawParams& p,
                        const PairKernelKey& key, std::size_t p0, std::size_t p1);

struct PairSum {
  double fx = 0, fy = 0, ft = 0;  // force on the particle, sum of tangential components
};

// Sum of particle i's pair results, in partner-id order. The owner of a pair receives
// +f, the partner -f (exact negation: Newton's third law to the bit); both receive the
// same tangential component, whose torque is R ft on each (SPEC 3).
inline PairSum sum_pairs_of(const NeighborList& l, std::size_t i) {
  PairSum r;
  const auto b = static_cast<std::size_t>(l.start[i]);
  const auto e = b + static_cast<std::size_t>(l.count[i]);
  for (std::size_t k = b; k < e; ++k) {
    const std::int32_t c = l.inc[k];
    const auto q = static_cast<std::size_t>(c >> 1);
    // +1 for the owner, -1 for the partner: multiplying by -1 is an exact negation, and
    // a branch here would be mispredicted about half the time.
    const double sign = static_cast<double>(1 - 2 * (c & 1));
    const double* res = l.pres.data() + 3 * q;
    r.fx += sign * res[0];
    r.fy += sign * res[1];
    r.ft += res[2];
  }
  return r;
}

// sum_pairs_of for particles i and j at once, each in its own canonical order (the same
// bits as two calls). Each sum is a serial chain of additions whose latency bounds the
// finish pass once lists are long (the attraction's ~30 entries); walking the two lists
// side by side keeps two independent chains in flight.
inline void sum_pairs_of2(const NeighborList& l, std::size_t i, std::size_t j, PairSum& ri, PairSum& rj) {
  const std::int32_t* inc = l.inc.data();
  const double* pres = l.pres.data();
  auto ki = static_cast<std::size_t>(l.start[i]), kj = static_cast<std::size_t>(l.start[j]);
  const std::size_t ei = ki + static_cast<std::size_t>(l.count[i]), ej = kj + static_cast<std::size_t>(l.count[j]);
  double ax = 0, ay = 0, at = 0, bx = 0, by = 0, bt = 0;
  for (; ki < ei && kj < ej; ++ki, ++kj) {
    const std::int32_t ci = inc[ki], cj = inc[kj];
    const double si = static_cast<double>(1 - 2 * (ci & 1)), sj = static_cast<double>(1 - 2 * (cj & 1));
    const double* pa = pres + 3 * static_cast<std::size_t>(ci >> 1);
    const double* pb = pres + 3 * static_cast<std::size_t>(cj >> 1);
    ax += si * pa[0];
    bx += sj * pb[0];
    ay += si * pa[1];
    by += sj * pb[1];
    at += pa[2];
    bt += pb[2];
  }
  // The longer list's rest. These two loops repeat sum_pairs_of's body on purpose: one
  // inline helper shared by all three (sums passed by reference, copied to locals) made
  // the finish pass about 10% slower (0.95-0.98 s against 1.05-1.09 s, paper-mono-soft,
  // 4 alternating runs, same hash).
  for (; ki < ei; ++ki) {
    const std::int32_t c = inc[ki];
    const double sg = static_cast<double>(1 - 2 * (c & 1));
    const double* pa = pres + 3 * static_cast<std::size_t>(c >> 1);
    ax += sg * pa[0];
    ay += sg * pa[1];
    at += pa[2];
  }
  for (; kj < ej; ++kj) {
    const std::int32_t c = inc[kj];
    const double sg = static_cast<double>(1 - 2 * (c & 1));
    const double* pb = pres + 3 * static_cast<std::size_t>(c >> 1);
    bx += sg * pb[0];
    by += sg * pb[1];
    bt += pb[2];
  }
  ri = PairSum{ax, ay, at};
  rj = PairSum{bx, by, bt};
}

// Whole pair phase for tests and benchmarks: evaluate all pairs (SIMD or scalar), then
// write every particle's sums into s.fx, s.fy and s.tq.
void evaluate_pair_forces(ParticleStore& s, NeighborList& list, const LawParams& p, const PairKernelKey& key,
                          bool scalar = false);

}  // namespace dempack::kernels
