#include "kernels/integrate.hpp"

#include "kernels/integrate_impl.hpp"

namespace dempack::kernels {

namespace detail {
FinishFn select_finish_kernel_split(const FinishKey& key);  // integrate_split.cpp
}

FinishFn select_finish_kernel(const FinishKey& key) {
  return key.split ? detail::select_finish_kernel_split(key) : detail::select_finish_kernel_for<false>(key);
}

}  // namespace dempack::kernels
