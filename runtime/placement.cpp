#include "runtime/placement.hpp"

#include <algorithm>
#include <cmath>
#include <sstream>

namespace dempack {

PlacementResult place_particles(const SceneConfig& sc) {
  PlacementResult out;
  const std::size_t n = static_cast<std::size_t>(sc.count);
  out.particles.reserve(n);
  // Occupancy grid with cells of one maximum diameter: overlaps are only possible
  // with disks in the 3x3 block of cells around the candidate.
  const double cell = 2.0 * sc.radius_max;
  const int nx = std::max(1, static_cast<int>(std::ceil(sc.width / cell)));
  const int ny = std::max(1, static_cast<int>(std::ceil(sc.height / cell)));
  std::vector<std::vector<std::int32_t>> cells(static_cast<std::size_t>(nx) * static_cast<std::size_t>(ny));
  auto cell_of = [&](double v, double c, int nmax) { return std::min(nmax - 1, std::max(0, static_cast<int>(v / c))); };

  SplitMix64 rng(sc.seed);
  long long attempts = 0;
  while (out.particles.size() < n) {
    if (attempts >= sc.max_attempts) {
      std::ostringstream msg;
      msg << "placement: placed only " << out.particles.size() << " of " << n << " disks in "
          << attempts << " attempts (particles.max_attempts = " << sc.max_attempts
          << "); enlarge the box, reduce particles.count or raise particles.max_attempts";
      throw SceneError(msg.str());
    }
    ++attempts;
    const double r = sc.monosized() ? sc.radius_min : rng.uniform(sc.radius_min, sc.radius_max);
    const double x = rng.uniform(r, sc.width - r);
    const double y = rng.uniform(r, sc.height - r);
    const int cx = cell_of(x, cell, nx), cy = cell_of(y, cell, ny);
    bool free = true;
    for (int yy = std::max(0, cy - 1); free && yy <= std::min(ny - 1, cy + 1); ++yy)
      for (int xx = std::max(0, cx - 1); free && xx <= std::min(nx - 1, cx + 1); ++xx)
        for (std::int32_t k : cells[static_cast<std::size_t>(yy * nx + xx)]) {
          const ParticleInit& q = out.particles[static_cast<std::size_t>(k)];
          const double dx = q.x - x, dy = q.y - y, rs = q.r + r;
          if (dx * dx + dy * dy < rs * rs) {
            free = false;
            break;
          }
        }
    if (!free) continue;
    cells[static_cast<std::size_t>(cy * nx + cx)].push_back(static_cast<std::int32_t>(out.particles.size()));
    ParticleInit p;
    p.x = x;
    p.y = y;
    p.r = r;
    out.particles.push_back(p);
  }
  out.attempts = attempts;
  return out;
}

}  // namespace dempack
