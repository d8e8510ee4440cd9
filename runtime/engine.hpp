// The simulation: state, neighbour lists, the selected kernels, and the step loop.
//
// One step (SPEC 6): rebuild the neighbour list if some particle moved more than
// skin/2 since the last build (re-sorting the storage into Morton order every
// `sort_every` builds); evaluate pair forces (one specialized kernel); then walls,
// gravity, background friction and the leapfrog update in one fused pass. All loops
// run under a TBB arena of the requested width. Each pair is evaluated once into its own
// result slot and each particle sums its pairs in partner-id order, and every reduction
// has a fixed order, so the state after any number of steps is bit-identical for every
// thread count, skin, sort interval and SIMD width.
#pragma once

#include <array>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include <tbb/task_arena.h>

#include "kernels/integrate.hpp"
#include "kernels/pair_kernel.hpp"
#include "runtime/neighbor.hpp"
#include "runtime/scene.hpp"
#include "runtime/store.hpp"

namespace dempack {

// A run stopped by the engine's guard (non-finite state, coincident centres, overlap
// beyond the bound). The message names the particles (by id), the step and the likely
// cause; the guard also gives them as fields (failure.json of `dempack run`).
class SimulationError : public std::runtime_error {
 public:
  struct Details {
    std::string kind;                // "non_finite", "coincident_centres", "pair_overlap", "wall_overlap"; "" = other
    std::int64_t step = -1;          // the engine's step count when it stopped
    double time = 0.0;               // step * dt (s)
    std::vector<std::int64_t> ids;   // the particles named (non_finite: all non-finite ones)
    std::string cause;               // the likely cause, in words
  };
  using std::runtime_error::runtime_error;
  SimulationError(const std::string& message, Details details)
      : std::runtime_error(message), details_(std::move(details)) {}
  const Details& details() const { return details_; }

 private:
  Details details_;
};

// Which particle of a pair owns it in the pair list (runtime/neighbor.hpp): the same
// results to the bit either way, only the speed differs.
enum class PairOwner { Auto, Id, Slot };

struct EngineOptions {
  int threads = 0;             // 0 = all cores
  bool deterministic = false;  // recorded only: results are always deterministic (see above)
  // Auto: by slot from kSlotOwnerFrom particles on, by id below. Measured on the
  // project's machine (1 MiB L2 per core, docs/performance.md, session 8): one thread's
  // pair and finish time per particle-step is the same both ways at 1e4 disks, 15%
  // higher by slot at 5000 and 30-40% lower at 2e4 and 5e4.
  PairOwner pair_owner = PairOwner::Auto;
  static constexpr std::size_t kSlotOwnerFrom = 12000;
  // With the attraction, the pairs that cannot touch before the next build apart in the
  // pair list (ListPolicy::split_far); off: one part. The same results to the bit.
  bool split_far = true;
  // Without the attraction, the pairs apart by more than kLooseGapOfSkin x the skin at the
  // build in a part of their own (ListPolicy::loose_gap); off: one part. The same bits.
  // Auto: from loose_min_pairs_per_disk contact pairs per disk in the last list.
  bool split_loose = true;
  static constexpr double kLooseGapOfSkin = 0.1;
  double loose_min_pairs_per_disk = 3.2;
  // Under the slot rule too (from kSlotOwnerFrom disks on). Off: there the one-thread
  // step runs the pair rows and the particles as one sweep, which a second part's rows
  // break up, and above 32768 disks the flag needs the 64-bit sort keys (paper-poly-soft
  // at 5e4 disks: loop 1.04, docs/performance.md, "Session 20"). Tests turn it on.
  bool loose_by_slot = false;
};

// The effects actually simulated: a scene switch that is on *and* a non-zero parameter.
struct ResolvedEffects {
  bool gravity = false, friction = false, rotation = false, attraction = false, background = false;
  kernels::Damping damping = kernels::Damping::None;
  std::array<bool, 4> walls{};
  std::string describe() const;
};
ResolvedEffects resolve_effects(const SceneConfig& sc);
kernels::LawParams law_params(const SceneConfig& sc);

struct PhaseTimes {  // seconds spent per phase
  // neighbor: the list builds with the guard's scan of each new list and the threads' new
  // ranges, less the builds' re-sorts of the storage, which are `sort` (the Morton order
  // and the permutation; 0 where no build re-sorted).
  double pair = 0, neighbor = 0, sort = 0, integrate = 0;
  // One thread runs the pair phase and the finish pass as one sweep (runtime/engine.cpp):
  // pair and integrate then hold the split of that time measured on the steps run in two
  // phases, and `fused` the fused steps' time, split in the same proportion by
  // `split()`.
  double fused = 0;
  PhaseTimes split() const {
    PhaseTimes t = *this;
    const double sampled = pair + integrate;
    const double share = sampled > 0 ? pair / sampled : 0.5;
    t.pair += share * fused;
    t.integrate += (1.0 - share) * fused;
    t.fused = 0;
    return t;
  }
};

// Everything of a simulation that determines its future (a checkpoint), in id order:
// the particle state, the reference positions of the current neighbour list (so that a
// restored run rebuilds exactly the list the uninterrupted run holds, and its rebuild
// schedule, list_builds and peak overlap stay identical), the wall and pair
// elongations, and the counters. The neighbour list itself is rebuilt on restore.
struct HistoryEntryIds {
  std::int64_t a, b;  // a < b
  double delta;
};
struct EngineState {
  std::int64_t steps = 0;
  std::vector<double> x, y, vx, vy, theta, omega, r, x_ref, y_ref;
  std::array<std::vector<double>, 4> wall_delta;
  std::vector<HistoryEntryIds> history;  // every non-zero pair elongation, a < b, ascending
  bool need_rebuild = false, force_resort = false;
  std::uint64_t list_builds = 0, builds_since_sort = 0;
  double peak_overlap = 0.0;
  long long placement_attempts = 0;
};

class Simulation {
 public:
  // Places particles per SPEC 8 (or takes the scene's explicit list).
  Simulation(const SceneConfig& scene, const EngineOptions& opt);
  // Starts from the given particles.
  Simulation(const SceneConfig& scene, const std::vector<ParticleInit>& init, const EngineOptions& opt);
  // Restores a saved state (a checkpoint) for `scene`, which must be the scene it was
  // saved from. Continuing gives bit-identical results to the uninterrupted run, for any
  // thread count. Throws SimulationError if the state does not fit the scene.
  Simulation(const SceneConfig& scene, const EngineState& state, const EngineOptions& opt);
  ~Simulation();
  Simulation(const Simulation&) = delete;
  Simulation& operator=(const Simulation&) = delete;

  void step();
  void run_steps(std::int64_t count);

  std::int64_t steps() const { return steps_; }
  double time() const { return static_cast<double>(steps_) * scene_.dt; }
  const SceneConfig& scene() const { return scene_; }
  const ParticleStore& store() const { return store_; }
  const NeighborList& neighbors() const { return list_; }
  const ResolvedEffects& effects() const { return effects_; }
  const kernels::PairKernelKey& pair_key() const { return pair_key_; }
  const kernels::FinishKey& finish_key() const { return finish_key_; }
  // The finish kernel's parameters as the next step would use them (dt_kick aside).
  const kernels::StepParams& step_params() const { return step_params_; }
  PhaseTimes phase_times() const { return times_.split(); }
  double skin() const { return policy_.skin; }
  // The neighbour lists' policy (skin, owner rule, layout), as the engine builds them.
  const ListPolicy& list_policy() const { return policy_; }
  // True if pairs belong to their smaller storage slot (else to their smaller id).
  bool pairs_owned_by_slot() const { return policy_.own_by_slot; }
  int threads() const { return threads_; }
  bool deterministic() const { return opt_.deterministic; }
  // False once the displacements since the last build may have let a pair approach by
  // the skin: the next step rebuilds the list before it is used.
  bool list_valid() const { return !need_rebuild_; }
  // True if the current state passes every check of the engine's guard (overlaps within
  // the bound, no coincident centres), so that no later guard stop can reject it (the
  // driver keeps such a state as its one last good copy). Changes nothing (not even the
  // peak overlap). With the list due for a rebuild it still decides when no pair beyond
  // the list can have come within the bound, and says false otherwise.
  bool passes_guard() const;
  long long placement_attempts() const { return placement_attempts_; }
  std::size_t list_builds() const { return list_.builds; }

  // Kinetic energy (translational, rotational), summed in id order.
  std::pair<double, double> kinetic_energy() const;
  // Largest pair overlap relative to the smaller radius, over listed pairs, now.
  double max_relative_overlap() const;
  // Largest overlap (pair: relative to the smaller radius; wall: to the radius) seen at
  // any neighbour-list build so far.
  double peak_relative_overlap() const { return peak_overlap_; }
  // FNV-1a 64 of the raw state in id order: x, y, vx, vy, theta, omega, the four wall
  // elongations, then every non-zero pair elongation as (partner id, delta), ascending.
  std::uint64_t state_hash() const;

  // Copies of the per-particle arrays in id order (for output and analysis);
  // positions_only: x, y and r only (the others stay empty).
  struct IdOrdered {
    std::vector<double> x, y, vx, vy, theta, omega, r, m;
    std::vector<std::int64_t> id;
  };
  IdOrdered id_ordered(bool positions_only = false) const;
  // Bytes held by the engine's particle storage, neighbour list and rebuild buffers
  // (capacities; the search grids, allocated within each rebuild, are not included).
  std::size_t memory_bytes() const;

  // Pair history in id terms (tests): (id_a, id_b, delta) for every non-zero entry.
  struct HistoryEntry {
    std::int64_t a, b;
    double delta;
  };
  std::vector<HistoryEntry> pair_history() const;

  // The state that determines the future (see EngineState).
  // With `walls`, a compact copy (the driver's last good state): r and wall_delta are
  // left empty, and the non-zero wall elongations go to walls[w] as (index in id order,
  // delta), bit-exact. Without it, the full state (a checkpoint).
  using SparseWalls = std::array<std::vector<std::pair<std::uint32_t, double>>, 4>;
  EngineState save_state(SparseWalls* walls = nullptr) const;
  // The same compact copy in two halves: snapshot() copies the state in storage order,
  // each thread its own range of slots (the step partition), so it reads no cache line
  // of the other core, which would then have to take it back at its next write (on two
  // core complexes the id-ordered save_state every 50 steps cost the driver's 2-thread
  // loop 6-20%). state_of() turns a snapshot into exactly what save_state(walls) returned
  // at that step; the driver calls it only after a guard stop.
  struct Snapshot {
    struct Part {
      std::vector<std::int64_t> id;
      std::vector<double> x, y, vx, vy, theta, omega, x_ref, y_ref;
      std::array<std::vector<std::pair<std::int64_t, double>>, 4> walls;  // (id, delta), non-zero bits
      std::vector<HistoryEntryIds> history;  // the non-zero elongations of the range's rows
    };
    std::vector<Part> parts;
    EngineState meta;  // the scalars; its arrays are empty
  };
  Snapshot snapshot() const;
  EngineState state_of(const Snapshot& snap, SparseWalls& walls) const;
  // Sets the elongation of every listed pair from `history` (keyed by ids, either
  // order); pairs not named get 0. Throws SimulationError if a named pair is not listed.
  void install_pair_history(const std::vector<HistoryEntryIds>& history);

  // Forces a list rebuild before the next step (optionally with a Morton re-sort).
  void request_rebuild(bool resort);

 private:
  void init_state(const std::vector<ParticleInit>& init);
  void setup(const std::vector<ParticleInit>& init);
  void rebuild();
  void update_parts();
  // Several threads, a list that stays valid: up to max_steps steps in one parallel
  // region (run_steps). Returns the steps it completed.
  std::int64_t run_region(std::int64_t max_steps);
  // Part u's pairs (the batches from its first owned pair) and its finish pass, with
  // their costs counted for the balance (update_parts); the pairs return when they ended.
  std::chrono::steady_clock::time_point pair_part(std::size_t u);
  void finish_part(std::size_t u);
  // The end of a step once the particles have moved: the step count, the checks that
  // stop a run, the rebuild rule.
  void end_step(const kernels::Motion& motion);
  [[noreturn]] void fail_non_finite();
  void check_overlaps();
  // Deepest pair and deepest wall contact, as parallel reductions whose result does not
  // depend on the split: the larger ratio wins, ties go to the smaller ids.
  struct Worst {
    double ratio = 0.0;
    std::int64_t a = -1, b = -1;  // pair ids, or (particle id, wall index)
    std::size_t i = 0, j = 0;     // slots (j unused for walls)
    double dist = 0.0;            // pairs: the centres' distance
  };
  static Worst better(const Worst& x, const Worst& y);
  Worst pair_worst(std::size_t q) const;  // pair q of the list, now
  // Throws if the deepest pair (wp) or wall contact (ww) is beyond the guard's bound.
  void judge_overlaps(const Worst& wp, const Worst& ww);
  // StepParams::on_deep of the fused sweep: folds the pairs of batches [b0, b1) into
  // sweep_worst_.
  static void note_deep(void* self, std::size_t b0, std::size_t b1);
  std::pair<Worst, Worst> deepest_overlaps() const;
  EngineState state_scalars() const;  // a saved state's scalars (steps, flags, counters); arrays empty
  double guard_bound() const { return steps_ == 0 ? 1.0 : scene_.max_overlap_fraction; }

  SceneConfig scene_;
  EngineOptions opt_;
  int threads_ = 1;
  std::unique_ptr<tbb::task_arena> arena_;
  ParticleStore store_;
  NeighborList list_;
  NeighborScratch scratch_;
  ListPolicy policy_;
  ResolvedEffects effects_;
  kernels::PairKernelKey pair_key_;
  kernels::FinishKey finish_key_;
  kernels::PairKernelFn pair_fn_ = nullptr;
  kernels::FinishFn finish_fn_ = nullptr;
  kernels::StepParams step_params_;
  // From here to times_: written by the calling thread at every step. Their own cache
  // lines (alignas), apart from what the other threads read in a step's parallel
  // region (the arrays' pointers above, the ranges and counters below), so that a
  // step's bookkeeping invalidates none of those in the other core's cache.
  alignas(64) std::int64_t steps_ = 0;
  bool need_rebuild_ = true;
  bool force_resort_ = true;
  std::size_t builds_since_sort_ = 0;
  long long placement_attempts_ = 0;
  double peak_overlap_ = 0.0;
  double r_min_ = 0.0;
  // Set by the kernels on any thread, read by all in a step's region: a line of its own.
  alignas(64) std::atomic<bool> deep_overlap_{false};
  // A wall contact beyond the bound, flagged by the finish pass: apart from the pairs'
  // flag, which says that the step must stop before anything moves, so that a thread
  // that reads the pairs' flag after the other thread's finish pass cannot take the one
  // for the other.
  alignas(64) std::atomic<bool> wall_deep_{false};
  // The fused sweep's guard: set when a batch had a pair beyond the bound, with the
  // deepest such pair at the step's start.
  alignas(64) bool sweep_deep_ = false;
  Worst sweep_worst_;  // set by the kernels: some overlap beyond the guard's bound
  PhaseTimes times_;
  // The particle ranges of the threads (update_parts), for the list of build parts_built_.
  alignas(64) std::vector<std::size_t> part_;
  std::size_t parts_built_ = static_cast<std::size_t>(-1);
  struct alignas(64) PartMotion {  // one cache line each: written by one thread per step
    kernels::Motion m;
  };
  std::vector<PartMotion> part_motion_;
  // Measured balance (update_parts): per thread, its busy time in the pair phase and the
  // finish pass since the last partition, the work it did there (pairs, particles),
  // and its smoothed cost per pair and per particle (0: not measured yet).
  struct alignas(64) ThreadLoad {  // one cache line each: every thread writes its own at every phase
    double pair_s = 0, fin_s = 0, pairs = 0, particles = 0;
    double per_pair = 0, per_particle = 0;
  };
  std::vector<ThreadLoad> load_;
};

}  // namespace dempack
