#include "runtime/neighbor.hpp"

#include <algorithm>
#include <cstdlib>
#include <bit>
#include <chrono>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <numeric>
#include <utility>

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/partitioner.h>
#include <tbb/task_arena.h>

#include "kernels/simd.hpp"
#include "runtime/parts.hpp"

#if defined(__AVX512F__)
#include <immintrin.h>
#endif

namespace dempack {

namespace {

constexpr std::size_t kBlock = 64;  // particles per build block (fixed: the result never depends on it); small, so
                                    // that the threads' shares follow the engine's ranges closely
constexpr int kMaxClasses = 8;

inline double pair_cut(const ListPolicy& p, double rsum) {
  return (p.attraction ? p.cutoff_factor * rsum : rsum) + p.skin;
}


// One size class: its particles binned in a grid covering their bounding box.
struct ClassGrid {
  double rmax = 0;
  double c = 1, x0 = 0, y0 = 0;
  // 1 / c. Cells are assigned and searched with the same multiplication (x - x0) * inv_c,
  // a monotone function of x, so a search range [lo, hi] maps to exactly the cells that
  // can hold an item in it; a division per bound was most of the candidate scan's cost.
  double inv_c = 1;
  bool clip = false;  // clip each searched row to the reach circle (see make_search)
  int nx = 1, ny = 1;
  std::vector<std::int32_t> cell_start;  // nx*ny + 1
  std::vector<std::int32_t> fill;        // build scratch: each cell's next free item
  std::vector<std::int32_t> items;       // build scratch: the slots, grouped by cell, ascending slot in a cell
  // The items' positions and radii, contiguous per cell, and their (id, slot) as the
  // candidate buffer stores them (std::pair<int32, int32>: the id in the low half), so
  // that a listed candidate is copied whole (ids are below 2^31: see rebuild_neighbors).
  std::vector<double> ix, iy, ir;
  std::vector<std::uint64_t> ikey;
};

static_assert(sizeof(std::pair<std::int32_t, std::int32_t>) == 8, "a candidate is stored as one 64-bit key");
// A split list's far candidates (ListPolicy::split_far) carry a flag in the slot's sign
// bit (slots are below 2^31) from the scan through the sort to the fill: the scan has
// the distance at hand, and the sort by id is blind to the slot half.
constexpr std::int32_t kSlotMask = 0x7FFFFFFF;
constexpr std::uint64_t kFarBit = std::uint64_t{1} << 63;  // of the 64-bit candidate
inline std::int32_t slot_of(std::int32_t second) { return second & kSlotMask; }
inline bool is_far(std::int32_t second) { return second < 0; }
// The far pairs' bound beyond R_i + R_j: the skin and a margin (collect_partners).
inline double far_skin(const ListPolicy& p) { return p.skin + 2e-9 * p.r_max; }
inline std::uint64_t candidate_key(std::int32_t id, std::int32_t slot) {
  return static_cast<std::uint32_t>(id) | (static_cast<std::uint64_t>(static_cast<std::uint32_t>(slot)) << 32);
}

struct Search {
  int nclasses = 1;
  double rmin = 0;
  std::vector<ClassGrid> grids;
  std::vector<std::int32_t> cls, cell_of;  // per particle: its class and cell (build scratch)
};

// The smallest and largest radius, and (`box`) the bounding box of the finite
// positions, over v[0, n). Eight independent lanes: as one chain of dependent min and
// max (std::min on doubles does not vectorize) the radius range alone was a third of
// make_search. Min and max are exact, so the lanes give the same values.
struct Range {
  double rmin = 0, rmax = 0;
  double x0 = 1e300, x1 = -1e300, y0 = 1e300, y1 = -1e300;
};
Range ranges(const ParticleStore& s, bool box) {
  Range out;
  const std::size_t n = s.n;
  if (n == 0) return out;
  const double *r = s.r.data(), *x = s.x.data(), *y = s.y.data();
  double lo[8], hi[8], ax0[8], ax1[8], ay0[8], ay1[8];
  for (int l = 0; l < 8; ++l) {
    lo[l] = hi[l] = r[0];
    ax0[l] = ay0[l] = 1e300;
    ax1[l] = ay1[l] = -1e300;
  }
  std::size_t i = 0;
  for (; i + 8 <= n; i += 8)
    for (int l = 0; l < 8; ++l) {
      const double v = r[i + l];
      lo[l] = v < lo[l] ? v : lo[l];
      hi[l] = v > hi[l] ? v : hi[l];
    }
  for (; i < n; ++i) {
    lo[0] = r[i] < lo[0] ? r[i] : lo[0];
    hi[0] = r[i] > hi[0] ? r[i] : hi[0];
  }
  if (box) {
    // Non-finite positions are left out (the engine's guard catches them): for them the
    // comparisons are false, and an infinity is masked by its finite partner test.
    auto take = [&](int l, double xv, double yv) __attribute__((always_inline)) {
      const bool ok = std::isfinite(xv) && std::isfinite(yv);
      ax0[l] = ok && xv < ax0[l] ? xv : ax0[l];
      ax1[l] = ok && xv > ax1[l] ? xv : ax1[l];
      ay0[l] = ok && yv < ay0[l] ? yv : ay0[l];
      ay1[l] = ok && yv > ay1[l] ? yv : ay1[l];
    };
    std::size_t k = 0;
    for (; k + 8 <= n; k += 8)
      for (int l = 0; l < 8; ++l) take(l, x[k + l], y[k + l]);
    for (; k < n; ++k) take(0, x[k], y[k]);
  }
  out.rmin = lo[0];
  out.rmax = hi[0];
  for (int l = 0; l < 8; ++l) {
    out.rmin = std::min(out.rmin, lo[l]);
    out.rmax = std::max(out.rmax, hi[l]);
    out.x0 = std::min(out.x0, ax0[l]);
    out.x1 = std::max(out.x1, ax1[l]);
    out.y0 = std::min(out.y0, ay0[l]);
    out.y1 = std::max(out.y1, ay1[l]);
  }
  return out;
}

// Builds the search grids into `se`. Every pass is a loop without a dependence between
// particles, except the two over the cells' counts.
// Which class and which cell a particle is binned in never changes the list: the scan
// tests every candidate's distance, and each class's reach uses that class's largest
// radius.
void make_search(const ParticleStore& s, const ListPolicy& p, Search& se) {
  const std::size_t n = s.n;
  // One pass for the radii's range and the finite positions' bounding box; every class
  // grid covers that box (the classes are mixed throughout a bed).
  const Range rg = ranges(s, true);
  const double rmin = rg.rmin, rmax = rg.rmax;
  se.rmin = rmin;
  se.nclasses = rmin > 0 ? std::min(kMaxClasses, 1 + static_cast<int>(std::floor(std::log2(rmax / rmin)))) : 1;
  const auto ncl = static_cast<std::size_t>(se.nclasses);
  se.grids.resize(ncl);
  auto& cls = se.cls;
  auto& cell_of = se.cell_of;
  cls.resize(n);
  cell_of.resize(n);
  const double* const r = s.r.data();
  std::int32_t* const cl = cls.data();
  if (ncl == 1) {
    se.grids[0].rmax = rmax;
    std::fill(cls.begin(), cls.end(), 0);
  } else {
    // Class k holds radii in [2^k, 2^(k+1)) rmin, the last one all above: the binary
    // exponent of R / rmin (exact, no logarithm), then each class's largest radius by
    // lanes (max is exact, so their order does not matter).
    const double inv = 1.0 / rmin;
    const auto top = static_cast<std::int32_t>(ncl - 1);
    double hi[kMaxClasses] = {};
    std::size_t i = 0;
#if defined(__AVX512F__)
    __m512d vhi[kMaxClasses];
    for (std::size_t k = 0; k < ncl; ++k) vhi[k] = _mm512_setzero_pd();
    const __m512d vinv = _mm512_set1_pd(inv), vtop = _mm512_set1_pd(static_cast<double>(top));
    for (; i + 8 <= n; i += 8) {
      const __m512d rv = _mm512_loadu_pd(r + i);
      // floor(log2(q)) for q >= 1 (the exponent, exact), clamped to [0, top]
      const __m512d e = _mm512_min_pd(_mm512_max_pd(_mm512_getexp_pd(_mm512_mul_pd(rv, vinv)), _mm512_setzero_pd()), vtop);
      _mm256_storeu_si256(reinterpret_cast<__m256i*>(cl + i), _mm512_cvttpd_epi32(e));
      for (std::size_t k = 0; k < ncl; ++k) {
        const __mmask8 m = _mm512_cmp_pd_mask(e, _mm512_set1_pd(static_cast<double>(k)), _CMP_EQ_OQ);
        vhi[k] = _mm512_mask_max_pd(vhi[k], m, vhi[k], rv);
      }
    }
    for (std::size_t k = 0; k < ncl; ++k) {
      alignas(64) double lanes[8];
      _mm512_store_pd(lanes, vhi[k]);
      for (double v : lanes) hi[k] = std::max(hi[k], v);
    }
#endif
    for (; i < n; ++i) {
      const double q = r[i] * inv;
      const int e = q >= 1.0 ? std::ilogb(q) : 0;
      const std::int32_t k = std::min(top, static_cast<std::int32_t>(e));
      cl[i] = k;
      hi[k] = std::max(hi[k], r[i]);
    }
    for (std::size_t k = 0; k < ncl; ++k) se.grids[k].rmax = hi[k];
  }
  const bool empty = !(rg.x0 <= rg.x1) || !(rg.y0 <= rg.y1);
  for (std::size_t k = 0; k < ncl; ++k) {
    auto& g = se.grids[k];
    if (g.rmax == 0 || empty) {
      g.nx = g.ny = 1;
      g.cell_start.assign(2, 0);
      continue;
    }
    // Contacts only: one cell per largest same-class cut, so that a query spans about 3
    // rows of 3 cells and scans whole rows; the per-row set-up of finer cells cost more
    // than the candidates they save. With the attraction the reach is 3x longer and a
    // whole 3 x 3 block would scan about 3x the reach circle's area, so cells are half the
    // cut and each row is clipped to the circle (docs/performance.md).
    g.clip = p.attraction;
    g.c = (g.clip ? 0.5 : 1.0) * pair_cut(p, 2.0 * g.rmax);
    g.x0 = rg.x0;
    g.y0 = rg.y0;
    // Never more cells than about 4 per particle of the whole store (guards against a stray particle).
    const double max_cells = 4.0 * static_cast<double>(n) + 16.0;
    while (((rg.x1 - rg.x0) / g.c + 1) * ((rg.y1 - rg.y0) / g.c + 1) > max_cells) g.c *= 2;
    g.inv_c = 1.0 / g.c;
    g.nx = static_cast<int>((rg.x1 - rg.x0) * g.inv_c) + 1;
    g.ny = static_cast<int>((rg.y1 - rg.y0) * g.inv_c) + 1;
    g.cell_start.assign(static_cast<std::size_t>(g.nx) * static_cast<std::size_t>(g.ny) + 1, 0);
  }
  // Each particle's cell in its class's grid (-1: a non-finite position, which the
  // engine's guard reports), then the cells' counts.
  {
    const double *x = s.x.data(), *y = s.y.data();
    std::int32_t* const co = cell_of.data();
    if (ncl == 1) {
      const ClassGrid& g = se.grids[0];
      const double x0 = g.x0, y0 = g.y0, ic = g.inv_c;
      const int nxm = g.nx - 1, nym = g.ny - 1, nx = g.nx;
      for (std::size_t i = 0; i < n; ++i) {
        const bool ok = std::isfinite(x[i]) && std::isfinite(y[i]);
        const double fx = ok ? (x[i] - x0) * ic : 0.0, fy = ok ? (y[i] - y0) * ic : 0.0;
        const int cx = std::min(nxm, static_cast<int>(fx)), cy = std::min(nym, static_cast<int>(fy));
        co[i] = ok ? cy * nx + cx : -1;
      }
    } else {
      for (std::size_t i = 0; i < n; ++i) {
        const ClassGrid& g = se.grids[static_cast<std::size_t>(cl[i])];
        const bool ok = std::isfinite(x[i]) && std::isfinite(y[i]);
        const double fx = ok ? (x[i] - g.x0) * g.inv_c : 0.0, fy = ok ? (y[i] - g.y0) * g.inv_c : 0.0;
        const int cx = std::min(g.nx - 1, static_cast<int>(fx)), cy = std::min(g.ny - 1, static_cast<int>(fy));
        co[i] = ok ? cy * g.nx + cx : -1;
      }
    }
    for (std::size_t i = 0; i < n; ++i)
      if (co[i] >= 0) ++se.grids[static_cast<std::size_t>(cl[i])].cell_start[static_cast<std::size_t>(co[i]) + 1];
  }
  for (auto& g : se.grids) {
    std::partial_sum(g.cell_start.begin(), g.cell_start.end(), g.cell_start.begin());
    // The cells' fill positions, for the scatter of the slots into their cells.
    g.fill.assign(g.cell_start.begin(), g.cell_start.end() - 1);
    g.items.resize(static_cast<std::size_t>(g.cell_start.back()));
  }
  for (std::size_t i = 0; i < n; ++i) {
    if (cell_of[i] < 0) continue;
    auto& g = se.grids[static_cast<std::size_t>(cls[i])];
    g.items[static_cast<std::size_t>(g.fill[static_cast<std::size_t>(cell_of[i])]++)] = static_cast<std::int32_t>(i);
  }
  // The items' positions, radii and keys, contiguous per cell (read in the items' order).
  for (auto& g : se.grids) {
    const std::size_t m = g.items.size();
    g.ix.resize(m);
    g.iy.resize(m);
    g.ir.resize(m);
    g.ikey.resize(m);
    for (std::size_t k = 0; k < m; ++k) {
      const auto j = static_cast<std::size_t>(g.items[k]);
      g.ix[k] = s.x[j];
      g.iy[k] = s.y[j];
      g.ir[k] = s.r[j];
      g.ikey[k] = candidate_key(static_cast<std::int32_t>(s.id[j]), g.items[k]);
    }
  }
}

// Appends (partner id, slot) of every listed partner j != i, from every class within i's
// reach of that class. The test runs on the grid's contiguous copies with a branchless
// append, so scanning a cell costs a few loads per candidate and no mispredicted branch.
//
// `out` is a buffer that only grows; `used` is its logical size. A row's candidates are
// written in place and the buffer is never shrunk, so no append zero-fills memory that the
// next row overwrites (that fill was a tenth of the scan).
// Split: flag the far candidates (a template parameter: as a run-time test inside the
// scan's loop it cost the attraction's candidate pass a third more).
// Split: flag the candidates beyond R_i + R_j + flag_pad (the far pairs: far_skin; or, for
// a contact list with a loose part, ListPolicy::loose_gap).
template <bool Split>
inline void collect_partners(const Search& se, const ParticleStore& s, const ListPolicy& p, std::size_t i,
                             std::vector<std::pair<std::int32_t, std::int32_t>>& out, std::size_t& used,
                             double flag_pad) {
  const double xi = s.x[i], yi = s.y[i], ri = s.r[i];
  const auto me = static_cast<std::int32_t>(s.id[i]);
  const double f = p.attraction ? p.cutoff_factor : 1.0;
  // Split lists: far where d^2 > (R_i + R_j + skin')^2, skin' = skin + 2e-9 R_max: the
  // same operations whichever side scans the pair (so both find the same), and a margin
  // far above the rounding of the distance and of the rebuild rule's bounds.
  const double skin_far = flag_pad;
  for (const ClassGrid& g : se.grids) {
    if (g.ikey.empty()) continue;
    const double reach = pair_cut(p, ri + g.rmax);
    const double reach2 = reach * reach;
    const int cx0 = std::max(0, static_cast<int>(std::floor((xi - reach - g.x0) * g.inv_c)));
    const int cx1 = std::min(g.nx - 1, static_cast<int>(std::floor((xi + reach - g.x0) * g.inv_c)));
    const int cy0 = std::max(0, static_cast<int>(std::floor((yi - reach - g.y0) * g.inv_c)));
    const int cy1 = std::min(g.ny - 1, static_cast<int>(std::floor((yi + reach - g.y0) * g.inv_c)));
    if (cx0 > cx1) continue;  // the reach misses this grid's box (rows are checked by the loop)
    for (int cy = cy0; cy <= cy1; ++cy) {
      const double ylo = g.y0 + cy * g.c, yhi = ylo + g.c;
      const double dyc = std::max({0.0, ylo - yi, yi - yhi});
      if (dyc * dyc > reach2) continue;
      // The row's cells [a, b] form one contiguous range of items: the whole [cx0, cx1]
      // for full-cut cells (about 3 cells), else the cells overlapping [xi - hw, xi + hw].
      // hw is inflated by a rounding margin, so no cell that can hold a listed partner is
      // ever left out.
      int a = cx0, b = cx1;
      if (g.clip) {
        const double hw = std::sqrt(reach2 - dyc * dyc) * (1.0 + 1e-12) + 1e-18;
        a = std::max(cx0, static_cast<int>(std::floor((xi - hw - g.x0) * g.inv_c)));
        b = std::min(cx1, static_cast<int>(std::floor((xi + hw - g.x0) * g.inv_c)));
        if (a > b) continue;
      }
      const auto k0 = static_cast<std::size_t>(g.cell_start[static_cast<std::size_t>(cy * g.nx + a)]);
      const auto k1 = static_cast<std::size_t>(g.cell_start[static_cast<std::size_t>(cy * g.nx + b) + 1]);
      // Room for the row's candidates plus one vector's overhang (the SIMD path stores
      // whole vectors).
      if (out.size() < used + (k1 - k0) + 8) {
        // Grown by 1.5x (reserve first: resize alone would double the capacity), so that
        // the 64-particle blocks keep little slack.
        const std::size_t want = std::max(out.size() + out.size() / 2, used + (k1 - k0) + 64);
        out.reserve(want);
        out.resize(want);
      }
      auto* dst = out.data();
      std::size_t w = used;
#if defined(__AVX512F__)
      // Eight candidates per vector, the row's tail masked: the same operations as the
      // scalar test below (so the same decisions), and the listed keys compressed into
      // place, one store per vector.
      const __m512d vxi = _mm512_set1_pd(xi), vyi = _mm512_set1_pd(yi), vri = _mm512_set1_pd(ri);
      const __m512d vf = _mm512_set1_pd(f), vskin = _mm512_set1_pd(p.skin), vskin_far = _mm512_set1_pd(skin_far);
      const __m512i vme = _mm512_set1_epi64(static_cast<std::int64_t>(static_cast<std::uint32_t>(me)));
      const __m512i low = _mm512_set1_epi64(0xFFFFFFFFll);
      const __m512i vfar = _mm512_set1_epi64(static_cast<long long>(kFarBit));
      for (std::size_t k = k0; k < k1; k += 8) {
        const std::size_t left = k1 - k;
        const __mmask8 m = left >= 8 ? static_cast<__mmask8>(0xFF) : static_cast<__mmask8>((1u << left) - 1u);
        const __m512d dx = _mm512_sub_pd(_mm512_maskz_loadu_pd(m, g.ix.data() + k), vxi);
        const __m512d dy = _mm512_sub_pd(_mm512_maskz_loadu_pd(m, g.iy.data() + k), vyi);
        const __m512d rsum = _mm512_add_pd(vri, _mm512_maskz_loadu_pd(m, g.ir.data() + k));
        const __m512d c = _mm512_add_pd(_mm512_mul_pd(vf, rsum), vskin);
        const __m512d d2 = _mm512_add_pd(_mm512_mul_pd(dx, dx), _mm512_mul_pd(dy, dy));
        __m512i keys = _mm512_maskz_loadu_epi64(m, g.ikey.data() + k);
        __mmask8 keep = _mm512_mask_cmp_pd_mask(m, d2, _mm512_mul_pd(c, c), _CMP_LT_OQ);
        keep = _mm512_mask_cmpneq_epi64_mask(keep, _mm512_and_si512(keys, low), vme);
        if constexpr (Split) {
          const __m512d cn = _mm512_add_pd(rsum, vskin_far);
          const __mmask8 far = _mm512_mask_cmp_pd_mask(keep, d2, _mm512_mul_pd(cn, cn), _CMP_GT_OQ);
          keys = _mm512_mask_or_epi64(keys, far, keys, vfar);
        }
        _mm512_storeu_si512(static_cast<void*>(dst + w), _mm512_maskz_compress_epi64(keep, keys));
        w += static_cast<std::size_t>(__builtin_popcount(static_cast<unsigned>(keep)));
      }
#else
      for (std::size_t k = k0; k < k1; ++k) {
        const double dx = g.ix[k] - xi, dy = g.iy[k] - yi;
        const double rsum = ri + g.ir[k];
        const double c = f * rsum + p.skin;
        const double d2 = dx * dx + dy * dy;
        const std::uint64_t key = g.ikey[k];
        const auto id = static_cast<std::int32_t>(static_cast<std::uint32_t>(key));
        const double cn = rsum + skin_far;
        const std::uint32_t far = Split && d2 > cn * cn ? 0x80000000u : 0u;
        dst[w] = {id, static_cast<std::int32_t>(static_cast<std::uint32_t>(key >> 32) | far)};
        w += (d2 < c * c) & (id != me);
      }
#endif
      used = w;
    }
  }
}

// A phase's split of the blocks among T threads, by the shares `frac` (thread t's
// fraction of the blocks; even where `frac` has another size, which it is then set to):
// thread t takes blocks [split[t], split[t + 1]).
std::vector<std::size_t> measured_split(std::vector<double>& frac, std::size_t T, std::size_t nblocks) {
  if (frac.size() != T) frac.assign(T, 1.0 / static_cast<double>(T));
  std::vector<std::size_t> split(T + 1, nblocks);
  split[0] = 0;
  double acc = 0;
  for (std::size_t t = 1; t < T; ++t) {
    acc += frac[t - 1];
    split[t] = std::max(split[t - 1], std::min(nblocks, static_cast<std::size_t>(std::llround(acc * static_cast<double>(nblocks)))));
  }
  return split;
}

// After the phase: blocks per second of each thread (`secs`: its busy time), and the
// shares that would have ended together; `frac` goes half of the way there (the costs
// are noisy and move with the bed). A thread left without blocks has no time to go by:
// then half-way back to an even split, so that no share stays at zero once it got there.
void adapt_split(std::vector<double>& frac, const std::vector<std::size_t>& split, const std::vector<double>& secs) {
  const std::size_t T = frac.size();
  if (T < 2) return;
  std::vector<double> speed(T, 0.0);
  double sum = 0;
  bool ok = true;
  for (std::size_t t = 0; t < T; ++t) {
    const auto nb = static_cast<double>(split[t + 1] - split[t]);
    ok = ok && nb > 0 && secs[t] > 0;
    speed[t] = ok ? nb / secs[t] : 0.0;
    sum += speed[t];
  }
  for (std::size_t t = 0; t < T; ++t)
    frac[t] = 0.5 * frac[t] + 0.5 * (ok && sum > 0 ? speed[t] / sum : 1.0 / static_cast<double>(T));
}

inline bool listed(const ParticleStore& s, const ListPolicy& p, std::size_t i, std::size_t j) {
  const double dx = s.x[j] - s.x[i], dy = s.y[j] - s.y[i];
  const double c = pair_cut(p, s.r[i] + s.r[j]);
  return dx * dx + dy * dy < c * c;
}

#if defined(__AVX512F__)
// Merges NREG sorted registers (a power of two) into one sorted run across them, for
// the register sorts below (lanes of 64 or 32 bits: min, max, a lane reversal and a
// register's cleaner given). Two runs v[o, o + k) and v[o + k, o + 2k): the first
// against the second reversed gives the smaller and the larger halves as two bitonic
// runs, which half-cleaners then sort (across registers, then within).
template <unsigned NREG, class Min, class Max, class Rev, class Clean>
__attribute__((always_inline)) inline void merge_runs(__m512i* v, Min mn, Max mx, Rev rev, Clean& clean) {
  auto merge = [&](unsigned o, unsigned k) __attribute__((always_inline)) {
    __m512i lo[NREG / 2 > 0 ? NREG / 2 : 1], hi[NREG / 2 > 0 ? NREG / 2 : 1];
    for (unsigned i = 0; i < k; ++i) {
      const __m512i x = v[o + i], y = rev(v[o + 2 * k - 1 - i]);
      lo[i] = mn(x, y);
      hi[i] = mx(x, y);
    }
    for (unsigned i = 0; i < k; ++i) {
      v[o + i] = lo[i];
      v[o + k + i] = hi[i];
    }
    for (unsigned h = 0; h < 2; ++h) {
      __m512i* w = v + o + h * k;
      for (unsigned d = k / 2; d >= 1; d /= 2)
        for (unsigned i = 0; i < k; ++i)
          if ((i & d) == 0) {
            const __m512i x = mn(w[i], w[i + d]), y = mx(w[i], w[i + d]);
            w[i] = x;
            w[i + d] = y;
          }
      for (unsigned i = 0; i < k; ++i) clean(w[i]);
    }
  };
  for (unsigned k = 1; k < NREG; k *= 2)
    for (unsigned o = 0; o < NREG; o += 2 * k) merge(o, k);
}

// sort_by_id's register sort of cnt <= 8 NREG items (NREG = 1, 2, 4 or 8 registers), one
// instantiation per register count, so that every register index is a constant and the
// runs never leave the registers.
template <unsigned NREG, bool Split>
inline std::int32_t sort_in_registers(std::pair<std::int32_t, std::int32_t>* b, unsigned cnt, std::int32_t me,
                                      std::int32_t at, std::uint64_t& later, std::uint64_t& far, std::int32_t* ids) {
  // The items, sorted in registers: each group of 8 by a sorting network (Knuth's
  // 19 comparators in 6 layers), then the sorted groups merged pairwise (bitonic
  // merges) into one run. Each in-register layer pairs every lane with its partner (a
  // permute) and keeps the min in the lower lane, the max in the upper. The keys are
  // the items with their halves swapped (id high, slot low), so unsigned 64-bit order
  // is id order (ids are distinct and non-negative); unused lanes hold ~0 and sort
  // last. No store and reload in between: the rank sort that this replaced wrote each
  // item to its place on the stack and copied the run back, and that reload stalled
  // on store forwarding (a third of the rebuild's per-particle phase in
  // paper-mono-soft). With the attraction a monosized bed's lists hold about 29
  // entries on average and more than 32 in its dense regions, which the rank count
  // below took until the registers went up to 64 (it still takes longer lists).
  static_assert(sizeof(std::pair<std::int32_t, std::int32_t>) == 8);
  constexpr unsigned nreg = NREG;  // a power of two, for the merges
  auto live_of = [&](unsigned r) {
    const unsigned lo = 8 * r;
    return static_cast<__mmask8>(cnt >= lo + 8 ? 0xFFu : cnt > lo ? (1u << (cnt - lo)) - 1u : 0u);
  };
  auto layer = [](__m512i& v, __m512i perm, __mmask8 upper) __attribute__((always_inline)) {
    const __m512i w = _mm512_permutexvar_epi64(perm, v);
    v = _mm512_mask_blend_epi64(upper, _mm512_min_epu64(v, w), _mm512_max_epu64(v, w));
  };
  auto clean8 = [&](__m512i& v) __attribute__((always_inline)) {  // a bitonic register, sorted
    layer(v, _mm512_setr_epi64(4, 5, 6, 7, 0, 1, 2, 3), 0xF0);
    layer(v, _mm512_setr_epi64(2, 3, 0, 1, 6, 7, 4, 5), 0xCC);
    layer(v, _mm512_setr_epi64(1, 0, 3, 2, 5, 4, 7, 6), 0xAA);
  };
  __m512i v[nreg];
  for (unsigned r = 0; r < nreg; ++r) {
    const __mmask8 live = live_of(r);
    const __m512i x = _mm512_mask_loadu_epi64(_mm512_set1_epi64(-1), live, b + 8 * r);
    v[r] = _mm512_mask_ror_epi64(x, live, x, 32);  // (id, slot) -> key with the id high
    layer(v[r], _mm512_setr_epi64(2, 3, 0, 1, 6, 7, 4, 5), 0xCC);  // (0,2) (1,3) (4,6) (5,7)
    layer(v[r], _mm512_setr_epi64(4, 5, 6, 7, 0, 1, 2, 3), 0xF0);  // (0,4) (1,5) (2,6) (3,7)
    layer(v[r], _mm512_setr_epi64(1, 0, 3, 2, 5, 4, 7, 6), 0xAA);  // (0,1) (2,3) (4,5) (6,7)
    layer(v[r], _mm512_setr_epi64(0, 1, 4, 5, 2, 3, 6, 7), 0x30);  // (2,4) (3,5)
    layer(v[r], _mm512_setr_epi64(0, 4, 2, 6, 1, 5, 3, 7), 0x50);  // (1,4) (3,6)
    layer(v[r], _mm512_setr_epi64(0, 2, 1, 4, 3, 6, 5, 7), 0x54);  // (1,2) (3,4) (5,6)
  }
  const __m512i reverse = _mm512_setr_epi64(7, 6, 5, 4, 3, 2, 1, 0);
  merge_runs<nreg>(
      v, [](__m512i x, __m512i y) { return _mm512_min_epu64(x, y); }, [](__m512i x, __m512i y) { return _mm512_max_epu64(x, y); },
      [&](__m512i x) { return _mm512_permutexvar_epi64(reverse, x); }, clean8);
  const __m512i low = _mm512_set1_epi64(0xFFFFFFFFll);
  const __m512i vme = _mm512_set1_epi64(static_cast<std::int64_t>(static_cast<std::uint32_t>(me)));
  const __m512i vat = _mm512_set1_epi64(at);
  const __m512i noflag = _mm512_set1_epi64(static_cast<long long>(~kFarBit));  // the slot without the far flag
  std::int32_t below = 0;
  std::uint64_t mask = 0, farm = 0;
  for (unsigned r = 0; r < nreg; ++r) {
    const __mmask8 live = live_of(r);
    const __m512i items = _mm512_ror_epi64(v[r], 32);  // back to (id, slot)
    // A split list's far flags (the items' sign bits), from the registers: read back
    // from the stored run, each 32-bit load of a lane the 512-bit store wrote would wait
    // for the store.
    if constexpr (Split) farm |= static_cast<std::uint64_t>(_mm512_mask_cmplt_epi64_mask(live, items, _mm512_setzero_si512())) << (8 * r);
    _mm512_mask_storeu_epi64(b + 8 * r, live, items);
    if (ids) _mm256_mask_storeu_epi32(ids + 8 * r, live, _mm512_cvtepi64_epi32(items));  // from the register (sort_by_id)
    // The ids (low halves) below `me`: the partners that own the pair.
    below += __builtin_popcount(static_cast<unsigned>(_mm512_mask_cmplt_epi64_mask(live, _mm512_and_si512(items, low), vme)));
    // The slots (high halves) after `at`: the pairs the slot rule gives this particle.
    const __m512i slots = Split ? _mm512_srli_epi64(_mm512_and_si512(items, noflag), 32) : _mm512_srai_epi64(items, 32);
    mask |= static_cast<std::uint64_t>(_mm512_mask_cmpgt_epi64_mask(live, slots, vat)) << (8 * r);
  }
  later = mask;
  far = farm;
  return below;
}

// Two lists of at most 8 items each sorted side by side: sort_in_registers<1, Split>'s
// network on two registers at once, each layer of the one beside the same layer of the
// other. The network is a chain of 6 dependent permute-min-max layers; one list at a
// time left the vector unit waiting on it (a quarter of a monosized contact bed's
// build, whose lists hold 4-7 items), two chains in flight fill its slots. The same
// comparators, so the same runs, counts and masks as two calls of the one-list sort.
template <bool Split>
inline void sort_two_in_registers(std::pair<std::int32_t, std::int32_t>* const b[2], const unsigned cnt[2],
                                  const std::int32_t me[2], const std::int32_t at[2], std::int32_t below[2],
                                  std::uint64_t later[2], std::uint64_t far[2], std::int32_t* const ids[2]) {
  auto layer = [](__m512i& v, __m512i perm, __mmask8 upper) __attribute__((always_inline)) {
    const __m512i w = _mm512_permutexvar_epi64(perm, v);
    v = _mm512_mask_blend_epi64(upper, _mm512_min_epu64(v, w), _mm512_max_epu64(v, w));
  };
  __mmask8 live[2];
  __m512i v[2];
  for (unsigned r = 0; r < 2; ++r) {
    live[r] = static_cast<__mmask8>(cnt[r] >= 8 ? 0xFFu : (1u << cnt[r]) - 1u);
    const __m512i x = _mm512_mask_loadu_epi64(_mm512_set1_epi64(-1), live[r], b[r]);
    v[r] = _mm512_mask_ror_epi64(x, live[r], x, 32);  // (id, slot) -> key with the id high
  }
  const __m512i p0 = _mm512_setr_epi64(2, 3, 0, 1, 6, 7, 4, 5), p1 = _mm512_setr_epi64(4, 5, 6, 7, 0, 1, 2, 3);
  const __m512i p2 = _mm512_setr_epi64(1, 0, 3, 2, 5, 4, 7, 6), p3 = _mm512_setr_epi64(0, 1, 4, 5, 2, 3, 6, 7);
  const __m512i p4 = _mm512_setr_epi64(0, 4, 2, 6, 1, 5, 3, 7), p5 = _mm512_setr_epi64(0, 2, 1, 4, 3, 6, 5, 7);
  for (unsigned r = 0; r < 2; ++r) layer(v[r], p0, 0xCC);  // (0,2) (1,3) (4,6) (5,7)
  for (unsigned r = 0; r < 2; ++r) layer(v[r], p1, 0xF0);  // (0,4) (1,5) (2,6) (3,7)
  for (unsigned r = 0; r < 2; ++r) layer(v[r], p2, 0xAA);  // (0,1) (2,3) (4,5) (6,7)
  for (unsigned r = 0; r < 2; ++r) layer(v[r], p3, 0x30);  // (2,4) (3,5)
  for (unsigned r = 0; r < 2; ++r) layer(v[r], p4, 0x50);  // (1,4) (3,6)
  for (unsigned r = 0; r < 2; ++r) layer(v[r], p5, 0x54);  // (1,2) (3,4) (5,6)
  const __m512i low = _mm512_set1_epi64(0xFFFFFFFFll);
  const __m512i noflag = _mm512_set1_epi64(static_cast<long long>(~kFarBit));
  for (unsigned r = 0; r < 2; ++r) {
    const __m512i items = _mm512_ror_epi64(v[r], 32);  // back to (id, slot)
    far[r] = Split ? static_cast<std::uint64_t>(_mm512_mask_cmplt_epi64_mask(live[r], items, _mm512_setzero_si512())) : 0;
    _mm512_mask_storeu_epi64(b[r], live[r], items);
    if (ids[r]) _mm256_mask_storeu_epi32(ids[r], live[r], _mm512_cvtepi64_epi32(items));
    const __m512i vme = _mm512_set1_epi64(static_cast<std::int64_t>(static_cast<std::uint32_t>(me[r])));
    below[r] = __builtin_popcount(static_cast<unsigned>(_mm512_mask_cmplt_epi64_mask(live[r], _mm512_and_si512(items, low), vme)));
    const __m512i slots = Split ? _mm512_srli_epi64(_mm512_and_si512(items, noflag), 32) : _mm512_srai_epi64(items, 32);
    later[r] = static_cast<std::uint64_t>(_mm512_mask_cmpgt_epi64_mask(live[r], slots, _mm512_set1_epi64(at[r])));
  }
}

// The same sort with 32-bit keys, (id << 16) | slot, where every id and slot is below
// 2^16 (up to 65536 particles; ids are 0 .. n-1): 16 keys per register, so a list of
// 9-64 items takes half the registers, and each register is sorted by a bitonic network
// of 10 layers and the registers merged as above. Unsigned key order is id order (ids
// are distinct). With the attraction's lists of about 29 (paper-mono-soft-eps10) the
// build took 0.83 of the 64-bit sort's time (`BM_NeighborBuild`, 8 rounds), whole runs'
// neighbour phase 0.93 on one thread and 0.90 on two (docs/performance.md, session 13);
// lists of up to 8 keep the 64-bit register, whose network has 6 layers.
template <unsigned NREG>
inline std::int32_t sort_in_registers16(std::pair<std::int32_t, std::int32_t>* b, unsigned cnt, std::int32_t me,
                                        std::int32_t at, std::uint64_t& later, bool split, std::uint64_t& far,
                                        std::int32_t* ids) {
  static_assert(sizeof(std::pair<std::int32_t, std::int32_t>) == 8);
  // A layer: lane i against lane i ^ j; the lanes in `upper` keep the larger key. The
  // network's 10 layers (k = 2..16, j = k/2..1) and the cleaner's 4 (k = 16), as tables.
  struct Layers {
    alignas(64) std::int32_t perm[4][16];  // j = 1, 2, 4, 8
    std::uint16_t upper[4][4];             // [log2 k - 1][log2 j]
  };
  static constexpr Layers L = [] {
    Layers t{};
    for (unsigned lj = 0; lj < 4; ++lj)
      for (unsigned i = 0; i < 16; ++i) t.perm[lj][i] = static_cast<std::int32_t>(i ^ (1u << lj));
    for (unsigned lk = 0; lk < 4; ++lk)
      for (unsigned lj = 0; lj < 4; ++lj) {
        unsigned m = 0;
        for (unsigned i = 0; i < 16; ++i) m |= static_cast<unsigned>(((i >> lj) & 1u) != ((i >> (lk + 1)) & 1u)) << i;
        t.upper[lk][lj] = static_cast<std::uint16_t>(m);
      }
    return t;
  }();
  auto layer = [](__m512i& v, unsigned lj, unsigned lk) __attribute__((always_inline)) {
    const __m512i w = _mm512_permutexvar_epi32(_mm512_load_si512(L.perm[lj]), v);
    v = _mm512_mask_blend_epi32(static_cast<__mmask16>(L.upper[lk][lj]), _mm512_min_epu32(v, w), _mm512_max_epu32(v, w));
  };
  auto clean16 = [&](__m512i& v) __attribute__((always_inline)) {
    for (int lj = 3; lj >= 0; --lj) layer(v, static_cast<unsigned>(lj), 3);  // k = 16: all ascending
  };
  auto live_of = [&](unsigned h) {  // 8-item half h of the run
    const unsigned lo = 8 * h;
    return static_cast<__mmask8>(cnt >= lo + 8 ? 0xFFu : cnt > lo ? (1u << (cnt - lo)) - 1u : 0u);
  };
  const __m512i low16 = _mm512_set1_epi64(0xFFFF), flag16 = _mm512_set1_epi64(0x8000);
  // The slot's bits of a key, and where a key's bit 15 goes back to: the slot's (lists
  // that are not split, up to 65536 particles) or the far flag (split lists).
  const __m512i slot16 = _mm512_set1_epi64(split ? 0x7FFF : 0xFFFF);
  const __m128i back15 = _mm_cvtsi32_si128(split ? 48 : 32);
  __m512i v[NREG];
  for (unsigned r = 0; r < NREG; ++r) {
    __m256i half[2];
    for (unsigned h = 0; h < 2; ++h) {
      const __mmask8 live = live_of(2 * r + h);
      // (id, slot) as id | slot << 32 -> (id << 16) | slot; unused lanes ~0. A split
      // list's far flag (the item's bit 63) goes to bit 15: its slots are below 2^15.
      const __m512i x = _mm512_maskz_loadu_epi64(live, b + 8 * (2 * r + h));
      const __m512i key = _mm512_or_si512(
          _mm512_or_si512(_mm512_slli_epi64(_mm512_and_si512(x, low16), 16), _mm512_and_si512(_mm512_srli_epi64(x, 32), low16)),
          _mm512_and_si512(_mm512_srli_epi64(x, 48), flag16));
      half[h] = _mm512_cvtepi64_epi32(_mm512_mask_blend_epi64(live, _mm512_set1_epi64(0xFFFFFFFFll), key));
    }
    v[r] = _mm512_inserti64x4(_mm512_castsi256_si512(half[0]), half[1], 1);
    for (unsigned lk = 0; lk < 4; ++lk)  // k = 2 << lk
      for (int lj = static_cast<int>(lk); lj >= 0; --lj) layer(v[r], static_cast<unsigned>(lj), lk);
  }
  const __m512i reverse = _mm512_setr_epi32(15, 14, 13, 12, 11, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1, 0);
  merge_runs<NREG>(
      v, [](__m512i x, __m512i y) { return _mm512_min_epu32(x, y); }, [](__m512i x, __m512i y) { return _mm512_max_epu32(x, y); },
      [&](__m512i x) { return _mm512_permutexvar_epi32(reverse, x); }, clean16);
  const __m512i vme = _mm512_set1_epi32(static_cast<std::int32_t>(static_cast<std::uint32_t>(me) << 16));
  const __m512i vat = _mm512_set1_epi32(at), low16x = _mm512_set1_epi32(split ? 0x7FFF : 0xFFFF);
  std::int32_t below = 0;
  std::uint64_t mask = 0, farm = 0;
  for (unsigned r = 0; r < NREG; ++r) {
    for (unsigned h = 0; h < 2; ++h) {
      const __mmask8 live = live_of(2 * r + h);
      const __m512i key = _mm512_cvtepu32_epi64(h == 0 ? _mm512_castsi512_si256(v[r]) : _mm512_extracti64x4_epi64(v[r], 1));
      // Back to (id, slot): id | slot << 32 (and the far flag).
      const __m512i item = _mm512_or_si512(
          _mm512_or_si512(_mm512_srli_epi64(key, 16), _mm512_slli_epi64(_mm512_and_si512(key, slot16), 32)),
          _mm512_sll_epi64(_mm512_and_si512(key, flag16), back15));
      _mm512_mask_storeu_epi64(b + 8 * (2 * r + h), live, item);
    }
    const auto live16 = static_cast<__mmask16>(live_of(2 * r) | (static_cast<unsigned>(live_of(2 * r + 1)) << 8));
    if (ids) _mm512_mask_storeu_epi32(ids + 16 * r, live16, _mm512_srli_epi32(v[r], 16));  // a key's id: its upper 16 bits
    below += __builtin_popcount(static_cast<unsigned>(_mm512_mask_cmplt_epu32_mask(live16, v[r], vme)));
    // The slots (low 16 bits) after `at`.
    mask |= static_cast<std::uint64_t>(_mm512_mask_cmpgt_epi32_mask(live16, _mm512_and_si512(v[r], low16x), vat)) << (16 * r);
    if (split) farm |= static_cast<std::uint64_t>(_mm512_mask_test_epi32_mask(live16, v[r], _mm512_set1_epi32(0x8000))) << (16 * r);
  }
  later = mask;
  far = farm;
  return below;
}
#endif

// The slot rule's owned entries of a list: bit e set where item e's slot is later than
// `me` (the first 64 items; count_later counts all), for the sorts that do not end in
// registers. With AVX-512 eight items per compare (their slots are the upper halves of
// the 64-bit items).
inline std::uint64_t later_slots(const std::pair<std::int32_t, std::int32_t>* b, std::int32_t c, std::int32_t me) {
  std::uint64_t mask = 0;
#if defined(__AVX512F__)
  const __m512i vme = _mm512_set1_epi64(me);
  const __m512i noflag = _mm512_set1_epi64(static_cast<long long>(~kFarBit));
  const std::int32_t n = std::min(c, 64);
  for (std::int32_t e = 0; e < n; e += 8) {
    const std::int32_t left = n - e;
    const __mmask8 m = left >= 8 ? static_cast<__mmask8>(0xFF) : static_cast<__mmask8>((1u << left) - 1u);
    const __m512i v = _mm512_maskz_loadu_epi64(m, b + e);
    const __mmask8 later = _mm512_mask_cmpgt_epi64_mask(m, _mm512_srli_epi64(_mm512_and_si512(v, noflag), 32), vme);
    mask |= static_cast<std::uint64_t>(later) << e;
  }
#else
  for (std::int32_t e = 0; e < std::min(c, 64); ++e) mask |= static_cast<std::uint64_t>(slot_of(b[e].second) > me) << e;
#endif
  return mask;
}
inline std::int32_t count_later(const std::pair<std::int32_t, std::int32_t>* b, std::int32_t c, std::int32_t me) {
  std::int32_t k = 0;
  for (std::int32_t e = 0; e < c; ++e) k += slot_of(b[e].second) > me;
  return k;
}

// Sorts a short run of (partner id, slot) pairs by id (ids in a run are distinct), and
// returns how many ids are below `me` (the partners that own the pair). Where `ids` is
// not null, the sorted ids alone go there too (the register sorts store them from their
// registers).
// - up to 64 with AVX-512: sorting networks and bitonic merges in registers (below),
//   on 32-bit keys beyond 8 items where ids and slots fit 16 bits (`keys16`);
// - up to 12 otherwise: insertion sort, the common contacts-only lists;
// - up to 96 (the attraction's longer lists): each item's rank is the number of
//   smaller ids, counted without branches over a contiguous copy of the ids (the compiler
//   vectorizes the count), and the item goes straight to its place. Insertion sort's
//   mispredicted exits made the sort twice the candidate scan with the attraction on.
// - beyond: std::sort.
inline std::int32_t count_below(const std::pair<std::int32_t, std::int32_t>* b, std::ptrdiff_t n, std::int32_t me) {
  std::int32_t c = 0;  // a short run: counted, no branches
  for (std::ptrdiff_t k = 0; k < n; ++k) c += b[k].first < me;
  return c;
}

// The index of `me` in a partner's list sorted by id, which holds it: the number of the
// list's ids below `me`, counted over the ids alone (NeighborScratch::Block::ids), sixteen
// per compare with AVX-512 (the attraction's lists of about 29 take two; over the (id,
// slot) items it read twice the lines, and the two-thread build with the attraction took
// 9% longer).
inline std::int32_t rank_among(const std::int32_t* ids, std::int32_t n, std::int32_t me) {
#if defined(__AVX512F__)
  const __m512i vme = _mm512_set1_epi32(me);
  std::int32_t c = 0;
  for (std::int32_t k = 0; k < n; k += 16) {
    const std::int32_t left = n - k;
    const auto live = static_cast<__mmask16>(left >= 16 ? 0xFFFFu : (1u << left) - 1u);
    const __m512i v = _mm512_maskz_loadu_epi32(live, ids + k);
    c += __builtin_popcount(static_cast<unsigned>(_mm512_mask_cmplt_epi32_mask(live, v, vme)));
  }
  return c;
#else
  std::int32_t c = 0;
  for (std::int32_t k = 0; k < n; ++k) c += ids[k] < me;
  return c;
#endif
}

// `later` receives the slot rule's mask of the sorted run (later_slots(b, n, at)). The
// register sorts compare the slots in their registers, one compare per register: the
// scalar loop of shifts and ors over the stored run that this replaced was worth
// 0.92-0.99 of the slot rule's whole build (`BM_NeighborBuild`, 5 rounds).
inline std::int32_t sort_by_id(std::pair<std::int32_t, std::int32_t>* b, std::pair<std::int32_t, std::int32_t>* e,
                               std::int32_t me, bool keys16, std::int32_t at, std::uint64_t& later, bool split,
                               std::uint64_t& far, std::int32_t* ids) {
  (void)keys16, (void)split;  // AVX-512 only
  const std::ptrdiff_t n = e - b;
  far = 0;
  auto copy_ids = [&] {
    if (ids)
      for (std::ptrdiff_t k = 0; k < n; ++k) ids[k] = b[k].first;
  };
  if (n > 96) {
    std::sort(b, e);
    later = later_slots(b, static_cast<std::int32_t>(n), at);
    copy_ids();
    return count_below(b, n, me);
  }
#if defined(__AVX512F__)
  if (n <= 64) {
    const auto cnt = static_cast<unsigned>(n);
    if (cnt <= 8) return split ? sort_in_registers<1, true>(b, cnt, me, at, later, far, ids) : sort_in_registers<1, false>(b, cnt, me, at, later, far, ids);
    if (keys16) {
      if (cnt <= 16) return sort_in_registers16<1>(b, cnt, me, at, later, split, far, ids);
      if (cnt <= 32) return sort_in_registers16<2>(b, cnt, me, at, later, split, far, ids);
      return sort_in_registers16<4>(b, cnt, me, at, later, split, far, ids);
    }
    if (split) {
      if (cnt <= 16) return sort_in_registers<2, true>(b, cnt, me, at, later, far, ids);
      if (cnt <= 32) return sort_in_registers<4, true>(b, cnt, me, at, later, far, ids);
      return sort_in_registers<8, true>(b, cnt, me, at, later, far, ids);
    }
    if (cnt <= 16) return sort_in_registers<2, false>(b, cnt, me, at, later, far, ids);
    if (cnt <= 32) return sort_in_registers<4, false>(b, cnt, me, at, later, far, ids);
    return sort_in_registers<8, false>(b, cnt, me, at, later, far, ids);
  }
#endif
  if (n > 12) {
    std::int32_t ids[96];
    std::pair<std::int32_t, std::int32_t> tmp[96];
    for (std::ptrdiff_t k = 0; k < n; ++k) ids[k] = b[k].first;
    for (std::ptrdiff_t k = 0; k < n; ++k) {
      const std::int32_t v = ids[k];
      std::int32_t rank = 0;
      for (std::ptrdiff_t q = 0; q < n; ++q) rank += ids[q] < v;
      tmp[rank] = b[k];
    }
    std::copy(tmp, tmp + n, b);
    later = later_slots(b, static_cast<std::int32_t>(n), at);
    for (std::ptrdiff_t k = 0; k < std::min<std::ptrdiff_t>(n, 64); ++k) far |= static_cast<std::uint64_t>(is_far(b[k].second)) << k;
    copy_ids();
    return count_below(b, n, me);
  }
  for (auto* it = b + 1; it < e; ++it) {
    auto v = *it;
    auto* h = it;
    while (h > b && (h - 1)->first > v.first) {
      *h = *(h - 1);
      --h;
    }
    *h = v;
  }
  later = later_slots(b, static_cast<std::int32_t>(n), at);
  for (std::ptrdiff_t k = 0; k < n; ++k) far |= static_cast<std::uint64_t>(is_far(b[k].second)) << k;
  copy_ids();
  return count_below(b, n, me);
}

}  // namespace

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
  // Cells of half the smallest pair's list cutoff, half the cell of the finest class
  // grid: the Z-order of the finer cells refines the coarser one, so a grid cell's
  // particles still sit close together in memory (positions outside the box are clamped).
  const double rmin = ranges(s, false).rmin;
  const double c = std::max(0.5 * pair_cut(p, 2.0 * rmin), 1e-300);
  const int nx = std::min(1 << 16, std::max(1, static_cast<int>(p.width / c) + 1));
  const int ny = std::min(1 << 16, std::max(1, static_cast<int>(p.height / c) + 1));
  auto cell = [&](double v, int nmax) {
    const double q = std::floor(v / c);
    if (!(q > 0)) return 0;
    return q >= nmax ? nmax - 1 : static_cast<int>(q);
  };
  // Each particle's key packs (cell's Morton key, id, slot) into 64 bits, most
  // significant first: ids are unique, so the order of the keys is the order by (Morton
  // key, id) and the slot below them is carried along. Between two re-sorts the storage
  // stays sorted in a settled bed (one check finds it so), but while the bed falls the
  // keys move en masse: an insertion sort gave up for std::sort at 55 of 62 re-sorts of
  // a 6 ms paper-mono-soft run, and keeping the increasing run set 45% of the keys
  // aside. So the keys are sorted by radix, 8 bits a pass over the Morton key's and the
  // id's bits only (4 passes on the paper's beds), passes whose digit is the same for
  // every key skipped.
  const std::size_t n = s.n;
  std::vector<std::uint64_t> key(n);
  std::uint32_t mmax = 0;
  std::int64_t idmax = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const std::uint32_t m = morton_key(cell(s.x[i], nx), cell(s.y[i], ny));
    mmax = std::max(mmax, m);
    idmax = std::max(idmax, s.id[i]);
    key[i] = m;
  }
  const auto slot_bits = static_cast<unsigned>(std::bit_width(n > 0 ? n - 1 : 0));
  const auto id_bits = static_cast<unsigned>(std::bit_width(static_cast<std::uint64_t>(idmax)));
  const auto m_bits = static_cast<unsigned>(std::bit_width(mmax));
  std::vector<std::int32_t> order(n);
  if (slot_bits + id_bits + m_bits > 64) {  // beyond the paper's scales: a comparison sort
    std::vector<std::pair<std::pair<std::uint64_t, std::int64_t>, std::int32_t>> keyed(n);
    for (std::size_t i = 0; i < n; ++i) keyed[i] = {{key[i], s.id[i]}, static_cast<std::int32_t>(i)};
    std::sort(keyed.begin(), keyed.end());
    for (std::size_t k = 0; k < n; ++k) order[k] = keyed[k].second;
    return order;
  }
  bool sorted = true;
  for (std::size_t i = 0; i < n; ++i) {
    key[i] = (key[i] << (id_bits + slot_bits)) | (static_cast<std::uint64_t>(s.id[i]) << slot_bits) | i;
    sorted = sorted && (i == 0 || key[i - 1] < key[i]);
  }
  if (!sorted) {
    std::vector<std::uint64_t> tmp(n);
    for (unsigned lo = slot_bits; lo < slot_bits + id_bits + m_bits; lo += 8) {
      std::size_t count[257] = {};
      for (std::size_t i = 0; i < n; ++i) ++count[((key[i] >> lo) & 0xFF) + 1];
      if (std::find(count + 1, count + 257, n) != count + 257) continue;  // one digit for all keys
      for (int d = 0; d < 256; ++d) count[d + 1] += count[d];
      for (std::size_t i = 0; i < n; ++i) tmp[count[(key[i] >> lo) & 0xFF]++] = key[i];
      key.swap(tmp);
    }
  }
  const std::uint64_t slot_mask = slot_bits ? (std::uint64_t{1} << slot_bits) - 1 : 0;
  for (std::size_t k = 0; k < n; ++k) order[k] = static_cast<std::int32_t>(key[k] & slot_mask);
  return order;
}

void rebuild_neighbors(ParticleStore& s, NeighborList& list, const ListPolicy& p, bool resort) {
  NeighborScratch scratch;
  rebuild_neighbors(s, list, p, resort, scratch);
}

void rebuild_neighbors(ParticleStore& s, NeighborList& list, const ListPolicy& p, bool resort,
                       NeighborScratch& scratch) {
  const std::size_t n = s.n;
  if (n > static_cast<std::size_t>(std::numeric_limits<std::int32_t>::max() - 1))
    throw std::length_error("neighbour list: more than 2^31 - 2 particles");
  // The tangential history is all that the new list takes from the old one: the old
  // pair arrays (owner ranges, partners, elongations) and the permutation's order carry
  // it across a re-sort. Everything else of the list is overwritten in place, so a
  // rebuild never holds two whole lists.
  const bool by_slot = p.own_by_slot;
  const bool carry = list.pair_start.size() == n + 1 && list.contact_pairs() > 0 && list.partner_id.size() >= list.pairs() &&
                     (!list.has_loose() || list.partner_id.size() >= list.loose_q0 + list.loose_pairs());
  if (carry && list.by_slot != by_slot)
    throw std::invalid_argument("neighbour list: rebuilt with another owner rule (ListPolicy::own_by_slot) than it was built with");
  list.by_slot = by_slot;
  auto& old_pair_start = scratch.old_pair_start;
  auto& old_partner_id = scratch.old_partner_id;
  auto& old_delta = scratch.old_delta;
  std::swap(old_pair_start, list.pair_start);
  auto& old_loose_start = scratch.old_loose_start;
  std::swap(old_loose_start, list.loose_start);
  list.loose_start.clear();
  const std::size_t old_loose_q0 = list.loose_q0;  // (the list's own is rewritten below)
  const bool old_loose = carry && old_loose_start.size() == n + 1;
  std::swap(old_partner_id, list.partner_id);
  std::swap(old_delta, list.delta);
  // A particle's slot in the old list: its slot, or where the re-sort took it from
  // (moved[k]: new slot k took old slot order[k]). No map by id is needed: the
  // candidates carry their slots.
  std::vector<std::int32_t> order;
  bool moved = false;
  if (resort) {
    const auto t_sort = std::chrono::steady_clock::now();
    // A settled bed often keeps its order: then there is nothing to move.
    order = morton_order(s, p);
    bool same = true;
    for (std::size_t k = 0; k < n && same; ++k) same = order[k] == static_cast<std::int32_t>(k);
    moved = !same;
    if (moved) s.permute(order, scratch.parts);  // refreshes the records too
    else s.refresh_records(scratch.parts);
    scratch.sort_seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - t_sort).count();
  } else {
    s.refresh_records(scratch.parts);
  }
  auto old_slot = [&](std::size_t k) { return moved ? static_cast<std::size_t>(order[k]) : k; };
  const std::size_t nblocks = (n + kBlock - 1) / kBlock;
  // The threads' shares of the blocks: thread t takes the blocks that begin in its
  // range of the engine's partition (NeighborScratch::parts), for every phase below,
  // and the static partitioner runs index t on the same thread as the engine's step
  // loops do. So the lists and records of the particles a thread advances are written
  // by that thread, and stay in its core's caches: with TBB's dynamic chunks here, the
  // steps after each build fetched about half of them from the other core, which cost
  // more than the build itself when the two vCPUs sit on two core complexes
  // (docs/performance.md, session 9).
  const std::size_t T = arena_threads();
  std::vector<std::size_t> share(T + 1, nblocks);
  share[0] = 0;
  {
    const auto cuts = thread_ranges(scratch.parts, n, T);
    for (std::size_t t = 1; t < T; ++t)
      share[t] = std::max(share[t - 1], std::min(nblocks, (cuts[t] + kBlock / 2) / kBlock));
  }
  auto per_thread = [&](auto&& body) { for_each_thread(T, body); };
  // The candidate pass has its own split of the blocks: its cost goes by the particles
  // and their candidates, not by the pairs and particles that the step partition
  // balances (while the bed falls, the thread with the dilute top had 60% of the disks).
  // Each thread's share follows its measured time per block in the previous builds
  // (both the region's density and the vCPU's speed), from an even split.
  const std::vector<std::size_t> cshare = measured_split(scratch.cand_frac, T, nblocks);
  std::vector<double> cand_s(T, 0.0);
  // Several threads fill the partner-owned entries by rank (below), one thread by a visit.
  const bool rank_inc = T > 1;
  // One search grid per thread, each built by the thread that reads it: the grid is
  // read at scattered places, and each line of a grid that the other core wrote is a
  // remote fetch.
  // (Built per build, not kept: kept per thread they would hold about 44 B per particle
  // each between builds, and reusing them measured no faster.)
  std::vector<Search> grids(T);
  // Split lists (ListPolicy::split_far): the far pairs apart from the near ones.
  const bool split = p.attraction && p.split_far;
  // Contact lists: the pairs apart by more than loose_gap at the build in a second part.
  const bool loose = !p.attraction && p.loose_gap >= 0.0;
  // Either way a second part, whose candidates the scan flags (the far bit) and whose
  // owned pairs each particle counts (nfar).
  const bool two = split || loose;
  const double flag_pad = split ? far_skin(p) : p.loose_gap;
  // Ids and slots below 2^16: the sort's 32-bit keys hold both (sort_in_registers16);
  // a two-part list's keys hold the flag in the slot's top bit, so slots below 2^15.
  const bool keys16 = !p.sort_keys64 && n <= (std::size_t{1} << (two ? 15 : 16));
  using BlockOut = NeighborScratch::Block;
  auto& blocks = scratch.blocks;
  blocks.resize(nblocks);
  list.count.resize(n);
  // Candidates per particle, sorted by partner id, and per block the totals that place
  // the block in the lists.
  per_thread([&](std::size_t t) {
   const auto t_cand = std::chrono::steady_clock::now();
   make_search(s, p, grids[t]);
   const Search& se = grids[t];
   for (std::size_t b = cshare[t]; b < cshare[t + 1]; ++b) {
    BlockOut& out = blocks[b];
    const std::size_t i0 = b * kBlock, i1 = std::min(n, i0 + kBlock);
    out.offs.resize(i1 - i0);
    out.below.resize(i1 - i0);
    out.nown.resize(i1 - i0);
    if (by_slot) out.ownmask.resize(i1 - i0);  // read only by the slot rule
    if (two) {
      out.nfar.resize(i1 - i0);
      out.farmask.resize(i1 - i0);
    }
    std::size_t used = 0;  // out.items is a grow-only buffer: entries [0, used) are this block's
    std::int64_t entries = 0, pairs = 0, far = 0;
    // Particle i's list, sorted (first: its offset in out.items, c: its count): the
    // block's counts, owned pairs and far pairs.
    auto record = [&](std::size_t i, std::size_t first, std::int32_t c, std::int32_t below, std::uint64_t later,
                      std::uint64_t farbits) __attribute__((always_inline)) {
      auto* it = out.items.data() + first;
      // The pairs this particle owns: partners in later slots.
      std::int32_t own = c - below;  // by id: the items from `below` on (no mask needed)
      if (by_slot) {
        own = c <= 64 ? __builtin_popcountll(later) : count_later(it, c, static_cast<std::int32_t>(i));
        out.ownmask[i - i0] = later;
      }
      out.offs[i - i0] = static_cast<std::int32_t>(first);
      out.below[i - i0] = below;
      out.nown[i - i0] = own;
      if (two && c <= 64) out.farmask[i - i0] = farbits;  // the fill's masks of each part
      if (two) {  // the owned pairs that are far (or loose): by the sort's bits up to 64 items
        std::int32_t nf = 0;
        if (c <= 64) {
          const std::uint64_t all = c == 64 ? ~0ull : (1ull << c) - 1ull;
          const std::uint64_t owned = by_slot ? later : below >= 64 ? 0 : all & ~((1ull << below) - 1ull);  // by id: the items from `below` on
          nf = __builtin_popcountll(farbits & owned);
        } else if (!by_slot) {
          for (std::int32_t e = below; e < c; ++e) nf += is_far(it[e].second);
        } else {
          for (std::int32_t e = 0; e < c; ++e) nf += is_far(it[e].second) & (slot_of(it[e].second) > static_cast<std::int32_t>(i));
        }
        out.nfar[i - i0] = nf;
        far += nf;
      }
      list.count[i] = c;
      entries += c;
      pairs += own;
    };
    // Several threads: the ids alone, beside the items (what the partners' rank searches
    // read: half the lines), written by the sorts from their registers. Copied from the
    // sorted run instead, each 32-bit load of a lane that the sort's 512-bit store had
    // just written waited for that store: the two-thread build's candidate pass took
    // 1.5x the CPU time of the one-thread pass.
    auto ids_at = [&](std::size_t first) -> std::int32_t* {
      if (!rank_inc) return nullptr;
      if (out.ids.size() < out.items.size()) out.ids.resize(out.items.size());
      return out.ids.data() + first;
    };
    auto collect = [&](std::size_t i) __attribute__((always_inline)) {
      if (two) collect_partners<true>(se, s, p, i, out.items, used, flag_pad);
      else collect_partners<false>(se, s, p, i, out.items, used, flag_pad);
    };
    std::size_t i = i0;
#if defined(__AVX512F__)
    // Two particles at a time where both lists fit one register (sort_two_in_registers),
    // a pair sorted after the next pair's scan, whose stores of its candidates have then
    // left the store queue (a load of a run that the scan's overlapping vector stores
    // just wrote cannot be forwarded from them and waits for them).
    auto sort_pair = [&](std::size_t i, std::size_t f0, std::size_t f1, std::size_t f2) __attribute__((always_inline)) {
      const auto c0 = static_cast<std::int32_t>(f1 - f0), c1 = static_cast<std::int32_t>(f2 - f1);
      std::int32_t below[2];
      std::uint64_t later[2] = {0, 0}, farbits[2] = {0, 0};
      std::pair<std::int32_t, std::int32_t>* const it[2] = {out.items.data() + f0, out.items.data() + f1};
      std::int32_t* ids0 = ids_at(f0);
      std::int32_t* const ids[2] = {ids0, ids0 ? ids0 + (f1 - f0) : nullptr};
      if (c0 <= 8 && c1 <= 8) {
        const unsigned cnt[2] = {static_cast<unsigned>(c0), static_cast<unsigned>(c1)};
        const std::int32_t me[2] = {static_cast<std::int32_t>(s.id[i]), static_cast<std::int32_t>(s.id[i + 1])};
        const std::int32_t at[2] = {static_cast<std::int32_t>(i), static_cast<std::int32_t>(i + 1)};
        if (two) sort_two_in_registers<true>(it, cnt, me, at, below, later, farbits, ids);
        else sort_two_in_registers<false>(it, cnt, me, at, below, later, farbits, ids);
      } else {
        for (unsigned r = 0; r < 2; ++r) {
          const std::int32_t c = r == 0 ? c0 : c1;
          below[r] = sort_by_id(it[r], it[r] + c, static_cast<std::int32_t>(s.id[i + r]), keys16, static_cast<std::int32_t>(i + r), later[r], two, farbits[r], ids[r]);
        }
      }
      record(i, f0, c0, below[0], later[0], farbits[0]);
      record(i + 1, f1, c1, below[1], later[1], farbits[1]);
    };
    bool pending = false;
    std::size_t pf0 = 0, pf1 = 0, pf2 = 0;
    for (; i + 2 <= i1; i += 2) {
      const std::size_t f0 = used;
      collect(i);
      const std::size_t f1 = used;
      collect(i + 1);
      if (pending) sort_pair(i - 2, pf0, pf1, pf2);
      pending = true;
      pf0 = f0;
      pf1 = f1;
      pf2 = used;
    }
    if (pending) sort_pair(i - 2, pf0, pf1, pf2);
#endif
    for (; i < i1; ++i) {
      const std::size_t first = used;
      collect(i);
      auto* it = out.items.data() + first;
      const auto c = static_cast<std::int32_t>(used - first);
      std::uint64_t later = 0, farbits = 0;
      const std::int32_t below = sort_by_id(it, it + c, static_cast<std::int32_t>(s.id[i]), keys16, static_cast<std::int32_t>(i), later, two, farbits, ids_at(first));
      record(i, first, c, below, later, farbits);
    }
    out.entries = entries;
    out.pairs = pairs;
    out.far = far;
   }
   cand_s[t] = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_cand).count();
  });
  adapt_split(scratch.cand_frac, cshare, cand_s);

  // Offsets: full list and owned pairs. The blocks' bases are a prefix sum over the few
  // blocks; within a block, in parallel.
  auto& ebase = scratch.ebase;
  auto& pbase = scratch.pbase;
  auto& fbase = scratch.fbase;
  ebase.resize(nblocks + 1);
  pbase.resize(nblocks + 1);
  fbase.resize(nblocks + 1);
  ebase[0] = pbase[0] = fbase[0] = 0;
  for (std::size_t b = 0; b < nblocks; ++b) {
    ebase[b + 1] = ebase[b] + blocks[b].entries;
    pbase[b + 1] = pbase[b] + blocks[b].pairs - blocks[b].far;
    fbase[b + 1] = fbase[b] + blocks[b].far;
  }
  if (ebase[nblocks] > std::numeric_limits<std::int32_t>::max() || pbase[nblocks] + fbase[nblocks] > std::numeric_limits<std::int32_t>::max() / 2)
    throw std::length_error("neighbour list: more than 2^30 pairs");
  list.start.resize(n + 1);
  list.pair_start.resize(n + 1);
  if (split) list.far_start.resize(n + 1);
  else list.far_start.clear();
  if (loose) list.loose_start.resize(n + 1);  // (cleared above otherwise)
  // The second part's rows: the far ones, or the loose ones.
  std::int32_t* const second_start = split ? list.far_start.data() : loose ? list.loose_start.data() : nullptr;
  list.start[0] = list.pair_start[0] = 0;
  if (two) second_start[0] = 0;
  per_thread([&](std::size_t t) {
   for (std::size_t b = share[t]; b < share[t + 1]; ++b) {
    const BlockOut& in = blocks[b];
    auto e = static_cast<std::int32_t>(ebase[b]), q = static_cast<std::int32_t>(pbase[b]), qf = static_cast<std::int32_t>(fbase[b]);
    const std::size_t i0 = b * kBlock;
    for (std::size_t k = 0; k < in.nown.size(); ++k) {
      const std::size_t i = i0 + k;
      const std::int32_t nf = two ? in.nfar[k] : 0;
      e += list.count[i];
      q += in.nown[k] - nf;
      list.start[i + 1] = e;
      list.pair_start[i + 1] = q;
      if (two) second_start[i + 1] = qf += nf;
    }
   }
  });
  const auto total = static_cast<std::size_t>(list.start[n]);
  const auto nnear = static_cast<std::size_t>(list.pair_start[n]);
  const std::size_t nfar = two ? static_cast<std::size_t>(second_start[n]) : 0;  // far or loose
  constexpr std::size_t Wd = simd::W;
  // Near (or touching) pairs, padded to a whole batch; then the far (or loose) ones, padded.
  const std::size_t q2 = two ? (nnear + Wd - 1) / Wd * Wd : 0;
  const std::size_t far_q0 = split ? q2 : 0;
  list.far_q0 = far_q0;
  list.loose_q0 = loose ? q2 : 0;
  const std::size_t npairs = two ? q2 + nfar : nnear;  // pair indices in use (padding between the parts)
  const std::size_t npad = (npairs + Wd - 1) / Wd * Wd;
  // Every element of these is written below (or, for pres, never read unwritten), so
  // they are resized, not filled.
  list.inc.resize(total);
  list.pi.resize(npad);
  list.pj.resize(npad);
  list.delta.resize(npad);
  list.partner_id.resize(npad);
  // Results: three doubles per near pair, two per far pair (NeighborList::res_of);
  // written by every evaluation before they are read.
  const std::size_t nres = split ? 3 * far_q0 + 2 * (npad - far_q0) : 3 * npad;
  list.pres.resize(nres + 5);
  list.pres[nres] = 0.0;  // slack: the finish pass's 4-wide loads read past a pair
  list.pres[nres + 1] = 0.0;
  list.lane_pad = nres + 1;  // the lane sums' pad entry: -0.0, which adds nothing to any sum
  for (std::size_t c = 0; c < 4; ++c) list.pres[list.lane_pad + c] = -0.0;
  auto pad = [&](std::size_t q0, std::size_t q1) {  // padding lanes: the ghost, no history
    for (std::size_t q = q0; q < q1; ++q) {
      list.pi[q] = static_cast<std::int32_t>(n);
      list.pj[q] = 0;
      list.delta[q] = 0.0;
      list.partner_id[q] = -1;
    }
  };
  pad(nnear, two ? q2 : npad);
  if (two) pad(npairs, npad);

  // The old elongation of the pair (ids a, b) in the rows of its old owner `os` (pairs
  // by ascending partner id there: its row of the first part, and of the loose part if
  // the old list had one), found by bisection; 0 if the old list lacked it.
  auto old_delta_in_row = [&](std::size_t os, std::int32_t partner) {
    auto in = [&](std::size_t lo, std::size_t hi, double& d) {
      while (lo < hi) {
        const std::size_t m = lo + (hi - lo) / 2;
        const std::int32_t id = old_partner_id[m];
        if (id < partner) lo = m + 1;
        else if (id > partner) hi = m;
        else {
          d = old_delta[m];
          return true;
        }
      }
      return false;
    };
    double d = 0.0;
    if (in(static_cast<std::size_t>(old_pair_start[os]), static_cast<std::size_t>(old_pair_start[os + 1]), d)) return d;
    if (old_loose)
      in(old_loose_q0 + static_cast<std::size_t>(old_loose_start[os]), old_loose_q0 + static_cast<std::size_t>(old_loose_start[os + 1]), d);
    return d;
  };

  // Full list and owned pairs, with the carried history: each particle writes only its
  // own entries, pairs and reference position, and the entries whose pair a partner
  // owns are written in one of two ways (the same list either way):
  // - one thread: a visit of the particles in ascending id. Row b holds its pairs by
  //   ascending partner id, so that visit hands every owner its pairs in row order: a
  //   running position per owner suffices, no search.
  // - several: each owner also writes its partner's entry, whose index in the
  //   partner's list (sorted by id) is the number of the partner's partners with a
  //   smaller id than the owner (rank_among). On one thread that costs more than the
  //   visit with the attraction's ~30-entry lists (BM_NeighborBuild +30%), but it is
  //   parallel, and the partner is a near neighbour, so its entry lies in the owner's
  //   thread's range except near the range's edges. The serial visit read and wrote
  //   every particle's lists from one core.
  auto& pos = scratch.pos;
  auto visit = [&] {
        for (std::size_t k = 0; k < n; ++k) {
          const auto a = static_cast<std::size_t>(s.slot_of_id[k]);
          const BlockOut& ab = blocks[a / kBlock];
          const std::size_t ak = a % kBlock;
          const auto* it = ab.items.data() + ab.offs[ak];
          const auto c = static_cast<std::size_t>(list.count[a]), below = static_cast<std::size_t>(ab.below[ak]);
          const auto base = static_cast<std::size_t>(list.start[a]);
          auto theirs = [&](std::size_t e) __attribute__((always_inline)) {
            const auto bs = static_cast<std::size_t>(slot_of(it[e].second));
            // The pair's place in its owner's row: the owner's cursor in the near or the
            // far part (a pair is far from both sides or from neither), side by side in
            // one line, chosen by the flag without a branch.
            const std::size_t q = static_cast<std::size_t>(
                two ? pos[2 * bs + static_cast<std::size_t>(is_far(it[e].second))]++ : pos[bs]++);
            list.inc[base + e] = static_cast<std::int32_t>(2 * q + (e < below ? 1 : 0));
          };
          if (!by_slot) {
            // By id these are the first `below` entries.
            for (std::size_t e = 0; e < below; ++e) theirs(e);
          } else if (c <= 64) {
            // The entries whose pair the partner owns, by the bits of the owned mask (no
            // branch on each entry's owner).
            const std::uint64_t all = c == 64 ? ~0ull : (1ull << c) - 1ull;
            for (std::uint64_t m = ~ab.ownmask[ak] & all; m != 0; m &= m - 1) theirs(static_cast<std::size_t>(__builtin_ctzll(m)));
          } else {
            for (std::size_t e = 0; e < c; ++e)
              if (static_cast<std::size_t>(slot_of(it[e].second)) < a) theirs(e);
          }
        }
  };
  if (!rank_inc) {
    // Each owner's next free pair, in its near row (and, split, in its far row).
    pos.resize(two ? 2 * n : n);
    for (std::size_t k = 0; k < n; ++k) {
      if (two) {
        pos[2 * k] = list.pair_start[k];
        pos[2 * k + 1] = static_cast<std::int32_t>(q2) + second_start[k];
      } else {
        pos[k] = list.pair_start[k];
      }
    }
    visit();
  }
  // The fill's own split of the blocks, as the candidate pass's: its cost goes by the
  // particles more than the step partition's weights (the thread with the dilute top
  // took 1.3x the other's time on the step's ranges); it starts from those ranges.
  if (scratch.fill_frac.size() != T && T > 1) {
    scratch.fill_frac.assign(T, 0.0);
    for (std::size_t t = 0; t < T; ++t) scratch.fill_frac[t] = static_cast<double>(share[t + 1] - share[t]) / static_cast<double>(std::max<std::size_t>(1, nblocks));
  }
  const std::vector<std::size_t> fshare = T > 1 ? measured_split(scratch.fill_frac, T, nblocks) : share;
  std::vector<double> fill_s(T, 0.0);
  // One instantiation per owner rule, thread mode and carry (and for the slot rule's
  // carry, re-sort or not), so that none of them is tested per entry (whole 6 ms runs on
  // one thread: the neighbour phase 0.93-0.95 of the run-time flags', with the carry's
  // change below, bits unchanged).
  auto fill = [&]<bool BySlot, bool RankInc, bool Carry, bool Moved, bool Two>(std::size_t t) {
         static_assert(BySlot || !Moved, "only the slot rule's carry looks at the partner's old slot");
         const std::int32_t* const ord = order.data();
         auto oslot = [ord](std::size_t k) __attribute__((always_inline)) {
           if constexpr (Moved) return static_cast<std::size_t>(ord[k]);
           else return k;
         };
         for (std::size_t b = fshare[t]; b < fshare[t + 1]; ++b) {
          const BlockOut& in = blocks[b];
          const std::size_t i0 = b * kBlock;
          for (std::size_t k = 0; k < in.nown.size(); ++k) {
            const std::size_t i = i0 + k;
            const auto* it = in.items.data() + in.offs[k];
            const auto base = static_cast<std::size_t>(list.start[i]);
            const auto cnt = static_cast<std::size_t>(list.count[i]);
            const auto below = static_cast<std::size_t>(in.below[k]);
            const auto me = static_cast<std::int32_t>(s.id[i]);
            const auto si = static_cast<std::int32_t>(i);
            std::size_t q = static_cast<std::size_t>(list.pair_start[i]);
            std::size_t qf = Two ? q2 + static_cast<std::size_t>(second_start[i]) : 0;
            // Carry: the old owner is this particle (by id: its owned pairs are those with a
            // larger partner id), or by slot whichever of the two had the smaller old slot.
            // Where it is this particle, its old row is walked alongside (both by partner id).
            // An old list with a loose part: this particle's old loose row too (hl, hle).
            // Each part's pass has its own pair of cursors (h, hl for the first, h2, hl2 for the second).
            std::size_t h = 0, he = 0, ob = 0, os = 0, hl = 0, hle = 0, obl = 0, h2 = 0, hl2 = 0;
            if constexpr (Carry) {
              os = old_slot(i);
              ob = static_cast<std::size_t>(old_pair_start[os]);
              he = static_cast<std::size_t>(old_pair_start[os + 1]) - ob;
              if (old_loose) {
                obl = old_loose_q0 + static_cast<std::size_t>(old_loose_start[os]);
                hle = old_loose_q0 + static_cast<std::size_t>(old_loose_start[os + 1]) - obl;
              }
            }
            // Part 0: the near (or touching) pairs, with history; part 1: the far pairs
            // (split lists: no history, as they have been apart since before the last
            // step) or the loose ones (with history). Known per call, so that no select or
            // branch per entry depends on the part (they mispredicted).
            auto mine = [&]<int Part>(std::size_t e) __attribute__((always_inline)) {
              const std::int32_t slot = slot_of(it[e].second);
              const std::int32_t partner = it[e].first;
              const bool second = BySlot && e < below;  // this particle has the larger id
              const std::size_t at = Part == 1 ? qf : q;
              list.pi[at] = second ? slot : si;
              list.pj[at] = second ? si : slot;
              list.partner_id[at] = partner;
              list.inc[base + e] = static_cast<std::int32_t>(2 * at + (second ? 1 : 0));
              if constexpr (RankInc) {  // the partner's entry: the other side of the pair
                const auto ps = static_cast<std::size_t>(slot);
                const BlockOut& pb = blocks[ps / kBlock];
                const std::int32_t* pids = pb.ids.data() + pb.offs[ps % kBlock];
                const auto e2 = static_cast<std::size_t>(rank_among(pids, list.count[ps], me));
                list.inc[static_cast<std::size_t>(list.start[ps]) + e2] = static_cast<std::int32_t>(2 * at + (second ? 0 : 1));
              }
              double d = 0.0;
              if (Part == 0 || loose) {
                if constexpr (Carry) {
                  // This particle's old rows first: they hold the pair if this particle
                  // owned it (each row by partner id, walked alongside): the row of the
                  // pair's own part first (a pair seldom changes parts between builds),
                  // each row's cursor moved only when looked in. Otherwise, and only after
                  // a re-sort under the slot rule, the partner may have owned it (a smaller
                  // old slot; 2.3% of the pairs in a 6 ms paper-mono-soft run). Testing the
                  // partner's old slot before every walk instead made this pass 1.3x
                  // slower under the slot rule (probe timers).
                  auto look = [&](std::size_t& c, std::size_t ce, std::size_t cb) __attribute__((always_inline)) {
                    while (c < ce && old_partner_id[cb + c] < partner) ++c;
                    if (c < ce && old_partner_id[cb + c] == partner) {
                      d = old_delta[cb + c];
                      return true;
                    }
                    return false;
                  };
                  const bool found = Part == 0 ? look(h, he, ob) || look(hl, hle, obl) : look(hl2, hle, obl) || look(h2, he, ob);
                  if (found) {
                  } else if constexpr (BySlot && Moved) {
                    const std::size_t ps = oslot(static_cast<std::size_t>(slot));
                    if (ps < os) d = old_delta_in_row(ps, me);
                  }
                }
              }
              list.delta[at] = d;
              if constexpr (Part == 1) ++qf;
              else ++q;
            };
            auto mine0 = [&](std::size_t e) __attribute__((always_inline)) { mine.template operator()<0>(e); };
            auto mine1 = [&](std::size_t e) __attribute__((always_inline)) { mine.template operator()<1>(e); };
            auto each = [](std::uint64_t m, auto&& f) __attribute__((always_inline)) {
              for (; m != 0; m &= m - 1) f(static_cast<std::size_t>(__builtin_ctzll(m)));
            };
            if constexpr (!Two) {
              if constexpr (!BySlot) {
                for (std::size_t e = below; e < cnt; ++e) mine0(e);  // by id: the tail
              } else if (cnt <= 64) {
                each(in.ownmask[k], mine0);
              } else {
                for (std::size_t e = 0; e < cnt; ++e)
                  if (slot_of(it[e].second) > si) mine0(e);
              }
            } else if (cnt <= 64) {
              // Two parts: each part's owned items by its mask (the sort's flag bits), the
              // first part's then the second's, each in partner-id order.
              const std::uint64_t all = cnt == 64 ? ~0ull : (1ull << cnt) - 1ull;
              std::uint64_t owned;
              if constexpr (BySlot) owned = in.ownmask[k];
              else owned = below >= 64 ? 0 : all & ~((1ull << below) - 1ull);
              const std::uint64_t flagged = in.farmask[k];
#if defined(__AVX512F__) && defined(__AVX512VL__)
              // The id rule's loose parts with at most 8 owned items (nearly every disk of
              // a contact bed): the items in one register, each part's pairs written by
              // compressed vectors, their places in the full list by expanded ranks, and
              // the history by comparing the items' partner ids with each old pair's (the
              // disk's old rows, about as short); no loop over the items, whose exits and
              // per-part choices mispredicted. The same values as the loops below.
              if constexpr (!BySlot) {
                if (loose && cnt - below <= 8) {
                  const auto no = static_cast<unsigned>(cnt - below);
                  const auto live = static_cast<__mmask8>((1u << no) - 1u);
                  const __m512i items = _mm512_maskz_loadu_epi64(live, it + below);
                  const __m256i ids = _mm512_cvtepi64_epi32(items);
                  const __m256i sec = _mm512_cvtepi64_epi32(_mm512_srli_epi64(items, 32));
                  const __m256i slots = _mm256_and_si256(sec, _mm256_set1_epi32(kSlotMask));
                  const __mmask8 lm = _mm256_mask_cmplt_epi32_mask(live, sec, _mm256_setzero_si256());
                  const auto tm = static_cast<__mmask8>(live & ~lm);
                  const auto kt = static_cast<unsigned>(__builtin_popcount(tm)), kl = static_cast<unsigned>(__builtin_popcount(lm));
                  const auto first_t = static_cast<__mmask8>((1u << kt) - 1u), first_l = static_cast<__mmask8>((1u << kl) - 1u);
                  const __m256i vsi = _mm256_set1_epi32(si);
                  _mm256_mask_storeu_epi32(list.pi.data() + q, first_t, vsi);
                  _mm256_mask_storeu_epi32(list.pj.data() + q, first_t, _mm256_maskz_compress_epi32(tm, slots));
                  _mm256_mask_storeu_epi32(list.partner_id.data() + q, first_t, _mm256_maskz_compress_epi32(tm, ids));
                  _mm256_mask_storeu_epi32(list.pi.data() + qf, first_l, vsi);
                  _mm256_mask_storeu_epi32(list.pj.data() + qf, first_l, _mm256_maskz_compress_epi32(lm, slots));
                  _mm256_mask_storeu_epi32(list.partner_id.data() + qf, first_l, _mm256_maskz_compress_epi32(lm, ids));
                  // Item e's pair: q + its rank among the first part's items, or qf + its
                  // rank among the loose ones; the owner is the pi side (low bit 0).
                  const __m256i iota = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
                  const __m256i at = _mm256_mask_blend_epi32(lm, _mm256_add_epi32(_mm256_set1_epi32(static_cast<std::int32_t>(q)), _mm256_maskz_expand_epi32(tm, iota)),
                                                             _mm256_add_epi32(_mm256_set1_epi32(static_cast<std::int32_t>(qf)), _mm256_maskz_expand_epi32(lm, iota)));
                  _mm256_mask_storeu_epi32(list.inc.data() + base + below, live, _mm256_slli_epi32(at, 1));
                  __m512d d = _mm512_setzero_pd();
                  if constexpr (Carry) {
                    const __m512i ids64 = _mm512_cvtepi32_epi64(ids);
                    auto take = [&](std::size_t r0, std::size_t rn) __attribute__((always_inline)) {
                      for (std::size_t j = 0; j < rn; ++j) {
                        const __mmask8 m = _mm512_mask_cmpeq_epi64_mask(live, ids64, _mm512_set1_epi64(old_partner_id[r0 + j]));
                        d = _mm512_mask_blend_pd(m, d, _mm512_set1_pd(old_delta[r0 + j]));
                      }
                    };
                    take(ob, he);
                    take(obl, hle);
                  }
                  _mm512_mask_storeu_pd(list.delta.data() + q, first_t, _mm512_maskz_compress_pd(tm, d));
                  _mm512_mask_storeu_pd(list.delta.data() + qf, first_l, _mm512_maskz_compress_pd(lm, d));
                  if constexpr (RankInc) {  // the partners' entries, item by item
                    alignas(32) std::int32_t ats[8], sl[8];
                    _mm256_store_si256(reinterpret_cast<__m256i*>(ats), at);
                    _mm256_store_si256(reinterpret_cast<__m256i*>(sl), slots);
                    for (unsigned e = 0; e < no; ++e) {
                      const auto ps = static_cast<std::size_t>(sl[e]);
                      const BlockOut& pb = blocks[ps / kBlock];
                      const std::int32_t* pids = pb.ids.data() + pb.offs[ps % kBlock];
                      const auto e2 = static_cast<std::size_t>(rank_among(pids, list.count[ps], me));
                      list.inc[static_cast<std::size_t>(list.start[ps]) + e2] = 2 * ats[e] + 1;
                    }
                  }
                  q += kt;
                  qf += kl;
                  s.x_ref[i] = s.x[i];
                  s.y_ref[i] = s.y[i];
                  continue;
                }
              }
#endif
              each(owned & ~flagged, mine0);
              each(owned & flagged, mine1);
            } else {
              for (std::size_t e = 0; e < cnt; ++e) {
                const bool own = BySlot ? slot_of(it[e].second) > si : e >= below;
                if (own && !is_far(it[e].second)) mine0(e);
              }
              for (std::size_t e = 0; e < cnt; ++e) {
                const bool own = BySlot ? slot_of(it[e].second) > si : e >= below;
                if (own && is_far(it[e].second)) mine1(e);
              }
            }
            s.x_ref[i] = s.x[i];
            s.y_ref[i] = s.y[i];
          }
         }
  };
  per_thread([&](std::size_t t) {
    const auto t_fill = std::chrono::steady_clock::now();
    struct Timed {  // the thread's busy time, however the instantiation below returns
      std::chrono::steady_clock::time_point t0;
      double& out;
      ~Timed() { out = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(); }
    } timed{t_fill, fill_s[t]};
    // (Two parts or one: its own instantiation, so that a one-part list's fill keeps
    // the loop it had before there were loose parts; 1.3% of a monosized loop.)
    auto go2 = [&]<bool BySlot, bool RankInc, bool Two>() {
      if (!carry) fill.template operator()<BySlot, RankInc, false, false, Two>(t);
      else if constexpr (BySlot) {
        if (moved) fill.template operator()<true, RankInc, true, true, Two>(t);
        else fill.template operator()<true, RankInc, true, false, Two>(t);
      } else {
        fill.template operator()<false, RankInc, true, false, Two>(t);
      }
    };
    auto go = [&]<bool BySlot, bool RankInc>() {
      if (two) go2.template operator()<BySlot, RankInc, true>();
      else go2.template operator()<BySlot, RankInc, false>();
    };
    if (by_slot) {
      if (rank_inc) go.template operator()<true, true>();
      else go.template operator()<true, false>();
    } else {
      if (rank_inc) go.template operator()<false, true>();
      else go.template operator()<false, false>();
    }
  });
  if (T > 1) adapt_split(scratch.fill_frac, fshare, fill_s);
  // The finish pass's lane tables (NeighborList::lane_off): a block's steps are its
  // largest count; each thread fills the blocks of 8 within its blocks of kBlock. Only
  // the AVX-512 finish pass reads them, so other targets do not build them.
  list.lanes_for = static_cast<std::size_t>(-1);
  bool lanes = false;
#if defined(__AVX512F__) && defined(__AVX512VL__)
  if (list.lane_pad + 4 <= static_cast<std::size_t>(std::numeric_limits<std::int32_t>::max())) {
    const std::size_t nb8 = n / 8;
    list.lane_start.resize(nb8 + 1);
    list.lane_start[0] = 0;
    for (std::size_t b = 0; b < nb8; ++b) {
      std::int32_t k = 0;
      for (std::size_t l = 0; l < 8; ++l) k = std::max(k, list.count[8 * b + l]);
      list.lane_start[b + 1] = list.lane_start[b] + k;
    }
    const auto steps = static_cast<std::size_t>(list.lane_start[nb8]);
    list.lane_off.resize(8 * steps);
    list.lane_side.resize(steps);
    if (split) list.lane_far.resize(steps);
    else list.lane_far.clear();
    const __m256i vq0 = _mm256_set1_epi32(static_cast<std::int32_t>(far_q0));
    lanes = true;
    const auto pad = static_cast<std::int32_t>(list.lane_pad);
    per_thread([&](std::size_t t) {
      const std::size_t b0 = std::min(nb8, share[t] * (kBlock / 8)), b1 = std::min(nb8, share[t + 1] * (kBlock / 8));
      for (std::size_t b = b0; b < b1; ++b) {
        const auto k0 = static_cast<std::size_t>(list.lane_start[b]), k1 = static_cast<std::size_t>(list.lane_start[b + 1]);
        // Step by step, the 8 lanes' offsets as one contiguous row (a masked gather of the
        // lanes' k-th entries) and their sign bits as one mask.
        std::int32_t* row = list.lane_off.data() + 8 * k0;
        const __m256i st = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(list.start.data() + 8 * b));
        const __m256i cn = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(list.count.data() + 8 * b));
        const __m256i vpad = _mm256_set1_epi32(pad), one = _mm256_set1_epi32(1);
        for (std::size_t e = 0; e < k1 - k0; ++e, row += 8) {
          const __m256i ve = _mm256_set1_epi32(static_cast<std::int32_t>(e));
          const __mmask8 m = _mm256_cmpgt_epi32_mask(cn, ve);
          const __m256i v = _mm256_mmask_i32gather_epi32(vpad, m, _mm256_add_epi32(st, ve), list.inc.data(), 4);
          const __m256i h = _mm256_srli_epi32(v, 1);
          // 3 q, or for a far pair 3 q - (q - far_q0) = 3 far_q0 + 2 (q - far_q0).
          __m256i off = _mm256_add_epi32(h, _mm256_slli_epi32(h, 1));
          __mmask8 far = 0;
          if (split) {
            far = _mm256_mask_cmpge_epi32_mask(m, h, vq0);
            off = _mm256_mask_sub_epi32(off, far, off, _mm256_sub_epi32(h, vq0));
          }
          if (split) list.lane_far[k0 + e] = static_cast<std::uint8_t>(far);
          _mm256_storeu_si256(reinterpret_cast<__m256i*>(row), _mm256_mask_blend_epi32(m, vpad, off));
          list.lane_side[k0 + e] = static_cast<std::uint8_t>(_mm256_mask_test_epi32_mask(m, v, one));
        }
      }
    });
  }
#endif
  // A pair with history that dropped out of the list had separated (its delta would be
  // reset at the next evaluation anyway), so nothing is lost.
  ++list.builds;
  if (lanes) list.lanes_for = list.builds;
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
