// Instantiations of the pair kernel with Damping::Restitution (see pair_kernel_impl.hpp).
#include "kernels/pair_kernel_impl.hpp"

namespace dempack::kernels {
PairKernelFn pair_kernel_restitution(const PairKernelKey& k) { return pair_kernel_for<Damping::Restitution>(k); }
}  // namespace dempack::kernels
