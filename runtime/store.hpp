// Particle storage: structure of arrays with stable ids.
//
// Index i is a storage slot; `id[i]` is the particle's permanent identity. Storage is
// periodically permuted (Morton order of the neighbour grid's cells, ties broken by id)
// so that neighbours sit close in memory; everything that must survive a permutation is
// either a per-particle array here (permuted together) or keyed by ids (pair history,
// see NeighborList). `slot_of_id` is the inverse permutation, used to visit particles in
// id order (state hash, output, canonical reductions).
//
// Each array has n + 1 entries: slot n is a "ghost" far outside the box with zero
// radius, which padded neighbour-list lanes point at; it never interacts.
#pragma once

#include <array>
#include <bit>
#include <cstdint>
#include <vector>

#include <xsimd/xsimd.hpp>

namespace dempack {

template <class T>
using avec = std::vector<T, xsimd::aligned_allocator<T, 64>>;

enum WallIndex : int { kWallLeft = 0, kWallRight = 1, kWallBottom = 2, kWallTop = 3 };

struct ParticleStore {
  std::size_t n = 0;
  avec<double> x, y, vx, vy, theta, omega;  // state (v, omega: leapfrog half-step values)
  // Pair force and torque sums, for tests and benchmarks only (kernels::evaluate_pair_forces
  // sizes them): the engine's finish pass sums each particle's pair results and uses them
  // at once, so a simulation keeps these empty.
  avec<double> fx, fy, tq;
  avec<double> r, m, inv_m, inv_I;          // per-particle constants
  avec<double> x_ref, y_ref;                // positions at the last neighbour-list build
  std::array<avec<double>, 4> wall_delta;   // tangential elongation per wall
  // The pair kernel's packed copy of what it reads: one 64-byte record per slot (n + 1),
  // fields kRecX..kRecM. On AVX-512 the kernel loads a batch's 8 records and transposes
  // them, where it would gather 6-7 scattered fields per side. refresh_records() writes
  // them from the arrays (every list rebuild does); the finish pass then updates x, y, v
  // and omega as it advances them. The eighth field, kRecPad, is 0 (a record is one
  // 64-byte line).
  // x, y and R lead, so that a kernel that needs only them (kernels::far_pair_kernel)
  // loads and transposes the records' first halves (simd::load_transpose4).
  static constexpr std::size_t kRec = 8;
  enum RecField : std::size_t { kRecX = 0, kRecY, kRecR, kRecM, kRecVx, kRecVy, kRecOmega, kRecPad };
  static std::uint8_t wall_flag(const ParticleStore& s, std::size_t i) {
    bool any = false;  // by bits: a -0.0 is reset to +0.0 like any other elongation
    for (const auto& w : s.wall_delta) any |= std::bit_cast<std::uint64_t>(w[i]) != 0;
    return any ? 1 : 0;
  }
  avec<double> rec;
  // The finish pass's own flags, one byte per slot (n + 1): 1 if some wall elongation
  // of the particle may be non-zero (wall_flag), else 0, so that a disk away from the
  // walls has its four elongations reset only once. Kept in the records' eighth field
  // before, the AVX-512 pass gathered eight lines for them per eight disks.
  // refresh_records() writes them, the finish pass keeps them.
  avec<std::uint8_t> wall_any;
  std::vector<std::int64_t> id;
  std::vector<std::int32_t> slot_of_id;

  void resize(std::size_t count);
  void set_ghost();  // (re)writes slot n
  // The work of the two below can be split by `parts`, one range of slots per thread of
  // the calling arena ([parts[t], parts[t + 1]), parts.back() == n): thread t then
  // writes the slots that it advances in the engine's steps (runtime/engine.cpp,
  // update_parts), and no line moves between the cores afterwards. Empty (or not
  // matching): an even split. The result is the same either way.
  void refresh_records(const std::vector<std::size_t>& parts = {});  // rec of every slot, ghost included, from the arrays
  // Applies `order` (new slot k takes old slot order[k]) to every per-particle array, in
  // place (no array is allocated).
  void permute(const std::vector<std::int32_t>& order, const std::vector<std::size_t>& parts = {});
};

}  // namespace dempack
