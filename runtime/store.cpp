#include "runtime/store.hpp"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/partitioner.h>

namespace dempack {

namespace {
template <class V>
void apply(V& v, const std::vector<std::int32_t>& order, std::size_t n) {
  if (v.empty()) return;  // an array that is not in use (fx, fy, tq)
  V out(v.size());
  for (std::size_t k = 0; k < n; ++k) out[k] = v[static_cast<std::size_t>(order[k])];
  for (std::size_t k = n; k < v.size(); ++k) out[k] = v[k];
  v.swap(out);
}
}  // namespace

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

void ParticleStore::refresh_records() {
  if (rec.size() < kRec * (n + 1)) rec.assign(kRec * (n + 1), 0.0);
  // Contiguous ranges, one per thread (a copy: the same for any split).
  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, n + 1, 1024), [&](const auto& range) {
    for (std::size_t i = range.begin(); i < range.end(); ++i) {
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
  }, tbb::static_partitioner());
}

void ParticleStore::permute(const std::vector<std::int32_t>& order) {
  // The arrays are independent: one task each (a copy, the same for any thread count).
  avec<double>* doubles[] = {&x,  &y,  &vx,    &vy,    &theta, &omega, &fx,           &fy,           &tq,           &r,
                             &m,  &inv_m, &inv_I, &x_ref, &y_ref, &wall_delta[0], &wall_delta[1], &wall_delta[2], &wall_delta[3]};
  constexpr std::size_t nd = sizeof(doubles) / sizeof(doubles[0]);
  tbb::parallel_for(std::size_t(0), nd + 1, [&](std::size_t a) {
    if (a < nd)
      apply(*doubles[a], order, n);
    else
      apply(id, order, n);
  });
  for (std::size_t k = 0; k < n; ++k) slot_of_id[static_cast<std::size_t>(id[k])] = static_cast<std::int32_t>(k);
  refresh_records();
}

}  // namespace dempack
