// Pair-force kernels: one specialized instantiation per set of effects in use.
//
// `select_pair_kernel` maps the scene's runtime effect set to a function pointer once
// per run; inside, the effect flags are template parameters, so an effect that is off
// is not compiled into the loop at all. The instantiations are spread over several
// translation units (pair_kernel_*.cpp) to keep the build parallel and light.
#pragma once

#include <cstddef>

#include "kernels/force_law.hpp"
#include "runtime/neighbor.hpp"
#include "runtime/store.hpp"

namespace dempack::kernels {

// Computes s.fx, s.fy, s.tq (pair contributions only) for slots [begin, end) and
// advances the tangential history in `list`.
using PairKernelFn = void (*)(ParticleStore& s, NeighborList& list, const LawParams& p,
                              std::size_t begin, std::size_t end);

struct PairKernelKey {
  Damping damping = Damping::None;
  bool friction = false, rotation = false, attraction = false;
  bool canonical = false;  // sequential summation in partner-id order (deterministic mode)
};

PairKernelFn select_pair_kernel(const PairKernelKey& key);

// Scalar reference of the same kernel (tests compare the SIMD path against it).
void pair_forces_scalar(ParticleStore& s, NeighborList& list, const LawParams& p,
                        const PairKernelKey& key, std::size_t begin, std::size_t end);

}  // namespace dempack::kernels
