#include "runtime/store.hpp"

#include "runtime/parts.hpp"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/partitioner.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <cstdint>
#include <iterator>
#include <stdexcept>
#include <string>

namespace dempack {


void ParticleStore::resize(std::size_t count) {
  n = count;
  const std::size_t s = count + 1;
  for (auto* v : {&x, &y, &vx, &vy, &theta, &omega, &r, &m, &inv_m, &inv_I, &x_ref, &y_ref}) v->assign(s, 0.0);
  for (auto* v : {&fx, &fy, &tq}) v->clear();
  for (auto& w : wall_delta) w.assign(s, 0.0);
  rec.assign(kRec * s, 0.0);
  id.assign(s, -1);
  slot_of_id.assign(count, 0);
  for (std::size_t i = 0; i < count; ++i) {
    id[i] = static_cast<std::int64_t>(i);
    slot_of_id[i] = static_cast<std::int32_t>(i);
  }
  set_ghost();
}

void ParticleStore::set_ghost() {
  // Far away (1 km) and of zero size: every distance to it exceeds any cutoff, and
  // its contribution through a padded lane is exactly zero.
  x[n] = 1e3;
  y[n] = 1e3;
  vx[n] = vy[n] = theta[n] = omega[n] = 0.0;
  r[n] = 0.0;
  m[n] = 1.0;
  inv_m[n] = inv_I[n] = 0.0;
  id[n] = -1;
  refresh_records();
}

void ParticleStore::refresh_records(const std::vector<std::size_t>& parts) {
  if (rec.size() < kRec * (n + 1)) rec.assign(kRec * (n + 1), 0.0);
  const std::size_t T = arena_threads();
  auto ranges = thread_ranges(parts, n, T);
  ranges.back() = n + 1;  // the ghost with the last range
  for_each_thread(T, [&](std::size_t t) {
    for (std::size_t i = ranges[t]; i < ranges[t + 1]; ++i) {
      double* q = rec.data() + kRec * i;
      q[kRecX] = x[i];
      q[kRecY] = y[i];
      q[kRecVx] = vx[i];
      q[kRecVy] = vy[i];
      q[kRecR] = r[i];
      q[kRecOmega] = omega[i];
      q[kRecM] = m[i];
      q[kRecWall] = wall_flag(*this, i);
    }
  });
}

void ParticleStore::permute(const std::vector<std::int32_t>& order, const std::vector<std::size_t>& parts) {
  // In place, cycle by cycle (new slot k takes old slot order[k]): no array is allocated
  // or zero-filled (fresh copies of the 19 arrays were 60% of a re-sort's permutation on
  // one thread), and each step of a cycle moves a slot's values in every array at once,
  // so the walk's dependent loads of `order` are shared by all of them. A cycle within
  // one thread's range of `parts` is moved by that thread (it then writes the slots it
  // advances, as the steps' phases do); those that cross ranges (few, but they can be long:
  // 214 in the 62 re-sorts of a 6 ms two-thread paper-mono-soft run) afterwards by this one.
  avec<double>* doubles[] = {&x,  &y,  &vx,    &vy,    &theta, &omega, &fx,           &fy,           &tq,           &r,
                             &m,  &inv_m, &inv_I, &x_ref, &y_ref, &wall_delta[0], &wall_delta[1], &wall_delta[2], &wall_delta[3]};
  constexpr std::size_t kMax = std::size(doubles);
  double* arr[kMax];
  std::size_t na = 0;
  for (auto* v : doubles)
    if (!v->empty()) arr[na++] = v->data();  // fx, fy, tq may be unused (empty)
  std::int64_t* ids = id.data();
  if (order.size() != n) throw std::invalid_argument("ParticleStore::permute: the order has " + std::to_string(order.size()) + " slots for " + std::to_string(n) + " particles");
  const std::size_t T = arena_threads();
  const auto ranges = thread_ranges(parts, n, T);
  auto range_of = [&](std::size_t k) {
    std::size_t t = 0;
    while (t + 1 < T && k >= ranges[t + 1]) ++t;
    return t;
  };
  // The cycles' first slots, per range (index T: the cycles that cross ranges).
  std::vector<std::vector<std::size_t>> starts(T + 1);
  std::vector<std::uint8_t> seen(n, 0);
  for (std::size_t k = 0; k < n; ++k) {
    if (seen[k] || static_cast<std::size_t>(order[k]) == k) continue;
    const std::size_t t0 = range_of(k);
    bool inside = true;
    std::size_t j = k, len = 0;
    do {
      // A walk longer than n, or off the slots, means `order` is no permutation (a
      // repeated slot): refused rather than walked forever.
      if (++len > n || static_cast<std::size_t>(order[j]) >= n)
        throw std::invalid_argument("ParticleStore::permute: the order is not a permutation of the slots");
      seen[j] = 1;
      inside = inside && range_of(j) == t0;
      j = static_cast<std::size_t>(order[j]);
    } while (j != k);
    starts[inside ? t0 : T].push_back(k);
  }
  auto cycle = [&](std::size_t k0) {
    double first[kMax];
    for (std::size_t a = 0; a < na; ++a) first[a] = arr[a][k0];
    const std::int64_t first_id = ids[k0];
    std::size_t k = k0;
    for (;;) {
      const auto src = static_cast<std::size_t>(order[k]);
      if (src == k0) break;
      for (std::size_t a = 0; a < na; ++a) arr[a][k] = arr[a][src];
      ids[k] = ids[src];
      k = src;
    }
    for (std::size_t a = 0; a < na; ++a) arr[a][k] = first[a];
    ids[k] = first_id;
  };
  for_each_thread(T, [&](std::size_t t) {
    for (const std::size_t k0 : starts[t]) cycle(k0);
  });
  for (const std::size_t k0 : starts[T]) cycle(k0);
  for (std::size_t k = 0; k < n; ++k) slot_of_id[static_cast<std::size_t>(id[k])] = static_cast<std::int32_t>(k);
  refresh_records(parts);
}

}  // namespace dempack
