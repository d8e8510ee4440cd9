// Neighbour search: cell grid, Morton re-sort of the storage, Verlet lists with a skin.
//
// Two views of the same neighbour set:
// - the *full* list: every particle holds all its partners, sorted by the partner's id
//   (not its storage slot), with no padding (no kernel runs SIMD over it);
// - the *pair* list: every pair once, in the row of its *owner*, a row's pairs by
//   ascending partner id, padded at the end to the SIMD width. A pair's two sides
//   (pi, pj) are always (smaller id, larger id), whoever owns it, so the kernel computes
//   every pair the same way whatever the storage order.
// The pair kernel evaluates each pair once (exact Newton's third law, half the work of a
// full list, no padding waste per particle) and writes its result to the pair's own
// slot, so no two threads ever write the same memory. Each particle then sums its pairs
// through `inc`, in the order of its full list, i.e. by partner id: the summation order
// is canonical, independent of thread count, storage order, sort interval, skin, SIMD
// width and owner rule.
//
// Two owner rules (ListPolicy::own_by_slot), with the same results to the bit:
// - by id (the smaller id owns): a particle's owned pairs are the tail of its full list
//   and contiguous in its row, so its sum reads them without an index. Fastest while
//   the pair results stay in cache (the paper's 5000 disks).
// - by slot (the smaller storage slot owns): a particle's pairs are all in its own row or
//   in the rows of the slots before it, which the Morton order puts close by. Once the
//   rows up to slot i are evaluated, particles up to i can be advanced: one thread then
//   sweeps pair rows and particles together (runtime/engine.cpp), and reads each result
//   back while it is still in cache. With ownership by id the partner-owned results lie
//   anywhere in memory (ids follow the random placement), which costs at large N.
//
// A pair (i, j) is listed when d_ij < rc_ij + skin, with rc_ij = cutoff_factor (R_i+R_j)
// when the attraction is on and R_i + R_j (contact only) when it is off. The list stays
// valid while no pair can have approached by more than the skin (runtime/engine.cpp checks
// two bounds on |d_i - d_j|: 2 max |d| and the displacements' bounding-box diagonal). The
// classic form of the rule: until some particle has moved more than skin/2, because no pair
// can then have approached by more than the skin.
//
// The pair list may have a second part, whose pairs the build flags by distance: with
// the attraction the far pairs (beyond R_i + R_j + skin: the attraction alone until the
// next build), without it the loose ones (apart by more than ListPolicy::loose_gap at
// the build), so that whole batches of each part take the kernel's cheap paths. Where a
// pair lies never changes a bit: the sums run in the full list's order.
//
// Tangential history lives per pair (`delta`) and is carried across rebuilds and
// re-sorts by the pair of ids, never by slot.
//
// Search structure for size ratios up to 1:7 and beyond: particles are split into size
// classes whose radii differ by at most 2x, each class with its own cell grid sized for
// its largest same-class pair. Particle i searches class B's grid only within its own
// reach f (R_i + R_max(B)) + skin, over the rows of cells within it, so a small particle
// does not scan the area a large pair needs. Contacts-only grids use cells of the full
// same-class cut and scan whole rows; attraction grids use half-cut cells and clip each
// row to the reach circle (runtime/neighbor.cpp, make_search).
#pragma once

#include <cstdint>
#include <vector>

#include "kernels/simd.hpp"
#include "runtime/store.hpp"

namespace dempack {

struct ListPolicy {
  bool attraction = false;
  double cutoff_factor = 3.0;  // used when attraction is on
  double skin = 0.0;
  double width = 0, height = 0;  // box, for the grid
  double r_max = 0;              // largest radius present
  bool own_by_slot = false;      // the owner rule (see above)
  // The candidates' sort on 64-bit keys at any size, as beyond 65536 particles (where
  // ids and slots no longer fit the 32-bit keys' 16 bits each): the same lists; tests.
  bool sort_keys64 = false;
  // With the attraction: the pairs beyond R_i + R_j + skin at the build (a margin for
  // rounding aside) kept apart from the others in the pair arrays (NeighborList::far_q0),
  // so that whole batches of them take the attraction alone. Such a pair cannot touch
  // before the next build, which comes before any pair can have approached by the skin.
  // The same results to the bit either way (tests turn it off to check that).
  bool split_far = true;
  // Without the attraction: the pairs whose gap d - (R_i + R_j) exceeds loose_gap at the
  // build kept in a second part of the pair arrays (NeighborList::loose_q0), so that the
  // pairs touching at the build fill their own batches and most batches of the second
  // part stay all apart (the kernel's cheap path) until the next build. Negative: off.
  // Only the layout changes: the same results to the bit (tests turn it off to check).
  double loose_gap = -1.0;
};

struct NeighborList {
  // Full list.
  std::vector<std::int32_t> start;  // n + 1 offsets into inc
  std::vector<std::int32_t> count;  // real (unpadded) entries per particle
  avec<std::int32_t> inc;           // pair of each entry: 2 * pair + (1 if this particle is its pj side: the larger id)
  // Pair list. Where split (far_start not empty; ListPolicy::split_far), in two parts: the pairs that
  // may touch before the next build, [0, pairs()) in the owners' rows from pair_start,
  // padded to far_q0; then the far pairs, apart until then (no elongation, and the
  // attraction alone: kernels::far_pair_kernel), owner i's from far_q0 + far_start[i],
  // padded to the end. A row is in partner-id order in either part.
  std::vector<std::int32_t> pair_start;  // n + 1: near pairs owned by each slot (unpadded)
  std::vector<std::int32_t> far_start;   // n + 1 where split, else empty: far pairs owned by each slot, from far_q0
  std::size_t far_q0 = 0;                // first far pair (a multiple of the SIMD width) where split
  // Contact lists with a loose part (ListPolicy::loose_gap): the pairs touching or
  // nearly touching at the build in the owners' rows from pair_start, padded to
  // loose_q0; then the others, owner i's from loose_q0 + loose_start[i], padded to the
  // end. Both parts are contact pairs (history, three-double results, the contact
  // kernel); an owner's near pairs are its rows in both parts, each in partner-id order.
  std::vector<std::int32_t> loose_start;  // n + 1 where there is a loose part, else empty
  std::size_t loose_q0 = 0;
  avec<std::int32_t> pi, pj;             // slots of the smaller and the larger id; padding lanes (ghost, 0)
  avec<double> delta;                    // tangential elongation per pair (0 for every far pair)
  // Per pair, the id of the side that is not its owner: what the next rebuild's history
  // carry looks up in the owner's row.
  std::vector<std::int32_t> partner_id;
  bool by_slot = false;  // the owner rule it was built with
  // Last evaluation, three doubles per pair side by side (pair q at 3q): the force on the
  // pi side (x, y) and the tangential component. Interleaved, so that the finish pass, which
  // visits a particle's pairs in partner-id order (scattered q), touches one cache line
  // per pair instead of three.
  // A split list's far pairs have no tangential force (it is +0.0): their results are
  // two doubles (x, y) from 3 far_q0, pair q at 3 far_q0 + 2 (q - far_q0) (res_of).
  avec<double> pres;
  bool far_pair(std::size_t q) const { return split() && q >= far_q0; }
  std::size_t res_of(std::size_t q) const { return far_pair(q) ? 3 * far_q0 + 2 * (q - far_q0) : 3 * q; }
  double pfx(std::size_t q) const { return pres[res_of(q)]; }
  double pfy(std::size_t q) const { return pres[res_of(q) + 1]; }
  double pft(std::size_t q) const { return far_pair(q) ? 0.0 : pres[3 * q + 2]; }
  std::size_t builds = 0;
  // Lane tables of the finish pass's sums (kernels::sum_pairs_lanes), for the aligned
  // blocks of 8 slots (slots 8b .. 8b + 7, b < n / 8): block b has K_b steps
  // [lane_start[b], lane_start[b + 1]), K_b its largest count. Step k holds, per lane l,
  // the offset in pres of the k-th entry of slot 8b + l (its entries in the full list's
  // order, so the sum's order), and lane_side[k] a bit per lane: set where that entry is
  // the pair's pj side (fx, fy negated). A lane with fewer entries points at lane_pad,
  // four doubles of -0.0, the exact identity of addition. Valid while lanes_for == builds.
  avec<std::int32_t> lane_off;
  std::vector<std::uint8_t> lane_side;
  // Per step, a bit per lane set where that entry is a far pair of a split list (its
  // tangential lane is not a result: the sum skips it, as adding +0.0 would change no
  // sum, which starts at +0.0 and so is never -0.0). Empty where not split.
  std::vector<std::uint8_t> lane_far;
  std::vector<std::int32_t> lane_start;
  std::size_t lane_pad = 0;
  std::size_t lanes_for = static_cast<std::size_t>(-1);

  std::size_t entries() const { return count.empty() ? 0 : static_cast<std::size_t>(start.back()); }
  // The partner slot of full-list entry k: the other side of its pair. (Only the cold
  // paths read it: state export, failure messages, tests; no kernel does, so the build
  // keeps no array of partner slots.)
  std::size_t partner(std::size_t k) const {
    const auto v = static_cast<std::size_t>(inc[k]);
    return static_cast<std::size_t>((v & 1) ? pi[v >> 1] : pj[v >> 1]);
  }
  // The pairs of the first part: the near pairs where split, the touching ones where there
  // is a loose part, else all pairs.
  std::size_t pairs() const { return pair_start.empty() ? 0 : static_cast<std::size_t>(pair_start.back()); }
  std::size_t far_pairs() const { return far_start.empty() ? 0 : static_cast<std::size_t>(far_start.back()); }
  std::size_t loose_pairs() const { return loose_start.empty() ? 0 : static_cast<std::size_t>(loose_start.back()); }
  // All pairs that can touch before the next build (with history, the guard's pairs).
  std::size_t contact_pairs() const { return pairs() + loose_pairs(); }
  bool split() const { return !far_start.empty(); }
  bool has_loose() const { return !loose_start.empty(); }
  // Batches of the whole pair arrays, of the near part (the contact kernel's: both parts
  // of a list with a loose part), of the first part alone, and of the far part.
  std::size_t pair_batches() const { return pi.size() / simd::W; }
  std::size_t near_batches() const { return split() ? far_q0 / simd::W : pair_batches(); }
  std::size_t first_batches() const { return split() ? far_q0 / simd::W : has_loose() ? loose_q0 / simd::W : pair_batches(); }
  // Batches holding the first-part / far / loose pairs of the owners in slots [a, b) begin at these.
  std::size_t near_batch_of(std::size_t a) const { return static_cast<std::size_t>(pair_start[a]) / simd::W; }
  std::size_t far_batch_of(std::size_t a) const { return (far_q0 + static_cast<std::size_t>(far_start[a])) / simd::W; }
  std::size_t loose_batch_of(std::size_t a) const { return (loose_q0 + static_cast<std::size_t>(loose_start[a])) / simd::W; }
  // f(q0, q1) for each range of contact pairs: the first part's and the loose part's.
  template <class F>
  void for_each_contact_range(F&& f) const {
    f(std::size_t{0}, pairs());
    if (has_loose()) f(loose_q0, loose_q0 + loose_pairs());
  }
  // The same for the contact pairs owned by the slots [a, b).
  template <class F>
  void for_each_contact_range(std::size_t a, std::size_t b, F&& f) const {
    f(static_cast<std::size_t>(pair_start[a]), static_cast<std::size_t>(pair_start[b]));
    if (has_loose()) f(loose_q0 + static_cast<std::size_t>(loose_start[a]), loose_q0 + static_cast<std::size_t>(loose_start[b]));
  }
  // Elongation of full-list entry k (the pair's, seen from either side: both are equal).
  double entry_delta(std::size_t k) const { return delta[static_cast<std::size_t>(inc[k] >> 1)]; }
};

// Maximum list cutoff of any pair for this policy (largest pair + skin).
double max_list_cutoff(const ListPolicy& p);

// Morton (Z-order) key of a cell.
std::uint32_t morton_key(int cx, int cy);

// Storage order sorted by (Morton key of the particle's cell, id): order[k] = old slot.
std::vector<std::int32_t> morton_order(const ParticleStore& s, const ListPolicy& p);

// Buffers reused across rebuilds (the carried history, per-block candidates), so that a
// rebuild allocates little once sizes have settled (the threads' search grids are
// built afresh).
struct NeighborScratch {
  // The previous list's pair arrays (swapped out at each rebuild).
  std::vector<std::int32_t> old_pair_start;
  std::vector<std::int32_t> old_loose_start;  // and the old loose part's rows (empty if it had none)
  std::vector<std::int32_t> old_partner_id;
  avec<double> old_delta;
  struct Block {
    std::vector<std::pair<std::int32_t, std::int32_t>> items;  // (partner id, slot), sorted per particle; a grow-only buffer (its size is not the count: see offs and NeighborList::count)
    std::vector<std::int32_t> ids;   // several threads: the items' ids alone, at the items' offsets (what partner_rank searches)
    std::vector<std::int32_t> offs;  // per particle: its first item
    std::vector<std::int32_t> below;  // per particle: how many partners have a smaller id (its first items)
    std::vector<std::int32_t> nown;   // per particle: how many pairs it owns (partners in later slots)
    std::vector<std::uint64_t> ownmask;  // owner by slot, per particle with at most 64 items: bit e set if it owns item e
    std::vector<std::int32_t> nfar;      // split lists: per particle, how many of its owned pairs are far (or loose)
    std::vector<std::uint64_t> farmask;  // two parts, per particle with at most 64 items: bit e set if item e is far (or loose)
    std::int64_t entries = 0, pairs = 0, far = 0;  // full-list entries, owned pairs (near and far), far pairs of the block
  };
  std::vector<Block> blocks;
  std::vector<std::int64_t> ebase, pbase, fbase;  // per block: first full-list entry, first near pair, first far pair
  std::vector<std::int32_t> pos;  // the one-thread visit's next free pair per owner (split: near and far, side by side)
  std::vector<double> cand_frac;  // per thread, its share of the candidate pass's blocks (adapted to the measured times)
  std::vector<double> fill_frac;  // the same for the fill of the lists (several threads)
  // Per-thread ranges of slots, one per thread of the calling arena (t's range is
  // [parts[t], parts[t + 1])): the engine's step partition (Simulation::update_parts).
  // Each phase of the build then gives thread t the particles of its range, so the
  // lists and records it writes are those it reads in the steps. Empty or stale
  // (another size): an even split. It never changes the list.
  std::vector<std::size_t> parts;
  // Seconds spent re-sorting the storage (the Morton order and the permutation), summed
  // over the rebuilds that re-sorted: the engine reports them as its sort phase.
  double sort_seconds = 0.0;
};

// Rebuilds `list` for the current positions (history carried over by id pairs) and
// records the reference positions. If `resort` is set, the storage is first permuted
// into Morton order (history and wall history follow). Uses TBB; deterministic.
void rebuild_neighbors(ParticleStore& s, NeighborList& list, const ListPolicy& p, bool resort,
                       NeighborScratch& scratch);
void rebuild_neighbors(ParticleStore& s, NeighborList& list, const ListPolicy& p, bool resort);

// Brute-force reference (tests): for each slot, the partner slots within rc_ij + skin,
// sorted by partner id.
std::vector<std::vector<std::int32_t>> brute_force_neighbors(const ParticleStore& s, const ListPolicy& p);

}  // namespace dempack
