#include "runtime/engine.hpp"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstring>
#include <numbers>
#include <sstream>
#include <thread>

#include <tbb/blocked_range.h>
#include <tbb/global_control.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_reduce.h>
#include <tbb/partitioner.h>

#include "runtime/parts.hpp"
#include "runtime/placement.hpp"
#include "runtime/fnv.hpp"

namespace dempack {

namespace {

using Clock = std::chrono::steady_clock;
// The eight fields of a particle's motion that a saved state keeps, from src's index si
// to dst's index di (a ParticleStore, an EngineState or a Snapshot::Part: the same names).
template <class D, class S>
void copy_motion(D& dst, std::size_t di, const S& src, std::size_t si) {
  dst.x[di] = src.x[si];
  dst.y[di] = src.y[si];
  dst.vx[di] = src.vx[si];
  dst.vy[di] = src.vy[si];
  dst.theta[di] = src.theta[si];
  dst.omega[di] = src.omega[si];
  dst.x_ref[di] = src.x_ref[si];
  dst.y_ref[di] = src.y_ref[si];
}

// A spin-wait's pause: no system call (a yield would cost the waiting thread its TLB on
// this VM, which has no PCID).
inline void spin_pause() {
#if defined(__x86_64__) || defined(__i386__)
  __builtin_ia32_pause();
#endif
}

double since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

}  // namespace

std::string ResolvedEffects::describe() const {
  std::ostringstream o;
  const char* damp = damping == kernels::Damping::None ? "off" : damping == kernels::Damping::Gamma ? "gamma_n" : "restitution";
  o << "gravity " << (gravity ? "on" : "off") << ", normal damping " << damp << ", friction "
    << (friction ? "on" : "off") << ", rotation " << (rotation ? "on" : "off") << ", attraction "
    << (attraction ? "on" : "off") << ", background friction " << (background ? "on" : "off") << ", walls";
  const char* names[4] = {"left", "right", "bottom", "top"};
  bool any = false;
  for (int k = 0; k < 4; ++k)
    if (walls[static_cast<std::size_t>(k)]) {
      o << ' ' << names[k];
      any = true;
    }
  if (!any) o << " none";
  return o.str();
}

ResolvedEffects resolve_effects(const SceneConfig& sc) {
  ResolvedEffects e;
  const auto& sw = sc.effects;
  e.gravity = sw.gravity && sc.gravity != 0.0;
  if (sw.normal_damping) {
    if (sc.damping_input == DampingInput::Gamma && sc.gamma_n > 0.0) e.damping = kernels::Damping::Gamma;
    if (sc.damping_input == DampingInput::Restitution && sc.restitution < 1.0) e.damping = kernels::Damping::Restitution;
  }
  e.friction = sw.friction && sc.mu_s > 0.0;
  e.rotation = sw.rotation;
  e.attraction = sw.attraction && sc.epsilon_min != 0.0;
  e.background = sw.background_friction && sc.gamma_b > 0.0;
  e.walls = {sc.walls.left, sc.walls.right, sc.walls.bottom, sc.walls.top};
  return e;
}

kernels::LawParams law_params(const SceneConfig& sc) {
  kernels::LawParams p;
  p.kn = sc.kn;
  p.kt = sc.kt;
  p.inv_kt = sc.kt > 0.0 ? 1.0 / sc.kt : 0.0;
  p.gamma_n = sc.gamma_n;
  if (sc.damping_input == DampingInput::Restitution && sc.restitution < 1.0) {
    const double le = std::log(sc.restitution);
    const double zeta = -le / std::sqrt(std::numbers::pi * std::numbers::pi + le * le);
    p.zeta2_sqrt_kn = 2.0 * zeta * std::sqrt(sc.kn);
  }
  p.gamma_t = sc.gamma_t;
  p.mu_s = sc.mu_s;
  p.mu_d = sc.mu_d;
  p.dt = sc.dt;
  p.overlap_bound = sc.max_overlap_fraction;
  const double eps = std::fabs(sc.epsilon_min);
  p.eps24 = 24.0 * eps;
  p.sigma2_factor = std::pow(2.0, -1.0 / 3.0);
  p.cut2_factor = sc.cutoff_factor * sc.cutoff_factor;
  if (sc.shifted_force) {
    const double c6 = 0.5 / std::pow(sc.cutoff_factor, 6);
    p.shift_k = 24.0 * eps * c6 * (1.0 - 2.0 * c6) / sc.cutoff_factor;
  }
  return p;
}

Simulation::Simulation(const SceneConfig& scene, const EngineOptions& opt) : scene_(scene), opt_(opt) {
  if (!scene.explicit_particles.empty()) {
    init_state(scene.explicit_particles);
  } else {
    PlacementResult pr = place_particles(scene);
    placement_attempts_ = pr.attempts;
    init_state(pr.particles);
  }
}

Simulation::Simulation(const SceneConfig& scene, const std::vector<ParticleInit>& init, const EngineOptions& opt)
    : scene_(scene), opt_(opt) {
  init_state(init);
}

Simulation::~Simulation() = default;

void Simulation::init_state(const std::vector<ParticleInit>& init) {
  setup(init);
  rebuild();
  check_overlaps();
}

void Simulation::setup(const std::vector<ParticleInit>& init) {
  // TBB never runs more workers than its process-wide limit (by default the number of
  // cores), whatever the arena asks for: report the number that actually runs.
  const int limit = static_cast<int>(tbb::global_control::active_value(tbb::global_control::max_allowed_parallelism));
  threads_ = opt_.threads > 0 ? opt_.threads : static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  threads_ = std::max(1, std::min(threads_, limit));
  arena_ = std::make_unique<tbb::task_arena>(threads_);
  const std::size_t n = init.size();
  store_.resize(n);
  double rmax = 0.0;
  for (std::size_t i = 0; i < n; ++i) {
    const ParticleInit& p = init[i];
    store_.x[i] = p.x;
    store_.y[i] = p.y;
    store_.vx[i] = p.vx;
    store_.vy[i] = p.vy;
    store_.theta[i] = p.theta;
    store_.omega[i] = p.omega;
    store_.r[i] = p.r;
    store_.m[i] = scene_.mass_of(p.r);
    store_.inv_m[i] = 1.0 / store_.m[i];
    store_.inv_I[i] = 2.0 / (store_.m[i] * p.r * p.r);  // disk: I = m R^2 / 2
    rmax = std::max(rmax, p.r);
  }
  double rmin = rmax, sum_r = 0.0, sum_r2 = 0.0, sum_r3 = 0.0;
  for (const auto& p : init) {
    rmin = std::min(rmin, p.r);
    sum_r += p.r;
    sum_r2 += p.r * p.r;
    sum_r3 += p.r * p.r * p.r;
  }
  effects_ = resolve_effects(scene_);
  policy_.attraction = effects_.attraction;
  policy_.cutoff_factor = scene_.cutoff_factor;
  // Automatic skin: the area-weighted mean radius (sum r^3 / sum r^2), exactly R for a
  // monosized bed, and at most twice the mean radius and four smallest radii (the lists
  // of the smallest disks grow with (2 R_min + skin)^2). Measured on the paper scenes
  // (docs/performance.md, "The skin"): R = 2 um beds run fastest at 2 um, and the 1-7 um
  // beds at 3-4 um (their area-weighted mean is 3.65 um), where the previous rule (two
  // smallest radii, 2 um) rebuilt the list every 9 steps in paper-poly-hard.
  double auto_skin = rmin;
  if (rmax > rmin && sum_r2 > 0.0)
    auto_skin = std::min({sum_r3 / sum_r2, 2.0 * sum_r / static_cast<double>(init.size()), 4.0 * rmin});
  policy_.skin = scene_.skin > 0.0 ? scene_.skin : auto_skin;
  r_min_ = rmin;
  policy_.width = scene_.width;
  policy_.height = scene_.height;
  policy_.r_max = rmax;
  policy_.split_far = opt_.split_far;
  // Contact beds: the pairs apart by more than a tenth of the skin at the build in a part
  // of their own (ListPolicy::loose_gap), whose batches then mostly stay all apart; each
  // build decides by the last list (Simulation::rebuild). The first build: one part.
  policy_.loose_gap = -1.0;
  policy_.own_by_slot = opt_.pair_owner == PairOwner::Slot ||
                        (opt_.pair_owner == PairOwner::Auto && n >= EngineOptions::kSlotOwnerFrom);

  pair_key_ = {effects_.damping, effects_.friction, effects_.rotation && effects_.friction, effects_.attraction};
  pair_fn_ = kernels::select_pair_kernel(pair_key_);
  finish_key_ = {effects_.damping, effects_.friction, effects_.rotation, effects_.gravity, effects_.background,
                 policy_.attraction && policy_.split_far};
  finish_fn_ = kernels::select_finish_kernel(finish_key_);
  step_params_.law = law_params(scene_);
  step_params_.width = scene_.width;
  step_params_.height = scene_.height;
  for (int k = 0; k < 4; ++k) step_params_.walls[k] = effects_.walls[static_cast<std::size_t>(k)];
  step_params_.g = scene_.gravity;
  step_params_.gamma_b = scene_.gamma_b;
  step_params_.dt_drift = scene_.dt;
  step_params_.pairs = &list_;
  step_params_.wall_overlap_flag = &wall_deep_;

  for (std::size_t i = 0; i < n; ++i)
    if (!std::isfinite(init[i].x) || !std::isfinite(init[i].y) || !std::isfinite(init[i].vx) ||
        !std::isfinite(init[i].vy) || !std::isfinite(init[i].theta) || !std::isfinite(init[i].omega) ||
        !(init[i].r > 0.0)) {
      std::ostringstream m;
      m << "initial state: particle " << i << " has a non-finite value or a non-positive radius";
      throw SimulationError(m.str());
    }
}

Simulation::Simulation(const SceneConfig& scene, const EngineState& st, const EngineOptions& opt)
    : scene_(scene), opt_(opt) {
  const std::size_t n = st.x.size();
  for (const auto* v : {&st.y, &st.vx, &st.vy, &st.theta, &st.omega, &st.r, &st.x_ref, &st.y_ref, &st.wall_delta[0],
                        &st.wall_delta[1], &st.wall_delta[2], &st.wall_delta[3]})
    if (v->size() != n) throw SimulationError("saved state: arrays of different lengths");
  if (st.steps < 0) throw SimulationError("saved state: negative step count");
  // Build the list at the reference positions of the saved list: the same pair set as
  // the uninterrupted run holds now (it depends only on those positions, the radii and
  // the skin), then put the current positions back.
  std::vector<ParticleInit> init(n);
  for (std::size_t k = 0; k < n; ++k) {
    ParticleInit& p = init[k];
    p.x = st.x_ref[k];
    p.y = st.y_ref[k];
    p.vx = st.vx[k];
    p.vy = st.vy[k];
    p.theta = st.theta[k];
    p.omega = st.omega[k];
    p.r = st.r[k];
    if (!std::isfinite(st.x[k]) || !std::isfinite(st.y[k]))
      throw SimulationError("saved state: particle " + std::to_string(k) + " has a non-finite position");
  }
  setup(init);
  placement_attempts_ = st.placement_attempts;
  rebuild();
  ParticleStore& s = store_;
  for (std::size_t k = 0; k < n; ++k) {
    const auto i = static_cast<std::size_t>(s.slot_of_id[k]);
    s.x[i] = st.x[k];
    s.y[i] = st.y[k];
    for (std::size_t w = 0; w < 4; ++w) s.wall_delta[w][i] = st.wall_delta[w][k];
  }
  s.refresh_records();  // the pair kernel's copy of the positions just put back
  install_pair_history(st.history);
  steps_ = st.steps;
  list_.builds = static_cast<std::size_t>(st.list_builds);
  builds_since_sort_ = static_cast<std::size_t>(st.builds_since_sort);
  force_resort_ = st.force_resort;
  need_rebuild_ = st.need_rebuild;
  peak_overlap_ = st.peak_overlap;
}

void Simulation::install_pair_history(const std::vector<HistoryEntryIds>& history) {
  const ParticleStore& s = store_;
  std::vector<std::pair<std::pair<std::int64_t, std::int64_t>, double>> keyed;
  keyed.reserve(history.size());
  for (const auto& h : history) keyed.push_back({{std::min(h.a, h.b), std::max(h.a, h.b)}, h.delta});
  std::sort(keyed.begin(), keyed.end(), [](const auto& l, const auto& r) { return l.first < r.first; });
  std::vector<char> used(keyed.size(), 0);
  std::fill(list_.delta.begin(), list_.delta.end(), 0.0);
  list_.for_each_contact_range([&](std::size_t q0, std::size_t q1) {
  for (std::size_t q = q0; q < q1; ++q) {
    const std::int64_t ia = s.id[static_cast<std::size_t>(list_.pi[q])], ib = s.id[static_cast<std::size_t>(list_.pj[q])];
    const std::pair<std::int64_t, std::int64_t> key{std::min(ia, ib), std::max(ia, ib)};
    auto it = std::lower_bound(keyed.begin(), keyed.end(), key, [](const auto& e, const auto& k) { return e.first < k; });
    if (it != keyed.end() && it->first == key) {
      list_.delta[q] = it->second;
      used[static_cast<std::size_t>(it - keyed.begin())] = 1;
    }
  }
  });
  for (std::size_t k = 0; k < keyed.size(); ++k)
    if (!used[k] && keyed[k].second != 0.0)
      throw SimulationError("saved state: pair (" + std::to_string(keyed[k].first.first) + ", " +
                            std::to_string(keyed[k].first.second) +
                            ") has tangential history but is not in the rebuilt neighbour list (state and scene do not match)");
}

EngineState Simulation::save_state(SparseWalls* walls) const {
  const ParticleStore& s = store_;
  EngineState st = state_scalars();  // the scalars; the arrays below
  const std::size_t n = s.n;
  const bool full = walls == nullptr;
  for (auto* v : {&st.x, &st.y, &st.vx, &st.vy, &st.theta, &st.omega, &st.x_ref, &st.y_ref}) v->resize(n);
  if (full)
    for (auto* v : {&st.r, &st.wall_delta[0], &st.wall_delta[1], &st.wall_delta[2], &st.wall_delta[3]}) v->resize(n);
  else
    for (auto& w : *walls) w.clear();
  for (std::size_t k = 0; k < n; ++k) {
    const auto i = static_cast<std::size_t>(s.slot_of_id[k]);
    copy_motion(st, k, s, i);
    if (full) {
      st.r[k] = s.r[i];
      for (std::size_t w = 0; w < 4; ++w) st.wall_delta[w][k] = s.wall_delta[w][i];
    } else {
      for (std::size_t w = 0; w < 4; ++w)
        if (std::bit_cast<std::uint64_t>(s.wall_delta[w][i]) != 0)
          (*walls)[w].emplace_back(static_cast<std::uint32_t>(k), s.wall_delta[w][i]);
    }
  }
  // Every non-zero pair elongation once, a < b, ascending: ids in order, and within a
  // particle its partners by id, those above its own id. By id these are exactly the
  // pairs it owns, which its row holds in that order; by slot (or with a loose part, whose
  // rows split an owner's pairs in two) they are found through the full list's entries
  // (also in partner-id order).
  for (std::size_t k = 0; k < n; ++k) {
    const auto i = static_cast<std::size_t>(s.slot_of_id[k]);
    if (!list_.by_slot && !list_.has_loose()) {
      const auto q0 = static_cast<std::size_t>(list_.pair_start[i]), q1 = static_cast<std::size_t>(list_.pair_start[i + 1]);
      for (std::size_t q = q0; q < q1; ++q)
        if (list_.delta[q] != 0.0) st.history.push_back({s.id[i], s.id[static_cast<std::size_t>(list_.pj[q])], list_.delta[q]});
      continue;
    }
    const auto e0 = static_cast<std::size_t>(list_.start[i]), e1 = e0 + static_cast<std::size_t>(list_.count[i]);
    for (std::size_t e = e0; e < e1; ++e) {
      if (list_.inc[e] & 1) continue;  // the partner has the smaller id
      const double d = list_.entry_delta(e);
      if (d != 0.0) st.history.push_back({s.id[i], s.id[list_.partner(e)], d});
    }
  }
  return st;
}

EngineState Simulation::state_scalars() const {
  EngineState st;
  st.steps = steps_;
  st.need_rebuild = need_rebuild_;
  st.force_resort = force_resort_;
  st.list_builds = list_.builds;
  st.builds_since_sort = builds_since_sort_;
  st.peak_overlap = peak_overlap_;
  st.placement_attempts = placement_attempts_;
  return st;
}

Simulation::Snapshot Simulation::snapshot() const {
  const ParticleStore& s = store_;
  const std::size_t n = s.n;
  const auto T = static_cast<std::size_t>(threads_);
  const auto cuts = thread_ranges(part_, n, T);
  Snapshot snap;
  snap.parts.resize(T);
  auto copy = [&](std::size_t t) {
    const std::size_t b = cuts[t], e = cuts[t + 1];
    Snapshot::Part& p = snap.parts[t];
    p.id.assign(s.id.begin() + static_cast<std::ptrdiff_t>(b), s.id.begin() + static_cast<std::ptrdiff_t>(e));
    auto take = [&](std::vector<double>& out, const avec<double>& in) {
      out.assign(in.begin() + static_cast<std::ptrdiff_t>(b), in.begin() + static_cast<std::ptrdiff_t>(e));
    };
    take(p.x, s.x);
    take(p.y, s.y);
    take(p.vx, s.vx);
    take(p.vy, s.vy);
    take(p.theta, s.theta);
    take(p.omega, s.omega);
    take(p.x_ref, s.x_ref);
    take(p.y_ref, s.y_ref);
    for (std::size_t w = 0; w < 4; ++w)
      for (std::size_t i = b; i < e; ++i)
        if (std::bit_cast<std::uint64_t>(s.wall_delta[w][i]) != 0) p.walls[w].emplace_back(s.id[i], s.wall_delta[w][i]);
    // The range's rows: each pair once, (pi, pj) = (smaller id, larger id).
    if (list_.pair_start.size() == n + 1)
      list_.for_each_contact_range(b, e, [&](std::size_t q0, std::size_t q1) {
        for (std::size_t q = q0; q < q1; ++q)
          if (list_.delta[q] != 0.0)
            p.history.push_back({s.id[static_cast<std::size_t>(list_.pi[q])], s.id[static_cast<std::size_t>(list_.pj[q])], list_.delta[q]});
      });
  };
  arena_->execute([&] { for_each_thread(T, copy); });
  snap.meta = state_scalars();
  return snap;
}

EngineState Simulation::state_of(const Snapshot& snap, SparseWalls& walls) const {
  EngineState st = snap.meta;
  std::size_t n = 0;
  for (const auto& p : snap.parts) n += p.id.size();
  for (auto* v : {&st.x, &st.y, &st.vx, &st.vy, &st.theta, &st.omega, &st.x_ref, &st.y_ref}) v->resize(n);
  for (auto& w : walls) w.clear();
  for (const auto& p : snap.parts) {
    for (std::size_t k = 0; k < p.id.size(); ++k) {
      copy_motion(st, static_cast<std::size_t>(p.id[k]), p, k);
    }
    for (std::size_t w = 0; w < 4; ++w)
      for (const auto& [id, d] : p.walls[w]) walls[w].emplace_back(static_cast<std::uint32_t>(id), d);
    st.history.insert(st.history.end(), p.history.begin(), p.history.end());
  }
  // save_state's orders: walls by id, the history by (a, b).
  for (auto& w : walls) std::sort(w.begin(), w.end(), [](const auto& u, const auto& v) { return u.first < v.first; });
  std::sort(st.history.begin(), st.history.end(), [](const HistoryEntryIds& u, const HistoryEntryIds& v) {
    return u.a != v.a ? u.a < v.a : u.b < v.b;
  });
  return st;
}

void Simulation::rebuild() {
  const bool resort = force_resort_ || builds_since_sort_ + 1 >= static_cast<std::size_t>(std::max(1, scene_.sort_every));
  const auto t0 = Clock::now();
  scratch_.parts = part_;  // the ranges of the last build: which thread advances which particles
  const double sorted0 = scratch_.sort_seconds;
  // A loose part where the last list held enough contact pairs per disk: it makes the
  // pair kernel's batches of pairs apart cheap, but it costs every build (the flags, a
  // second part's rows), which a bed with few pairs per disk does not win back
  // (docs/performance.md, "Session 20"). Only the layout depends on it, no bit.
  if (opt_.split_loose && !policy_.attraction && (opt_.loose_by_slot || !policy_.own_by_slot)) {
    const double per_disk = store_.n ? static_cast<double>(list_.contact_pairs()) / static_cast<double>(store_.n) : 0.0;
    policy_.loose_gap = list_.builds > 0 && per_disk >= opt_.loose_min_pairs_per_disk ? EngineOptions::kLooseGapOfSkin * policy_.skin : -1.0;
  }
  arena_->execute([&] { rebuild_neighbors(store_, list_, policy_, resort, scratch_); });
  const double sort_s = scratch_.sort_seconds - sorted0;  // the re-sort's share of the build
  times_.sort += sort_s;
  times_.neighbor += std::max(0.0, since(t0) - sort_s);
  builds_since_sort_ = resort ? 0 : builds_since_sort_ + 1;
  force_resort_ = false;
  need_rebuild_ = false;
}

void Simulation::update_parts() {
  // One contiguous range of particles per thread, fixed until the next rebuild, for both
  // the pair phase (the pairs the range's particles own) and the finish pass (its
  // particles). A thread then reads, in each phase, what it wrote in the previous one:
  // on this project's 2-core VM a cache line written by the other core costs about
  // 200 ns to fetch (docs/performance.md, "Two threads"), and TBB's dynamic chunks moved
  // most lines between the cores at every phase. Which thread runs which range never
  // changes a result: every pair and every particle is computed the same way.
  //
  // The ranges balance the threads' *measured* costs. Each thread's busy time in the
  // two phases since the last partition, divided by the pairs and particles it had,
  // gives its cost per pair and per particle (smoothed over partitions). A range's
  // predicted time on thread t is then per_pair_t x its pairs + per_particle_t x its
  // particles, and the cuts make the largest prediction as small as possible. This
  // follows both the scene (a falling region has particles but few pairs) and the
  // vCPUs, whose speeds differ by up to 45% on this VM for minutes at a time (a fixed
  // weight left the faster core idle at every barrier). Before any measurement: 2 units
  // per pair and 1 per particle, the weights of sessions 6-8.
  const std::size_t n = store_.n;
  const auto T = static_cast<std::size_t>(threads_);
  load_.resize(T);
  for (auto& l : load_) {
    if (l.pairs > 0 && l.particles > 0 && l.pair_s > 0 && l.fin_s > 0) {
      const double pp = l.pair_s / l.pairs, pq = l.fin_s / l.particles;
      l.per_pair = l.per_pair > 0 ? 0.5 * (l.per_pair + pp) : pp;
      l.per_particle = l.per_particle > 0 ? 0.5 * (l.per_particle + pq) : pq;
    }
    l.pair_s = l.fin_s = l.pairs = l.particles = 0;
  }
  bool measured = true;
  for (const auto& l : load_) measured = measured && l.per_pair > 0 && l.per_particle > 0;
  auto cost = [&](std::size_t t, std::size_t a, std::size_t b) {
    double pairs = static_cast<double>(list_.pair_start[b] - list_.pair_start[a]);
    if (list_.split()) pairs += static_cast<double>(list_.far_start[b] - list_.far_start[a]);
    if (list_.has_loose()) pairs += static_cast<double>(list_.loose_start[b] - list_.loose_start[a]);
    const double parts = static_cast<double>(b - a);
    return measured ? load_[t].per_pair * pairs + load_[t].per_particle * parts : 2.0 * pairs + parts;
  };
  part_.assign(T + 1, n);
  part_[0] = 0;
  if (T > 1 && n > 0) {
    // The smallest bound C on every thread's predicted time for which taking, thread by
    // thread, the longest range within C covers all particles (bisection on C).
    auto fill = [&](double c) {
      std::size_t a = 0;
      for (std::size_t t = 0; t + 1 < T; ++t) {
        std::size_t lo = a, hi = n;  // the last b with cost(t, a, b) <= c
        while (lo < hi) {
          const std::size_t m = lo + (hi - lo + 1) / 2;
          if (cost(t, a, m) <= c) lo = m;
          else hi = m - 1;
        }
        part_[t + 1] = lo;
        a = lo;
      }
      return cost(T - 1, a, n) <= c;
    };
    double hi = 0;
    for (std::size_t t = 0; t < T; ++t) hi = std::max(hi, cost(t, 0, n));
    double lo = 0;
    for (int it = 0; it < 60 && hi - lo > 1e-9 * hi; ++it) {
      const double mid = 0.5 * (lo + hi);
      if (fill(mid)) hi = mid;
      else lo = mid;
    }
    fill(hi);
    // Cuts at multiples of 8: the finish pass's lane sums take aligned blocks of 8
    // (NeighborList::lane_off). Moving a cut by at most 4 particles changes no result.
    for (std::size_t t = 1; t < T; ++t) part_[t] = std::max(part_[t - 1], std::min(n, (part_[t] + 4) / 8 * 8));
  }
  parts_built_ = list_.builds;
}

void Simulation::request_rebuild(bool resort) {
  need_rebuild_ = true;
  force_resort_ = force_resort_ || resort;
}

void Simulation::step() {
  if (need_rebuild_) {
    rebuild();
    // The guard's scan of the new list and the threads' new ranges belong to the build's
    // cost: counted with it (they were in no phase, and the comparison with LAMMPS left
    // them out of dempack's loop).
    const auto tg = Clock::now();
    check_overlaps();
    if (parts_built_ != list_.builds) update_parts();
    times_.neighbor += since(tg);
  }
  const std::size_t n = store_.n;
  auto t0 = Clock::now();
  if (parts_built_ != list_.builds) update_parts();
  const std::size_t T = part_.size() - 1;
  // Written only when it changes: the other threads read step_params_ in every region.
  if (const double kick = steps_ == 0 ? 0.5 * scene_.dt : scene_.dt; step_params_.dt_kick != kick) step_params_.dt_kick = kick;
  kernels::Motion motion;
  // One thread, pairs owned by slot: the pair phase and the finish pass as one sweep over
  // the storage (StepParams::sweep_fn), so that each row's results are summed while
  // still in cache.
  // Every kFusedSample-th step runs them in two phases instead (the same bits), to
  // measure the split of the time between them (PhaseTimes::split).
  constexpr std::int64_t kFusedSample = 128;
  // (Not with a loose part, whose second rows would break up the sweep's order; the
  // slot rule's lists have one only where EngineOptions::loose_by_slot asks.)
  if (T == 1 && list_.by_slot && !list_.has_loose() && steps_ % kFusedSample != 0) {
    sweep_deep_ = false;
    sweep_worst_ = Worst{};
    step_params_.sweep_fn = pair_fn_;
    step_params_.sweep_list = &list_;
    step_params_.sweep_b0 = 0;
    step_params_.sweep_b1 = list_.near_batches();
    step_params_.sweep_far_fn = &kernels::far_pair_kernel;  // a split list's far rows, in the same sweep
    step_params_.on_deep = &Simulation::note_deep;
    step_params_.deep_ctx = this;
    motion = finish_fn_(store_, step_params_, 0, n);
    step_params_.sweep_fn = nullptr;
    times_.fused += since(t0);
    // A pair beyond the bound, named as check_overlaps would have named it before the
    // step: the sweep judged every pair before either side moved. The state has moved
    // on meanwhile, but a stopped run's state is not used (the driver keeps its own
    // last good copy).
    if (sweep_deep_) judge_overlaps(sweep_worst_, Worst{});
  } else {
    if (T == 1) {
      if (pair_fn_(store_, list_, step_params_.law, 0, list_.near_batches())) deep_overlap_.store(true, std::memory_order_relaxed);
      kernels::far_pair_kernel(store_, list_, step_params_.law, list_.near_batches(), list_.pair_batches());
      times_.pair += since(t0);
      // The kernels flag overlaps beyond the guard's bound every step; naming them (and
      // stopping) is the rare path.
      if (deep_overlap_.load()) check_overlaps();
      t0 = Clock::now();
      motion = finish_fn_(store_, step_params_, 0, n);
      times_.integrate += since(t0);
    } else {
      // Several threads: both phases in one parallel region, the finish pass after all
      // pairs are done. One fork and join per step instead of two (each costs a few
      // microseconds when the vCPUs sit on two core complexes). Each phase is split
      // into the threads' items; a thread runs its own item, then any item no thread has
      // claimed yet (so a thread that joins late, or never, cannot hold the others up),
      // and waits only for items that running threads have claimed. A pair beyond the
      // guard's bound stops the region before any particle moves, as in two phases.
      part_motion_.assign(T, PartMotion{});
      std::vector<std::atomic<bool>> claimed(2 * T);
      for (auto& c : claimed) c.store(false, std::memory_order_relaxed);
      std::atomic<std::size_t> pairs_done{0};
      std::atomic<std::int64_t> pairs_end_ns{0};
      const auto start = t0;
      auto pair_item = [&](std::size_t u) {
        if (claimed[u].exchange(true, std::memory_order_acq_rel)) return;
        const auto c1 = pair_part(u);
        if (pairs_done.fetch_add(1, std::memory_order_acq_rel) + 1 == T)
          pairs_end_ns.store(std::chrono::duration_cast<std::chrono::nanoseconds>(c1 - start).count(), std::memory_order_relaxed);
      };
      auto finish_item = [&](std::size_t u) {
        if (claimed[T + u].exchange(true, std::memory_order_acq_rel)) return;
        finish_part(u);
      };
      auto body = [&](std::size_t t) {
        pair_item(t);
        for (std::size_t u = 0; u < T; ++u) pair_item(u);
        while (pairs_done.load(std::memory_order_acquire) < T) spin_pause();
        if (deep_overlap_.load(std::memory_order_relaxed)) return;  // judged below, before anything moves
        finish_item(t);
        for (std::size_t u = 0; u < T; ++u) finish_item(u);
      };
      arena_->execute([&] { for_each_thread(T, body); });
      const double pair_s = 1e-9 * static_cast<double>(pairs_end_ns.load());
      times_.pair += pair_s;
      if (deep_overlap_.load()) {
        check_overlaps();  // throws for a pair beyond the bound; else the finish pass runs now
        for (std::size_t u = 0; u < T; ++u) claimed[T + u].store(false);
        arena_->execute([&] {
          for_each_thread(T, [&](std::size_t t) {
            finish_item(t);
            for (std::size_t u = 0; u < T; ++u) finish_item(u);
          });
        });
      }
      times_.integrate += since(start) - pair_s;
      for (const auto& pm : part_motion_) motion = kernels::Motion::combine(motion, pm.m);
    }
  }
  end_step(motion);
}

void Simulation::end_step(const kernels::Motion& motion) {
  const std::size_t n = store_.n;
  ++steps_;
  if (motion.bad) fail_non_finite();
  if (deep_overlap_.load() || wall_deep_.load()) check_overlaps();
  if (deep_overlap_.load(std::memory_order_relaxed)) deep_overlap_.store(false);
  if (wall_deep_.load(std::memory_order_relaxed)) wall_deep_.store(false);
  // Rebuild rule: the list holds every pair within rc + skin at the build, so it stays
  // valid while no pair can have approached by more than the skin. Two bounds on that
  // approach |d_i - d_j| (d = displacement since the build), either one suffices:
  //   |d_1| + |d_2|, the two largest displacements (the classic Verlet rule, 2 max |d|,
  //   made tighter: a pair's approach is at most |d_i| + |d_j|), and
  //   the diagonal of the displacements' bounding box (blind to a common motion, such
  //   as the whole bed falling together, which changes no distance).
  // Which pairs are listed never changes results (the summation order is by id, and a
  // listed pair out of range contributes exactly nothing), only how often we rebuild.
  const double skin2 = policy_.skin * policy_.skin;
  const double top2 = std::sqrt(motion.max_d2) + std::sqrt(motion.second_d2);
  const double classic = top2 * top2;
  const double sx = motion.dx_max - motion.dx_min, sy = motion.dy_max - motion.dy_min;
  const double spread = n ? sx * sx + sy * sy : 0.0;
  if (classic > skin2 && spread > skin2) need_rebuild_ = true;
}

Clock::time_point Simulation::pair_part(std::size_t u) {
  const std::size_t T = part_.size() - 1;
  // Part t's pairs: the batches from the one holding part t's first owned pair (in each
  // part of a split list).
  auto batch_of = [&](std::size_t t) {
    return t == T ? list_.first_batches() : list_.near_batch_of(part_[t]);
  };
  const auto c0 = Clock::now();
  const std::size_t b0 = batch_of(u), b1 = batch_of(u + 1);
  if (b1 > b0 && pair_fn_(store_, list_, step_params_.law, b0, b1)) deep_overlap_.store(true, std::memory_order_relaxed);
  double pairs = static_cast<double>(list_.pair_start[part_[u + 1]] - list_.pair_start[part_[u]]);
  if (list_.has_loose()) {
    auto loose_of = [&](std::size_t t) { return t == T ? list_.pair_batches() : list_.loose_batch_of(part_[t]); };
    const std::size_t l0 = loose_of(u), l1 = loose_of(u + 1);
    if (l1 > l0 && pair_fn_(store_, list_, step_params_.law, l0, l1)) deep_overlap_.store(true, std::memory_order_relaxed);
    pairs += static_cast<double>(list_.loose_start[part_[u + 1]] - list_.loose_start[part_[u]]);
  }
  if (list_.split()) {
    auto far_of = [&](std::size_t t) { return t == T ? list_.pair_batches() : list_.far_batch_of(part_[t]); };
    kernels::far_pair_kernel(store_, list_, step_params_.law, far_of(u), far_of(u + 1));
    pairs += static_cast<double>(list_.far_start[part_[u + 1]] - list_.far_start[part_[u]]);
  }
  const auto c1 = Clock::now();
  load_[u].pair_s += std::chrono::duration<double>(c1 - c0).count();
  load_[u].pairs += pairs;
  return c1;
}

void Simulation::finish_part(std::size_t u) {
  const auto c0 = Clock::now();
  part_motion_[u].m = finish_fn_(store_, step_params_, part_[u], part_[u + 1]);
  load_[u].fin_s += since(c0);
  load_[u].particles += static_cast<double>(part_[u + 1] - part_[u]);
}

void Simulation::run_steps(std::int64_t count) {
  arena_->execute([&] {
    for (std::int64_t k = 0; k < count;) {
      // Between rebuilds, several threads run their steps in one parallel region: a fork
      // and a join per step cost 4-9 us together when the two vCPUs sit on two core
      // complexes, against a step of 45-60 us at 5000 disks (docs/performance.md,
      // "Session 12").
      if (part_.size() > 2 && !need_rebuild_ && parts_built_ == list_.builds && steps_ > 0 && count - k > 1) {
        k += run_region(count - k);
      } else {
        step();
        ++k;
      }
    }
  });
}

std::int64_t Simulation::run_region(std::int64_t max_steps) {
  const std::size_t T = part_.size() - 1;
  const auto nT = static_cast<std::int64_t>(T);
  if (step_params_.dt_kick != scene_.dt) step_params_.dt_kick = scene_.dt;  // steps_ > 0
  // The same items as step()'s region, each claimed for one step at a time: item u's
  // slot holds the last step (1, 2, ... within the region) it was claimed for, so a
  // thread that joins late, or never, finds the items of the steps it missed taken and
  // holds no one up. The first thread in leads: it starts each step, waits for all its
  // items, and runs the end of the step alone (end_step). The others wait for the next
  // step (cur), or for the end of the region (cur = -1).
  struct alignas(64) Slot {
    std::atomic<std::int64_t> v{0};
  };
  std::vector<Slot> claim(2 * T);
  Slot pairs_done, fin_done, cur, leader, pairs_end_ns;
  Clock::time_point start;  // of the step in progress, written by the leader before it publishes the step
  enum class Stop { None, DeepPairs, Checks } stop = Stop::None;
  kernels::Motion last;
  std::int64_t done = 0;
  auto pair_item = [&](std::size_t u, std::int64_t s) {
    std::int64_t e = s - 1;
    if (!claim[u].v.compare_exchange_strong(e, s, std::memory_order_acq_rel)) return;
    const auto c1 = pair_part(u);
    if (pairs_done.v.fetch_add(1, std::memory_order_acq_rel) + 1 == s * nT)
      pairs_end_ns.v.store(std::chrono::duration_cast<std::chrono::nanoseconds>(c1 - start).count(), std::memory_order_relaxed);
  };
  auto finish_item = [&](std::size_t u, std::int64_t s) {
    std::int64_t e = s - 1;
    if (!claim[T + u].v.compare_exchange_strong(e, s, std::memory_order_acq_rel)) return;
    finish_part(u);
    fin_done.v.fetch_add(1, std::memory_order_acq_rel);
  };
  // One step's items from thread t; false if a pair beyond the guard's bound stops the
  // step before any particle moves (as in step()).
  auto run_step = [&](std::size_t t, std::int64_t s) {
    pair_item(t, s);
    for (std::size_t u = 0; u < T; ++u) pair_item(u, s);
    while (pairs_done.v.load(std::memory_order_acquire) < s * nT) spin_pause();
    if (deep_overlap_.load(std::memory_order_relaxed)) return false;
    finish_item(t, s);
    for (std::size_t u = 0; u < T; ++u) finish_item(u, s);
    return true;
  };
  auto body = [&](std::size_t t) {
    std::int64_t z = 0;
    if (leader.v.compare_exchange_strong(z, 1, std::memory_order_acq_rel)) {
      for (std::int64_t s = 1;; ++s) {
        for (auto& pm : part_motion_) pm = PartMotion{};
        start = Clock::now();
        cur.v.store(s, std::memory_order_release);
        const bool moved = run_step(t, s);
        if (!moved) {
          stop = Stop::DeepPairs;
          break;
        }
        while (fin_done.v.load(std::memory_order_acquire) < s * nT) spin_pause();
        const double pair_s = 1e-9 * static_cast<double>(pairs_end_ns.v.load(std::memory_order_relaxed));
        times_.pair += pair_s;
        times_.integrate += since(start) - pair_s;
        kernels::Motion motion;
        for (const auto& pm : part_motion_) motion = kernels::Motion::combine(motion, pm.m);
        if (motion.bad || deep_overlap_.load() || wall_deep_.load()) {  // end_step may throw: after the region
          last = motion;
          stop = Stop::Checks;
          break;
        }
        end_step(motion);  // throws only for the two cases above
        ++done;
        if (done == max_steps || need_rebuild_) break;
      }
      cur.v.store(-1, std::memory_order_release);
    } else {
      for (std::int64_t seen = 0;;) {
        std::int64_t c;
        while ((c = cur.v.load(std::memory_order_acquire)) == seen) spin_pause();
        if (c < 0) break;
        seen = c;
        run_step(t, c);
      }
    }
  };
  part_motion_.assign(T, PartMotion{});
  for_each_thread(T, body);
  if (stop == Stop::Checks) {
    end_step(last);  // names and throws, or carries on as step() would
    ++done;
  } else if (stop == Stop::DeepPairs) {
    // As step(): the deep pair is judged before anything moves; within the bound the
    // step finishes in a region of its own.
    const double pair_s = 1e-9 * static_cast<double>(pairs_end_ns.v.load());
    times_.pair += pair_s;
    check_overlaps();
    const auto c0 = Clock::now();
    part_motion_.assign(T, PartMotion{});
    for_each_thread(T, [&](std::size_t t) {
      part_motion_[t].m = finish_fn_(store_, step_params_, part_[t], part_[t + 1]);
    });
    times_.integrate += since(c0);
    kernels::Motion motion;
    for (const auto& pm : part_motion_) motion = kernels::Motion::combine(motion, pm.m);
    end_step(motion);
    ++done;
  }
  return done;
}

void Simulation::fail_non_finite() {
  const ParticleStore& s = store_;
  std::ostringstream m;
  m << "non-finite state at step " << steps_ << " (t = " << time() << " s): ";
  int shown = 0;
  std::vector<std::int64_t> bad;
  for (std::size_t i = 0; i < s.n; ++i)
    if (!std::isfinite(s.x[i]) || !std::isfinite(s.y[i]) || !std::isfinite(s.vx[i]) || !std::isfinite(s.vy[i]))
      bad.push_back(s.id[i]);
  std::sort(bad.begin(), bad.end());
  m << bad.size() << " particle(s), ids";
  for (auto id : bad) {
    if (shown++ == 8) {
      m << " ...";
      break;
    }
    m << ' ' << id;
  }
  // Coincident centres give an undefined contact normal: name them if that is the cause.
  for (std::size_t i = 0; i < s.n; ++i)
    for (auto k = static_cast<std::size_t>(list_.start[i]); k < static_cast<std::size_t>(list_.start[i] + list_.count[i]); ++k) {
      const std::size_t j = list_.partner(k);
      if (s.id[j] > s.id[i] && s.x_ref[j] == s.x_ref[i] && s.y_ref[j] == s.y_ref[i]) {
        m << "; particles " << s.id[i] << " and " << s.id[j] << " had coincident centres";
        throw SimulationError(m.str(), {"coincident_centres", steps_, time(), {s.id[i], s.id[j]},
                                        "coincident centres: the contact normal is undefined"});
      }
    }
  m << ". Likely cause: the time step is too large for the stiffness (run `dempack check`), or the initial state is invalid";
  throw SimulationError(m.str(), {"non_finite", steps_, time(), bad,
                                  "the time step is too large for the stiffness, or the initial state is invalid"});
}

double Simulation::max_relative_overlap() const {
  const ParticleStore& s = store_;
  double worst = 0.0;
  for (std::size_t i = 0; i < s.n; ++i)
    for (auto k = static_cast<std::size_t>(list_.start[i]); k < static_cast<std::size_t>(list_.start[i] + list_.count[i]); ++k) {
      const std::size_t j = list_.partner(k);
      const double dx = s.x[j] - s.x[i], dy = s.y[j] - s.y[i];
      const double xi = s.r[i] + s.r[j] - std::sqrt(dx * dx + dy * dy);
      worst = std::max(worst, xi / std::min(s.r[i], s.r[j]));
    }
  return worst;
}

Simulation::Worst Simulation::better(const Worst& x, const Worst& y) {
  if (x.ratio != y.ratio) return x.ratio > y.ratio ? x : y;
  return std::pair{x.a, x.b} <= std::pair{y.a, y.b} ? x : y;
}

Simulation::Worst Simulation::pair_worst(std::size_t q) const {
  const ParticleStore& s = store_;
  const auto i = static_cast<std::size_t>(list_.pi[q]), j = static_cast<std::size_t>(list_.pj[q]);
  const double dx = s.x[j] - s.x[i], dy = s.y[j] - s.y[i];
  const double d = std::sqrt(dx * dx + dy * dy);
  const double ratio = d == 0.0 ? 2.0 : (s.r[i] + s.r[j] - d) / std::min(s.r[i], s.r[j]);
  return Worst{ratio, s.id[i], s.id[j], i, j, d};
}

void Simulation::note_deep(void* self, std::size_t b0, std::size_t b1) {
  // Both sides of every pair in these batches are still at the step's start (the sweep
  // has not advanced them), so the ratios are those check_overlaps would find now.
  auto& sim = *static_cast<Simulation*>(self);
  // From Worst{} (ratio 0), as deepest_overlaps starts: pairs apart never win. The
  // batches' contact pairs (not their padding) of whichever part they are in.
  sim.list_.for_each_contact_range([&](std::size_t q0, std::size_t q1) {
    for (std::size_t q = std::max(q0, b0 * simd::W); q < std::min(q1, b1 * simd::W); ++q)
      sim.sweep_worst_ = better(sim.sweep_worst_, sim.pair_worst(q));
  });
  sim.sweep_deep_ = true;
}

std::pair<Simulation::Worst, Simulation::Worst> Simulation::deepest_overlaps() const {
  const ParticleStore& s = store_;
  // Deepest pair and deepest wall contact, as parallel reductions whose result does not
  // depend on the split: the larger ratio wins, ties go to the smaller ids.
  auto better = &Simulation::better;
  Worst wp, ww;
  // Each thread scans the pairs and particles of its own range (the step's partition,
  // update_parts): a scan by TBB's chunks read lines that the other core then had to
  // take back before its next write.
  const std::size_t T = static_cast<std::size_t>(threads_);
  const auto cuts = thread_ranges(part_, s.n, T);
  auto cut = [&](std::size_t t) { return cuts[t]; };
  auto by_parts = [&](auto&& range_of, auto&& body) {
    std::vector<Worst> acc(T);
    auto run = [&](std::size_t t) {
      const auto [b, e] = range_of(t);
      if (b < e) acc[t] = body(tbb::blocked_range<std::size_t>(b, e), Worst{});
    };
    for_each_thread(T, run);
    Worst w;
    for (const auto& a : acc) w = better(w, a);
    return w;
  };
  arena_->execute([&] {
    // The contact pairs' parts one after the other (the first part, then a loose part's
    // rows from loose_q0): each part's pairs end at np, its owners' rows begin at
    // q_base + rows[slot]; the deepest of both wins as within a part.
    const bool loose = list_.has_loose();
    for (int part = 0; part < (loose ? 2 : 1); ++part) {
    const std::size_t q_base = part == 0 ? 0 : list_.loose_q0;
    const std::int32_t* const rows = part == 0 ? list_.pair_start.data() : list_.loose_start.data();
    const std::size_t np = part == 0 ? list_.pairs() : list_.loose_q0 + list_.loose_pairs();
    auto pair_at = [&](std::size_t q) { return pair_worst(q); };
#if defined(__AVX512F__)
    // Eight pairs at a time from the records (the arrays' values, so the same ratios);
    // each lane keeps its best pair, and an exact tie with a lane's best goes through
    // `better` (the ids decide), so the result is the scalar loop's.
    constexpr std::size_t W = simd::W;
    const std::size_t nb = (np + W - 1) / W;
    auto batches = [&](std::size_t t) {
      auto at = [&](std::size_t k) { return k >= T ? nb : std::min(nb, (q_base + static_cast<std::size_t>(rows[cut(k)])) / W); };
      return std::pair{t == 0 ? q_base / W : at(t), at(t + 1)};
    };
    const Worst wpart = by_parts(batches,
        [&](const auto& r, Worst acc) {
          const double* rec = s.rec.data();
          __m512d best = _mm512_setzero_pd();
          __m512i best_q = _mm512_set1_epi64(-1);  // -1: no pair yet (acc's default)
          for (std::size_t bt = r.begin(); bt != r.end(); ++bt) {
            const std::size_t k = bt * W;
            const auto live = static_cast<__mmask8>(np - k >= W ? 0xFFu : (1u << (np - k)) - 1u);
            static_assert(ParticleStore::kRecX < 4 && ParticleStore::kRecY < 4 && ParticleStore::kRecR < 4);
            simd::Vd a[4], c[4];  // x, y and R lead the records: their first halves suffice
            simd::load_transpose4(rec, list_.pi.data() + k, a);
            simd::load_transpose4(rec, list_.pj.data() + k, c);
            const __m512d dx = _mm512_sub_pd(c[ParticleStore::kRecX], a[ParticleStore::kRecX]);
            const __m512d dy = _mm512_sub_pd(c[ParticleStore::kRecY], a[ParticleStore::kRecY]);
            const __m512d ri = a[ParticleStore::kRecR], rj = c[ParticleStore::kRecR];
            const __m512d d2 = _mm512_add_pd(_mm512_mul_pd(dx, dx), _mm512_mul_pd(dy, dy));
            // A lane takes only a ratio above 0 (its start, with no pair) or tying its best,
            // which is then above 0: a batch of pairs all apart (d beyond R_i + R_j, with
            // the pair kernel's rounding margin) changes nothing, and skips the square
            // root and the division (half the batches or more in the paper's beds). With the
            // walls' test below, this scan after each build went 40 -> 20 us (paper-mono-hard)
            // and 113 -> 89 us (paper-mono-soft-eps10, comparison states at 10 ms).
            // And a lane whose pair cannot reach its best so far (ratio >= best needs
            // d <= R_i + R_j - best min(R_i, R_j), here with a margin of 1e-12 (R_i +
            // R_j) far above the rounding) skips them too: once the lanes' bests have
            // grown, most batches with a contact do. With the records' half loads
            // above, the comparison's mono-soft run's neighbour phase 0.985 (0.993 with
            // the half loads alone; alternating, 4/4).
            const __m512d rs = _mm512_add_pd(ri, rj);
            const __m512d reach = _mm512_add_pd(_mm512_sub_pd(rs, _mm512_mul_pd(best, _mm512_min_pd(ri, rj))),
                                                _mm512_mul_pd(rs, _mm512_set1_pd(1e-12)));
            const __mmask8 can = _mm512_mask_cmp_pd_mask(live, reach, _mm512_setzero_pd(), _CMP_GT_OQ) &
                                 _mm512_mask_cmp_pd_mask(live, d2, _mm512_mul_pd(reach, reach), _CMP_LE_OQ);
            if (can == 0) continue;
            const __m512d d = _mm512_sqrt_pd(d2);
            __m512d ratio = _mm512_div_pd(_mm512_sub_pd(_mm512_add_pd(ri, rj), d), _mm512_min_pd(ri, rj));
            ratio = _mm512_mask_blend_pd(_mm512_cmp_pd_mask(d, _mm512_setzero_pd(), _CMP_EQ_OQ), ratio, _mm512_set1_pd(2.0));
            const __m512i q = _mm512_add_epi64(_mm512_set1_epi64(static_cast<long long>(k)),
                                               _mm512_setr_epi64(0, 1, 2, 3, 4, 5, 6, 7));
            const __mmask8 gt = _mm512_mask_cmp_pd_mask(live, ratio, best, _CMP_GT_OQ);
            const __mmask8 tie = _mm512_mask_cmp_pd_mask(live, ratio, best, _CMP_EQ_OQ) &
                                 _mm512_cmpneq_epi64_mask(best_q, _mm512_set1_epi64(-1));
            best = _mm512_mask_blend_pd(gt, best, ratio);
            best_q = _mm512_mask_blend_epi64(gt, best_q, q);
            if (tie) {
              alignas(64) std::int64_t bq[8];
              _mm512_store_si512(bq, best_q);
              for (unsigned t = tie; t != 0; t &= t - 1) {
                const auto l = static_cast<std::size_t>(__builtin_ctz(t));
                const Worst w = better(pair_at(static_cast<std::size_t>(bq[l])), pair_at(k + l));
                bq[l] = static_cast<std::int64_t>(w.i == static_cast<std::size_t>(list_.pi[k + l]) &&
                                                          w.j == static_cast<std::size_t>(list_.pj[k + l])
                                                      ? k + l
                                                      : static_cast<std::size_t>(bq[l]));
              }
              best_q = _mm512_load_si512(bq);
            }
          }
          alignas(64) std::int64_t bq[8];
          _mm512_store_si512(bq, best_q);
          for (std::size_t l = 0; l < W; ++l)
            if (bq[l] >= 0) acc = better(acc, pair_at(static_cast<std::size_t>(bq[l])));
          return acc;
        });
#else
    auto pairs_of = [&](std::size_t t) {
      auto at = [&](std::size_t k) { return k >= T ? np : std::min(np, q_base + static_cast<std::size_t>(rows[cut(k)])); };
      return std::pair{t == 0 ? q_base : at(t), at(t + 1)};
    };
    const Worst wpart = by_parts(pairs_of,
        [&](const auto& r, Worst acc) {
          for (std::size_t q = r.begin(); q != r.end(); ++q) {
            const Worst w = pair_at(q);
            if (w.ratio >= acc.ratio) acc = better(acc, w);
          }
          return acc;
        });
#endif
    wp = part == 0 ? wpart : better(wp, wpart);
    }
    ww = by_parts([&](std::size_t t) { return std::pair{cut(t), cut(t + 1)}; },
        [&](const auto& r, Worst acc) {
          // Only a ratio above 0 can win (acc starts at 0 with ids -1, which win a tie), and
          // the ratio is above 0 exactly when R - dist is. Most particles touch no wall:
          // one test of the four distances (no reloads, no division) passes them by.
          const double* X = s.x.data();
          const double* Y = s.y.data();
          const double* R = s.r.data();
          const double width = scene_.width, height = scene_.height;
          const double off = -1e300;  // a wall that is off: never touched
          const double lo_x = effects_.walls[0] ? 0.0 : off, hi_x = effects_.walls[1] ? width : -off;
          const double lo_y = effects_.walls[2] ? 0.0 : off, hi_y = effects_.walls[3] ? height : -off;
          for (std::size_t i = r.begin(); i != r.end(); ++i) {
            const double ri = R[i], xi = X[i], yi = Y[i];
            const bool near = (ri - (xi - lo_x) > 0.0) | (ri - (hi_x - xi) > 0.0) | (ri - (yi - lo_y) > 0.0) |
                              (ri - (hi_y - yi) > 0.0);
            // A non-finite position fails every test here, as it does below.
            if (!near) continue;
            // Walls: the overlap is R minus the signed distance of the centre from the wall.
            const double dist[4] = {s.x[i], scene_.width - s.x[i], s.y[i], scene_.height - s.y[i]};
            for (int k = 0; k < 4; ++k) {
              if (!effects_.walls[static_cast<std::size_t>(k)]) continue;
              if (!(s.r[i] - dist[k] > 0.0)) continue;
              const double ratio = (s.r[i] - dist[k]) / s.r[i];
              if (ratio >= acc.ratio) acc = better(acc, Worst{ratio, s.id[i], k, i, 0});
            }
          }
          return acc;
        });
  });
  return {wp, ww};
}

bool Simulation::passes_guard() const {
  if (!list_valid()) {
    // A pair beyond the list was more than R_i + R_j + skin apart at the build and has
    // approached by at most the two largest displacements since: its overlap is at most
    // that approach minus the skin. Within bound x R_min, the list's pairs decide.
    const ParticleStore& s = store_;
    double d1 = 0.0, d2 = 0.0;  // the two largest squared displacements
    for (std::size_t i = 0; i < s.n; ++i) {
      const double dx = s.x[i] - s.x_ref[i], dy = s.y[i] - s.y_ref[i];
      const double q = dx * dx + dy * dy;
      if (!std::isfinite(q)) return false;
      if (q > d1) {
        d2 = d1;
        d1 = q;
      } else if (q > d2) {
        d2 = q;
      }
    }
    const double approach = std::sqrt(d1) + std::sqrt(d2);
    if (!(approach - policy_.skin <= guard_bound() * r_min_)) return false;
  }
  const auto [wp, ww] = deepest_overlaps();
  const double bound = guard_bound();
  return !(ww.ratio > bound) && !(wp.ratio > bound) && wp.ratio < 2.0;
}

void Simulation::check_overlaps() {
  const auto [wp, ww] = deepest_overlaps();
  judge_overlaps(wp, ww);
}

void Simulation::judge_overlaps(const Worst& wp, const Worst& ww) {
  // Bound: in the initial state an overlap deeper than the smaller radius (the smaller
  // centre inside the larger disk) is refused as invalid input (VALIDATION 10). During
  // the run, impacts legitimately go deep (SPEC 7), so the bound is the scene's
  // run.max_overlap_fraction (default 1.9), still before two centres can pass each
  // other. Coincident centres are always refused: the contact normal is undefined.
  const ParticleStore& s = store_;
  const double bound = guard_bound();
  const double worst = wp.ratio, worst_wall = ww.ratio;
  const std::size_t wi = wp.i, wj = wp.j;
  const std::size_t wslot = ww.i;
  const int wall = static_cast<int>(ww.b);
  peak_overlap_ = std::max({peak_overlap_, worst, worst_wall});
  if (worst_wall > bound && worst_wall >= worst) {
    static const char* names[4] = {"left", "right", "bottom", "top"};
    std::ostringstream m;
    m << "step " << steps_ << " (t = " << time() << " s): particle " << s.id[wslot] << " overlaps the " << names[wall]
      << " wall by " << 100.0 * worst_wall << "% of its radius (bound: " << 100.0 * bound << "%, "
      << (steps_ == 0 ? "initial states" : "run.max_overlap_fraction")
      << "). Likely cause: contacts too soft for the impact speeds (kn, mass scale) or dt too large; run `dempack check`";
    throw SimulationError(m.str(), {"wall_overlap", steps_, time(), {s.id[wslot]},
                                    std::string("overlap of the ") + names[wall] +
                                        " wall beyond the bound: contacts too soft for the impact speeds (kn, mass scale) or dt too large"});
  }
  if (worst <= bound && worst < 2.0) return;
  const double d = wp.dist;
  std::ostringstream m;
  m << "step " << steps_ << " (t = " << time() << " s): particles " << s.id[wi] << " and " << s.id[wj];
  if (d == 0.0) {
    m << " have coincident centres (the contact normal is undefined)";
  } else {
    m << " overlap by " << (s.r[wi] + s.r[wj] - d) << " m, " << 100.0 * worst << "% of the smaller radius (bound: "
      << 100.0 * bound << "%, " << (steps_ == 0 ? "initial states" : "run.max_overlap_fraction") << ")";
  }
  m << ". Likely cause: " << (steps_ == 0 ? "an invalid initial state (explicit particles overlap too deeply)"
                                           : "contacts too soft for the impact speeds (kn, mass scale) or dt too large; run `dempack check`");
  throw SimulationError(m.str(), {d == 0.0 ? "coincident_centres" : "pair_overlap", steps_, time(), {s.id[wi], s.id[wj]},
                                  d == 0.0 ? "coincident centres: the contact normal is undefined"
                                  : steps_ == 0 ? "an invalid initial state (explicit particles overlap too deeply)"
                                                : "contacts too soft for the impact speeds (kn, mass scale) or dt too large"});
}

std::pair<double, double> Simulation::kinetic_energy() const {
  const ParticleStore& s = store_;
  double et = 0.0, er = 0.0;
  for (std::size_t k = 0; k < s.n; ++k) {
    const auto i = static_cast<std::size_t>(s.slot_of_id[k]);
    et += 0.5 * s.m[i] * (s.vx[i] * s.vx[i] + s.vy[i] * s.vy[i]);
    er += 0.25 * s.m[i] * s.r[i] * s.r[i] * s.omega[i] * s.omega[i];
  }
  return {et, er};
}

std::vector<Simulation::HistoryEntry> Simulation::pair_history() const {
  const ParticleStore& s = store_;
  std::vector<HistoryEntry> out;
  for (std::size_t k = 0; k < s.n; ++k) {
    const auto i = static_cast<std::size_t>(s.slot_of_id[k]);
    for (auto e = static_cast<std::size_t>(list_.start[i]); e < static_cast<std::size_t>(list_.start[i] + list_.count[i]); ++e)
      if (list_.entry_delta(e) != 0.0) out.push_back({s.id[i], s.id[list_.partner(e)], list_.entry_delta(e)});
  }
  return out;  // ascending (a, b): ids in order, partners sorted by id within a particle
}

std::uint64_t Simulation::state_hash() const {
  const ParticleStore& s = store_;
  Fnv f;
  f.add(static_cast<std::uint64_t>(s.n));
  for (std::size_t k = 0; k < s.n; ++k) {
    const auto i = static_cast<std::size_t>(s.slot_of_id[k]);
    f.add(s.x[i]);
    f.add(s.y[i]);
    f.add(s.vx[i]);
    f.add(s.vy[i]);
    f.add(s.theta[i]);
    f.add(s.omega[i]);
    for (const auto& w : s.wall_delta) f.add(w[i]);
  }
  for (const auto& h : pair_history()) {
    f.add(h.a);
    f.add(h.b);
    f.add(h.delta);
  }
  return f.h;
}

Simulation::IdOrdered Simulation::id_ordered(bool positions_only) const {
  const ParticleStore& s = store_;
  IdOrdered o;
  for (auto* v : {&o.x, &o.y, &o.r}) v->resize(s.n);
  for (std::size_t k = 0; k < s.n; ++k) {
    const auto i = static_cast<std::size_t>(s.slot_of_id[k]);
    o.x[k] = s.x[i];
    o.y[k] = s.y[i];
    o.r[k] = s.r[i];
  }
  if (positions_only) return o;
  for (auto* v : {&o.vx, &o.vy, &o.theta, &o.omega, &o.m}) v->resize(s.n);
  o.id.resize(s.n);
  for (std::size_t k = 0; k < s.n; ++k) {
    const auto i = static_cast<std::size_t>(s.slot_of_id[k]);
    o.vx[k] = s.vx[i];
    o.vy[k] = s.vy[i];
    o.theta[k] = s.theta[i];
    o.omega[k] = s.omega[i];
    o.m[k] = s.m[i];
    o.id[k] = static_cast<std::int64_t>(k);
  }
  return o;
}

std::size_t Simulation::memory_bytes() const {
  auto b = [](const auto& v) { return v.capacity() * sizeof(v[0]); };
  const ParticleStore& s = store_;
  std::size_t t = 0;
  for (const auto* v : {&s.x, &s.y, &s.vx, &s.vy, &s.theta, &s.omega, &s.fx, &s.fy, &s.tq, &s.r, &s.m, &s.inv_m, &s.inv_I,
                        &s.x_ref, &s.y_ref, &s.wall_delta[0], &s.wall_delta[1], &s.wall_delta[2], &s.wall_delta[3]})
    t += b(*v);
  t += b(s.rec) + b(s.wall_any) + b(s.id) + b(s.slot_of_id);
  const NeighborList& l = list_;
  t += b(l.start) + b(l.count) + b(l.inc) + b(l.pair_start) + b(l.far_start) + b(l.loose_start) + b(l.pi) + b(l.pj) + b(l.delta) + b(l.partner_id) + b(l.pres) + b(l.lane_off) + b(l.lane_side) + b(l.lane_far) + b(l.lane_start);
  const NeighborScratch& c = scratch_;
  t += b(c.old_pair_start) + b(c.old_loose_start) + b(c.old_partner_id) + b(c.old_delta) + b(c.ebase) + b(c.pbase) +
       b(c.fbase) + b(c.pos);
  for (const auto& blk : c.blocks)
    t += b(blk.items) + b(blk.ids) + b(blk.offs) + b(blk.below) + b(blk.nown) + b(blk.ownmask) + b(blk.nfar) + b(blk.farmask);
  return t;
}

}  // namespace dempack
