// Instantiations of the pair kernel with Damping::Gamma (see pair_kernel_impl.hpp).
#include "kernels/pair_kernel_impl.hpp"

namespace dempack::kernels {
PairKernelFn pair_kernel_gamma(const PairKernelKey& k) { return pair_kernel_for<Damping::Gamma>(k); }
}  // namespace dempack::kernels
