// Neighbour search: cell grid, Morton re-sort of the storage, Verlet lists with a skin.
//
// The list is "full": every particle owns the entries of all its partners, so each
// particle sums its own force and no two threads ever write the same memory. Entries
// of a particle are sorted by the partner's id (not its storage slot), which makes the
// summation order canonical: independent of thread count, storage order, sort interval
// and skin. Each particle's segment is padded to a multiple of the SIMD width with the
// ghost slot, so kernels never run remainder loops.
//
// A pair (i, j) is listed when d_ij < rc_ij + skin, with rc_ij = cutoff_factor (R_i+R_j)
// when the attraction is on and R_i + R_j (contact only) when it is off. The list stays
// valid until some particle has moved more than skin/2 since the build, because no pair
// can then have approached by more than the skin.
//
// Tangential history lives per list slot (`delta`) and is carried across rebuilds and
// re-sorts by the pair of ids, never by slot.
//
// Search structure for size ratios up to 1:7 and beyond: particles are split into size
// classes whose radii differ by at most 2x, each class with its own cell grid sized for
// its largest same-class pair. Particle i searches class B's grid only within its own
// reach f (R_i + R_max(B)) + skin, skipping cells whose nearest point is beyond it, so a
// small particle does not scan the area a large pair needs.
#pragma once

#include <cstdint>
#include <vector>

#include "runtime/store.hpp"

namespace dempack {

struct ListPolicy {
  bool attraction = false;
  double cutoff_factor = 3.0;  // used when attraction is on
  double skin = 0.0;
  double width = 0, height = 0;  // box, for the grid
  double r_max = 0;              // largest radius present
};

struct NeighborList {
  std::vector<std::int32_t> start;  // n + 1 offsets into j/delta, multiples of the SIMD width
  std::vector<std::int32_t> count;  // real (unpadded) entries per particle
  avec<std::int32_t> j;             // partner slots (ghost slot n in padding lanes)
  avec<double> delta;               // tangential elongation per entry
  std::size_t builds = 0;

  std::size_t entries() const { return count.empty() ? 0 : static_cast<std::size_t>(start.back()); }
};

// Maximum list cutoff of any pair for this policy (largest pair + skin).
double max_list_cutoff(const ListPolicy& p);

// Morton (Z-order) key of a cell.
std::uint32_t morton_key(int cx, int cy);

// Storage order sorted by (Morton key of the particle's cell, id): order[k] = old slot.
std::vector<std::int32_t> morton_order(const ParticleStore& s, const ListPolicy& p);

// Rebuilds `list` for the current positions (history carried over by id pairs) and
// records the reference positions. If `resort` is set, the storage is first permuted
// into Morton order (history and wall history follow). Uses TBB; deterministic.
void rebuild_neighbors(ParticleStore& s, NeighborList& list, const ListPolicy& p, bool resort);

// Brute-force reference (tests): for each slot, the partner slots within rc_ij + skin,
// sorted by partner id.
std::vector<std::vector<std::int32_t>> brute_force_neighbors(const ParticleStore& s, const ListPolicy& p);

}  // namespace dempack
