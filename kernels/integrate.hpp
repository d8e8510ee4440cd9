// Per-particle part of a step: the sum of the particle's pair results, wall contacts,
// gravity, background friction, and the leapfrog update (SPEC 5, 6), fused into one
// pass over the storage.
//
// Leapfrog with half-step velocities: the stored v and omega are v(t - dt/2). A step
// computes the forces F(t) from r(t) and v(t - dt/2), then
//   v(t + dt/2) = v(t - dt/2) + F(t)/m * dt_kick,   r(t + dt) = r(t) + v(t + dt/2) * dt.
// The first step uses dt_kick = dt/2 (v(dt/2) = v0 + a0 dt/2), which makes the scheme
// exact for constant acceleration. Gravity enters as an acceleration (-g), not as a
// force divided by the mass, so free fall has no mass round-off.
#pragma once

#include <atomic>
#include <cstddef>

#include "kernels/force_law.hpp"
#include "kernels/pair_kernel.hpp"
#include "runtime/neighbor.hpp"
#include "runtime/store.hpp"

namespace dempack::kernels {

struct StepParams {
  LawParams law;
  // Pair results to sum (kernels/pair_kernel.hpp); null: use s.fx, s.fy, s.tq, which
  // kernels::evaluate_pair_forces must then have filled.
  const NeighborList* pairs = nullptr;
  double width = 0, height = 0;
  bool walls[4] = {true, true, true, true};  // left, right, bottom, top
  double g = 0;        // used when gravity is on
  double gamma_b = 0;  // used when background friction is on
  double dt_kick = 0, dt_drift = 0;
  // Set (never cleared) when a wall overlap exceeds law.overlap_bound x the radius.
  std::atomic<bool>* wall_overlap_flag = nullptr;
  // The fused sweep: the pass also evaluates the pair batches [sweep_b0, sweep_b1) of
  // sweep_list with sweep_fn (a pair kernel), each batch before the first particle whose
  // sum needs it is advanced. A pair belongs to the row of its smaller slot, so once the
  // rows up to particle i are evaluated, particle i has all its results, and neither
  // side of a pair evaluated later has moved yet. Null sweep_fn: the pair phase has run
  // before the pass.
  PairKernelFn sweep_fn = nullptr;
  NeighborList* sweep_list = nullptr;
  std::size_t sweep_b0 = 0, sweep_b1 = 0;
  // A split list's far part (NeighborList::far_q0) in the same sweep, row by row, with
  // its own kernel (kernels::far_pair_kernel); null: none.
  PairKernelFn sweep_far_fn = nullptr;
  // Called for every range of batches in which sweep_fn found an overlap beyond the
  // guard's bound, while none of their particles has moved yet.
  void (*on_deep)(void* ctx, std::size_t b0, std::size_t b1) = nullptr;
  void* deep_ctx = nullptr;
  // Tests only: advance every particle with the scalar loop, the reference that the
  // AVX-512 blocks of 8 particles must match bit for bit.
  bool scalar = false;
};

struct FinishKey {
  Damping damping = Damping::None;
  bool friction = false, rotation = false, gravity = false, background = false;
  // The pair list is split (NeighborList::split(): a far part with two-double results);
  // the pass refuses a list of the other layout.
  bool split = false;
};

// Displacements since the last list build over a range of particles: the two largest
// squared displacements and the bounding box of the displacement vectors. A pair can have
// approached by at most |d_i| + |d_j|, so by at most the sum of the two largest
// displacements (tighter than twice the largest when one disk is an outlier). The box bounds
// how much any pair can have approached (|d_i - d_j| <= its diagonal) even when the
// whole bed moves together, e.g. in free fall (runtime/engine.cpp, rebuild rule).
struct Motion {
  // Default: the identity of `combine` (an empty range).
  double max_d2 = 0.0;     // the largest |d|^2
  double second_d2 = 0.0;  // the second largest |d|^2 (over distinct particles)
  double dx_min = 1e300, dx_max = -1e300, dy_min = 1e300, dy_max = -1e300;
  bool bad = false;  // a position or velocity became non-finite
  static Motion combine(const Motion& a, const Motion& b) {
    Motion m;
    m.bad = a.bad || b.bad;
    m.max_d2 = a.max_d2 > b.max_d2 ? a.max_d2 : b.max_d2;
    const double lo = a.max_d2 > b.max_d2 ? b.max_d2 : a.max_d2;
    const double s2 = a.second_d2 > b.second_d2 ? a.second_d2 : b.second_d2;
    m.second_d2 = lo > s2 ? lo : s2;
    m.dx_min = a.dx_min < b.dx_min ? a.dx_min : b.dx_min;
    m.dx_max = a.dx_max > b.dx_max ? a.dx_max : b.dx_max;
    m.dy_min = a.dy_min < b.dy_min ? a.dy_min : b.dy_min;
    m.dy_max = a.dy_max > b.dy_max ? a.dy_max : b.dy_max;
    return m;
  }
};

// Advances particles [begin, end) and returns their motion since the last list build.
using FinishFn = Motion (*)(ParticleStore& s, const StepParams& p, std::size_t begin, std::size_t end);
FinishFn select_finish_kernel(const FinishKey& key);

}  // namespace dempack::kernels
