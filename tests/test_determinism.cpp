// VALIDATION case 11 (the parts that exist so far; checkpoint/restart comes later):
// one state hash for thread counts 1, 2, 3, 4 and 8 in fast and deterministic modes,
// equal repeated runs, a step-by-step comparison of 1 and 4 threads that names the first
// differing step and particle, output every step versus no output, and different seeds
// giving different states.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>

#include <bit>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <numbers>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>
#include <tbb/global_control.h>

#include "runtime/driver.hpp"
#include "runtime/engine.hpp"
#include "runtime/h5md.hpp"
#include "runtime/placement.hpp"
#include "runtime/scene.hpp"

namespace dempack {
namespace {

namespace fs = std::filesystem;
const std::string kScenes = std::string(DEMPACK_SOURCE_DIR) + "/scenes/";

// Polydisperse paper scene with attraction (-10 uJ) and friction; 2200 disks in a
// 300 x 200 um box (placement fill about 0.58). 2200 disks make the engine's parallel
// loops split into several blocks, so thread counts really change the scheduling.
SceneConfig scene(int count = 2200, std::uint64_t seed = 3) {
  return load_scene(kScenes + "paper-poly-soft-eps10.toml",
                    {"particles.count=" + std::to_string(count), "box.height=200 um",
                     "particles.seed=" + std::to_string(seed)});
}

// Placement plus random velocities and spins (|v| < 1 cm/s): gravity alone would move
// the disks a few nanometres in the steps a test can afford, the random velocities
// make hundreds of contacts (with tangential history) form within a few hundred steps.
std::vector<ParticleInit> agitated(const SceneConfig& sc, std::uint64_t seed = 5) {
  std::vector<ParticleInit> ps = place_particles(sc).particles;
  SplitMix64 g(seed);
  for (auto& p : ps) {
    const double a = g.uniform(0.0, 2.0 * std::numbers::pi), s = 0.01 * g.uniform();
    p.vx = s * std::cos(a);
    p.vy = s * std::sin(a);
    p.omega = g.uniform(-1.0, 1.0) * 0.01 / p.r;
  }
  return ps;
}

// TBB caps its worker pool at the hardware's concurrency, so on a 2-core machine an arena
// of 8 would silently run on 2 threads. Raising the process-wide limit for the duration
// of a test makes 3, 4 and 8 threads real (oversubscribed) threads everywhere.
struct AllowThreads {
  tbb::global_control gc{tbb::global_control::max_allowed_parallelism, 8};
};

struct RunResult {
  std::uint64_t hash;
  std::size_t history;
};

RunResult run(const SceneConfig& sc, const std::vector<ParticleInit>& init, int threads, bool det, int steps) {
  Simulation sim(sc, init, EngineOptions{threads, det});
  EXPECT_EQ(sim.threads(), threads);
  sim.run_steps(steps);
  return {sim.state_hash(), sim.pair_history().size()};
}

void expect_same_hash_for_thread_counts(bool det) {
  const AllowThreads allow;
  const SceneConfig sc = scene();
  const auto init = agitated(sc);
  const RunResult ref = run(sc, init, 1, det, 400);
  // Contacts with history formed: the run exercises friction, not just free flight.
  EXPECT_GT(ref.history, 300u);
  for (int t : {2, 3, 4, 8}) {
    const RunResult r = run(sc, init, t, det, 400);
    EXPECT_EQ(hash_hex(r.hash), hash_hex(ref.hash)) << (det ? "deterministic" : "fast") << " mode, " << t
                                                    << " threads vs 1";
  }
  // The hash is not that of the initial state: the run changed the state.
  Simulation fresh(sc, init, EngineOptions{1, det});
  EXPECT_NE(fresh.state_hash(), ref.hash);
}

TEST(Determinism, SameHashForThreadCountsFastMode) { expect_same_hash_for_thread_counts(false); }

TEST(Determinism, SameHashForThreadCountsDeterministicMode) { expect_same_hash_for_thread_counts(true); }

TEST(Determinism, RepeatedRunsEqual) {
  const AllowThreads allow;
  const SceneConfig sc = scene();
  const auto init = agitated(sc);
  for (bool det : {false, true}) {
    const RunResult a = run(sc, init, 4, det, 250);
    const RunResult b = run(sc, init, 4, det, 250);
    EXPECT_EQ(hash_hex(a.hash), hash_hex(b.hash)) << (det ? "deterministic" : "fast");
  }
  // Also from the scene alone (placement inside the engine).
  Simulation a(sc, EngineOptions{3, false}), b(sc, EngineOptions{3, false});
  a.run_steps(50);
  b.run_steps(50);
  EXPECT_EQ(a.state_hash(), b.state_hash());
}

// First difference between two simulations' states, in id order: "" if equal, else a
// message naming the field, the particle id and both values (bitwise comparison).
std::string first_difference(const Simulation& a, const Simulation& b) {
  const auto sa = a.id_ordered(), sb = b.id_ordered();
  if (sa.x.size() != sb.x.size()) return "different particle counts";
  const std::pair<const char*, const std::vector<double>*> fa[] = {{"x", &sa.x},         {"y", &sa.y},
                                                                   {"vx", &sa.vx},       {"vy", &sa.vy},
                                                                   {"theta", &sa.theta}, {"omega", &sa.omega}};
  const std::vector<double>* fb[] = {&sb.x, &sb.y, &sb.vx, &sb.vy, &sb.theta, &sb.omega};
  for (std::size_t k = 0; k < sa.x.size(); ++k)
    for (std::size_t f = 0; f < 6; ++f) {
      const double u = (*fa[f].second)[k], v = (*fb[f])[k];
      if (std::bit_cast<std::uint64_t>(u) != std::bit_cast<std::uint64_t>(v)) {
        std::ostringstream m;
        m.precision(17);
        m << "particle id " << sa.id[k] << ", " << fa[f].first << ": " << u << " vs " << v;
        return m.str();
      }
    }
  const auto ha = a.pair_history(), hb = b.pair_history();
  for (std::size_t k = 0; k < std::min(ha.size(), hb.size()); ++k)
    if (ha[k].a != hb[k].a || ha[k].b != hb[k].b ||
        std::bit_cast<std::uint64_t>(ha[k].delta) != std::bit_cast<std::uint64_t>(hb[k].delta)) {
      std::ostringstream m;
      m.precision(17);
      m << "pair history entry " << k << ": (" << ha[k].a << ", " << ha[k].b << ", " << ha[k].delta << ") vs ("
        << hb[k].a << ", " << hb[k].b << ", " << hb[k].delta << ")";
      return m.str();
    }
  if (ha.size() != hb.size()) return "pair history sizes " + std::to_string(ha.size()) + " vs " + std::to_string(hb.size());
  if (a.state_hash() != b.state_hash()) return "state hashes differ (wall history)";
  return "";
}

TEST(Determinism, FirstDifferenceHelperFindsDifferences) {
  // The helper must report a difference when there is one (else the step test is void).
  const SceneConfig sc = scene(300);
  auto init = agitated(sc);
  Simulation a(sc, init, EngineOptions{1, false});
  init[123].omega = std::nextafter(init[123].omega, 1e9);
  Simulation b(sc, init, EngineOptions{1, false});
  const std::string d = first_difference(a, b);
  EXPECT_NE(d.find("particle id 123, omega"), std::string::npos) << d;
  EXPECT_EQ(first_difference(a, a), "");
}

TEST(Determinism, OneVersusFourThreadsStepByStep) {
  const AllowThreads allow;
  const SceneConfig sc = scene();
  const auto init = agitated(sc);
  for (bool det : {false, true}) {
    Simulation one(sc, init, EngineOptions{1, det}), four(sc, init, EngineOptions{4, det});
    ASSERT_EQ(first_difference(one, four), "") << "initial state";
    for (int step = 1; step <= 200; ++step) {
      one.step();
      four.step();
      const std::string d = first_difference(one, four);
      ASSERT_EQ(d, "") << (det ? "deterministic" : "fast") << " mode: 1 and 4 threads first differ after step "
                       << step << ": " << d;
    }
    EXPECT_FALSE(one.pair_history().empty());
  }
}

std::string read_text(const fs::path& p) {
  std::ifstream f(p);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

TEST(Determinism, OutputEveryStepOrNeverGivesSameHash) {
  const AllowThreads allow;
  SceneConfig sc = scene(600);
  sc.explicit_particles = agitated(sc);
  sc.stop = StopRule::Duration;
  sc.duration = 300 * sc.dt;
  sc.trajectory_interval = sc.dt;
  sc.observables_interval = sc.dt;
  const fs::path base = fs::temp_directory_path() / ("dempack-determinism-" + std::to_string(::getpid()));
  fs::remove_all(base);

  auto run_to = [&](const std::string& name, bool traj, int threads) {
    RunOptions o;
    o.engine = EngineOptions{threads, false};
    o.out_dir = (base / name).string();
    o.quiet = true;
    o.write_trajectory = traj;
    const RunOutcome r = run_scene(sc, o);
    EXPECT_EQ(r.exit_code, kExitOk) << name;
    const auto j = nlohmann::json::parse(read_text(base / name / "summary.json"));
    EXPECT_EQ(j["steps"].get<std::int64_t>(), 300) << name;
    return j["state_hash"].get<std::string>();
  };
  const std::string every = run_to("every", true, 2);
  const std::string never = run_to("never", false, 2);
  const std::string never4 = run_to("never4", false, 4);
  EXPECT_EQ(every, never) << "writing a frame and sampling observables every step changed the state";
  EXPECT_EQ(never, never4);
  EXPECT_FALSE(fs::exists(base / "never" / "trajectory.h5"));
  ASSERT_TRUE(fs::exists(base / "every" / "trajectory.h5"));
  const TrajectoryInfo info = read_trajectory_info((base / "every" / "trajectory.h5").string());
  EXPECT_EQ(info.n_frames, 301u) << "one frame per step plus the initial one";
  EXPECT_EQ(info.n_particles, 600u);

  // The same number of steps without the driver gives the same hash too.
  Simulation sim(sc, EngineOptions{1, false});
  sim.run_steps(300);
  EXPECT_EQ(hash_hex(sim.state_hash()), every);
  // And the last frame is that final state.
  const Frame last = read_frame((base / "every" / "trajectory.h5").string(), -1);
  const auto o = sim.id_ordered();
  EXPECT_EQ(last.step, 300);
  ASSERT_EQ(last.x.size(), o.x.size());
  for (std::size_t k = 0; k < o.x.size(); ++k) {
    ASSERT_EQ(std::bit_cast<std::uint64_t>(last.x[k]), std::bit_cast<std::uint64_t>(o.x[k])) << k;
    ASSERT_EQ(std::bit_cast<std::uint64_t>(last.omega[k]), std::bit_cast<std::uint64_t>(o.omega[k])) << k;
  }
  fs::remove_all(base);
}

// A run under one pair-list layout: what must not depend on the layout.
struct LayoutRun {
  std::uint64_t hash;
  std::size_t builds;
  double peak;
};
LayoutRun layout_run(const Simulation& sim) { return LayoutRun{sim.state_hash(), sim.list_builds(), sim.peak_relative_overlap()}; }

// go(threads, owner, layout on) for one and two threads, both owner rules, the layout
// on and off: every run must equal one thread by id without it.
template <class Go>
void expect_layout_changes_no_bit(Go&& go, const char* layout) {
  const LayoutRun ref = go(1, PairOwner::Id, false);
  EXPECT_GT(ref.builds, 3u) << "the run must rebuild its lists";
  for (const int threads : {1, 2})
    for (const PairOwner owner : {PairOwner::Id, PairOwner::Slot})
      for (const bool on : {true, false}) {
        const LayoutRun r = go(threads, owner, on);
        const std::string what = std::to_string(threads) + " thread(s), owner " + (owner == PairOwner::Id ? "id" : "slot") +
                                 (on ? std::string(", ") + layout : std::string(", one part"));
        EXPECT_EQ(hash_hex(r.hash), hash_hex(ref.hash)) << what;
        EXPECT_EQ(r.builds, ref.builds) << what;
        EXPECT_EQ(r.peak, ref.peak) << what;
      }
}

// With the attraction the pair list keeps the pairs that cannot touch before the next
// build in a part of their own (ListPolicy::split_far), evaluated by a kernel of the
// attraction alone. Both owner rules and thread counts, split or not: the same bits,
// rebuild schedule and peak overlap; and no far pair ever touches (checked every step).
TEST(Determinism, SplitFarListGivesTheSameBits) {
  const SceneConfig sc = scene();
  const auto init = agitated(sc);
  auto go = [&](int threads, PairOwner owner, bool split) {
    EngineOptions o{threads, false};
    o.pair_owner = owner;
    o.split_far = split;
    Simulation sim(sc, init, o);
    std::size_t far_seen = 0, touching = 0;
    for (int k = 0; k < 400 && touching == 0; ++k) {
      sim.run_steps(1);
      const NeighborList& l = sim.neighbors();
      EXPECT_EQ(l.split(), split);
      if (!l.split()) continue;
      far_seen = std::max(far_seen, l.far_pairs());
      const ParticleStore& st = sim.store();
      for (std::size_t q = l.far_q0; q < l.far_q0 + l.far_pairs(); ++q) {
        const auto a = static_cast<std::size_t>(l.pi[q]), b = static_cast<std::size_t>(l.pj[q]);
        if (!(std::hypot(st.x[b] - st.x[a], st.y[b] - st.y[a]) > st.r[a] + st.r[b]) || l.delta[q] != 0.0) {
          ADD_FAILURE() << "far pair " << q << " touches at step " << k;
          ++touching;
        }
      }
    }
    if (split) {
      EXPECT_GT(far_seen, 10000u) << "the far part must hold most of the attraction's pairs";
    }
    return layout_run(sim);
  };
  expect_layout_changes_no_bit(go, "split");
}

// Without the attraction the pair list keeps the pairs apart by more than a tenth of the
// skin at the build in a part of their own (ListPolicy::loose_gap), so that the touching
// pairs fill their own batches. Only the layout changes: both owner rules and thread
// counts, with the loose part or without, give the same bits, rebuild schedule and peak
// overlap, and a restored copy continues the same way on the other layout.
TEST(Determinism, LooseContactPartGivesTheSameBits) {
  const SceneConfig sc = load_scene(kScenes + "paper-mono-hard.toml",
                                    {"particles.count=2200", "box.height=200 um", "particles.seed=3"});
  const auto init = agitated(sc);
  auto go = [&](int threads, PairOwner owner, bool loose) {
    EngineOptions o{threads, false};
    o.pair_owner = owner;
    o.split_loose = loose;
    o.loose_min_pairs_per_disk = 0.0;  // a loose part at every build after the first
    o.loose_by_slot = true;
    Simulation sim(sc, init, o);
    EXPECT_FALSE(sim.effects().attraction);
    std::size_t loose_seen = 0, tight_seen = 0;
    for (int k = 0; k < 8; ++k) {
      sim.run_steps(50);
      if (!loose || sim.list_builds() > 1) EXPECT_EQ(sim.neighbors().has_loose(), loose);  // (the first build: one part)
      loose_seen = std::max(loose_seen, sim.neighbors().loose_pairs());
      tight_seen = std::max(tight_seen, sim.neighbors().pairs());
    }
    if (loose) {
      EXPECT_GT(loose_seen, 500u) << "the loose part must hold pairs";
      EXPECT_GT(tight_seen, 500u) << "and the first part the touching ones";
    }
    // Continued from a saved state on the other layout.
    EngineOptions other = o;
    other.split_loose = !loose;
    Simulation cont(sc, sim.save_state(), other);
    sim.run_steps(100);
    cont.run_steps(100);
    EXPECT_EQ(hash_hex(cont.state_hash()), hash_hex(sim.state_hash())) << "restored on the other layout";
    return layout_run(sim);
  };
  expect_layout_changes_no_bit(go, "loose part");
}

TEST(Determinism, DifferentSeedsGiveDifferentHashes) {
  std::vector<std::uint64_t> h;
  for (std::uint64_t seed : {1u, 2u, 3u}) {
    const SceneConfig sc = scene(600, seed);
    Simulation sim(sc, agitated(sc, 5), EngineOptions{2, false});
    sim.run_steps(100);
    h.push_back(sim.state_hash());
  }
  EXPECT_NE(h[0], h[1]);
  EXPECT_NE(h[0], h[2]);
  EXPECT_NE(h[1], h[2]);
  // The engine's own placement too (disks at rest: only the placement differs).
  Simulation a(scene(600, 1), EngineOptions{2, false}), b(scene(600, 2), EngineOptions{2, false});
  a.run_steps(10);
  b.run_steps(10);
  EXPECT_NE(a.state_hash(), b.state_hash());
}

}  // namespace
}  // namespace dempack
