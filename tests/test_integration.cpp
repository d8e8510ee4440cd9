// Verification of the time integration (VALIDATION.md cases 3, 4, 7, 9): the leapfrog
// with half-step velocities (SPEC 6, kernels/integrate.hpp) against closed-form discrete
// and continuous solutions, its stability limit, the scene check's time-step refusal,
// and energy conservation without dissipation. Tolerances are stated and explained at
// each assertion.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <numbers>
#include <random>
#include <string>
#include <vector>

#include "kernels/force_law.hpp"
#include "runtime/check.hpp"
#include "runtime/engine.hpp"
#include "runtime/scene.hpp"
#include "tests/scene_fixtures.hpp"

namespace dempack {
namespace {

using test::one_thread;
using test::set_particles;

// Every effect off, no walls, a 200 um box: each test switches on what it needs.
SceneConfig bare_scene() { return test::quiet_scene(2e-4, 2e-4, false); }

namespace fs = std::filesystem;
constexpr double kPi = std::numbers::pi;

// ---------------------------------------------------------------------------------
// Case 3: free fall
// ---------------------------------------------------------------------------------

// Leapfrog is exact for a constant acceleration when the first kick is dt/2:
//   v_stored(n) = v(t_n - dt/2) = v0 - g (n - 1/2) dt,
//   y(n) = y0 + dt sum_{k<n} (vy0 - g (k + 1/2) dt) = y0 + vy0 t_n - g t_n^2 / 2.
TEST(IntegrationFreeFall, ExactForConstantAcceleration) {
  SceneConfig sc = bare_scene();
  sc.effects.gravity = true;
  sc.dt = 1e-5;
  // Two disks of different mass at the same height, far apart (no interaction).
  const double y0 = 1.5e-4, vx0 = 0.003, vy0 = 0.02;
  set_particles(sc, {ParticleInit{4e-5, y0, 1e-6, vx0, vy0, 0, 0}, ParticleInit{1.6e-4, y0, 3e-6, vx0, vy0, 0, 0}});
  Simulation sim(sc, sc.explicit_particles, one_thread());
  const double g = sc.gravity, dt = sc.dt;
  for (int n = 1; n <= 2000; ++n) {
    sim.step();
    const auto o = sim.id_ordered();
    const double t = n * dt;
    const double y_exact = y0 + vy0 * t - 0.5 * g * t * t;
    const double v_exact = vy0 - g * (n - 0.5) * dt;
    // Round-off only: one rounding per step in v and in y, accumulated over n <= 2000
    // steps, relative to the size of the terms (~2000 * 1.1e-16 = 2e-13; 1e-12 stated).
    const double yscale = std::fabs(y0) + std::fabs(vy0 * t) + 0.5 * g * t * t;
    const double vscale = std::fabs(vy0) + g * n * dt;
    for (std::size_t i = 0; i < 2; ++i) {
      ASSERT_NEAR(o.y[i], y_exact, 1e-12 * yscale) << "step " << n << ", particle " << i;
      ASSERT_NEAR(o.vy[i], v_exact, 1e-12 * vscale) << "step " << n;
      ASSERT_EQ(o.vx[i], vx0);  // no horizontal force at all
      ASSERT_NEAR(o.x[i] - sc.explicit_particles[i].x, vx0 * t, 1e-12 * (o.x[i] + vx0 * t));
    }
    // Gravity enters as an acceleration: both masses follow bit-identical trajectories.
    ASSERT_EQ(o.y[0], o.y[1]);
    ASSERT_EQ(o.vy[0], o.vy[1]);
  }
  EXPECT_DOUBLE_EQ(sim.time(), 2000 * dt);
}

// ---------------------------------------------------------------------------------
// Case 4: background friction
// ---------------------------------------------------------------------------------

struct Decay {
  double v_end, x_end;
  int steps;
};

// One disk, gravity off, f_b = -gamma_b v. Mass chosen so that gamma_b/m = 100 /s.
Decay run_decay(double dt, double duration, double v0, double* max_rel_err_discrete) {
  SceneConfig sc = bare_scene();
  sc.effects.background_friction = true;
  sc.gamma_b = 5.0;
  const double r = 2e-6, m = 0.05;
  sc.areal_density = m / (kPi * r * r);
  sc.dt = dt;
  const double x0 = 1e-4;
  set_particles(sc, {ParticleInit{x0, 1e-4, r, v0, -0.5 * v0, 0, 0}});
  Simulation sim(sc, sc.explicit_particles, one_thread());
  const double a = sc.gamma_b * dt / sim.store().m[0];
  const int n = static_cast<int>(std::lround(duration / dt));
  // Implemented update: first kick by dt/2, then full kicks:
  //   v_1 = v0 (1 - a/2),  v_{k+1} = v_k (1 - a),  a = gamma_b dt / m;  x_{k+1} = x_k + v_{k+1} dt.
  double v = v0, x = x0, worst = 0.0;
  for (int k = 1; k <= n; ++k) {
    sim.step();
    v *= (k == 1 ? 1.0 - 0.5 * a : 1.0 - a);
    x += v * dt;
    const auto& s = sim.store();
    worst = std::max(worst, std::fabs(s.vx[0] - v) / std::fabs(v));
    worst = std::max(worst, std::fabs(s.vy[0] - (-0.5 * v)) / std::fabs(0.5 * v));
    worst = std::max(worst, std::fabs((s.x[0] - x0) - (x - x0)) / std::fabs(x - x0));
  }
  if (max_rel_err_discrete) *max_rel_err_discrete = worst;
  // Closed form of the same recursion (checks the recursion above against algebra).
  const double v_closed = v0 * (1.0 - 0.5 * a) * std::pow(1.0 - a, n - 1);
  EXPECT_NEAR(v, v_closed, 1e-12 * std::fabs(v_closed));
  return {sim.store().vx[0], sim.store().x[0], n};
}

TEST(IntegrationBackground, FollowsDiscreteUpdate) {
  double worst = 1.0;
  const Decay d = run_decay(1e-5, 5e-3, 0.01, &worst);
  // The engine computes v + (-gamma_b v / m) dt, the reference v (1 - gamma_b dt / m):
  // algebraically equal, they round differently by ~1 ulp per step; over 500 steps
  // 1e-12 relative is a safe round-off bound (velocity and displacement).
  EXPECT_LT(worst, 1e-12);
  // It has decayed by exp(-0.5) (the discrete solution is within 0.1 % of it).
  EXPECT_NEAR(d.v_end / 0.01, std::exp(-100.0 * (5e-3 - 0.5e-5)), 1e-3);
}

TEST(IntegrationBackground, ConvergesToExponential) {
  // The stored velocity after n steps approximates v(t_n - dt/2) = v0 exp(-(gamma_b/m)(t_n - dt/2)).
  // From the recursion: ln(v_n / v0) = ln(1 - a/2) + (n-1) ln(1-a)
  //   = -(n - 1/2) a - (n - 3/4) a^2 / 2 + O(n a^3),
  // so the relative error is (n - 3/4) a^2 / 2 ~ (gamma_b/m)^2 T dt / 2: first order in dt.
  const double T = 5e-3, v0 = 0.01, rate = 100.0;
  double err[3];
  int k = 0;
  for (double dt : {1e-5, 5e-6, 2.5e-6}) {
    const Decay d = run_decay(dt, T, v0, nullptr);
    const double a = rate * dt;
    const double exact = v0 * std::exp(-rate * (d.steps - 0.5) * dt);
    err[k] = (exact - d.v_end) / exact;
    const double predicted = (d.steps - 0.75) * a * a / 2;
    // Leading-order prediction; the next term is O(n a^3) relative ~ a = 1e-3 of it.
    EXPECT_NEAR(err[k] / predicted, 1.0, 0.01) << "dt = " << dt;
    ++k;
  }
  // First order: halving dt halves the error.
  EXPECT_NEAR(err[0] / err[1], 2.0, 0.02);
  EXPECT_NEAR(err[1] / err[2], 2.0, 0.02);
}

// ---------------------------------------------------------------------------------
// Case 9: critical time step
// ---------------------------------------------------------------------------------

// A disk resting on the floor under gravity (m_eff = m), undamped and frictionless,
// started at its static overlap with a small vertical velocity v0: a linear oscillator
// of frequency omega_0 = sqrt(kn/m) while it stays in contact. For leapfrog with
// h = omega_0 dt, u_{n+1} - 2 u_n + u_{n-1} = -h^2 u_n: for h < 2, u_n = u_1 sin(n theta)/sin(theta)
// with cos(theta) = 1 - h^2/2, i.e. amplitude v0 / (omega_0 sqrt(1 - h^2/4)); for h > 2 one
// root has |lambda| = (h^2 - 2 + sqrt((h^2 - 2)^2 - 4)) / 2 > 1 and the motion grows.
struct Floor {
  SceneConfig sc;
  double m, omega0, y_eq, r;
};

Floor floor_oscillator(double h, double v0) {
  Floor f;
  f.sc = bare_scene();
  f.sc.walls = {false, false, true, false};
  f.sc.effects.gravity = true;
  f.r = 2e-6;
  f.m = f.sc.mass_of(f.r);
  f.omega0 = std::sqrt(f.sc.kn / f.m);
  f.sc.dt = h / f.omega0;
  f.y_eq = f.r - f.m * f.sc.gravity / f.sc.kn;
  set_particles(f.sc, {ParticleInit{1e-4, f.y_eq, f.r, 0.0, v0, 0, 0}});
  return f;
}

TEST(IntegrationCriticalDt, BoundedJustBelowTwoOverOmega) {
  const double h = 1.9;
  Floor probe = floor_oscillator(h, 0.0);
  const double xi_eq = probe.m * probe.sc.gravity / probe.sc.kn;
  // Amplitude one tenth of the static overlap: the disk never leaves the floor.
  const double amp_expected = 0.1 * xi_eq;
  const double v0 = amp_expected * probe.omega0 * std::sqrt(1 - h * h / 4);
  Floor f = floor_oscillator(h, v0);
  Simulation sim(f.sc, f.sc.explicit_particles, one_thread());
  const int n = 20000;  // ~7600 oscillations (theta = 2 asin(h/2) = 2.5 rad per step)
  double early = 0, late = 0, min_overlap = 1.0;
  double ke_early = 0, ke_late = 0;
  for (int k = 1; k <= n; ++k) {
    sim.step();
    const double u = std::fabs(sim.store().y[0] - f.y_eq);
    const double vy = sim.store().vy[0];
    if (k <= 2000) {
      early = std::max(early, u);
      ke_early = std::max(ke_early, vy * vy);
    }
    if (k > n - 2000) {
      late = std::max(late, u);
      ke_late = std::max(ke_late, vy * vy);
    }
    min_overlap = std::min(min_overlap, f.r - sim.store().y[0]);
  }
  ASSERT_GT(min_overlap, 0.5 * xi_eq);  // stayed in contact: the linear analysis holds
  // The sampled maximum of |u_1 sin(n theta) / sin(theta)| over 2000 steps reaches the
  // amplitude to within 1 - cos(pi/2000)-ish; the amplitude itself is exact for the
  // discrete map up to round-off of the equilibrium (xi_eq ~ 1.6e-9 m vs ulp(R) = 4e-22).
  EXPECT_NEAR(early / amp_expected, 1.0, 1e-3);
  EXPECT_NEAR(late / amp_expected, 1.0, 1e-3);
  // Bounded: no growth from the first to the last 2000 steps (energy: max v^2 likewise).
  EXPECT_NEAR(ke_late / ke_early, 1.0, 2e-3);
}

TEST(IntegrationCriticalDt, BlowsUpJustAboveTwoOverOmega) {
  const double h = 2.1;
  Floor probe = floor_oscillator(h, 0.0);
  const double xi_eq = probe.m * probe.sc.gravity / probe.sc.kn;
  const double v0 = 1e-9 * xi_eq / probe.sc.dt;  // first displacement 1e-9 of the static overlap
  Floor f = floor_oscillator(h, v0);
  Simulation sim(f.sc, f.sc.explicit_particles, one_thread());
  const double lambda = (h * h - 2 + std::sqrt((h * h - 2) * (h * h - 2) - 4)) / 2;  // 1.877
  std::vector<double> u;
  double ke_max = 0.0;
  const double ke0 = 0.5 * f.m * v0 * v0;
  bool stopped = false;
  try {
    for (int k = 1; k <= 400; ++k) {
      sim.step();
      u.push_back(sim.store().y[0] - f.y_eq);
      const double vy = sim.store().vy[0];
      ke_max = std::max(ke_max, 0.5 * f.m * vy * vy);
    }
  } catch (const SimulationError&) {
    stopped = true;  // the engine's guard is an acceptable outcome of a blow-up
  }
  ASSERT_GE(u.size(), 25u);
  // While in contact (|u| << xi_eq for the first ~30 steps) the growth per step is the
  // unstable root: measured over steps 10..20 where it dominates the other root
  // (1/lambda^2)^10 ~ 1e-6; 1e-3 relative covers that.
  const double growth = std::pow(std::fabs(u[19] / u[9]), 0.1);
  EXPECT_NEAR(growth, lambda, 1e-3 * lambda);
  // Energy grows by many orders of magnitude (or the engine stopped the run).
  EXPECT_TRUE(stopped || ke_max > 1e10 * ke0) << "ke_max / ke0 = " << ke_max / ke0;
}

// The scene check: its stability number, its refusal of dt > 1/Omega, and the paper scenes.
TEST(IntegrationCriticalDt, CheckSceneRefusesLargeDt) {
  Floor f = floor_oscillator(0.5, 0.0);
  f.sc.walls = {true, true, true, true};
  CheckReport ok = check_scene(f.sc);
  // Single disk of mass m on a wall (damping off): Omega dt = sqrt(kn/m) dt = 0.5; the
  // pair estimate uses m_eff = m/2 (two such disks): sqrt(2) * 0.5. Same formula, so
  // round-off only.
  EXPECT_NEAR(ok.omega_dt_wall, 0.5, 1e-12);
  EXPECT_NEAR(ok.omega_dt_pair, 0.5 * std::sqrt(2.0), 1e-12);
  EXPECT_TRUE(ok.ok()) << format_check(f.sc, ok);
  // Omega dt just above 1 for the pair: refused, and the message says which parameter.
  f.sc.dt = 1.05 / (f.omega0 * std::sqrt(2.0));
  const CheckReport bad = check_scene(f.sc);
  ASSERT_FALSE(bad.ok());
  EXPECT_GT(bad.omega_dt_pair, 1.0);
  bool mentions_dt = false;
  for (const auto& e : bad.errors) mentions_dt |= e.find("dt") != std::string::npos;
  EXPECT_TRUE(mentions_dt) << format_check(f.sc, bad);
}

TEST(IntegrationCriticalDt, PaperScenesAccepted) {
  const fs::path dir = fs::path(DEMPACK_SOURCE_DIR) / "scenes";
  int checked = 0;
  for (const auto& entry : fs::directory_iterator(dir)) {
    const std::string name = entry.path().filename().string();
    if (name.rfind("paper-", 0) != 0 || entry.path().extension() != ".toml" || name == "paper-literal.toml") continue;
    const SceneConfig sc = load_scene(entry.path().string());
    const CheckReport r = check_scene(sc);
    EXPECT_TRUE(r.ok()) << name << "\n" << format_check(sc, r);
    EXPECT_LE(r.omega_dt_pair, 1.0) << name;
    EXPECT_LE(r.omega_dt_wall, 1.0) << name;
    ++checked;
  }
  EXPECT_GE(checked, 6);
  // SPEC 7: the hard polydisperse scene is the binding one, Omega dt = 0.71 for two 1 um
  // disks (m = 4 kg, m_eff = 2 kg, kn = 1e12): sqrt(5e11) * 1e-6; the damping term
  // (gamma_n / 2 m_eff)^2 changes it by 1e-10 relative.
  const SceneConfig hard = load_scene((dir / "paper-poly-hard.toml").string());
  EXPECT_NEAR(check_scene(hard).omega_dt_pair, std::sqrt(0.5), 1e-6);
  // The literal SI reading is refused (overdamped at load time, or by the check).
  bool refused = false;
  try {
    refused = !check_scene(load_scene((dir / "paper-literal.toml").string())).ok();
  } catch (const SceneError&) {
    refused = true;
  }
  EXPECT_TRUE(refused);
  // Without damping it loads, and the check refuses its dt.
  const SceneConfig lit = load_scene((dir / "paper-literal.toml").string(), {"effects.normal_damping=false"});
  const CheckReport r = check_scene(lit);
  ASSERT_FALSE(r.ok());
  EXPECT_GT(r.omega_dt_pair, 1e4);
  bool mentions_dt = false;
  for (const auto& e : r.errors) mentions_dt |= e.find("dt") != std::string::npos;
  EXPECT_TRUE(mentions_dt);
}

// ---------------------------------------------------------------------------------
// Case 7: energy without dissipation
// ---------------------------------------------------------------------------------

// A small dense pile: a square lattice (spacing s) of 6 x 6 disks of radius R = 0.51 s,
// squeezed by the four walls so that every nearest-neighbour pair overlaps by 0.02 s and
// every outer disk overlaps its wall by the same 0.02 s: an exact equilibrium (all
// contact forces equal). The compression is kept small because a compressed square
// lattice buckles once the geometric softening of its contacts (f/d per contact, 30
// contacts per row-zigzag mode) beats the walls' restoring stiffness; at 2 % it is ~5x
// below that. Random velocities of ~2e-4 m/s move the disks by ~2e-9 m << 80 nm, so no
// contact opens or closes (asserted): the force field is smooth along the trajectory
// and leapfrog conserves a shadow energy, so the true energy fluctuates by O(dt^2)
// without drift. No damping, no friction, no gravity; optionally the shifted-force
// attraction, whose cutoff 3 (R_i + R_j) = 3.06 s lies between lattice shells (3 s and
// 3.16 s).
struct EnergyRun {
  double max_dev;   // max |E - E0| / KE0 (the static pre-stress energy is a constant)
  double drift;     // (mean of the last tenth - mean of the first tenth) / KE0
  bool contacts_constant;
  double attraction_swing;  // (max - min) of the attraction energy / KE0
};

EnergyRun energy_run(double omega_dt, double duration_periods, bool attraction) {
  SceneConfig sc = bare_scene();
  const double s = 4e-6, r = 0.51 * s, rw = 0.49 * s;
  const int nx = 6, ny = 6;
  sc.width = (nx - 1) * s + 2 * rw;
  sc.height = (ny - 1) * s + 2 * rw;
  sc.walls = {true, true, true, true};
  if (attraction) {
    sc.effects.attraction = true;
    // 100x the paper's -10 uJ, so that the attraction's share of the energy exchange is
    // significant (asserted below); its force (~500 N) is still far below the contact
    // forces (8 kN), so the lattice stays as described.
    sc.epsilon_min = -1e-3;
    sc.shifted_force = true;
  }
  std::mt19937_64 rng(2024);
  std::uniform_real_distribution<double> U(0.0, 1.0);
  std::vector<ParticleInit> ps;
  double ke0 = 0.0;
  for (int j = 0; j < ny; ++j)
    for (int i = 0; i < nx; ++i) {
      ParticleInit p;
      p.r = r;
      p.x = rw + i * s;
      p.y = rw + j * s;
      p.vx = 4e-4 * (U(rng) - 0.5);
      p.vy = 4e-4 * (U(rng) - 0.5);
      ke0 += 0.5 * sc.mass_of(r) * (p.vx * p.vx + p.vy * p.vy);
      ps.push_back(p);
    }
  set_particles(sc, ps);
  const double omega = std::sqrt(sc.kn / (sc.mass_of(r) / 2));  // pair frequency
  sc.dt = omega_dt / omega;
  Simulation sim(sc, sc.explicit_particles, one_thread());
  const double eps = std::fabs(sc.epsilon_min), cf = sc.cutoff_factor;

  auto count_contacts = [&](const Simulation::IdOrdered& o) {
    int c = 0;
    for (std::size_t i = 0; i < o.x.size(); ++i)
      for (std::size_t j = i + 1; j < o.x.size(); ++j)
        if (std::hypot(o.x[j] - o.x[i], o.y[j] - o.y[i]) < o.r[i] + o.r[j]) ++c;
    return c;
  };
  // Potential energy at the positions of `o`: contact springs once per pair, wall
  // springs, and the shifted attraction of pairs apart but within the cutoff.
  double att_min = 1e300, att_max = -1e300;
  auto potential = [&](const Simulation::IdOrdered& o) {
    double e = 0.0, ea = 0.0;
    for (std::size_t i = 0; i < o.x.size(); ++i) {
      for (std::size_t j = i + 1; j < o.x.size(); ++j) {
        const double d = std::hypot(o.x[j] - o.x[i], o.y[j] - o.y[i]);
        const double rsum = o.r[i] + o.r[j];
        if (d < rsum) e += 0.5 * sc.kn * (rsum - d) * (rsum - d);
        else if (attraction) ea += kernels::attraction_law(eps, rsum, d, cf, true).phi;
      }
      for (double xi : {o.r[i] - o.x[i], o.r[i] - (sc.width - o.x[i]), o.r[i] - o.y[i], o.r[i] - (sc.height - o.y[i])})
        if (xi > 0) e += 0.5 * sc.kn * xi * xi;
    }
    att_min = std::min(att_min, ea);
    att_max = std::max(att_max, ea);
    return e + ea;
  };

  // E_n = U(x_n) + KE of the synchronized velocity (v_{n-1/2} + v_{n+1/2}) / 2 (v_0 itself
  // for n = 0): the half-step velocity alone would give a first-order fluctuation.
  auto prev = sim.id_ordered();
  const int contacts0 = count_contacts(prev);
  EnergyRun out{0.0, 0.0, true, 0.0};
  std::vector<double> energy;
  const auto steps = static_cast<int>(duration_periods * 2 * kPi / omega_dt);
  for (int k = 0; k < steps; ++k) {
    sim.step();
    const auto cur = sim.id_ordered();
    double ke = 0.0;
    for (std::size_t i = 0; i < cur.x.size(); ++i) {
      const double vx = k == 0 ? ps[i].vx : 0.5 * (prev.vx[i] + cur.vx[i]);
      const double vy = k == 0 ? ps[i].vy : 0.5 * (prev.vy[i] + cur.vy[i]);
      ke += 0.5 * cur.m[i] * (vx * vx + vy * vy);
    }
    energy.push_back(ke + potential(prev));
    if (count_contacts(cur) != contacts0) out.contacts_constant = false;
    prev = cur;
  }
  const double e0 = energy.front();
  for (double e : energy) out.max_dev = std::max(out.max_dev, std::fabs(e - e0) / ke0);
  const std::size_t q = energy.size() / 10;
  double first = 0, last = 0;
  for (std::size_t i = 0; i < q; ++i) {
    first += energy[i];
    last += energy[energy.size() - 1 - i];
  }
  out.drift = (last - first) / static_cast<double>(q) / ke0;
  out.attraction_swing = (att_max - att_min) / ke0;
  return out;
}

void check_energy(bool attraction) {
  const double periods = 60;  // of the pair frequency
  const EnergyRun a = energy_run(0.2, periods, attraction);
  const EnergyRun b = energy_run(0.1, periods, attraction);
  ASSERT_TRUE(a.contacts_constant && b.contacts_constant) << "the pile must keep all its contacts";
  // Size: the shadow energy differs from E by O((omega dt)^2) of the oscillation energy
  // (measured 1.0e-2 of KE0 at omega dt = 0.2; 3e-2 stated).
  EXPECT_LT(a.max_dev, 0.03);
  // Second order: halving dt shrinks the fluctuation 4x (measured 4.00; 3.5..4.5 allows
  // for the sampled maximum and the O(dt^4) terms).
  EXPECT_GT(a.max_dev / b.max_dev, 3.5) << a.max_dev << " -> " << b.max_dev;
  EXPECT_LT(a.max_dev / b.max_dev, 4.5) << a.max_dev << " -> " << b.max_dev;
  // No secular drift: the mean of the last tenth differs from the first by a small part
  // of the fluctuation (measured < 1 %; a drift would grow with the duration).
  EXPECT_LT(std::fabs(a.drift), 0.05 * a.max_dev);
  EXPECT_LT(std::fabs(b.drift), 0.05 * b.max_dev);
  if (attraction) {
    // The attraction takes part in the exchange: its energy swings by more than the
    // fluctuation budget, so an attraction force inconsistent with Phi would show.
    EXPECT_GT(a.attraction_swing, 10 * b.max_dev);
  }
}

TEST(IntegrationEnergy, DensePileNoDriftSecondOrder) { check_energy(false); }

TEST(IntegrationEnergy, DensePileWithShiftedAttraction) { check_energy(true); }

}  // namespace
}  // namespace dempack
