// Work split by the engine's thread partition: one contiguous range of particle slots
// per thread (Simulation::update_parts), the same thread for the same range in every
// loop. A thread then writes, and later reads, the data of the particles it advances,
// so no cache line moves between the cores between phases (on a VM whose two vCPUs sit
// on two core complexes such a line costs about 200 ns: docs/performance.md). Which
// thread runs which range never changes a result.
#pragma once

#include <algorithm>
#include <cstddef>
#include <vector>

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/partitioner.h>
#include <tbb/task_arena.h>

namespace dempack {

// The calling arena's thread count.
inline std::size_t arena_threads() { return static_cast<std::size_t>(std::max(1, tbb::this_task_arena::max_concurrency())); }

// T + 1 cuts of [0, n): `parts` where it is such a partition, else an even split.
inline std::vector<std::size_t> thread_ranges(const std::vector<std::size_t>& parts, std::size_t n, std::size_t T) {
  if (parts.size() == T + 1 && parts.front() == 0 && parts.back() == n) return parts;
  std::vector<std::size_t> even(T + 1);
  for (std::size_t t = 0; t <= T; ++t) even[t] = n * t / T;
  return even;
}

// body(t) for t in [0, T), in the calling arena. The static partitioner maps index t to
// arena slot t in every such loop; one thread: a plain call.
template <class F>
void for_each_thread(std::size_t T, F&& body) {
  if (T == 1) {
    body(std::size_t(0));
    return;
  }
  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, T, 1), [&](const tbb::blocked_range<std::size_t>& r) {
    for (std::size_t t = r.begin(); t < r.end(); ++t) body(t);
  }, tbb::static_partitioner());
}

}  // namespace dempack
