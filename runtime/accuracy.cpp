#include "runtime/accuracy.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <limits>
#include <numbers>
#include <sstream>
#include <thread>

#include <nlohmann/json.hpp>

#include "analysis/analyze.hpp"
#include "analysis/observables.hpp"
#include "dempack_build_info.hpp"
#include "runtime/check.hpp"
#include "runtime/driver.hpp"
#include "runtime/engine.hpp"
#include "runtime/files.hpp"
#include "runtime/units.hpp"

namespace dempack {

namespace fs = std::filesystem;

namespace {

using Clock = std::chrono::steady_clock;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr int kSortNever = 1 << 30;  // no re-sort after the one at construction

double since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

double median(std::vector<double> v) {
  if (v.empty()) return kNaN;
  std::sort(v.begin(), v.end());
  const std::size_t m = v.size() / 2;
  return v.size() % 2 ? v[m] : 0.5 * (v[m - 1] + v[m]);
}

std::string g3(double v, int digits = 3) {
  if (!std::isfinite(v)) return "";
  char b[40];
  std::snprintf(b, sizeof b, "%.*g", digits, v);
  return b;
}

std::string full(double v) {
  if (!std::isfinite(v)) return "";
  char b[40];
  std::snprintf(b, sizeof b, "%.10g", v);
  return b;
}

// The inner-box margin of `dempack run` (summary.json inner_margin_m).
double margin_of(const SceneConfig& sc, double rmax) { return sc.inner_margin > 0.0 ? sc.inner_margin : 8.0 * rmax; }

// ---- potential energy of a configuration (the undamped test scene) -----------------

// Attraction potential consistent with the truncated force (SPEC 4): Phi(d) - Phi(r_c)
// for R_i + R_j < d < r_c (shifted-force variant: Phi_sf), 0 beyond r_c. In contact the
// attraction is off, so its potential stays at its value at contact.
double attraction_potential(double eps, double rsum, double d, double cf, bool shifted) {
  const double rc = cf * rsum;
  if (eps == 0.0 || !(d < rc)) return 0.0;
  const double dd = std::max(d, rsum);
  const double sig6 = 0.5 * std::pow(rsum, 6);  // sigma^6 = (2^(-1/6) (R_i + R_j))^6
  auto phi = [&](double r) {
    const double s6 = sig6 / std::pow(r, 6);
    return 4.0 * eps * (s6 * s6 - s6);
  };
  auto force = [&](double r) {  // dPhi/dr
    const double s6 = sig6 / std::pow(r, 6);
    return 24.0 * eps * s6 * (1.0 - 2.0 * s6) / r;
  };
  if (shifted) return phi(dd) - phi(rc) - (dd - rc) * force(rc);
  return phi(dd) - phi(rc);
}

// Contact springs (pairs and walls, k_n xi^2 / 2) plus the attraction, over all pairs
// found with a cell grid of the largest interaction range (independent of the engine).
double potential_energy(const SceneConfig& sc, const ResolvedEffects& e, const Simulation::IdOrdered& o) {
  const std::size_t n = o.x.size();
  if (n == 0) return 0.0;
  const double rmax = *std::max_element(o.r.begin(), o.r.end());
  const double cf = e.attraction ? sc.cutoff_factor : 1.0;
  const double h = cf * 2.0 * rmax;
  const int nx = std::clamp(static_cast<int>(sc.width / h), 1, 4096);
  const int ny = std::clamp(static_cast<int>(sc.height / h), 1, 4096);
  auto cell_of = [&](double x, double y) {
    const int cx = std::clamp(static_cast<int>(std::floor(x / sc.width * nx)), 0, nx - 1);
    const int cy = std::clamp(static_cast<int>(std::floor(y / sc.height * ny)), 0, ny - 1);
    return std::pair{cx, cy};
  };
  std::vector<int> start(static_cast<std::size_t>(nx * ny + 1), 0), items(n);
  std::vector<int> cell(n);
  for (std::size_t i = 0; i < n; ++i) {
    const auto [cx, cy] = cell_of(o.x[i], o.y[i]);
    cell[i] = cy * nx + cx;
    ++start[static_cast<std::size_t>(cell[i] + 1)];
  }
  for (std::size_t c = 1; c < start.size(); ++c) start[c] += start[c - 1];
  {
    std::vector<int> fill(start.begin(), start.end() - 1);
    for (std::size_t i = 0; i < n; ++i) items[static_cast<std::size_t>(fill[static_cast<std::size_t>(cell[i])]++)] = static_cast<int>(i);
  }
  const double eps = std::fabs(sc.epsilon_min);
  double u = 0.0;
  for (std::size_t i = 0; i < n; ++i) {
    const int cx = cell[i] % nx, cy = cell[i] / nx;
    for (int dy = -1; dy <= 1; ++dy)
      for (int dx = -1; dx <= 1; ++dx) {
        const int qx = cx + dx, qy = cy + dy;
        if (qx < 0 || qy < 0 || qx >= nx || qy >= ny) continue;
        const auto c = static_cast<std::size_t>(qy * nx + qx);
        for (int k = start[c]; k < start[c + 1]; ++k) {
          const auto j = static_cast<std::size_t>(items[static_cast<std::size_t>(k)]);
          if (j <= i) continue;
          const double d = std::hypot(o.x[j] - o.x[i], o.y[j] - o.y[i]);
          const double rsum = o.r[i] + o.r[j];
          if (d < rsum) u += 0.5 * sc.kn * (rsum - d) * (rsum - d);
          if (e.attraction) u += attraction_potential(eps, rsum, d, sc.cutoff_factor, sc.shifted_force);
        }
      }
    const double dist[4] = {o.x[i], sc.width - o.x[i], o.y[i], sc.height - o.y[i]};
    for (std::size_t w = 0; w < 4; ++w) {
      if (!e.walls[w]) continue;
      const double xi = o.r[i] - dist[w];
      if (xi > 0.0) u += 0.5 * sc.kn * xi * xi;
    }
  }
  return u;
}

// ---- one run --------------------------------------------------------------------------

struct Measure {
  double margin = 0;
  analysis::RdfParams rdf;
  int samples = 20;
  int threads = 0;
};

struct Probe {
  bool ok = true;
  std::string message;
  std::vector<double> ke, energy;      // on the grid t_k = k H / K, k = 0..K
  std::vector<double> xs, ys, xe, ye;  // id order, at H/10 and at H
  double packing = 0, z = 0;
  std::vector<double> rdf;             // g (conventional normalisation) at H
  std::uint64_t hash = 0;
  double wall = 0;                     // seconds spent stepping
  std::int64_t steps = 0;
};

// Runs `n` steps (a multiple of K) of scene `v` from `start`. At each grid point the
// synchronous velocity v(t) = (v(t - dt/2) + v(t + dt/2)) / 2 is formed from the step
// that follows (the start state is synchronous itself), so the kinetic energy is
// second-order accurate in time; with `energy`, the potential energy is added.
Probe run_probe(const SceneConfig& v, const EngineState& start, std::int64_t n, const Measure& m, bool energy) {
  Probe p;
  const int K = m.samples;
  const std::int64_t per = n / K;
  const int k_short = std::max(1, K / 10);
  try {
    EngineOptions eo;
    eo.threads = m.threads;
    eo.deterministic = true;
    Simulation sim(v, start, eo);
    for (int k = 0; k <= K; ++k) {
      const std::int64_t target = per * k;
      if (sim.steps() < target) {
        const auto t0 = Clock::now();
        sim.run_steps(target - sim.steps());
        p.wall += since(t0);
      }
      const Simulation::IdOrdered a = sim.id_ordered();
      if (k == K) p.hash = sim.state_hash();
      std::vector<double> vx = a.vx, vy = a.vy, om = a.omega;
      if (k > 0) {
        const auto t0 = Clock::now();
        sim.step();
        p.wall += since(t0);
        const Simulation::IdOrdered b = sim.id_ordered();
        for (std::size_t i = 0; i < vx.size(); ++i) {
          vx[i] = 0.5 * (a.vx[i] + b.vx[i]);
          vy[i] = 0.5 * (a.vy[i] + b.vy[i]);
          om[i] = 0.5 * (a.omega[i] + b.omega[i]);
        }
      }
      double ke = 0.0;
      for (std::size_t i = 0; i < vx.size(); ++i)
        ke += 0.5 * a.m[i] * (vx[i] * vx[i] + vy[i] * vy[i]) + 0.25 * a.m[i] * a.r[i] * a.r[i] * om[i] * om[i];
      p.ke.push_back(ke);
      if (energy) p.energy.push_back(ke + potential_energy(v, sim.effects(), a));
      if (k == k_short) {
        p.xs = a.x;
        p.ys = a.y;
      }
      if (k == K) {
        p.xe = a.x;
        p.ye = a.y;
        const analysis::Config c{a.x.size(), a.x.data(), a.y.data(), a.r.data(), v.width, v.height};
        p.packing = analysis::packing_density(c).plain;
        p.z = analysis::coordination(c, m.margin).mean;
        p.rdf = analysis::radial_distribution(c, m.margin, m.rdf).g;
      }
    }
    p.steps = sim.steps();
  } catch (const SimulationError& e) {
    p.ok = false;
    p.message = e.what();
  }
  return p;
}

double rms_distance(const std::vector<double>& x, const std::vector<double>& y, const std::vector<double>& xr,
                    const std::vector<double>& yr) {
  if (x.empty()) return 0.0;
  double s = 0.0;
  for (std::size_t i = 0; i < x.size(); ++i) s += (x[i] - xr[i]) * (x[i] - xr[i]) + (y[i] - yr[i]) * (y[i] - yr[i]);
  return std::sqrt(s / static_cast<double>(x.size()));
}

void compare(AccuracyRow& row, const Probe& p, const Probe& ref, double r_min) {
  row.packing_density = p.packing;
  row.coordination = p.z;
  row.err_packing = std::fabs(p.packing - ref.packing);
  row.err_coordination = std::fabs(p.z - ref.z);
  double s2 = 0.0, mx = 0.0;
  for (std::size_t k = 0; k < p.rdf.size() && k < ref.rdf.size(); ++k) {
    const double d = p.rdf[k] - ref.rdf[k];
    s2 += d * d;
    mx = std::max(mx, std::fabs(d));
  }
  row.rdf_rms = p.rdf.empty() ? 0.0 : std::sqrt(s2 / static_cast<double>(p.rdf.size()));
  row.rdf_max = mx;
  double num = 0.0, den = 0.0;
  for (std::size_t k = 0; k < p.ke.size() && k < ref.ke.size(); ++k) {
    num += (p.ke[k] - ref.ke[k]) * (p.ke[k] - ref.ke[k]);
    den += ref.ke[k] * ref.ke[k];
  }
  row.ke_rel_l2 = den > 0.0 ? std::sqrt(num / den) : (num > 0.0 ? kNaN : 0.0);
  row.divergence_short = rms_distance(p.xs, p.ys, ref.xs, ref.ys) / r_min;
  row.divergence_end = rms_distance(p.xe, p.ye, ref.xe, ref.ye) / r_min;
}

void mark_failed(AccuracyRow& row, const std::string& why) {
  row.status = "guard";
  row.note = (row.note.empty() ? "" : row.note + "; ") + "stopped by the guard: " + why;
  for (double* d : {&row.particle_steps_per_s, &row.wall_s, &row.wall_s_per_sim_ms, &row.packing_density,
                    &row.coordination, &row.err_packing, &row.err_coordination, &row.rdf_rms, &row.rdf_max,
                    &row.ke_rel_l2, &row.divergence_short, &row.divergence_end, &row.divergence_vs_scene})
    *d = kNaN;
}

// A setting of the sweep: the scene variant it runs and how.
struct Setting {
  AccuracyRow row;
  std::vector<double> xs, ys;  // positions at H/10 (id order), for the comparison with the scene row
  SceneConfig scene;
  std::int64_t n = 0;
  bool energy = false;  // also run the undamped copy
  bool run = true;      // false: a row that states what exists (precision, mode)
};

std::string frac_label(double f) {
  if (f >= 1.0) return g3(f) + "/Omega";
  return "1/(" + g3(1.0 / f) + " Omega)";
}

bool wanted(const AccuracySettings& s, const std::string& knob) {
  return s.knobs.empty() || std::find(s.knobs.begin(), s.knobs.end(), knob) != s.knobs.end();
}

SceneConfig undamped(const SceneConfig& v) {
  SceneConfig u = v;
  u.effects.normal_damping = false;
  u.effects.friction = false;
  u.effects.background_friction = false;
  u.effects.gravity = false;
  return u;
}

std::string csv_field(const std::string& s) {
  if (s.find_first_of(",\"\n") == std::string::npos) return s;
  std::string q = "\"";
  for (char c : s) {
    if (c == '"') q += '"';
    q += c;
  }
  return q + "\"";
}

}  // namespace

const std::vector<std::string>& accuracy_knobs() {
  static const std::vector<std::string> k = {"dt", "cutoff", "skin", "sort", "precision", "mode"};
  return k;
}

const std::vector<std::string>& accuracy_csv_columns() {
  static const std::vector<std::string> c = {
      "knob", "setting", "status", "reference", "scene_row", "dt_s", "omega0_dt", "paper_omega_dt",
      "cutoff_factor", "skin_m", "sort_every", "steps", "repeats", "repeats_identical", "particle_steps_per_s",
      "wall_s", "wall_s_per_sim_ms", "packing_density", "coordination", "err_packing_density",
      "err_coordination", "rdf_rms", "rdf_max", "ke_rel_l2", "divergence_short", "divergence_end", "divergence_vs_scene",
      "energy_drift", "energy_dev_max", "state_hash", "same_as_scene", "note"};
  return c;
}

SceneConfig accuracy_quick_scene(const SceneConfig& sc) {
  SceneConfig q = sc;
  if (q.explicit_particles.empty() && q.count > 300) {
    const double f = std::sqrt(300.0 / static_cast<double>(q.count));
    q.count = 300;
    q.width *= f;
    q.height *= f;
  }
  if (q.inner_margin <= 0.0) q.inner_margin = 4.0 * q.radius_max;  // two maximum diameters
  q.name = sc.name + "-quick";
  return q;
}

AccuracyReport accuracy_sweep(const SceneConfig& sc_in, const AccuracySettings& s) {
  if (!(s.horizon > 0.0) || !std::isfinite(s.horizon))
    throw SceneError("accuracy: the horizon must be a positive simulated time, got " + g3(s.horizon) + " s");
  if (s.repeats < 1) throw SceneError("accuracy: --repeats must be >= 1, got " + std::to_string(s.repeats));
  if (s.samples < 10) throw SceneError("accuracy: at least 10 samples are needed");
  for (const auto& k : s.knobs)
    if (std::find(accuracy_knobs().begin(), accuracy_knobs().end(), k) == accuracy_knobs().end())
      throw SceneError("accuracy: unknown knob '" + k + "' (known: dt, cutoff, skin, sort, precision, mode)");
  const auto wall0 = Clock::now();
  const SceneConfig sc = sc_in;
  const int K = s.samples;
  AccuracyReport rep;
  rep.scene = sc.name;
  rep.scene_file = sc.source_path;
  rep.dt_scene = sc.dt;
  rep.repeats = s.repeats;
  rep.samples = K;

  // Stability numbers as `dempack check` derives them: Omega (damped, the paper's bound
  // dt <= 1/Omega) and omega_0 (undamped) of the lightest pair or wall contact.
  const CheckReport chk = check_scene(sc);
  SceneConfig nodamp = sc;
  nodamp.effects.normal_damping = false;
  const CheckReport chk0 = check_scene(nodamp);
  rep.omega = std::max(chk.omega_dt_pair, chk.omega_dt_wall) / sc.dt;
  rep.omega0 = std::max(chk0.omega_dt_pair, chk0.omega_dt_wall) / sc.dt;
  rep.dt_paper = 1.0 / rep.omega;

  // Horizon: a multiple of K scene steps (at least 2 per interval).
  const std::int64_t n_scene =
      K * std::max<std::int64_t>(2, static_cast<std::int64_t>(std::ceil(s.horizon / (K * sc.dt) * (1.0 - 1e-9))));
  const double H = static_cast<double>(n_scene) * sc.dt;
  rep.horizon = H;

  // Warm-up at the scene's own dt.
  double warm = s.warmup;
  if (warm < 0.0) {
    const ResolvedEffects e = resolve_effects(sc);
    warm = e.gravity ? 0.5 * std::sqrt(2.0 * sc.height / sc.gravity) : 0.0;
  }
  const auto n_warm = static_cast<std::int64_t>(std::llround(warm / sc.dt));
  rep.warmup = static_cast<double>(n_warm) * sc.dt;
  EngineOptions eo;
  eo.threads = s.threads;
  eo.deterministic = true;
  if (!s.quiet)
    std::cerr << "dempack accuracy: " << sc.name << ": warm-up of " << g3(rep.warmup * 1e3) << " ms (" << n_warm
              << " steps at the scene's dt) ...\n";
  EngineState st;
  double est_speed = 0.0;
  double rmin = 0.0, rmax = 0.0;
  {
    Simulation w(sc, eo);
    rep.n = w.store().n;
    rep.threads = w.threads();
    rep.auto_skin = w.skin();
    rep.attraction = w.effects().attraction;
    const auto t0 = Clock::now();
    w.run_steps(n_warm);
    const double tw = since(t0);
    if (n_warm > 0 && tw > 0) est_speed = static_cast<double>(n_warm) * static_cast<double>(rep.n) / tw;
    st = w.save_state();
    if (n_warm > 0) {
      w.step();
      const EngineState nx = w.save_state();
      for (std::size_t i = 0; i < st.vx.size(); ++i) {
        st.vx[i] = 0.5 * (st.vx[i] + nx.vx[i]);
        st.vy[i] = 0.5 * (st.vy[i] + nx.vy[i]);
        st.omega[i] = 0.5 * (st.omega[i] + nx.omega[i]);
      }
    }
  }
  st.steps = 0;
  st.x_ref = st.x;
  st.y_ref = st.y;
  st.need_rebuild = false;
  st.force_resort = true;
  st.list_builds = 0;
  st.builds_since_sort = 0;
  st.peak_overlap = 0.0;
  rmin = st.r.empty() ? 0.0 : *std::min_element(st.r.begin(), st.r.end());
  rmax = st.r.empty() ? 0.0 : *std::max_element(st.r.begin(), st.r.end());
  rep.r_min = rmin;
  {
    const analysis::Config c{st.x.size(), st.x.data(), st.y.data(), st.r.data(), sc.width, sc.height};
    rep.warm_coordination = analysis::coordination(c, margin_of(sc, rmax)).mean;
    double ke = 0.0;
    for (std::size_t i = 0; i < st.x.size(); ++i) {
      const double m = sc.mass_of(st.r[i]);
      ke += 0.5 * m * (st.vx[i] * st.vx[i] + st.vy[i] * st.vy[i]) + 0.25 * m * st.r[i] * st.r[i] * st.omega[i] * st.omega[i];
    }
    rep.warm_kinetic = ke;
  }
  EngineState st_undamped = st;  // no friction: no tangential history
  st_undamped.history.clear();
  for (auto& w : st_undamped.wall_delta) std::fill(w.begin(), w.end(), 0.0);

  Measure meas;
  meas.margin = margin_of(sc, rmax);
  const bool mono = rmax - rmin <= 1e-12 * rmax;
  meas.rdf.dr = mono ? 0.1e-6 : 1.0e-6;
  meas.rdf.rings = mono ? 210 : 21;
  meas.samples = K;
  meas.threads = s.threads;

  // ---- the plan ----
  auto base_row = [&](const std::string& knob, const std::string& setting) {
    AccuracyRow r;
    r.knob = knob;
    r.setting = setting;
    r.dt = sc.dt;
    r.cutoff_factor = sc.cutoff_factor;
    r.skin = sc.skin > 0.0 ? sc.skin : rep.auto_skin;
    r.sort_every = sc.sort_every;
    return r;
  };
  std::vector<Setting> plan;
  {
    Setting scene_set;
    scene_set.row = base_row("dt", "scene dt (" + g3(sc.dt * 1e6) + " us)");
    scene_set.row.scene_row = true;
    scene_set.scene = sc;
    scene_set.n = n_scene;
    scene_set.energy = true;
    plan.push_back(scene_set);
    std::vector<std::int64_t> used = {n_scene};
    std::vector<Setting> fr;
    double f = 1.5;
    for (int it = 0; it < 16; ++it) {
      const std::int64_t n = K * std::max<std::int64_t>(2, static_cast<std::int64_t>(std::ceil(H / (f * rep.dt_paper * K) * (1.0 - 1e-12))));
      const double dt = H / static_cast<double>(n);
      if (std::find(used.begin(), used.end(), n) == used.end()) {
        used.push_back(n);
        Setting x;
        x.row = base_row("dt", "dt = " + frac_label(f));
        if (f == 1.5) x.row.note = "beyond the paper's bound (dempack check refuses it)";
        if (f == 1.0) x.row.note = "the paper's bound dt <= 1/Omega";
        x.row.dt = dt;
        x.scene = sc;
        x.scene.dt = dt;
        x.n = n;
        x.energy = true;
        fr.push_back(x);
      }
      if (dt <= 0.5 * sc.dt) break;
      f = f == 1.5 ? 1.0 : 0.5 * f;
    }
    // Reference: the smallest dt (always run, even when the dt knob is not swept).
    std::size_t iref = 0;
    for (std::size_t i = 1; i < fr.size(); ++i)
      if (fr[i].n > fr[iref].n) iref = i;
    fr[iref].row.reference = true;
    fr[iref].row.note = (fr[iref].row.note.empty() ? "" : fr[iref].row.note + "; ") + std::string("reference");
    plan.insert(plan.begin(), fr[iref]);  // the reference runs first
    if (wanted(s, "dt"))
      for (std::size_t i = 0; i < fr.size(); ++i)
        if (i != iref) plan.push_back(fr[i]);
  }
  if (wanted(s, "cutoff") && rep.attraction)
    for (double c : {3.0, 2.5, 2.0}) {
      if (std::fabs(c - sc.cutoff_factor) < 1e-12) continue;
      Setting x;
      x.row = base_row("cutoff", "cutoff_factor = " + g3(c));
      x.row.cutoff_factor = c;
      x.scene = sc;
      x.scene.cutoff_factor = c;
      x.n = n_scene;
      x.energy = true;
      plan.push_back(x);
    }
  const double skin0 = sc.skin > 0.0 ? sc.skin : rep.auto_skin;
  if (wanted(s, "skin"))
    for (double mlt : {0.25, 0.5, 2.0, 4.0}) {
      Setting x;
      x.row = base_row("skin", (mlt < 1 ? "1/" + g3(1.0 / mlt) : g3(mlt)) + " x " + (sc.skin > 0.0 ? "scene" : "auto") +
                                   " skin (" + g3(mlt * skin0 * 1e6) + " um)");
      x.row.skin = mlt * skin0;
      x.scene = sc;
      x.scene.skin = mlt * skin0;
      x.n = n_scene;
      plan.push_back(x);
    }
  if (wanted(s, "sort"))
    for (int e : {1, 4, 16, kSortNever}) {
      if (e == sc.sort_every) continue;
      Setting x;
      x.row = base_row("sort", e == kSortNever ? std::string("sort_every = never") : "sort_every = " + std::to_string(e));
      x.row.sort_every = e;
      x.scene = sc;
      x.scene.sort_every = e;
      x.n = n_scene;
      plan.push_back(x);
    }
  if (wanted(s, "precision")) {
    Setting x;
    x.row = base_row("precision", "double (the only one)");
    x.row.note = "same run as the scene row: every kernel is double precision; no float or mixed-precision kernel exists";
    x.run = false;
    plan.push_back(x);
  }
  if (wanted(s, "mode")) {
    Setting x;
    x.row = base_row("mode", "deterministic (the only one)");
    x.row.note = "same run as the scene row: the engine has one mode, bit-identical for any thread count; "
                 "--deterministic is a recorded no-op and no faster non-deterministic mode exists";
    x.run = false;
    plan.push_back(x);
  }

  std::int64_t total_steps = 0, runs = 0, energy_runs = 0;
  for (const auto& p : plan) {
    if (!p.run) continue;
    total_steps += (p.n + 1) * s.repeats + (p.energy ? p.n + 1 : 0);
    runs += s.repeats;
    energy_runs += p.energy ? 1 : 0;
  }
  rep.planned_steps = total_steps;
  const double total_ps = static_cast<double>(total_steps) * static_cast<double>(rep.n);
  // Speed for the estimate: a few steps from the start state at the scene's settings (the
  // warm-up's free fall has fewer contacts and runs faster than the sweep).
  {
    Simulation trial(sc, st, eo);
    const auto t0 = Clock::now();
    trial.run_steps(2 * K);
    const double tt = since(t0);
    if (tt > 0) est_speed = 2.0 * K * static_cast<double>(rep.n) / tt;
  }
  if (!s.quiet) {
    std::cerr << "dempack accuracy: N = " << rep.n << ", horizon " << g3(H * 1e3) << " ms after the warm-up, "
              << rep.threads << " thread(s); 1/Omega = " << g3(rep.dt_paper * 1e6) << " us, omega_0 dt = "
              << g3(rep.omega0 * sc.dt) << " at the scene's dt\n"
              << "  warm state: z = " << g3(rep.warm_coordination) << " (inner box), E_k = " << g3(rep.warm_kinetic)
              << " J\n"
              << "  plan: " << plan.size() << " settings, " << runs << " timed runs + " << energy_runs
              << " undamped runs, " << total_steps << " steps = " << g3(total_ps) << " particle-steps";
    if (est_speed > 0) std::cerr << "; about " << g3(total_ps / est_speed, 2) << " s at the speed of a trial run";
    std::cerr << '\n';
  }

  // ---- run ----
  Probe ref;
  std::string scene_hash;
  std::size_t done = 0;
  const std::size_t n_run = static_cast<std::size_t>(std::count_if(plan.begin(), plan.end(), [](const Setting& p) { return p.run; }));
  for (auto& p : plan) {
    AccuracyRow& row = p.row;
    if (!p.run) continue;
    ++done;
    const auto ts = Clock::now();
    row.steps = p.n;
    row.omega0_dt = rep.omega0 * row.dt;
    row.paper_dt = rep.omega * row.dt;
    row.repeats = s.repeats;
    std::vector<double> pss, walls;
    Probe first;
    for (int r = 0; r < s.repeats; ++r) {
      Probe pr = run_probe(p.scene, st, p.n, meas, false);
      if (!pr.ok) {
        first = std::move(pr);
        break;
      }
      pss.push_back(pr.wall > 0 ? static_cast<double>(pr.steps) * static_cast<double>(rep.n) / pr.wall : kNaN);
      walls.push_back(pr.wall);
      if (r == 0) first = std::move(pr);
      else if (pr.hash != first.hash) row.repeats_identical = false;
    }
    if (!first.ok) {
      if (row.reference) throw SimulationError("accuracy: the reference run (dt = " + g3(row.dt) + " s) was stopped by the guard: " + first.message);
      mark_failed(row, first.message);
    } else {
      row.particle_steps_per_s = median(pss);
      row.wall_s = median(walls);
      row.wall_s_per_sim_ms = row.wall_s / (H * 1e3);
      row.hash = hash_hex(first.hash);
      if (row.reference) ref = first;
      if (row.scene_row) scene_hash = row.hash;
      compare(row, first, ref, rmin);
      p.xs = first.xs;
      p.ys = first.ys;
    }
    row.energy_drift = row.energy_dev_max = kNaN;
    if (p.energy) {
      const Probe u = run_probe(undamped(p.scene), st_undamped, p.n, meas, true);
      if (u.ok && !u.energy.empty() && u.energy.front() != 0.0) {
        const double e0 = u.energy.front();
        row.energy_drift = std::fabs(u.energy.back() - e0) / std::fabs(e0);
        row.energy_dev_max = 0.0;
        for (double e : u.energy) row.energy_dev_max = std::max(row.energy_dev_max, std::fabs(e - e0) / std::fabs(e0));
      } else if (!u.ok) {
        row.note = (row.note.empty() ? "" : row.note + "; ") + "undamped copy stopped by the guard";
      }
    }
    if (!s.quiet) {
      std::ostringstream o;
      o << "  [" << done << "/" << n_run << "] " << row.knob << ": " << row.setting << ": ";
      if (row.status != "ok") o << "stopped by the guard";
      else
        o << g3(row.particle_steps_per_s) << " particle-steps/s, " << g3(row.wall_s_per_sim_ms) << " s per simulated ms, divergence "
          << g3(row.divergence_short) << " R_min at H/10";
      if (std::isfinite(row.energy_drift)) o << ", undamped drift " << g3(row.energy_drift);
      o << " (" << g3(since(ts), 2) << " s)";
      std::cerr << o.str() << '\n';
    }
  }
  const Setting* scene_probe = nullptr;
  for (const auto& p : plan)
    if (p.row.scene_row && p.row.status == "ok") scene_probe = &p;
  for (auto& p : plan) {
    if (!p.run || p.row.status != "ok" || !scene_probe) continue;
    p.row.same_as_scene = p.row.hash == scene_hash ? 1 : 0;
    p.row.divergence_vs_scene = rms_distance(p.xs, p.ys, scene_probe->xs, scene_probe->ys) / rmin;
  }
  // Rows that only state what exists take the scene row's numbers.
  const AccuracyRow* scene_row = nullptr;
  for (const auto& p : plan)
    if (p.row.scene_row) scene_row = &p.row;
  for (auto& p : plan)
    if (!p.run && scene_row) {
      AccuracyRow r = *scene_row;
      r.knob = p.row.knob;
      r.setting = p.row.setting;
      r.note = p.row.note;
      r.scene_row = false;
      r.same_as_scene = 1;
      p.row = r;
    }
  // Output order: dt rows by decreasing dt, then the other knobs in sweep order.
  for (const auto& knob : accuracy_knobs()) {
    std::vector<AccuracyRow> rows;
    for (const auto& p : plan)
      if (p.row.knob == knob) rows.push_back(p.row);
    if (knob == "dt")
      std::stable_sort(rows.begin(), rows.end(), [](const AccuracyRow& a, const AccuracyRow& b) { return a.dt > b.dt; });
    rep.rows.insert(rep.rows.end(), rows.begin(), rows.end());
  }
  rep.wall_total_s = since(wall0);
  return rep;
}

void write_accuracy_files(const AccuracyReport& r, const fs::path& dir) {
  fs::create_directories(dir);
  // CSV
  {
    std::ostringstream o;
    const auto& cols = accuracy_csv_columns();
    for (std::size_t c = 0; c < cols.size(); ++c) o << (c ? "," : "") << cols[c];
    o << '\n';
    for (const auto& x : r.rows) {
      const std::vector<std::string> f = {
          x.knob, x.setting, x.status, x.reference ? "1" : "0", x.scene_row ? "1" : "0", full(x.dt), full(x.omega0_dt),
          full(x.paper_dt), full(x.cutoff_factor), full(x.skin), std::to_string(x.sort_every), std::to_string(x.steps),
          std::to_string(x.repeats), x.repeats_identical ? "1" : "0", full(x.particle_steps_per_s), full(x.wall_s),
          full(x.wall_s_per_sim_ms), full(x.packing_density), full(x.coordination), full(x.err_packing),
          full(x.err_coordination), full(x.rdf_rms), full(x.rdf_max), full(x.ke_rel_l2), full(x.divergence_short),
          full(x.divergence_end), full(x.divergence_vs_scene), full(x.energy_drift), full(x.energy_dev_max), x.hash,
          x.same_as_scene < 0 ? "" : std::to_string(x.same_as_scene), x.note};
      for (std::size_t c = 0; c < f.size(); ++c) o << (c ? "," : "") << csv_field(f[c]);
      o << '\n';
    }
    write_text_atomically(dir / "accuracy.csv", o.str());
  }
  const AccuracyRow* ref = nullptr;
  const AccuracyRow* scene = nullptr;
  for (const auto& x : r.rows) {
    if (x.reference) ref = &x;
    if (x.scene_row) scene = &x;
  }
  // Markdown
  {
    std::ostringstream o;
    o << "# dempack accuracy: " << r.scene << (r.quick ? " (quick)" : "") << "\n\n";
    o << "`dempack accuracy " << r.scene_file << (r.quick ? " --quick" : "") << "`, dempack " << DEMPACK_VERSION << ", N = " << r.n
      << ", " << r.threads << " thread(s) of " << std::thread::hardware_concurrency() << " cores, " << r.repeats
      << " timed repeat(s) per setting (medians), " << g3(r.wall_total_s, 2) << " s in all.\n\n";
    o << "Every setting starts from the same state: the scene after a warm-up of " << g3(r.warmup * 1e3)
      << " ms at its own dt (z = " << g3(r.warm_coordination) << " in the inner box), made synchronous, and runs "
      << g3(r.horizon * 1e3) << " ms (the horizon H). The reference is the smallest dt ("
      << (ref ? g3(ref->dt * 1e6) : std::string("?")) << " us), everything else as in the scene; errors are against it at t = H. "
      << "1/Omega = " << g3(r.dt_paper * 1e6) << " us is the paper's bound (SPEC 6, the lightest contact as `dempack check` "
      << "derives it); omega_0 is the undamped frequency of the same contact (leapfrog is linearly stable up to omega_0 dt = 2).\n\n";
    o << "| knob | setting | dt (us) | omega_0 dt | particle-steps/s | s per simulated ms | err sigma | err z | RDF RMS | "
         "E_k history (rel. L2) | RMS dr / R_min at H/10 | at H | vs scene row at H/10 | undamped: energy drift | max dev. | "
         "bits = scene row | notes |\n";
    o << "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n";
    for (const auto& x : r.rows) {
      const bool ok = x.status == "ok";
      auto e = [&](double v) { return ok ? (v == 0.0 ? std::string("0") : g3(v)) : std::string("-"); };
      o << "| " << x.knob << " | " << x.setting << (x.reference ? " **(reference)**" : "") << " | " << g3(x.dt * 1e6, 4) << " | "
        << g3(x.omega0_dt) << " | " << e(x.particle_steps_per_s) << " | " << e(x.wall_s_per_sim_ms) << " | " << e(x.err_packing)
        << " | " << e(x.err_coordination) << " | " << e(x.rdf_rms) << " | " << e(x.ke_rel_l2) << " | " << e(x.divergence_short)
        << " | " << e(x.divergence_end) << " | " << e(x.divergence_vs_scene) << " | " << (std::isfinite(x.energy_drift) ? g3(x.energy_drift) : "") << " | "
        << (std::isfinite(x.energy_dev_max) ? g3(x.energy_dev_max) : "") << " | "
        << (x.same_as_scene < 0 ? "" : x.same_as_scene ? "yes" : "no") << " | " << x.note << " |\n";
    }
    o << "\nNotes:\n\n";
    o << "- Cost is stepping time only (no output), the median of the repeats. Seconds per simulated ms is the cost "
         "that matters for dt: particle-steps/s falls as dt grows, because the disks travel further per step and the "
         "neighbour list is rebuilt after fewer steps. Timings vary with the load of the machine.\n";
    o << "- err sigma, err z: absolute differences of the packing density (plain disk areas) and of the mean coordination "
         "number (inner box) at t = H. RDF RMS: RMS difference of the conventional g(r) over "
      << (r.r_min > 0 ? "the rings" : "the rings") << ". E_k history: relative L2 difference of the kinetic energy on "
      << r.samples + 1 << " grid points (synchronous velocities). RMS dr / R_min: RMS position difference over all disks, "
         "in units of the smallest radius, at H/10 and at H; a granular bed is chaotic, so this grows quickly with time "
         "and says how soon two runs stop being the same trajectory. vs scene row: the same at H/10 against the scene "
         "row instead of the reference, i.e. the knob's own effect (exactly 0 when the knob changes no bit).\n";
    o << "- Energy drift: |E(H) - E(0)| / E(0) of an undamped copy of the scene (normal damping, friction, background "
         "friction and gravity off; E = kinetic + contact springs + attraction, which the exact dynamics conserves) from "
         "the same state, at each dt (and each cutoff); max dev. is the largest |E(t) - E(0)| / E(0) on the grid. Each "
         "contact leaves an energy error of order (omega_0 dt)^2 whose sign depends on where the contact falls between "
         "steps, so E(t) wanders like a random walk: the max deviation follows dt^2 more steadily than the end value. "
         "Neither is compared with the reference, which has its own drift.";
    if (r.attraction)
      o << " The truncated, unshifted attraction force jumps at r_c, which costs energy at every crossing, so its drift "
           "falls only about linearly with dt.";
    o << "\n";
    std::vector<std::string> same, differ;
    for (const auto& x : r.rows)
      if ((x.knob == "skin" || x.knob == "sort") && x.status == "ok") (x.same_as_scene == 1 ? same : differ).push_back(x.setting);
    if (!same.empty() || !differ.empty()) {
      o << "- Skin and sort interval: ";
      if (differ.empty())
        o << "every row has the scene row's state hash (" << (scene ? scene->hash : "") << "), verified, so these knobs are "
             "bit-identical: the error they add is exactly 0 and only the cost changes. Their error columns equal the "
             "scene row's, which is the error of the scene's dt against the reference.\n";
      else {
        o << "**the state hash differs from the scene row's for:";
        for (const auto& d : differ) o << ' ' << d << ';';
        o << "** this breaks the engine's determinism guarantee and is a bug.\n";
      }
    }
    o << "- Precision and mode: the engine has one precision (double) and one mode (deterministic); the rows say so "
         "and repeat the scene row's numbers. There is no float, mixed or fast mode to measure.\n";
    bool all_identical = true;
    for (const auto& x : r.rows) all_identical = all_identical && x.repeats_identical;
    o << "- Repeats: " << (all_identical ? "every repeat of every setting gave the same state hash."
                                         : "**some repeats gave different state hashes (a determinism bug).**")
      << "\n";
    write_text_atomically(dir / "accuracy.md", o.str());
  }
  // JSON
  {
    nlohmann::json j;
    j["scene"] = r.scene;
    j["scene_file"] = r.scene_file;
    j["quick"] = r.quick;
    j["n_particles"] = r.n;
    j["threads"] = r.threads;
    j["cores"] = std::thread::hardware_concurrency();
    j["repeats"] = r.repeats;
    j["samples"] = r.samples;
    j["horizon_s"] = r.horizon;
    j["warmup_s"] = r.warmup;
    j["dt_scene_s"] = r.dt_scene;
    j["paper_bound_dt_s"] = r.dt_paper;
    j["omega_rad_s"] = r.omega;
    j["omega0_rad_s"] = r.omega0;
    j["r_min_m"] = r.r_min;
    j["auto_skin_m"] = r.auto_skin;
    j["attraction"] = r.attraction;
    j["warm_coordination"] = r.warm_coordination;
    j["warm_kinetic_energy_J"] = r.warm_kinetic;
    j["planned_steps"] = r.planned_steps;
    j["wall_time_s"] = r.wall_total_s;
    j["version"] = DEMPACK_VERSION;
    j["build"] = DEMPACK_BUILD_FLAGS;
    auto num = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr); };
    nlohmann::json rows = nlohmann::json::array();
    for (const auto& x : r.rows)
      rows.push_back({{"knob", x.knob}, {"setting", x.setting}, {"status", x.status}, {"reference", x.reference},
                      {"scene_row", x.scene_row}, {"dt_s", num(x.dt)}, {"omega0_dt", num(x.omega0_dt)},
                      {"paper_omega_dt", num(x.paper_dt)}, {"cutoff_factor", x.cutoff_factor}, {"skin_m", x.skin},
                      {"sort_every", x.sort_every}, {"steps", x.steps}, {"repeats", x.repeats},
                      {"repeats_identical", x.repeats_identical}, {"particle_steps_per_s", num(x.particle_steps_per_s)},
                      {"wall_s", num(x.wall_s)}, {"wall_s_per_sim_ms", num(x.wall_s_per_sim_ms)},
                      {"packing_density", num(x.packing_density)}, {"coordination", num(x.coordination)},
                      {"err_packing_density", num(x.err_packing)}, {"err_coordination", num(x.err_coordination)},
                      {"rdf_rms", num(x.rdf_rms)}, {"rdf_max", num(x.rdf_max)}, {"ke_rel_l2", num(x.ke_rel_l2)},
                      {"divergence_short", num(x.divergence_short)}, {"divergence_end", num(x.divergence_end)},
                      {"divergence_vs_scene", num(x.divergence_vs_scene)},
                      {"energy_drift", num(x.energy_drift)}, {"energy_dev_max", num(x.energy_dev_max)},
                      {"state_hash", x.hash}, {"same_as_scene", x.same_as_scene}, {"note", x.note}});
    j["rows"] = rows;
    write_text_atomically(dir / "accuracy.json", j.dump(2) + "\n");
  }
}

int run_accuracy(const AccuracyOptions& opt) {
  AccuracySettings s;
  if (opt.repeats < 1) throw SceneError("accuracy: --repeats must be >= 1, got " + std::to_string(opt.repeats));
  if (opt.threads < 0) throw SceneError("accuracy: --threads must be >= 0 (0 = all cores), got " + std::to_string(opt.threads));
  s.repeats = opt.repeats;
  s.threads = opt.threads;
  s.quiet = opt.quiet;
  if (opt.horizon.empty()) {
    s.horizon = opt.quick ? 0.5e-3 : 1e-3;
  } else {
    s.horizon = units::parse_quantity(opt.horizon, units::Time, "--horizon");
    if (!(s.horizon > 0.0) || !std::isfinite(s.horizon))
      throw SceneError("accuracy: --horizon = '" + opt.horizon + "': must be a positive simulated time, e.g. \"1 ms\"");
  }
  if (!opt.warmup.empty()) {
    s.warmup = units::parse_quantity(opt.warmup, units::Time, "--warmup");
    if (!(s.warmup >= 0.0) || !std::isfinite(s.warmup))
      throw SceneError("accuracy: --warmup = '" + opt.warmup + "': must be a simulated time >= 0, e.g. \"5 ms\"");
  }
  for (const auto& k : opt.knobs) {
    std::stringstream ss(k);
    std::string one;
    while (std::getline(ss, one, ',')) {
      if (one.empty()) continue;
      if (std::find(accuracy_knobs().begin(), accuracy_knobs().end(), one) == accuracy_knobs().end())
        throw SceneError("accuracy: unknown knob '" + one + "' in --knobs (known: dt, cutoff, skin, sort, precision, mode)");
      s.knobs.push_back(one);
    }
  }
  SceneConfig sc = load_scene(opt.scene_path, opt.sets);
  if (opt.quick) sc = accuracy_quick_scene(sc);
  const CheckReport chk = check_scene(sc);
  if (!chk.ok()) {
    for (const auto& e : chk.errors) std::cerr << "dempack: refused: " << e << '\n';
    std::cerr << "dempack: `dempack check " << opt.scene_path << "` explains the numbers\n";
    return kExitCheckRefused;
  }
  const fs::path dir = opt.out_dir.empty() ? fs::path("out") / ("accuracy-" + sc.name) : fs::path(opt.out_dir);
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec || !fs::is_directory(dir)) {
    std::cerr << "dempack: cannot create output folder " << dir << ": " << ec.message() << '\n';
    return kExitError;
  }
  AccuracyReport r = accuracy_sweep(sc, s);
  r.quick = opt.quick;
  r.scene_file = opt.scene_path;
  write_accuracy_files(r, dir);
  if (!opt.quiet)
    std::cerr << "dempack accuracy: " << r.rows.size() << " rows in " << g3(r.wall_total_s, 2) << " s; wrote "
              << (dir / "accuracy.csv").string() << ", accuracy.md, accuracy.json\n";
  if (opt.plot) {
    std::vector<std::string> args = {dir.string()};
    if (opt.quiet) args.push_back("--quiet");
    const int rc = run_plot_script("dempack_accuracy_plot.py", args);
    if (rc != 0) {
      std::cerr << "dempack: accuracy.png not written (the plotting script failed); the tables are complete\n";
      return kExitError;
    }
  }
  std::cout << dir.string() << '\n';
  return kExitOk;
}

}  // namespace dempack
