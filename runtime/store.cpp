#include "runtime/store.hpp"

#include "runtime/parts.hpp"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/partitioner.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <bit>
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
  wall_any.assign(s, 0);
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
  if (wall_any.size() < n + 1) wall_any.assign(n + 1, 0);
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
      q[kRecPad] = 0.0;
    }
    // The flags in a loop of their own: one with the records' double stores and these
    // byte stores took 18% longer than the two (perf, BM_NeighborBuild/0).
    for (std::size_t i = ranges[t]; i < ranges[t + 1]; ++i) wall_any[i] = wall_flag(*this, i);
  });
}

void ParticleStore::permute(const std::vector<std::int32_t>& order, const std::vector<std::size_t>& parts) {
  // In place, cycle by cycle (new slot k takes old slot order[k]): no array is allocated
  // or zero-filled (fresh copies of the 19 arrays were 60% of a re-sort's permutation on
  // one thread), and each step of a cycle moves a slot's values in every array at once,
  // so the walk's dependent loads of `order` are shared by all of them. Each slot is
  // written by the thread whose range of `parts` holds it (it then writes the slots it
  // advances, as the steps' phases do): a cycle within one range by that thread, and a
  // cycle that crosses ranges in pieces, each a run of its slots in one range, moved by
  // that range's thread after the first value of every piece has been saved (a piece's
  // last slot takes the next piece's first value). While a bed falls such cycles hold
  // most slots (a 15 ms two-thread paper-mono-soft run from the comparison's state: 3650
  // of 5000 per re-sort), and moved by one thread they were 70% of its re-sorts' time.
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
  // The cycles' first slots, per range; the cycles that cross ranges as their walks
  // (`walk`, cycle c at [cyc[c], cyc[c + 1])) and their pieces (per range: the first
  // index in `walk` of each piece, and its end).
  std::vector<std::vector<std::size_t>> starts(T);
  std::vector<std::uint8_t> seen(n, 0);
  std::vector<std::size_t> walk, cyc{0};
  for (std::size_t k = 0; k < n; ++k) {
    if (seen[k] || static_cast<std::size_t>(order[k]) == k) continue;
    const std::size_t t0 = range_of(k);
    bool inside = true;
    const std::size_t w0 = walk.size();
    std::size_t j = k, len = 0;
    do {
      // A walk longer than n, or off the slots, means `order` is no permutation (a
      // repeated slot): refused rather than walked forever.
      if (++len > n || static_cast<std::size_t>(order[j]) >= n)
        throw std::invalid_argument("ParticleStore::permute: the order is not a permutation of the slots");
      seen[j] = 1;
      inside = inside && range_of(j) == t0;
      if (T > 1) walk.push_back(j);  // one thread: every cycle is within its range
      j = static_cast<std::size_t>(order[j]);
    } while (j != k);
    if (inside) {
      walk.resize(w0);
      starts[t0].push_back(k);
    } else {
      cyc.push_back(walk.size());
    }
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
  // Pieces: maximal runs of a crossing cycle's walk in one range. Piece p covers walk
  // [pb[p], pe[p]); its slots take the values of the slots after them in the walk, and
  // its last slot the saved first value of the next piece of its cycle (`next`).
  std::vector<std::size_t> pb, pe, next;
  std::vector<std::vector<std::size_t>> pieces(T);
  for (std::size_t c = 0; c + 1 < cyc.size(); ++c) {
    const std::size_t p0 = pb.size();
    for (std::size_t w = cyc[c]; w < cyc[c + 1];) {
      const std::size_t t = range_of(walk[w]);
      std::size_t e = w + 1;
      while (e < cyc[c + 1] && range_of(walk[e]) == t) ++e;
      pieces[t].push_back(pb.size());
      pb.push_back(w);
      pe.push_back(e);
      next.push_back(pb.size());
      w = e;
    }
    next.back() = p0;  // the cycle's last piece hands on to its first
  }
  std::vector<double> saved(pb.size() * (na + 1));  // each piece's first values, then its id (as bits)
  for (std::size_t q = 0; q < pb.size(); ++q) {
    const std::size_t k = walk[pb[q]];
    for (std::size_t a = 0; a < na; ++a) saved[q * (na + 1) + a] = arr[a][k];
    saved[q * (na + 1) + na] = std::bit_cast<double>(ids[k]);
  }
  for_each_thread(T, [&](std::size_t t) {
    for (const std::size_t k0 : starts[t]) cycle(k0);
    for (const std::size_t q : pieces[t]) {
      for (std::size_t w = pb[q]; w + 1 < pe[q]; ++w) {
        const std::size_t k = walk[w], src = walk[w + 1];
        for (std::size_t a = 0; a < na; ++a) arr[a][k] = arr[a][src];
        ids[k] = ids[src];
      }
      const std::size_t k = walk[pe[q] - 1];
      const double* v = saved.data() + next[q] * (na + 1);
      for (std::size_t a = 0; a < na; ++a) arr[a][k] = v[a];
      ids[k] = std::bit_cast<std::int64_t>(v[na]);
    }
  });
  for (std::size_t k = 0; k < n; ++k) slot_of_id[static_cast<std::size_t>(id[k])] = static_cast<std::int32_t>(k);
  refresh_records(parts);
}

}  // namespace dempack
