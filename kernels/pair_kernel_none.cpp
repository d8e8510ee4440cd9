// Instantiations of the pair kernel with Damping::None (see pair_kernel_impl.hpp).
#include "kernels/pair_kernel_impl.hpp"

namespace dempack::kernels {
PairKernelFn pair_kernel_none(const PairKernelKey& k) { return pair_kernel_for<Damping::None>(k); }
}  // namespace dempack::kernels
