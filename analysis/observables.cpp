// Observables of SPEC section 9 (see observables.hpp for the definitions).
//
// Design: every pair search goes through CellGrid, a counting-sorted uniform grid whose
// cell side is at least the search reach, so a query visits only the 3x3 block of cells
// around a particle and a scan of a packing is O(N). The grid covers the bounding box of
// the centres rather than the nominal box, so particles that left the box are still
// seen, and its cell count is capped near 4N, so a far outlier cannot exhaust memory.
// Cells hold particles in ascending input order: results do not depend on anything but
// the input. Contacts use the engine's criterion xi = R_i + R_j - d > 0 (strict), with
// d = sqrt(dx^2 + dy^2). Lens areas are summed from two circular segments, with a series
// for thin segments, so tiny overlaps stay accurate where the textbook acos formula
// cancels.
#include "analysis/observables.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numbers>
#include <stdexcept>

namespace dempack::analysis {
namespace {

constexpr double kPi = std::numbers::pi;
constexpr std::uint32_t kNone = static_cast<std::uint32_t>(-1);

class CellGrid {
 public:
  // Any two centres closer than `reach` lie in the same or in adjacent cells.
  CellGrid(const Config& c, double reach) : c_(c) {
    constexpr double inf = std::numeric_limits<double>::infinity();
    double xmin = inf, xmax = -inf, ymin = inf, ymax = -inf;
    for (std::size_t i = 0; i < c.n; ++i) {
      if (!finite(i)) continue;
      xmin = std::min(xmin, c.x[i]);
      xmax = std::max(xmax, c.x[i]);
      ymin = std::min(ymin, c.y[i]);
      ymax = std::max(ymax, c.y[i]);
    }
    if (xmin > xmax) return;  // no finite centre

    const double sx = xmax - xmin, sy = ymax - ymin;
    const double max_cells = 4.0 * static_cast<double>(c.n) + 64.0;
    double side = std::max({reach * (1.0 + 1e-12), std::sqrt(sx * sy / max_cells),
                            (sx + sy) / max_cells});
    if (!(side > 0.0)) side = 1.0;  // all centres coincide and nothing can be in reach
    x0_ = xmin;
    y0_ = ymin;
    inv_side_ = 1.0 / side;
    nx_ = static_cast<std::size_t>(sx * inv_side_) + 1;
    ny_ = static_cast<std::size_t>(sy * inv_side_) + 1;

    // 32-bit cells and items (half the memory of a sample's grid): below 2^30 particles,
    // the at most about 4n + 64 cells fit too.
    if (c.n >= (std::size_t{1} << 30)) throw std::length_error("analysis: more than 2^30 - 1 particles");
    cell_.assign(c.n, kNone);
    start_.assign(nx_ * ny_ + 1, 0);
    for (std::size_t i = 0; i < c.n; ++i) {
      if (!finite(i)) continue;
      const std::size_t cx = std::min(static_cast<std::size_t>((c.x[i] - x0_) * inv_side_), nx_ - 1);
      const std::size_t cy = std::min(static_cast<std::size_t>((c.y[i] - y0_) * inv_side_), ny_ - 1);
      cell_[i] = static_cast<std::uint32_t>(cy * nx_ + cx);
      ++start_[cell_[i] + 1];
    }
    for (std::size_t k = 1; k < start_.size(); ++k) start_[k] += start_[k - 1];
    items_.resize(start_.back());
    // Each cell's start serves as its fill cursor (ending at the next cell's start), and
    // is then shifted back: no second array of cursors.
    for (std::size_t i = 0; i < c.n; ++i)
      if (cell_[i] != kNone) items_[start_[cell_[i]]++] = static_cast<std::uint32_t>(i);
    for (std::size_t k = start_.size() - 1; k > 0; --k) start_[k] = start_[k - 1];
    start_[0] = 0;
  }

  // Calls f(i, j) once for every unordered pair in the same or adjacent cells.
  template <class F>
  void for_each_pair(F&& f) const {
    constexpr int forward[4][2] = {{1, 0}, {-1, 1}, {0, 1}, {1, 1}};
    for (std::size_t cy = 0; cy < ny_; ++cy) {
      for (std::size_t cx = 0; cx < nx_; ++cx) {
        const std::size_t a = cy * nx_ + cx;
        for (std::size_t p = start_[a]; p < start_[a + 1]; ++p)
          for (std::size_t q = p + 1; q < start_[a + 1]; ++q) f(items_[p], items_[q]);
        for (const auto& o : forward) {
          const std::size_t bx = cx + o[0], by = cy + o[1];  // wraps below 0 to huge
          if (bx >= nx_ || by >= ny_) continue;
          const std::size_t b = by * nx_ + bx;
          for (std::size_t p = start_[a]; p < start_[a + 1]; ++p)
            for (std::size_t q = start_[b]; q < start_[b + 1]; ++q) f(items_[p], items_[q]);
        }
      }
    }
  }

  // Calls f(j) for every particle j != i in the 3x3 block of cells around i.
  template <class F>
  void for_each_neighbour(std::size_t i, F&& f) const {
    if (cell_.empty() || cell_[i] == kNone) return;
    const std::size_t cx = cell_[i] % nx_, cy = cell_[i] / nx_;
    for (std::size_t by = (cy > 0 ? cy - 1 : 0); by <= std::min(cy + 1, ny_ - 1); ++by) {
      for (std::size_t bx = (cx > 0 ? cx - 1 : 0); bx <= std::min(cx + 1, nx_ - 1); ++bx) {
        const std::size_t b = by * nx_ + bx;
        for (std::size_t q = start_[b]; q < start_[b + 1]; ++q)
          if (items_[q] != i) f(items_[q]);
      }
    }
  }

 private:
  bool finite(std::size_t i) const { return std::isfinite(c_.x[i]) && std::isfinite(c_.y[i]); }

  const Config& c_;
  double x0_ = 0, y0_ = 0, inv_side_ = 1;
  std::size_t nx_ = 0, ny_ = 0;
  std::vector<std::uint32_t> cell_;   // flat cell of each particle, kNone if not finite
  std::vector<std::uint32_t> start_;  // cell k holds items_[start_[k] .. start_[k+1])
  std::vector<std::uint32_t> items_;
};

double distance(const Config& c, std::size_t i, std::size_t j) {
  const double dx = c.x[j] - c.x[i], dy = c.y[j] - c.y[i];
  return std::sqrt(dx * dx + dy * dy);
}

// Calls f(i, j, d) once for every particle pair in contact (R_i + R_j - d > 0).
template <class F>
void for_each_contact(const Config& c, F&& f) {
  double r_max = 0;
  for (std::size_t i = 0; i < c.n; ++i) r_max = std::max(r_max, c.r[i]);
  if (!(r_max > 0.0)) return;
  const CellGrid grid(c, 2.0 * r_max);
  grid.for_each_pair([&](std::size_t i, std::size_t j) {
    const double d = distance(c, i, j);
    if (c.r[i] + c.r[j] - d > 0.0) f(i, j, d);
  });
}

bool inside(const InnerBox& b, const Config& c, std::size_t i) {
  return c.x[i] > b.x0 && c.x[i] < b.x1 && c.y[i] > b.y0 && c.y[i] < b.y1;
}

// t - sin t, accurate also for small t where the difference cancels.
double t_minus_sin(double t) {
  if (t < 0.5) {
    const double t2 = t * t;
    return t * t2 / 6.0 *
           (1 - t2 / 20 * (1 - t2 / 42 * (1 - t2 / 72 * (1 - t2 / 110 * (1 - t2 / 156)))));
  }
  return t - std::sin(t);
}

// Ring counts of the references in each group: group_of(i) gives the group of reference
// candidate i (inner-box particles only) or -1 to skip it.
template <class Group>
std::vector<Rdf> ring_statistics(const Config& c, double margin, const RdfParams& p,
                                 std::size_t groups, Group group_of) {
  if (!(p.dr > 0.0) || !std::isfinite(p.dr))
    throw std::invalid_argument("radial_distribution: dr must be positive and finite");

  std::vector<Rdf> out(groups);
  for (auto& g : out) g.count.assign(p.rings, 0);

  const double area = c.width * top_height(c);
  const double density = area > 0.0 ? static_cast<double>(c.n) / area : 0.0;
  const double reach = p.dr * static_cast<double>(p.rings);
  const double rings = static_cast<double>(p.rings);

  if (p.rings > 0 && c.n > 0) {
    const InnerBox box = inner_box(c, margin);
    const CellGrid grid(c, reach);
    for (std::size_t i = 0; i < c.n; ++i) {
      if (!inside(box, c, i)) continue;
      const int g = group_of(i);
      if (g < 0) continue;
      Rdf& rdf = out[static_cast<std::size_t>(g)];
      ++rdf.references;
      grid.for_each_neighbour(i, [&](std::size_t j) {
        const double q = distance(c, i, j) / p.dr;
        if (q < rings) ++rdf.count[static_cast<std::size_t>(q)];
      });
    }
  }

  for (auto& rdf : out) {
    rdf.density = density;
    rdf.r.resize(p.rings);
    rdf.g_paper.assign(p.rings, 0.0);
    rdf.g.assign(p.rings, 0.0);
    double z = 0;
    for (std::size_t k = 0; k < p.rings; ++k) {
      rdf.r[k] = (static_cast<double>(k) + 0.5) * p.dr;
      const double shell = 2.0 * kPi * rdf.r[k] * p.dr;
      rdf.g_paper[k] = static_cast<double>(rdf.count[k]) / shell;
      z += rdf.g_paper[k];
      const double ideal = static_cast<double>(rdf.references) * density * shell;
      if (ideal > 0.0) rdf.g[k] = static_cast<double>(rdf.count[k]) / ideal;
    }
    if (z > 0.0)
      for (double& v : rdf.g_paper) v /= z;
  }
  return out;
}

}  // namespace

double top_height(const Config& c) {
  if (c.n == 0) return 0.0;
  double h = -std::numeric_limits<double>::infinity();
  for (std::size_t i = 0; i < c.n; ++i) h = std::max(h, c.y[i] + c.r[i]);
  return h;
}

double lens_area(double r1, double r2, double d) {
  if (!(d < r1 + r2)) return 0.0;
  const double r_small = std::min(r1, r2);
  if (d <= std::abs(r1 - r2)) return kPi * r_small * r_small;
  // Half chord from Heron's product, grouped so that the result is exactly symmetric
  // in r1, r2.
  const double diff = r1 - r2, sum = r1 + r2;
  const double q = (sum - d) * (d + sum) * ((d + diff) * (d - diff));
  const double half_chord = std::sqrt(std::max(q, 0.0)) / (2.0 * d);
  const double a1 = (d * d + r1 * r1 - r2 * r2) / (2.0 * d);  // centre 1 to chord (signed)
  const double a2 = (d * d + r2 * r2 - r1 * r1) / (2.0 * d);
  const double seg1 = r1 * r1 * t_minus_sin(2.0 * std::atan2(half_chord, a1));
  const double seg2 = r2 * r2 * t_minus_sin(2.0 * std::atan2(half_chord, a2));
  return 0.5 * (seg1 + seg2);
}

PackingDensity packing_density(const Config& c) {
  PackingDensity out;
  out.height = top_height(c);
  const double area = c.width * out.height;
  if (!(area > 0.0)) return out;
  double disks = 0;
  for (std::size_t i = 0; i < c.n; ++i) disks += kPi * c.r[i] * c.r[i];
  double lenses = 0;
  for_each_contact(c, [&](std::size_t i, std::size_t j, double d) {
    lenses += lens_area(c.r[i], c.r[j], d);
  });
  out.plain = disks / area;
  out.overlap_corrected = (disks - lenses) / area;
  return out;
}

InnerBox inner_box(const Config& c, double margin) {
  return {margin, c.width - margin, margin, top_height(c) - margin};
}

std::vector<int> contact_counts(const Config& c) {
  std::vector<int> counts(c.n, 0);
  for_each_contact(c, [&](std::size_t i, std::size_t j, double) {
    ++counts[i];
    ++counts[j];
  });
  return counts;
}

Coordination coordination(const Config& c, double margin) {
  const std::vector<int> counts = contact_counts(c);
  const InnerBox box = inner_box(c, margin);
  Coordination out;
  std::size_t ends = 0, inner_sum = 0;
  for (std::size_t i = 0; i < c.n; ++i) {
    ends += static_cast<std::size_t>(counts[i]);
    if (!inside(box, c, i)) continue;
    ++out.counted;
    inner_sum += static_cast<std::size_t>(counts[i]);
  }
  out.contacts = ends / 2;
  if (out.counted > 0)
    out.mean = static_cast<double>(inner_sum) / static_cast<double>(out.counted);
  return out;
}

Rdf radial_distribution(const Config& c, double margin, const RdfParams& p, double r_lo,
                        double r_hi) {
  return ring_statistics(c, margin, p, 1, [&](std::size_t i) {
    return c.r[i] >= r_lo && c.r[i] < r_hi ? 0 : -1;
  }).front();
}

int radius_class(double r, const RadiusClasses& classes) {
  if (classes.count == 0 || !(classes.width > 0.0)) return -1;
  const double t = (r - classes.r0) / classes.width;
  const double nearest = std::round(t);
  const double snapped = std::abs(t - nearest) <= 1e-9 ? nearest : t;
  const double top = static_cast<double>(classes.count);
  if (!(snapped >= 0.0) || snapped > top) return -1;
  if (snapped == top) return static_cast<int>(classes.count) - 1;
  return static_cast<int>(std::floor(snapped));
}

std::vector<std::size_t> class_histogram(const Config& c, const RadiusClasses& classes) {
  std::vector<std::size_t> counts(classes.count, 0);
  for (std::size_t i = 0; i < c.n; ++i)
    if (const int k = radius_class(c.r[i], classes); k >= 0) ++counts[static_cast<std::size_t>(k)];
  return counts;
}

ClassCoordination coordination_by_class(const Config& c, double margin,
                                        const RadiusClasses& classes) {
  const std::vector<int> counts = contact_counts(c);
  const InnerBox box = inner_box(c, margin);
  ClassCoordination out;
  out.mean.assign(classes.count, 0.0);
  out.counted.assign(classes.count, 0);
  std::vector<std::size_t> sums(classes.count, 0);
  for (std::size_t i = 0; i < c.n; ++i) {
    if (!inside(box, c, i)) continue;
    const int k = radius_class(c.r[i], classes);
    if (k < 0) continue;
    ++out.counted[static_cast<std::size_t>(k)];
    sums[static_cast<std::size_t>(k)] += static_cast<std::size_t>(counts[i]);
  }
  for (std::size_t k = 0; k < classes.count; ++k)
    if (out.counted[k] > 0)
      out.mean[k] = static_cast<double>(sums[k]) / static_cast<double>(out.counted[k]);
  return out;
}

std::vector<Rdf> spectral_rdf(const Config& c, double margin, const RdfParams& p,
                              const RadiusClasses& classes) {
  return ring_statistics(c, margin, p, classes.count,
                         [&](std::size_t i) { return radius_class(c.r[i], classes); });
}

KineticEnergy kinetic_energy(std::span<const double> mass, std::span<const double> vx,
                             std::span<const double> vy, std::span<const double> inertia,
                             std::span<const double> omega) {
  const std::size_t n = mass.size();
  const bool rotation = !inertia.empty() || !omega.empty();
  if (vx.size() != n || vy.size() != n || (rotation && (inertia.size() != n || omega.size() != n)))
    throw std::invalid_argument("kinetic_energy: arrays differ in length");
  KineticEnergy e;
  for (std::size_t i = 0; i < n; ++i) e.translational += 0.5 * mass[i] * (vx[i] * vx[i] + vy[i] * vy[i]);
  if (rotation)
    for (std::size_t i = 0; i < n; ++i) e.rotational += 0.5 * inertia[i] * omega[i] * omega[i];
  return e;
}

std::vector<double> time_derivative(std::span<const double> t, std::span<const double> f) {
  if (t.size() != f.size())
    throw std::invalid_argument("time_derivative: t and f differ in length");
  const std::size_t n = t.size();
  std::vector<double> df(n, 0.0);
  if (n < 2) return df;
  if (n == 2) {
    df[0] = df[1] = (f[1] - f[0]) / (t[1] - t[0]);
    return df;
  }
  for (std::size_t i = 1; i + 1 < n; ++i) {
    const double h1 = t[i] - t[i - 1], h2 = t[i + 1] - t[i];
    df[i] = (h1 * h1 * f[i + 1] - h2 * h2 * f[i - 1] + (h2 * h2 - h1 * h1) * f[i]) /
            (h1 * h2 * (h1 + h2));
  }
  {
    const double h1 = t[1] - t[0], h2 = t[2] - t[1];
    df[0] = -(2 * h1 + h2) / (h1 * (h1 + h2)) * f[0] + (h1 + h2) / (h1 * h2) * f[1] -
            h1 / (h2 * (h1 + h2)) * f[2];
  }
  {
    const double h1 = t[n - 2] - t[n - 3], h2 = t[n - 1] - t[n - 2];
    df[n - 1] = h2 / (h1 * (h1 + h2)) * f[n - 3] - (h1 + h2) / (h1 * h2) * f[n - 2] +
                (h1 + 2 * h2) / (h2 * (h1 + h2)) * f[n - 1];
  }
  return df;
}

}  // namespace dempack::analysis
