#include "runtime/neighbor.hpp"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <utility>

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include "kernels/simd.hpp"

namespace dempack {

namespace {

constexpr std::size_t kGrain = 256;

inline double pair_cut(const ListPolicy& p, double rsum) {
  return (p.attraction ? p.cutoff_factor * rsum : rsum) + p.skin;
}

inline std::int32_t padded(std::int32_t c) {
  const auto w = static_cast<std::int32_t>(simd::W);
  return (c + w - 1) / w * w;
}

Grid make_grid(const ParticleStore& s, const ListPolicy& p) {
  Grid g;
  const double cut = max_list_cutoff(p);
  g.nx = std::max(1, static_cast<int>(std::floor(p.width / cut)));
  g.ny = std::max(1, static_cast<int>(std::floor(p.height / cut)));
  g.nx = std::min(g.nx, 1 << 15);
  g.ny = std::min(g.ny, 1 << 15);
  g.cw = p.width / g.nx;
  g.ch = p.height / g.ny;
  const std::size_t ncell = static_cast<std::size_t>(g.nx) * static_cast<std::size_t>(g.ny);
  std::vector<std::int32_t> cell_of(s.n);
  g.cell_start.assign(ncell + 1, 0);
  for (std::size_t i = 0; i < s.n; ++i) {
    cell_of[i] = g.cell_y(s.y[i]) * g.nx + g.cell_x(s.x[i]);
    ++g.cell_start[static_cast<std::size_t>(cell_of[i]) + 1];
  }
  std::partial_sum(g.cell_start.begin(), g.cell_start.end(), g.cell_start.begin());
  g.items.resize(s.n);
  std::vector<std::int32_t> fill(g.cell_start.begin(), g.cell_start.end() - 1);
  for (std::size_t i = 0; i < s.n; ++i) g.items[static_cast<std::size_t>(fill[static_cast<std::size_t>(cell_of[i])]++)] = static_cast<std::int32_t>(i);
  return g;
}

// Calls f(j) for every candidate partner slot j != i in the 3x3 block of cells around i.
template <class F>
inline void for_candidates(const Grid& g, const ParticleStore& s, std::size_t i, F&& f) {
  const int cx = g.cell_x(s.x[i]), cy = g.cell_y(s.y[i]);
  for (int yy = std::max(0, cy - 1); yy <= std::min(g.ny - 1, cy + 1); ++yy) {
    for (int xx = std::max(0, cx - 1); xx <= std::min(g.nx - 1, cx + 1); ++xx) {
      const auto c = static_cast<std::size_t>(yy * g.nx + xx);
      for (std::int32_t k = g.cell_start[c]; k < g.cell_start[c + 1]; ++k) {
        const std::int32_t j = g.items[static_cast<std::size_t>(k)];
        if (static_cast<std::size_t>(j) != i) f(j);
      }
    }
  }
}

inline bool listed(const ParticleStore& s, const ListPolicy& p, std::size_t i, std::size_t j) {
  const double dx = s.x[j] - s.x[i], dy = s.y[j] - s.y[i];
  const double c = pair_cut(p, s.r[i] + s.r[j]);
  return dx * dx + dy * dy < c * c;
}

// History of the old list, regrouped by particle id: for id a, entries
// [off[a], off[a+1]) of (partner id, delta), ascending partner id.
struct IdHistory {
  std::vector<std::int32_t> off;
  std::vector<std::pair<std::int64_t, double>> items;
};

IdHistory collect_history(const ParticleStore& s, const NeighborList& list) {
  IdHistory h;
  h.off.assign(s.n + 1, 0);
  if (list.count.size() != s.n) return h;
  for (std::size_t i = 0; i < s.n; ++i) {
    std::int32_t c = 0;
    for (std::int32_t k = list.start[i]; k < list.start[i] + list.count[i]; ++k)
      if (list.delta[static_cast<std::size_t>(k)] != 0.0) ++c;
    h.off[static_cast<std::size_t>(s.id[i]) + 1] = c;
  }
  std::partial_sum(h.off.begin(), h.off.end(), h.off.begin());
  h.items.resize(static_cast<std::size_t>(h.off.back()));
  for (std::size_t i = 0; i < s.n; ++i) {
    auto w = static_cast<std::size_t>(h.off[static_cast<std::size_t>(s.id[i])]);
    for (std::int32_t k = list.start[i]; k < list.start[i] + list.count[i]; ++k) {
      const double d = list.delta[static_cast<std::size_t>(k)];
      if (d != 0.0) h.items[w++] = {s.id[static_cast<std::size_t>(list.j[static_cast<std::size_t>(k)])], d};
    }
  }
  return h;
}

}  // namespace

int Grid::cell_x(double x) const {
  const double c = std::floor(x / cw);
  if (!(c > 0)) return 0;  // also catches NaN
  return c >= nx ? nx - 1 : static_cast<int>(c);
}
int Grid::cell_y(double y) const {
  const double c = std::floor(y / ch);
  if (!(c > 0)) return 0;
  return c >= ny ? ny - 1 : static_cast<int>(c);
}

double max_list_cutoff(const ListPolicy& p) { return pair_cut(p, 2.0 * p.r_max); }

std::uint32_t morton_key(int cx, int cy) {
  auto spread = [](std::uint32_t v) {
    v &= 0xFFFF;
    v = (v | (v << 8)) & 0x00FF00FF;
    v = (v | (v << 4)) & 0x0F0F0F0F;
    v = (v | (v << 2)) & 0x33333333;
    v = (v | (v << 1)) & 0x55555555;
    return v;
  };
  return spread(static_cast<std::uint32_t>(cx)) | (spread(static_cast<std::uint32_t>(cy)) << 1);
}

std::vector<std::int32_t> morton_order(const ParticleStore& s, const ListPolicy& p) {
  const Grid g = make_grid(s, p);
  std::vector<std::pair<std::uint64_t, std::int32_t>> keyed(s.n);
  for (std::size_t i = 0; i < s.n; ++i) {
    const std::uint64_t key = morton_key(g.cell_x(s.x[i]), g.cell_y(s.y[i]));
    keyed[i] = {(key << 32) | static_cast<std::uint64_t>(s.id[i]), static_cast<std::int32_t>(i)};
  }
  // Keys are unique (id in the low half), so the order is total and the sort deterministic.
  std::sort(keyed.begin(), keyed.end());
  std::vector<std::int32_t> order(s.n);
  for (std::size_t k = 0; k < s.n; ++k) order[k] = keyed[k].second;
  return order;
}

void rebuild_neighbors(ParticleStore& s, NeighborList& list, const ListPolicy& p, bool resort) {
  const IdHistory hist = collect_history(s, list);
  if (resort) s.permute(morton_order(s, p));

  const Grid g = make_grid(s, p);
  const std::size_t n = s.n;
  list.count.assign(n, 0);
  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, n, kGrain), [&](const auto& rg) {
    for (std::size_t i = rg.begin(); i != rg.end(); ++i) {
      std::int32_t c = 0;
      for_candidates(g, s, i, [&](std::int32_t j) { c += listed(s, p, i, static_cast<std::size_t>(j)); });
      list.count[i] = c;
    }
  });
  list.start.assign(n + 1, 0);
  for (std::size_t i = 0; i < n; ++i) list.start[i + 1] = list.start[i] + padded(list.count[i]);
  const auto total = static_cast<std::size_t>(list.start[n]);
  list.j.assign(total, static_cast<std::int32_t>(n));
  list.delta.assign(total, 0.0);

  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, n, kGrain), [&](const auto& rg) {
    std::vector<std::pair<std::int64_t, std::int32_t>> tmp;
    for (std::size_t i = rg.begin(); i != rg.end(); ++i) {
      tmp.clear();
      for_candidates(g, s, i, [&](std::int32_t j) {
        if (listed(s, p, i, static_cast<std::size_t>(j))) tmp.emplace_back(s.id[static_cast<std::size_t>(j)], j);
      });
      std::sort(tmp.begin(), tmp.end());
      const auto b = static_cast<std::size_t>(list.start[i]);
      // Carry history: both sequences are sorted by partner id.
      const auto a = static_cast<std::size_t>(s.id[i]);
      auto h = static_cast<std::size_t>(hist.off[a]);
      const auto he = static_cast<std::size_t>(hist.off[a + 1]);
      for (std::size_t k = 0; k < tmp.size(); ++k) {
        list.j[b + k] = tmp[k].second;
        while (h < he && hist.items[h].first < tmp[k].first) ++h;
        if (h < he && hist.items[h].first == tmp[k].first) list.delta[b + k] = hist.items[h].second;
      }
    }
  });
  // A pair with history that dropped out of the list had separated (its delta would be
  // reset at the next evaluation anyway), so nothing is lost.
  std::copy(s.x.begin(), s.x.end(), s.x_ref.begin());
  std::copy(s.y.begin(), s.y.end(), s.y_ref.begin());
  ++list.builds;
}

std::vector<std::vector<std::int32_t>> brute_force_neighbors(const ParticleStore& s, const ListPolicy& p) {
  std::vector<std::vector<std::int32_t>> out(s.n);
  for (std::size_t i = 0; i < s.n; ++i) {
    for (std::size_t j = 0; j < s.n; ++j)
      if (j != i && listed(s, p, i, j)) out[i].push_back(static_cast<std::int32_t>(j));
    std::sort(out[i].begin(), out[i].end(), [&](std::int32_t a, std::int32_t b) { return s.id[static_cast<std::size_t>(a)] < s.id[static_cast<std::size_t>(b)]; });
  }
  return out;
}

}  // namespace dempack
