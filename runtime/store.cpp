#include "runtime/store.hpp"

#include "runtime/parts.hpp"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/partitioner.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <iterator>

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

void ParticleStore::permute(const std::vector<std::int32_t>& order, const std::vector<std::size_t>& parts, Spare* spare) {
  avec<double>* doubles[] = {&x,  &y,  &vx,    &vy,    &theta, &omega, &fx,           &fy,           &tq,           &r,
                             &m,  &inv_m, &inv_I, &x_ref, &y_ref, &wall_delta[0], &wall_delta[1], &wall_delta[2], &wall_delta[3]};
  const std::size_t T = arena_threads();
  if (spare && T == 1) {
    // One array at a time through the spare buffer (the ghost and anything past n as
    // they are).
    auto through = [&](auto& v, auto& buf) {
      buf.resize(v.size());
      for (std::size_t k = 0; k < n; ++k) buf[k] = v[static_cast<std::size_t>(order[k])];
      for (std::size_t k = n; k < v.size(); ++k) buf[k] = v[k];
      v.swap(buf);
    };
    for (auto* v : doubles)
      if (!v->empty()) through(*v, spare->d);
    through(id, spare->id);
    for (std::size_t k = 0; k < n; ++k) slot_of_id[static_cast<std::size_t>(id[k])] = static_cast<std::int32_t>(k);
    refresh_records(parts);
    return;
  }
  // Each thread writes the new slots of its range in every array (a copy, the same for
  // any split).
  std::vector<avec<double>> out(std::size(doubles));
  for (std::size_t a = 0; a < out.size(); ++a) out[a].resize(doubles[a]->size());
  std::vector<std::int64_t> id_out(id.size());
  const auto ranges = thread_ranges(parts, n, T);
  for_each_thread(T, [&](std::size_t t) {
    const std::size_t b = ranges[t], e = ranges[t + 1];
    for (std::size_t a = 0; a < out.size(); ++a) {
      const auto& v = *doubles[a];
      if (v.empty()) continue;  // an array that is not in use (fx, fy, tq)
      auto& o = out[a];
      for (std::size_t k = b; k < e; ++k) o[k] = v[static_cast<std::size_t>(order[k])];
    }
    for (std::size_t k = b; k < e; ++k) id_out[k] = id[static_cast<std::size_t>(order[k])];
  });
  for (std::size_t a = 0; a < out.size(); ++a) {
    auto& v = *doubles[a];
    for (std::size_t k = n; k < v.size(); ++k) out[a][k] = v[k];  // the ghost
    v.swap(out[a]);
  }
  for (std::size_t k = n; k < id.size(); ++k) id_out[k] = id[k];
  id.swap(id_out);
  for (std::size_t k = 0; k < n; ++k) slot_of_id[static_cast<std::size_t>(id[k])] = static_cast<std::int32_t>(k);
  refresh_records(parts);
}

}  // namespace dempack
