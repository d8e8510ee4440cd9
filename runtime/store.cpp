#include "runtime/store.hpp"

namespace dempack {

namespace {
template <class V>
void apply(V& v, const std::vector<std::int32_t>& order, std::size_t n) {
  V out(v.size());
  for (std::size_t k = 0; k < n; ++k) out[k] = v[static_cast<std::size_t>(order[k])];
  for (std::size_t k = n; k < v.size(); ++k) out[k] = v[k];
  v.swap(out);
}
}  // namespace

void ParticleStore::resize(std::size_t count) {
  n = count;
  const std::size_t s = count + 1;
  for (auto* v : {&x, &y, &vx, &vy, &theta, &omega, &fx, &fy, &tq, &r, &m, &inv_m, &inv_I, &x_ref, &y_ref})
    v->assign(s, 0.0);
  for (auto& w : wall_delta) w.assign(s, 0.0);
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
}

void ParticleStore::permute(const std::vector<std::int32_t>& order) {
  for (auto* v : {&x, &y, &vx, &vy, &theta, &omega, &fx, &fy, &tq, &r, &m, &inv_m, &inv_I, &x_ref, &y_ref})
    apply(*v, order, n);
  for (auto& w : wall_delta) apply(w, order, n);
  apply(id, order, n);
  for (std::size_t k = 0; k < n; ++k) slot_of_id[static_cast<std::size_t>(id[k])] = static_cast<std::int32_t>(k);
}

}  // namespace dempack
