// The finish pass for split pair lists (kernels/integrate_impl.hpp), in a unit of its own.
#include "kernels/integrate_impl.hpp"

namespace dempack::kernels::detail {

FinishFn select_finish_kernel_split(const FinishKey& key) { return select_finish_kernel_for<true>(key); }

}  // namespace dempack::kernels::detail
