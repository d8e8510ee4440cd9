// Google Benchmark suite: whole steps and each kernel in isolation on the paper's scenes.
//
// Each scene is prepared once: particles placed per SPEC 8 and stepped until the bed
// has reached the floor (DEMPACK_BENCH_WARM_MS, default 6 ms), so contact and
// neighbour counts are those of the paper's runs. Counters report particle-steps (or
// pairs) per second. Environment: DEMPACK_BENCH_N overrides N (CI runs a small smoke
// version), DEMPACK_BENCH_THREADS the thread count (default 1).
#include <benchmark/benchmark.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdlib>
#include <thread>
#ifdef __linux__
#include <pthread.h>
#include <sched.h>
#endif
#include <map>
#include <memory>
#include <string>

#include "kernels/integrate.hpp"
#include "kernels/pair_kernel.hpp"
#include "runtime/engine.hpp"
#include "runtime/scene.hpp"

using namespace dempack;

namespace {

double env_or(const char* name, double fallback) {
  const char* v = std::getenv(name);
  return v ? std::atof(v) : fallback;
}

struct Prepared {
  SceneConfig scene;
  std::unique_ptr<Simulation> sim;
};

const char* kScenes[] = {"paper-mono-soft", "paper-mono-soft-eps10", "paper-poly-soft", "paper-poly-soft-eps10",
                         "paper-mono-hard", "paper-poly-hard"};

Prepared& prepared(int index) {
  static std::map<int, Prepared> cache;
  auto it = cache.find(index);
  if (it != cache.end()) return it->second;
  Prepared p;
  std::vector<std::string> sets;
  const double n = env_or("DEMPACK_BENCH_N", 0);
  if (n > 0) {
    // Same fill as the paper's box: scale the box with N at the paper's aspect.
    const double f = std::sqrt(n / 5000.0);
    sets.push_back("particles.count=" + std::to_string(static_cast<int>(n)));
    sets.push_back("box.width=\"" + std::to_string(300.0 * f) + " um\"");
    sets.push_back("box.height=\"" + std::to_string(500.0 * f) + " um\"");
  }
  p.scene = load_scene(std::string(DEMPACK_SOURCE_DIR) + "/scenes/" + kScenes[index] + ".toml", sets);
  EngineOptions opt;
  opt.threads = static_cast<int>(env_or("DEMPACK_BENCH_THREADS", 1));
  // DEMPACK_BENCH_OWNER: 1 = pairs owned by id, 2 = by slot (the CLI's --pair-owner); else auto.
  const int owner = static_cast<int>(env_or("DEMPACK_BENCH_OWNER", 0));
  opt.pair_owner = owner == 1 ? PairOwner::Id : owner == 2 ? PairOwner::Slot : PairOwner::Auto;
  // DEMPACK_BENCH_LOOSE_MIN: contact lists get a loose part from this many contact pairs
  // per disk (EngineOptions::loose_min_pairs_per_disk; 0: always, 1e9: never).
  opt.loose_min_pairs_per_disk = env_or("DEMPACK_BENCH_LOOSE_MIN", opt.loose_min_pairs_per_disk);
  p.sim = std::make_unique<Simulation>(p.scene, opt);
  p.sim->run_steps(static_cast<std::int64_t>(env_or("DEMPACK_BENCH_WARM_MS", 6.0) * 1e-3 / p.scene.dt));
  return cache.emplace(index, std::move(p)).first->second;
}

void name_args(benchmark::internal::Benchmark* b) {
  for (int i = 0; i < static_cast<int>(std::size(kScenes)); ++i) b->Arg(i);
}

void BM_Step(benchmark::State& st) {
  Prepared& p = prepared(static_cast<int>(st.range(0)));
  st.SetLabel(kScenes[st.range(0)]);
  for (auto _ : st) p.sim->step();
  st.counters["particle_steps_per_s"] = benchmark::Counter(
      static_cast<double>(st.iterations()) * static_cast<double>(p.sim->store().n), benchmark::Counter::kIsRate);
}

// Sixteen steps per iteration through Simulation::run_steps, as a run takes them: on
// several threads the steps between rebuilds share one parallel region, where BM_Step's
// single steps each fork and join. The time is per step.
void BM_Steps16(benchmark::State& st) {
  Prepared& p = prepared(static_cast<int>(st.range(0)));
  st.SetLabel(kScenes[st.range(0)]);
  constexpr int kSteps = 16;
  for (auto _ : st) {
    const auto t0 = std::chrono::steady_clock::now();
    p.sim->run_steps(kSteps);
    st.SetIterationTime(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() / kSteps);
  }
  st.counters["particle_steps_per_s"] = benchmark::Counter(
      static_cast<double>(st.iterations()) * static_cast<double>(p.sim->store().n), benchmark::Counter::kIsRate);  // iterations are steps: each one's time is a step's
}

void BM_PairKernel(benchmark::State& st) {
  Prepared& p = prepared(static_cast<int>(st.range(0)));
  st.SetLabel(kScenes[st.range(0)]);
  ParticleStore s = p.sim->store();
  NeighborList l = p.sim->neighbors();
  const auto fn = kernels::select_pair_kernel(p.sim->pair_key());
  const auto law = law_params(p.scene);
  // On DEMPACK_BENCH_THREADS threads, split by pair batches as the engine does, but with
  // no other phase in between: the same data stays with the same cores.
  const int threads = static_cast<int>(env_or("DEMPACK_BENCH_THREADS", 1));
  tbb::task_arena arena(threads);
  // A split list (with the attraction): the near part with the full kernel, the far
  // part with kernels::far_pair_kernel, as the engine runs them.
  const std::size_t nb = l.near_batches(), all = l.pair_batches();
  for (auto _ : st) {
    if (threads == 1) {
      fn(s, l, law, 0, nb);
      kernels::far_pair_kernel(s, l, law, nb, all);
    } else {
      arena.execute([&] {
        tbb::parallel_for(tbb::blocked_range<std::size_t>(0, all, 256), [&](const auto& r) {
          const std::size_t m = std::clamp(nb, r.begin(), r.end());
          fn(s, l, law, r.begin(), m);
          kernels::far_pair_kernel(s, l, law, m, r.end());
        });
      });
    }
    benchmark::DoNotOptimize(l.pres.data());
  }
  st.counters["near_batches"] = static_cast<double>(nb);
  st.counters["far_batches"] = static_cast<double>(all - nb);
  st.counters["particle_steps_per_s"] = benchmark::Counter(
      static_cast<double>(st.iterations()) * static_cast<double>(s.n), benchmark::Counter::kIsRate);
  st.counters["pairs_per_s"] = benchmark::Counter(
      static_cast<double>(st.iterations()) * static_cast<double>(l.pairs() + l.far_pairs()), benchmark::Counter::kIsRate);
}

// The far part of a split list alone (scenes with the attraction; elsewhere it is empty):
// the attraction's law on pairs that cannot touch, per batch of 8.
void BM_FarPairKernel(benchmark::State& st) {
  Prepared& p = prepared(static_cast<int>(st.range(0)));
  st.SetLabel(kScenes[st.range(0)]);
  ParticleStore s = p.sim->store();
  NeighborList l = p.sim->neighbors();
  const auto law = law_params(p.scene);
  const std::size_t nb = l.near_batches(), all = l.pair_batches();
  for (auto _ : st) {
    kernels::far_pair_kernel(s, l, law, nb, all);
    benchmark::DoNotOptimize(l.pres.data());
  }
  st.counters["far_batches"] = static_cast<double>(all - nb);
  st.counters["batches_per_s"] =
      benchmark::Counter(static_cast<double>(st.iterations()) * static_cast<double>(all - nb), benchmark::Counter::kIsRate);
}

void BM_NeighborBuild(benchmark::State& st) {
  Prepared& p = prepared(static_cast<int>(st.range(0)));
  st.SetLabel(kScenes[st.range(0)]);
  // Eight states 20 steps apart (about one rebuild interval), rebuilt in turn, each with
  // the list it had: rebuilding one state over and over let the branch predictors learn
  // its every decision, and its data stay in the caches, which a run never sees. On
  // paper-mono-soft that measured 440-470 us against 580-630 us for eight states (and
  // 490-510 us for eight copies of one state: about a third of the difference is memory, the
  // rest the predictors). Fewer states beyond 5000 particles, to bound the copies.
  const int nstates = static_cast<int>(std::clamp<std::size_t>(40000 / std::max<std::size_t>(p.sim->store().n, 1), 1, 8));
  std::vector<ParticleStore> ss;
  std::vector<NeighborList> ls;
  for (int k = 0; k < nstates; ++k) {
    if (k) p.sim->run_steps(20);
    ss.push_back(p.sim->store());
    ls.push_back(p.sim->neighbors());
  }
  ParticleStore& s = ss[0];
  // The engine's own policy: its skin, owner rule (by slot from 12000 disks on) and
  // layout (a far part with the attraction, a loose part without).
  const ListPolicy pol = p.sim->list_policy();
  tbb::task_arena arena(static_cast<int>(env_or("DEMPACK_BENCH_THREADS", 1)));
  NeighborScratch scratch;  // as in the engine: buffers reused between builds
  std::size_t it = 0;
  for (auto _ : st) {
    const std::size_t k = it++ % ss.size();
    arena.execute([&] { rebuild_neighbors(ss[k], ls[k], pol, false, scratch); });
  }
  st.counters["states"] = static_cast<double>(ss.size());
  st.counters["particles_per_s"] = benchmark::Counter(
      static_cast<double>(st.iterations()) * static_cast<double>(s.n), benchmark::Counter::kIsRate);
}

void BM_MortonSort(benchmark::State& st) {
  Prepared& p = prepared(static_cast<int>(st.range(0)));
  st.SetLabel(kScenes[st.range(0)]);
  ParticleStore s = p.sim->store();
  ListPolicy pol;
  pol.attraction = p.sim->effects().attraction;
  pol.skin = p.sim->skin();
  pol.width = p.scene.width;
  pol.height = p.scene.height;
  pol.r_max = p.scene.radius_max;
  for (auto _ : st) s.permute(morton_order(s, pol));
  st.counters["particles_per_s"] = benchmark::Counter(
      static_cast<double>(st.iterations()) * static_cast<double>(s.n), benchmark::Counter::kIsRate);
}

void BM_Integrate(benchmark::State& st) {
  Prepared& p = prepared(static_cast<int>(st.range(0)));
  st.SetLabel(kScenes[st.range(0)]);
  ParticleStore s = p.sim->store();
  const auto& e = p.sim->effects();
  NeighborList l = p.sim->neighbors();
  const auto fn = kernels::select_finish_kernel({e.damping, e.friction, e.rotation, e.gravity, e.background, l.split()});
  kernels::StepParams sp;
  sp.law = law_params(p.scene);
  sp.width = p.scene.width;
  sp.height = p.scene.height;
  sp.g = p.scene.gravity;
  sp.gamma_b = p.scene.gamma_b;
  sp.dt_kick = sp.dt_drift = 0.0;  // forces are applied but nothing moves: repeatable
  sp.pairs = &l;  // includes each particle's sum over its pairs
  for (auto _ : st) benchmark::DoNotOptimize(fn(s, sp, 0, s.n));
  st.counters["particle_steps_per_s"] = benchmark::Counter(
      static_cast<double>(st.iterations()) * static_cast<double>(s.n), benchmark::Counter::kIsRate);
}

// Per-effect cost: the same state (the attraction scene after the warm-up, all effects
// on), stepped with one effect set at a time, so each row differs from "contacts only"
// by exactly one effect's work. Each variant gets its own kernel instantiation (the
// engine selects it from the set in use), so an effect that is off costs nothing. The
// attraction row also pays for its longer neighbour list (cutoff 3 (R_i + R_j)).
struct EffectVariant {
  const char* name;
  EffectSwitches on;  // gravity, normal_damping, friction, rotation, attraction, background_friction
};
const EffectVariant kVariants[] = {
    {"contacts-only", {false, false, false, false, false, false}},
    {"+gravity", {true, false, false, false, false, false}},
    {"+normal-damping", {false, true, false, false, false, false}},
    {"+friction", {false, false, true, false, false, false}},
    {"+rotation", {false, false, false, true, false, false}},
    {"+friction+rotation", {false, false, true, true, false, false}},
    {"+attraction", {false, false, false, false, true, false}},
    {"+background-friction", {false, false, false, false, false, true}},
    {"all-on", {true, true, true, true, true, true}},
};

void BM_Effects(benchmark::State& st) {
  Prepared& p = prepared(1);  // paper-mono-soft-eps10: every effect present
  const EffectVariant& v = kVariants[st.range(0)];
  st.SetLabel(v.name);
  SceneConfig sc = p.scene;
  sc.effects = v.on;
  EngineOptions opt;
  opt.threads = static_cast<int>(env_or("DEMPACK_BENCH_THREADS", 1));
  Simulation sim(sc, p.sim->save_state(), opt);
  for (auto _ : st) sim.step();
  st.counters["particle_steps_per_s"] = benchmark::Counter(
      static_cast<double>(st.iterations()) * static_cast<double>(sim.store().n), benchmark::Counter::kIsRate);
  st.counters["pairs"] = static_cast<double>(sim.neighbors().pairs() + sim.neighbors().far_pairs());  // both parts of a split list
}

void variant_args(benchmark::internal::Benchmark* b) {
  for (int i = 0; i < static_cast<int>(std::size(kVariants)); ++i) b->Arg(i);
}

// The machine's gather rate, the limit of the pair kernel (docs/performance.md): W-wide
// gathers of doubles with random 32-bit indices from an array that fits in L1 (32 KiB)
// or in L2 (512 KiB), summed so nothing is optimised away.
void BM_Gather(benchmark::State& st) {
  const std::size_t n = static_cast<std::size_t>(st.range(0));
  avec<double> src(n, 1.0);
  std::vector<std::int32_t> idx(1 << 16);
  std::uint64_t h = 0x9E3779B97F4A7C15ull;
  for (auto& v : idx) {
    h ^= h << 13;
    h ^= h >> 7;
    h ^= h << 17;
    v = static_cast<std::int32_t>(h % n);
  }
  simd::Vd a0(0.0), a1(0.0), a2(0.0), a3(0.0);  // four chains: the adds never limit the rate
  for (auto _ : st) {
    for (std::size_t k = 0; k + 4 * simd::W <= idx.size(); k += 4 * simd::W) {
      a0 = a0 + simd::gather(src.data(), idx.data() + k);
      a1 = a1 + simd::gather(src.data(), idx.data() + k + simd::W);
      a2 = a2 + simd::gather(src.data(), idx.data() + k + 2 * simd::W);
      a3 = a3 + simd::gather(src.data(), idx.data() + k + 3 * simd::W);
    }
    benchmark::DoNotOptimize(a0 + a1 + a2 + a3);
  }
  st.counters["elements_per_s"] = benchmark::Counter(static_cast<double>(st.iterations()) * static_cast<double>(idx.size()),
                                                      benchmark::Counter::kIsRate);
}

// The divider's rate for the attraction's law, per vector of 8, over 16 independent
// vectors so that only the unit's throughput limits (the multiplies between cost a
// fraction of its time). /1: the law's one division, 1 / d^2 (since session 19: the
// force is F(d)/d times (dx, dy)); /0: the square root and two divisions it took before
// (1/d and sigma^2 (R_i + R_j)^2 / d^2).
void BM_Divider(benchmark::State& st) {
  const bool one_division = st.range(0) != 0;
  simd::Vd d2[16];
  for (int k = 0; k < 16; ++k) d2[k] = simd::Vd(1.0 + 0.01 * k);
  const simd::Vd one(1.0), c(0.7);
  for (auto _ : st) {
    for (int rep = 0; rep < 64; ++rep)
      for (int k = 0; k < 16; ++k) {
        if (one_division) {
          const simd::Vd inv_d2 = one / d2[k];
          d2[k] = d2[k] + (inv_d2 * c) * simd::Vd(1e-300);  // keeps the chain, changes nothing
        } else {
          const simd::Vd inv_d = one / xsimd::sqrt(d2[k]);
          const simd::Vd s2 = c / d2[k];
          d2[k] = d2[k] + (inv_d * s2) * simd::Vd(1e-300);
        }
      }
    for (auto& v : d2) benchmark::DoNotOptimize(v);
  }
  st.counters["vectors_per_s"] = benchmark::Counter(static_cast<double>(st.iterations()) * 64.0 * 16.0, benchmark::Counter::kIsRate);
}
BENCHMARK(BM_Divider)->Arg(1)->Arg(0)->Unit(benchmark::kMicrosecond)->UseRealTime();

// The memory floor of the finish pass (docs/performance.md, session 8): per particle
// it reads the 12 arrays the pass reads (x, y, v, omega, theta, R, m, 1/m, 1/I, the
// reference position) and the 64-byte record, and writes the 6 state arrays and the
// record back, with next to no arithmetic: 160 B read and 112 B written per particle.
// Its time per particle against N shows how much of the finish pass's growth with N the
// streaming alone forces, whatever the pass computes.
void BM_StreamFinish(benchmark::State& st) {
  const std::size_t n = static_cast<std::size_t>(st.range(0));
  std::vector<avec<double>> a(12, avec<double>(n, 1.0));
  avec<double> rec(8 * n, 1.0);
  const double dt = 1e-6;
  for (auto _ : st) {
    double* __restrict x = a[0].data();
    double* __restrict y = a[1].data();
    double* __restrict vx = a[2].data();
    double* __restrict vy = a[3].data();
    double* __restrict om = a[4].data();
    double* __restrict th = a[5].data();
    const double* __restrict r = a[6].data();
    const double* __restrict m = a[7].data();
    const double* __restrict im = a[8].data();
    const double* __restrict ii = a[9].data();
    const double* __restrict xr = a[10].data();
    const double* __restrict yr = a[11].data();
    double* __restrict q = rec.data();
    for (std::size_t i = 0; i < n; ++i) {
      const double nvx = vx[i] + im[i] * dt, nvy = vy[i] - ii[i] * dt;
      const double nx = x[i] + nvx * dt + 0.0 * xr[i], ny = y[i] + nvy * dt + 0.0 * yr[i];
      const double nom = om[i] + q[8 * i + 7] * dt;
      vx[i] = nvx;
      vy[i] = nvy;
      x[i] = nx;
      y[i] = ny;
      om[i] = nom;
      th[i] += nom * dt;
      double* qi = q + 8 * i;
      qi[0] = nx;
      qi[1] = ny;
      qi[2] = nvx;
      qi[3] = nvy;
      qi[4] = r[i];
      qi[5] = nom;
      qi[6] = m[i];
      qi[7] += 0.0;
    }
    benchmark::DoNotOptimize(rec.data());
    benchmark::ClobberMemory();
  }
  st.counters["ns_per_particle"] = benchmark::Counter(static_cast<double>(st.iterations()) * static_cast<double>(n) * 1e-9,
                                                       benchmark::Counter::kIsRate | benchmark::Counter::kInvert);
}

// Core-to-core round trip: two threads pass a token through one cache line, pinned to
// CPUs 0 and 1. On the project's 2-core VM the host places the two vCPUs on the same
// core complex at some times (about 85 ns) and on different ones at others (about
// 400 ns), and dempack's two-thread gain follows (docs/performance.md, "Two threads"),
// so bench/compare_lammps.py records this figure next to its table.
// Pins the calling thread to one CPU (Linux; elsewhere a no-op).
void pin_to_cpu(int cpu) {
#ifdef __linux__
  cpu_set_t set;
  CPU_ZERO(&set);
  CPU_SET(cpu, &set);
  pthread_setaffinity_np(pthread_self(), sizeof set, &set);
#else
  (void)cpu;
#endif
}

void BM_CoreToCore(benchmark::State& st) {
  if (std::thread::hardware_concurrency() < 2) {
    st.SkipWithError("needs two CPUs");
    return;
  }
  constexpr int kTrips = 20000;
  alignas(64) std::atomic<int> token{0};
  std::atomic<bool> stop{false};
  auto pin = pin_to_cpu;
  // The partner answers every odd value with the next even one.
  std::thread partner([&] {
    pin(1);
    int seen = 0;
    while (!stop.load(std::memory_order_relaxed)) {
      const int v = token.load(std::memory_order_acquire);
      if (v != seen && (v & 1)) {
        seen = v + 1;
        token.store(seen, std::memory_order_release);
      }
    }
  });
  pin(0);
  int v = 0;
  double seconds = 0.0;
  // A partner whose CPU is busy with another process answers only when the scheduler
  // lets it run; the deadline keeps a loaded machine (a parallel test run) from hanging.
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  bool late = false;
  for (auto _ : st) {
    const auto t0 = std::chrono::steady_clock::now();
    for (int k = 0; k < kTrips && !late; ++k) {
      token.store(++v, std::memory_order_release);
      ++v;
      for (unsigned spins = 1; token.load(std::memory_order_acquire) != v; ++spins)
        if ((spins & 4095) == 0 && std::chrono::steady_clock::now() > deadline) {
          late = true;
          break;
        }
    }
    seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  }
  stop.store(true);
  partner.join();
  if (late) {
    st.SkipWithError("CPU 1 did not answer within 5 s (busy with another process?)");
    return;
  }
  st.counters["round_trip_ns"] = seconds * 1e9 / (static_cast<double>(st.iterations()) * kTrips);
}

// What the lines two threads exchange along the cut between their ranges cost at best,
// per line, when many are handled at once (independent loads or stores, so as many
// misses in flight as the core allows). K lines spread over 4 MiB (a fixed random
// choice), three exchanges per iteration:
// - remote read: CPU 1 writes one double in each line, then CPU 0 reads them all (a
//   record or a pair result the other thread wrote in its last phase);
// - remote write: CPU 1 reads each line, then CPU 0 writes one double in each and
//   fences (CPU 0 must take each line back from CPU 1's cache: a record or a result the
//   other thread read in its last phase, written again);
// - local: the same reads and writes of lines CPU 0 already holds.
// Counters: ns per line of each, and `exchange_us`, both remote kinds less local for
// all K lines (one step's exchange of K lines each way).
void BM_CutLines(benchmark::State& st) {
  if (std::thread::hardware_concurrency() < 2) {
    st.SkipWithError("needs two CPUs");
    return;
  }
  const auto K = static_cast<std::size_t>(st.range(0));
  constexpr std::size_t kLines = (4u << 20) / 64;
  std::vector<double, xsimd::aligned_allocator<double, 64>> buf(kLines * 8, 1.0);
  std::vector<std::size_t> at(K);
  std::uint64_t h = 0x9E3779B97F4A7C15ull;
  for (auto& a : at) {  // random lines (xorshift; a repeat among 65536 lines is rare and only touches a line twice)
    h ^= h << 13, h ^= h >> 7, h ^= h << 17;
    a = (h % kLines) * 8;
  }
  auto read_all = [&] {
    double a0 = 0, a1 = 0, a2 = 0, a3 = 0;
    std::size_t k = 0;
    for (; k + 4 <= K; k += 4) a0 += buf[at[k]], a1 += buf[at[k + 1]], a2 += buf[at[k + 2]], a3 += buf[at[k + 3]];
    for (; k < K; ++k) a0 += buf[at[k]];
    return a0 + a1 + a2 + a3;
  };
  auto write_all = [&] {
    for (const std::size_t a : at) buf[a] = 2.0;
    std::atomic_thread_fence(std::memory_order_seq_cst);  // the stores complete (mfence)
  };
  // cmd: 1 = CPU 1 writes the lines, 2 = CPU 1 reads them; done counts the commands served.
  alignas(64) std::atomic<int> cmd{0};
  alignas(64) std::atomic<int> done{0};
  std::atomic<bool> stop{false};
  std::atomic<double> partner_sink{0.0};
  std::thread partner([&] {
    pin_to_cpu(1);
    int served = 0;
    double sink = 0;
    while (!stop.load(std::memory_order_relaxed)) {
      const int c = cmd.load(std::memory_order_acquire);
      if (c == 0) continue;
      if (c == 1) {
        for (const std::size_t a : at) buf[a] += 1.0;
      } else {
        sink += read_all();
      }
      cmd.store(0, std::memory_order_relaxed);
      done.store(++served, std::memory_order_release);
    }
    partner_sink.store(sink);
  });
  pin_to_cpu(0);
  int asked = 0;
  double rread = 0, rwrite = 0, lread = 0, lwrite = 0, sink = 0;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  bool late = false;
  auto ask = [&](int c) {
    cmd.store(c, std::memory_order_release);
    ++asked;
    for (unsigned spins = 1; done.load(std::memory_order_acquire) != asked && !late; ++spins)
      if ((spins & 4095) == 0 && std::chrono::steady_clock::now() > deadline) late = true;
  };
  using Clock = std::chrono::steady_clock;
  auto timed = [](auto&& f, double& acc) {
    const auto t0 = Clock::now();
    f();
    acc += std::chrono::duration<double>(Clock::now() - t0).count();
  };
  for (auto _ : st) {
    ask(1);
    if (late) break;
    timed([&] { sink += read_all(); }, rread);
    timed([&] { sink += read_all(); }, lread);
    ask(2);
    if (late) break;
    timed(write_all, rwrite);
    timed(write_all, lwrite);
  }
  stop.store(true);
  partner.join();
  benchmark::DoNotOptimize(sink);
  benchmark::DoNotOptimize(partner_sink.load());
  if (late) {
    st.SkipWithError("CPU 1 did not answer within 5 s (busy with another process?)");
    return;
  }
  const double it = static_cast<double>(st.iterations()), k = static_cast<double>(K);
  st.counters["remote_read_ns_per_line"] = rread * 1e9 / (it * k);
  st.counters["remote_write_ns_per_line"] = rwrite * 1e9 / (it * k);
  st.counters["local_read_ns_per_line"] = lread * 1e9 / (it * k);
  st.counters["local_write_ns_per_line"] = lwrite * 1e9 / (it * k);
  st.counters["exchange_us"] = (rread + rwrite - lread - lwrite) * 1e6 / it;
}

// What the machine's two CPUs deliver together for work that shares nothing: the same
// fixed work on CPU 0 alone, then on CPUs 0 and 1 at once (each its own copy), as
// gain = 2 t_alone / t_together, for two kinds of work: chains of vector multiply-adds
// (the arithmetic of the force laws) and 8-lane gathers from a 512 KiB table (the
// kernels' loads, from L2). 2.0 is a machine whose second CPU is a whole free core; a
// host that shares the core, runs other guests on it, or lowers the clock when both
// are busy gives less. An engine's own two-thread gain is bounded by it
// (bench/compare_lammps.py records it beside each repeat).
namespace ceiling {
double fma_work(long n) {
  using simd::Vd;
  Vd a[8];
  for (int k = 0; k < 8; ++k) a[k] = Vd(1.0 + 1e-3 * k);
  const Vd m(0.9999999), c(1e-7);
  for (long i = 0; i < n; ++i)
    for (int k = 0; k < 8; ++k) a[k] = a[k] * m + c;
  double s = 0.0;
  for (int k = 0; k < 8; ++k) s += xsimd::hadd(a[k]);
  return s;
}
double gather_work(long n, const std::vector<double>& table, const std::vector<std::int32_t>& idx) {
  using simd::Vd;
  Vd s(0.0);
  for (long i = 0; i < n; ++i)
    for (std::size_t k = 0; k + simd::W <= idx.size(); k += simd::W) s = s + simd::gather(table.data(), idx.data() + k);
  return xsimd::hadd(s);
}
}  // namespace ceiling

void BM_TwoCpuCeiling(benchmark::State& st) {
  if (std::thread::hardware_concurrency() < 2) {
    st.SkipWithError("needs two CPUs");
    return;
  }
  auto pin = pin_to_cpu;
  std::vector<double> table(65536, 1.0);  // 512 KiB
  std::vector<std::int32_t> idx(16384);
  std::uint32_t x = 1;
  for (auto& v : idx) {
    x = x * 1664525u + 1013904223u;
    v = static_cast<std::int32_t>(x >> 16);
  }
  const long fma_n = 4000000, gather_n = 100;  // about 20 ms each, alone
  auto work = [&](int kind) { return kind == 0 ? ceiling::fma_work(fma_n) : ceiling::gather_work(gather_n, table, idx); };
  double alone[2] = {0, 0}, together[2] = {0, 0}, sink = 0;
  for (auto _ : st) {
    for (int kind = 0; kind < 2; ++kind) {
      pin(0);
      auto t0 = std::chrono::steady_clock::now();
      sink += work(kind);
      alone[kind] += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      std::atomic<int> ready{0};
      double other = 0;
      std::thread partner([&] {
        pin(1);
        ready.fetch_add(1);
        while (ready.load() < 2) {
        }
        other = work(kind);
      });
      ready.fetch_add(1);
      while (ready.load() < 2) {
      }
      t0 = std::chrono::steady_clock::now();
      sink += work(kind);
      partner.join();  // both done: the slower of the two decides
      together[kind] += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      sink += other;
    }
  }
  benchmark::DoNotOptimize(sink);
  st.counters["gain_fma"] = 2.0 * alone[0] / together[0];
  st.counters["gain_gather"] = 2.0 * alone[1] / together[1];
}

}  // namespace

BENCHMARK(BM_CoreToCore)->Unit(benchmark::kMicrosecond)->UseRealTime()->Iterations(20);
BENCHMARK(BM_CutLines)->Arg(50)->Arg(200)->Arg(800)->Unit(benchmark::kMicrosecond)->UseRealTime()->Iterations(2000);
BENCHMARK(BM_TwoCpuCeiling)->Unit(benchmark::kMillisecond)->UseRealTime()->Iterations(5);
BENCHMARK(BM_Gather)->Arg(4096)->Arg(65536)->Unit(benchmark::kMicrosecond);
BENCHMARK(BM_StreamFinish)->Arg(5000)->Arg(20000)->Arg(50000)->Arg(500000)->Arg(1000000)->Unit(benchmark::kMicrosecond);
BENCHMARK(BM_Effects)->Apply(variant_args)->Unit(benchmark::kMicrosecond)->UseRealTime();
BENCHMARK(BM_Step)->Apply(name_args)->Unit(benchmark::kMicrosecond)->UseRealTime();
BENCHMARK(BM_Steps16)->Apply(name_args)->Unit(benchmark::kMicrosecond)->UseManualTime();
BENCHMARK(BM_PairKernel)->Apply(name_args)->Unit(benchmark::kMicrosecond)->UseRealTime();
BENCHMARK(BM_FarPairKernel)->Arg(1)->Arg(3)->Unit(benchmark::kMicrosecond)->UseRealTime();
BENCHMARK(BM_NeighborBuild)->Apply(name_args)->Unit(benchmark::kMicrosecond)->UseRealTime();
BENCHMARK(BM_MortonSort)->Apply(name_args)->Unit(benchmark::kMicrosecond)->UseRealTime();
BENCHMARK(BM_Integrate)->Apply(name_args)->Unit(benchmark::kMicrosecond)->UseRealTime();
BENCHMARK_MAIN();
