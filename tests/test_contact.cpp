// Contact-level verification of the force laws (VALIDATION.md cases 1, 2, 5, 6, plus
// friction): each test sets up a tiny hand-made state, runs the real engine or calls
// the stateless laws, and compares with the closed-form result of the linear
// spring-dashpot / Coulomb / Lennard-Jones model of SPEC.md. Tolerances are stated next
// to each assertion together with the reason for their size.
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <map>
#include <numbers>
#include <random>
#include <stdexcept>
#include <utility>
#include <vector>

#include "kernels/force_law.hpp"
#include "kernels/integrate.hpp"
#include "kernels/pair_kernel.hpp"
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

constexpr double kPi = std::numbers::pi;
constexpr double kU = std::numeric_limits<double>::epsilon() / 2;  // unit round-off

bool same_bits(double a, double b) { return std::memcmp(&a, &b, sizeof(double)) == 0; }

// ---------------------------------------------------------------------------------
// Normal impacts (cases 1 and 2)
// ---------------------------------------------------------------------------------

struct Impact {
  double v_app = 0, v_sep = 0;      // normal relative speed before / after (both > 0)
  double max_overlap = 0;           // largest overlap seen at a force evaluation
  double max_force = 0;             // largest |normal force| seen (engine's pair force for pairs)
  int contact_steps = 0;            // force evaluations with overlap > 0
  double max_momentum_error = 0;    // |p - p0| / (sum m |v|), pairs only
  bool separated = false;
};

// Two disks (radii r1, r2) approaching head-on along the unit vector (cos a, sin a) with
// normal relative speed vrel, plus a common drift so that the total momentum is non-zero.
// `phase` in [0, 1) sets where between two force evaluations the contact begins: the
// discretization error of an impact depends on it (it changes sign with it), so
// convergence is judged on the worst case over several phases.
Impact pair_impact(SceneConfig sc, double r1, double r2, double vrel, double dt, double phase = 0.37) {
  sc.dt = dt;
  const double a = 0.3;  // oblique line: exercises both components of the geometry
  const double nx = std::cos(a), ny = std::sin(a);
  const double gap = (3.0 + phase) * vrel * dt;  // a few steps of free flight before contact
  const double cx = 1e-4, cy = 1e-4;
  const double d0 = r1 + r2 + gap;
  // v1 - v2 = vrel n (approach), centre-of-mass drift 0.2 vrel along n and 0.1 vrel along t.
  const double m1 = sc.mass_of(r1), m2 = sc.mass_of(r2);
  const double f1 = m2 / (m1 + m2), f2 = m1 / (m1 + m2);
  const double dvx = 0.2 * vrel * nx - 0.1 * vrel * ny, dvy = 0.2 * vrel * ny + 0.1 * vrel * nx;
  ParticleInit p1{cx - f2 * d0 * nx, cy - f2 * d0 * ny, r1, f1 * vrel * nx + dvx, f1 * vrel * ny + dvy, 0, 0};
  ParticleInit p2{cx + f1 * d0 * nx, cy + f1 * d0 * ny, r2, -f2 * vrel * nx + dvx, -f2 * vrel * ny + dvy, 0, 0};
  set_particles(sc, {p1, p2});
  Simulation sim(sc, sc.explicit_particles, one_thread());

  auto state = [&](int id) {
    const auto& s = sim.store();
    return static_cast<std::size_t>(s.slot_of_id[static_cast<std::size_t>(id)]);
  };
  auto normal_rel_speed = [&] {
    const auto& s = sim.store();
    const auto i = state(0), j = state(1);
    return (s.vx[i] - s.vx[j]) * nx + (s.vy[i] - s.vy[j]) * ny;
  };
  auto momentum = [&] {
    const auto& s = sim.store();
    const auto i = state(0), j = state(1);
    return std::pair{s.m[i] * s.vx[i] + s.m[j] * s.vx[j], s.m[i] * s.vy[i] + s.m[j] * s.vy[j]};
  };
  Impact out;
  out.v_app = normal_rel_speed();
  const auto p0 = momentum();
  const double pscale = m1 * std::hypot(p1.vx, p1.vy) + m2 * std::hypot(p2.vx, p2.vy);
  const double omega0 = std::sqrt(sc.kn * (m1 + m2) / (m1 * m2));
  const auto max_steps = static_cast<int>((gap / vrel + 3.0 * kPi / omega0) / dt) + 20;
  bool touched = false;
  int apart_after_touch = 0;
  for (int k = 0; k < max_steps && apart_after_touch < 3; ++k) {
    const auto& s = sim.store();
    const auto i = state(0), j = state(1);
    const double xi = s.r[i] + s.r[j] - std::hypot(s.x[j] - s.x[i], s.y[j] - s.y[i]);  // at the next evaluation
    sim.step();
    if (xi > 0) {
      touched = true;
      ++out.contact_steps;
      out.max_overlap = std::max(out.max_overlap, xi);
    } else if (touched) {
      ++apart_after_touch;
    }
    const auto ii = state(0);
    const auto fi = kernels::sum_pairs_of(sim.neighbors(), ii);  // the pair force of this step
    out.max_force = std::max(out.max_force, std::hypot(fi.fx, fi.fy));
    const auto p = momentum();
    out.max_momentum_error = std::max(out.max_momentum_error, std::hypot(p.first - p0.first, p.second - p0.second) / pscale);
  }
  out.separated = apart_after_touch >= 3;
  out.v_sep = -normal_rel_speed();
  return out;
}

// One disk of radius r moving towards the floor (bottom wall only) with speed v.
Impact wall_impact(SceneConfig sc, double r, double v, double dt, double phase = 0.71) {
  sc.dt = dt;
  sc.walls = {false, false, true, false};
  const double gap = (2.0 + phase) * v * dt;
  ParticleInit p{1e-4, r + gap, r, 0.0, -v, 0, 0};
  set_particles(sc, {p});
  Simulation sim(sc, sc.explicit_particles, one_thread());
  const double m = sc.mass_of(r);
  const double omega0 = std::sqrt(sc.kn / m);
  Impact out;
  out.v_app = v;
  const auto max_steps = static_cast<int>((gap / v + 3.0 * kPi / omega0) / dt) + 20;
  bool touched = false;
  int apart_after_touch = 0;
  for (int k = 0; k < max_steps && apart_after_touch < 3; ++k) {
    const double xi = r - sim.store().y[0];
    // Undamped wall force is kn * xi exactly (the engine does not store wall forces).
    if (xi > 0) {
      touched = true;
      ++out.contact_steps;
      out.max_overlap = std::max(out.max_overlap, xi);
      out.max_force = std::max(out.max_force, sc.kn * xi);
    } else if (touched) {
      ++apart_after_touch;
    }
    sim.step();
  }
  out.separated = apart_after_touch >= 3;
  out.v_sep = sim.store().vy[0];
  return out;
}

// The discretization error of one impact depends on where the contact begins and ends
// between two force evaluations, and changes sign with it. To see the systematic error
// and its convergence, every check takes the worst case over a grid of such phases: the
// fractional part of t_c/dt (dt = t_c / (N + j/8), j = 0..7, N = round(omega_0 t_c /
// omega_dt)) and the entry phase (0, 1/4, 1/2, 3/4 of a step).
struct Worst {
  double e = 0, overlap = 0, force = 0, duration = 0, momentum = 0;  // duration in steps
};

Worst worst_impact(const SceneConfig& sc, bool wall, double r1, double r2, double v, double omega_dt,
                   double e_expected) {
  const double m1 = sc.mass_of(r1), m2 = sc.mass_of(r2);
  const double meff = wall ? m1 : m1 * m2 / (m1 + m2);
  const double omega0 = std::sqrt(sc.kn / meff);
  double zeta = 0.0;
  if (sc.effects.normal_damping)
    zeta = sc.damping_input == DampingInput::Restitution ? zeta_from_restitution(sc.restitution)
                                                         : sc.gamma_n / (2.0 * std::sqrt(meff * sc.kn));
  const double tc = kPi / (omega0 * std::sqrt(1.0 - zeta * zeta));
  const double n = std::round(tc * omega0 / omega_dt);
  Worst w;
  for (int j = 0; j < 8; ++j)
    for (double ph : {0.0, 0.25, 0.5, 0.75}) {
      const double dt = tc / (n + j / 8.0);
      const Impact im = wall ? wall_impact(sc, r1, v, dt, ph) : pair_impact(sc, r1, r2, v, dt, ph);
      EXPECT_TRUE(im.separated);
      w.e = std::max(w.e, std::fabs(im.v_sep / im.v_app - e_expected));
      w.overlap = std::max(w.overlap, std::fabs(im.max_overlap / (v / omega0) - 1.0));
      w.force = std::max(w.force, std::fabs(im.max_force / (v * std::sqrt(sc.kn * meff)) - 1.0));
      w.duration = std::max(w.duration, std::fabs(im.contact_steps * dt - tc) / dt);
      w.momentum = std::max(w.momentum, im.max_momentum_error);
    }
  return w;
}

// Undamped, frictionless head-on impact of two equal disks: e = 1, peak force
// v sqrt(kn m_eff), peak overlap v/omega_0, duration pi/omega_0, momentum to round-off.
TEST(ContactImpact, EqualDisksUndamped) {
  SceneConfig sc = bare_scene();
  const double r = 2e-6, v = 0.01;
  Worst w[2];
  int k = 0;
  for (double wdt : {0.08, 0.02}) {
    w[k] = worst_impact(sc, false, r, r, v, wdt, 1.0);
    // Leapfrog is symplectic but the contact force has a kink at xi = 0: entering and
    // leaving between two evaluations costs O((omega dt)^2) of energy (measured worst
    // 0.12 (omega dt)^2).
    EXPECT_LT(w[k].e, 0.2 * wdt * wdt) << "omega0 dt = " << wdt;
    // Peaks are sampled at force evaluations: the sampled maximum of a sine misses the
    // true one by up to 1 - cos(omega dt / 2) ~ (omega dt)^2/8, and leapfrog changes the
    // amplitude by O((omega dt)^2) too.
    EXPECT_LT(w[k].overlap, 0.3 * wdt * wdt);
    EXPECT_LT(w[k].force, 0.3 * wdt * wdt);
    // Duration: counted in whole steps (evaluations with xi > 0), so within 1.5 steps.
    EXPECT_LT(w[k].duration, 1.5);
    // Equal masses and exactly antisymmetric pair forces: each step adds +a dt and -a dt
    // to the two velocities, so only the rounding of those additions remains (~1e-16
    // per step, a few hundred steps).
    EXPECT_LT(w[k].momentum, 1e-14);
    ++k;
  }
  // Second order: the worst restitution error drops 16x from omega dt = 0.08 to 0.02.
  EXPECT_LT(w[1].e, 0.1 * w[0].e);
}

TEST(ContactImpact, DiskOnWallUndamped) {
  SceneConfig sc = bare_scene();
  const double r = 1.5e-6, v = 0.01;  // wall: m_eff = m
  Worst w[2];
  int k = 0;
  for (double wdt : {0.08, 0.02}) {
    w[k] = worst_impact(sc, true, r, r, v, wdt, 1.0);
    // Same reasons and budgets as for the pair.
    EXPECT_LT(w[k].e, 0.2 * wdt * wdt) << "omega0 dt = " << wdt;
    EXPECT_LT(w[k].overlap, 0.3 * wdt * wdt);
    EXPECT_LT(w[k].force, 0.3 * wdt * wdt);
    EXPECT_LT(w[k].duration, 1.5);
    ++k;
  }
  EXPECT_LT(w[1].e, 0.1 * w[0].e);
}

// Restitution mode: gamma_n = 2 zeta sqrt(m_eff kn) per pair, no force clamp, so the
// continuous model gives exactly e (the contact ends when the overlap returns to zero,
// at t = pi/omega_d). Unequal disks (1 and 2 um) exercise m_eff.
TEST(ContactRestitution, SweepConvergesToTarget) {
  const double r1 = 1e-6, r2 = 2e-6, v = 0.01;
  for (double e_target : {0.1, 0.3, 0.5, 0.7, 0.9}) {
    SceneConfig sc = bare_scene();
    sc.effects.normal_damping = true;
    sc.damping_input = DampingInput::Restitution;
    sc.restitution = e_target;
    double err[2];
    int k = 0;
    for (double wdt : {0.04, 0.01}) {
      const Worst w = worst_impact(sc, false, r1, r2, v, wdt, e_target);
      // The dashpot sees the half-step velocity v(t - dt/2), and near the end of the
      // contact it pulls for a whole step: first order in omega dt (measured worst
      // 0.06 .. 0.27 omega dt across the sweep).
      EXPECT_LT(w.e, 0.35 * wdt) << "e = " << e_target << ", omega0 dt = " << wdt;
      // Contact time pi/omega_d counted in whole steps; the first-order lag of the
      // dashpot shifts the end by a fraction of a step: within two steps.
      EXPECT_LT(w.duration, 2.0) << "e = " << e_target;
      // Momentum: unequal masses, so the two velocity updates round differently, still
      // at the 1e-16-per-step level.
      EXPECT_LT(w.momentum, 1e-14);
      err[k++] = w.e;
    }
    // Convergence: first order, so the worst error at dt/4 is about 4x smaller.
    EXPECT_LT(err[1], 0.35 * err[0]) << "e = " << e_target << ": " << err[0] << " -> " << err[1];
  }
}

TEST(ContactRestitution, DiskOnWallRestitutionMode) {
  const double r = 2e-6, v = 0.01;  // wall: m_eff = m
  for (double e_target : {0.3, 0.7}) {
    SceneConfig sc = bare_scene();
    sc.effects.normal_damping = true;
    sc.damping_input = DampingInput::Restitution;
    sc.restitution = e_target;
    double err[2];
    int k = 0;
    for (double wdt : {0.04, 0.01}) {
      const Worst w = worst_impact(sc, true, r, r, v, wdt, e_target);
      EXPECT_LT(w.e, 0.35 * wdt) << "e = " << e_target;  // first order, as for pairs
      EXPECT_LT(w.duration, 2.0);
      err[k++] = w.e;
    }
    EXPECT_LT(err[1], 0.35 * err[0]);
  }
}

// Gamma mode: a fixed gamma_n; the expected restitution follows from the pair's zeta.
TEST(ContactRestitution, GammaModeMatchesZetaFormula) {
  const double r1 = 2e-6, r2 = 3e-6, v = 0.01;
  SceneConfig sc = bare_scene();
  sc.effects.normal_damping = true;
  sc.damping_input = DampingInput::Gamma;
  const double m1 = sc.mass_of(r1), m2 = sc.mass_of(r2), meff = m1 * m2 / (m1 + m2);
  for (double zeta_set : {0.05, 0.3}) {
    sc.gamma_n = 2.0 * zeta_set * std::sqrt(meff * sc.kn);
    const double e_expected = restitution_from_zeta(sc.gamma_n / (2.0 * std::sqrt(meff * sc.kn)));
    double err[2];
    int k = 0;
    for (double wdt : {0.04, 0.01}) {
      const Worst w = worst_impact(sc, false, r1, r2, v, wdt, e_expected);
      EXPECT_LT(w.e, 0.35 * wdt) << "zeta = " << zeta_set;  // first order, as above
      EXPECT_LT(w.duration, 2.0);                           // t_c = pi/omega_d, whole steps
      err[k++] = w.e;
    }
    EXPECT_LT(err[1], 0.35 * err[0]) << "zeta = " << zeta_set;
  }
  // The paper's gamma_n = 15 kg/s on two 2 um disks (m_eff = 8 kg): zeta = 8.4e-6,
  // e = 0.99997 (SPEC 7: negligible); the simulated impact agrees within a
  // near-undamped budget.
  sc.gamma_n = 15.0;
  const double mm = sc.mass_of(2e-6) / 2;
  const double e_paper = restitution_from_zeta(15.0 / (2 * std::sqrt(mm * sc.kn)));
  EXPECT_NEAR(e_paper, 0.99997, 1e-5);
  const Worst w = worst_impact(sc, false, 2e-6, 2e-6, v, 0.04, e_paper);
  // Undamped-like second-order budget; the dashpot lag scales with zeta (~1e-7 here).
  EXPECT_LT(w.e, 0.2 * 0.04 * 0.04 + 1e-6);
  EXPECT_LT(w.duration, 1.5);
  // restitution_from_zeta and zeta_from_restitution are inverse (no-clamp formula).
  EXPECT_NEAR(restitution_from_zeta(zeta_from_restitution(0.37)), 0.37, 1e-14);
}

// ---------------------------------------------------------------------------------
// Pair law table (case 5)
// ---------------------------------------------------------------------------------

// Independent evaluation of SPEC 4 (written from the formula, not from the engine).
double lj_phi(double eps, double rsum, double d) {
  const double sigma = rsum / std::pow(2.0, 1.0 / 6.0);
  const double q = sigma / d;
  return 4.0 * eps * (std::pow(q, 12) - std::pow(q, 6));
}
double lj_force(double eps, double rsum, double d) {  // along n, positive towards j
  const double sigma = rsum / std::pow(2.0, 1.0 / 6.0);
  const double q = sigma / d;
  return 24.0 * eps / sigma * (std::pow(q, 7) - 2.0 * std::pow(q, 13));
}

struct LawTable {
  double rsum, eps, fpeak;
  std::vector<double> d;
};

LawTable law_table() {
  LawTable t;
  const double ri = 1e-6, rj = 3e-6;
  t.rsum = ri + rj;
  t.eps = 10e-6;
  for (int k = 0; k <= 2400; ++k) t.d.push_back(t.rsum * (0.9 + k * (3.3 - 0.9) / 2400.0));
  t.fpeak = 0;
  for (double d : t.d)
    if (d > t.rsum && d < 3 * t.rsum) t.fpeak = std::max(t.fpeak, std::fabs(lj_force(t.eps, t.rsum, d)));
  return t;
}

TEST(ContactPairLaw, AttractionTable) {
  const LawTable t = law_table();
  const double eps = t.eps, rsum = t.rsum;
  for (double d : t.d) {
    const auto law = kernels::attraction_law(eps, rsum, d);
    if (d <= rsum || d >= 3.0 * rsum) {
      // Outside (R_i + R_j, 3 (R_i + R_j)) the attraction does not act at all.
      EXPECT_EQ(law.force, 0.0) << "d/rsum = " << d / rsum;
      EXPECT_EQ(law.phi, 0.0) << "d/rsum = " << d / rsum;
      continue;
    }
    // Matches the formula of SPEC 4 (pow-based, another operation order): a few ulps of
    // the terms, measured against the peak force because (sigma/d)^7 - 2 (sigma/d)^13
    // cancels near contact.
    EXPECT_NEAR(law.force, lj_force(eps, rsum, d), 1e-13 * t.fpeak) << "d/rsum = " << d / rsum;
    EXPECT_NEAR(law.phi, lj_phi(eps, rsum, d), 1e-13 * eps);
    // Attractive (towards j) everywhere in range; potential never below its minimum -eps.
    EXPECT_GT(law.force, 0.0);
    EXPECT_GE(law.phi, -eps * (1 + 1e-14));
    EXPECT_LT(law.phi, 0.0);
    // F = dPhi/dd by central differences, h = 1e-5 (R_i + R_j): truncation h^2 Phi'''/6 ~
    // 1e-9 of the peak, cancellation eps_mach Phi / h ~ 1e-11; 1e-7 of the peak is safe.
    const double h = 1e-5 * rsum;
    if (d - h > rsum && d + h < 3.0 * rsum) {
      const double dphi = (kernels::attraction_law(eps, rsum, d + h).phi - kernels::attraction_law(eps, rsum, d - h).phi) / (2 * h);
      EXPECT_NEAR(law.force, dphi, 1e-7 * t.fpeak) << "d/rsum = " << d / rsum;
    }
  }
  // Exactly zero at contact, and the minimum -eps is reached as d -> R_i + R_j from above
  // (Phi is quadratic there: an offset of 1e-9 rsum changes it by ~1e-16 eps).
  EXPECT_EQ(kernels::attraction_law(eps, rsum, rsum).force, 0.0);
  const auto near = kernels::attraction_law(eps, rsum, rsum * (1 + 1e-9));
  EXPECT_NEAR(near.phi, -eps, 1e-12 * eps);
  EXPECT_LT(std::fabs(near.force), 1e-6 * t.fpeak);  // F ~ 72 eps/rsum^2 * 1e-9 rsum
  // Peak attraction where (sigma/d)^6 = 7/26 (d = 1.244 rsum): F* = 24 eps x (1 - 2x) / d*
  // with x = 7/26; it is a maximum, and the table (spacing 1e-3 rsum) never exceeds it.
  const double x6 = 7.0 / 26.0;
  const double dstar = rsum / std::pow(2.0, 1.0 / 6.0) / std::pow(x6, 1.0 / 6.0);
  const double fstar = kernels::attraction_law(eps, rsum, dstar).force;
  EXPECT_NEAR(fstar, 24.0 * eps * x6 * (1 - 2 * x6) / dstar, 1e-13 * fstar);
  EXPECT_GE(fstar, kernels::attraction_law(eps, rsum, dstar * (1 + 1e-4)).force);
  EXPECT_GE(fstar, kernels::attraction_law(eps, rsum, dstar * (1 - 1e-4)).force);
  EXPECT_LE(t.fpeak, fstar * (1 + 1e-14));
  EXPECT_GT(t.fpeak, fstar * (1 - 1e-5));  // quadratic sampling error (1e-3)^2 scale
  // eps = 0 is off.
  EXPECT_EQ(kernels::attraction_law(0.0, rsum, 1.5 * rsum).force, 0.0);
}

TEST(ContactPairLaw, KernelMatchesLawAndContact) {
  const LawTable t = law_table();
  SceneConfig sc = bare_scene();
  sc.epsilon_min = -t.eps;
  sc.effects.attraction = true;
  const kernels::LawParams p = law_params(sc);
  using E = kernels::PairEffects<kernels::Damping::None, false, false, true>;
  const double ang = 0.7;  // oblique: the force must come out along n
  const double cx = std::cos(ang), cy = std::sin(ang);
  for (double d : t.d) {
    double delta = 0.0;
    const auto f = kernels::pair_force<E, double>(p, d * cx, d * cy, 0.0, 0.0, t.rsum, 0.0, 0.0, delta);
    const double fn = f.fx * cx + f.fy * cy;        // along n (towards j)
    const double fperp = -f.fx * cy + f.fy * cx;    // must vanish
    if (d >= 3.0 * t.rsum) {
      EXPECT_EQ(f.fx, 0.0) << "beyond the cutoff, d/rsum = " << d / t.rsum;
      EXPECT_EQ(f.fy, 0.0);
    } else if (d < t.rsum) {
      // In contact the contact law alone acts: repulsion kn xi along -n. The normal is
      // rebuilt from rounded components (dx = d cos a, ...): a few ulps of the projection.
      const double xi = t.rsum - d;
      EXPECT_NEAR(fn, -sc.kn * xi, 1e-13 * sc.kn * xi);
    } else if (d > t.rsum) {
      // Same law as attraction_law; the kernel forms (sigma/d)^6 from d^2 without pow,
      // so they agree to round-off, measured against the peak force (cancellation near
      // contact makes the local relative difference meaningless there).
      EXPECT_NEAR(fn, kernels::attraction_law(t.eps, t.rsum, d).force, 1e-14 * t.fpeak) << "d/rsum = " << d / t.rsum;
    }
    EXPECT_NEAR(fperp, 0.0, 1e-15 * std::max(t.fpeak, sc.kn * std::fabs(t.rsum - d)));
    EXPECT_EQ(f.ft, 0.0);
  }
  // At exactly d = R_i + R_j the contact force is zero and the attraction is zero up to
  // round-off: the kernel forms (sigma/d)^6 = (2^(-1/3))^3 = 1/2 in floating point, so
  // 1 - 2 (sigma/d)^6 is a few ulps, i.e. ~1e-15 of the peak force.
  double delta = 0.0;
  const auto f0 = kernels::pair_force<E, double>(p, t.rsum, 0.0, 0.0, 0.0, t.rsum, 0.0, 0.0, delta);
  EXPECT_LT(std::fabs(f0.fx), 1e-14 * t.fpeak);
  EXPECT_EQ(f0.fy, 0.0);
}

TEST(ContactPairLaw, ShiftedForceVariant) {
  const LawTable t = law_table();
  const double eps = t.eps, rsum = t.rsum, rc = 3.0 * rsum;
  for (double d : t.d) {
    if (!(d > rsum && d < rc)) continue;
    const auto s = kernels::attraction_law(eps, rsum, d, 3.0, true);
    // Shifted force: F_sf = F - F(rc), Phi_sf = Phi - Phi(rc) - (d - rc) F(rc).
    const double fc = lj_force(eps, rsum, rc), pc = lj_phi(eps, rsum, rc);
    EXPECT_NEAR(s.force, lj_force(eps, rsum, d) - fc, 1e-13 * t.fpeak);
    EXPECT_NEAR(s.phi, lj_phi(eps, rsum, d) - pc - (d - rc) * fc, 1e-13 * eps);
    const double h = 1e-5 * rsum;  // same finite-difference budget as the plain law
    if (d - h > rsum && d + h < rc) {
      const double dphi = (kernels::attraction_law(eps, rsum, d + h, 3.0, true).phi -
                           kernels::attraction_law(eps, rsum, d - h, 3.0, true).phi) / (2 * h);
      EXPECT_NEAR(s.force, dphi, 1e-7 * t.fpeak);
    }
  }
  // Both go to zero continuously at the cutoff: linearly (F) and quadratically (Phi) in
  // the distance to rc; at rc (1 - 1e-9) they are ~1e-9 of the peak or less.
  const auto at = kernels::attraction_law(eps, rsum, rc * (1 - 1e-9), 3.0, true);
  EXPECT_LT(std::fabs(at.force), 1e-9 * t.fpeak);
  EXPECT_LT(std::fabs(at.phi), 1e-12 * eps);
  // Just above contact the shifted force is F(R_i + R_j) - F(rc) = -F(rc): the shift
  // makes the force jump by F(rc) (~0.2 % of the peak) where the contact law takes over
  // (zero force at xi = 0). A property of the variant, not of the plain law.
  const double fc = lj_force(eps, rsum, rc);
  EXPECT_NEAR(kernels::attraction_law(eps, rsum, rsum * (1 + 1e-12), 3.0, true).force, -fc, 1e-9 * t.fpeak);
  EXPECT_GT(fc, 1e-3 * t.fpeak);
  // The kernel's shifted variant (law_params with shifted_force) equals attraction_law.
  SceneConfig sc = bare_scene();
  sc.epsilon_min = -eps;
  sc.effects.attraction = true;
  sc.shifted_force = true;
  const kernels::LawParams p = law_params(sc);
  using E = kernels::PairEffects<kernels::Damping::None, false, false, true>;
  for (double d : t.d) {
    if (!(d > rsum)) continue;
    double delta = 0.0;
    const auto f = kernels::pair_force<E, double>(p, d, 0.0, 0.0, 0.0, rsum, 0.0, 0.0, delta);
    if (d >= rc) EXPECT_EQ(f.fx, 0.0);
    else EXPECT_NEAR(f.fx, kernels::attraction_law(eps, rsum, d, 3.0, true).force, 1e-14 * t.fpeak) << d / rsum;
  }
}

// ---------------------------------------------------------------------------------
// Newton's third law, scalar vs SIMD (case 6)
// ---------------------------------------------------------------------------------

using FullEffects = kernels::PairEffects<kernels::Damping::Restitution, true, true, true>;

// A disk of radius in [1.5, 2.3] um with a random velocity (components within
// +-0.01 m/s) and spin (within +-2000 rad/s), drawn from rng in a fixed order: radius,
// then whatever `place` draws for the position, then v and omega.
template <class Place>
ParticleInit random_disk(std::mt19937_64& rng, Place&& place) {
  std::uniform_real_distribution<double> U(0.0, 1.0);
  auto u = [&] { return U(rng); };
  ParticleInit p;
  p.r = 1.5e-6 + 0.8e-6 * u();
  place(p, u);
  p.vx = 0.02 * (u() - 0.5);
  p.vy = 0.02 * (u() - 0.5);
  p.omega = 4e3 * (u() - 0.5);
  return p;
}

// Polydisperse disks (R in [1.5, 2.3] um) on a jittered square lattice of spacing 3.7 um,
// below most radius sums: many overlapping pairs (overlap < 1.2 um < R_min, so the
// engine's guard accepts them), and every pair within the attraction range listed.
SceneConfig newton_scene() {
  SceneConfig sc = bare_scene();
  sc.width = 60e-6;
  sc.height = 60e-6;
  sc.walls = {true, true, true, true};
  sc.effects = EffectSwitches{};  // everything on
  sc.damping_input = DampingInput::Restitution;
  sc.restitution = 0.5;
  sc.epsilon_min = -10e-6;
  sc.gamma_b = 5.0;
  sc.dt = 1e-7;
  std::mt19937_64 rng(12345);
  std::vector<ParticleInit> ps;
  for (int iy = 0; iy < 12; ++iy)
    for (int ix = 0; ix < 12; ++ix)
      ps.push_back(random_disk(rng, [&](ParticleInit& p, auto u) {
        p.x = 8e-6 + 3.7e-6 * ix + 0.3e-6 * (u() - 0.5);
        p.y = 8e-6 + 3.7e-6 * iy + 0.3e-6 * (u() - 0.5);
      }));
  set_particles(sc, ps);
  return sc;
}

TEST(ContactNewton, ThirdLawScalarAndSimd) {
  const SceneConfig sc = newton_scene();
  Simulation sim(sc, sc.explicit_particles, one_thread());
  sim.run_steps(40);  // builds tangential history (sticking and sliding contacts)
  const auto key = sim.pair_key();
  ASSERT_EQ(key.damping, kernels::Damping::Restitution);
  ASSERT_TRUE(key.friction && key.rotation && key.attraction);
  const kernels::LawParams p = law_params(sc);
  const ParticleStore& s0 = sim.store();
  const NeighborList& l0 = sim.neighbors();
  const std::size_t n = s0.n;

  // (1) Tangential elongations of (a, b) and (b, a) are bit-identical.
  std::map<std::pair<std::int64_t, std::int64_t>, double> hist;
  for (const auto& h : sim.pair_history()) hist[{h.a, h.b}] = h.delta;
  ASSERT_GT(hist.size(), 100u) << "the configuration should have many contacts";
  for (const auto& [ab, delta] : hist) {
    const auto it = hist.find({ab.second, ab.first});
    ASSERT_NE(it, hist.end()) << "history of " << ab.first << "-" << ab.second << " has no mirror";
    EXPECT_TRUE(same_bits(delta, it->second)) << ab.first << "-" << ab.second;
  }

  // (2) Direct evaluation of every listed pair (i, j) and its mirror (j, i): the force on
  // j is bit-exactly minus the force on i, the tangential component (torque sign) and the
  // advanced elongation are bit-identical.
  std::vector<double> scale(n, 0.0);  // sum of |pair force components| per particle
  int contacts = 0, attracting = 0;
  for (std::size_t i = 0; i < n; ++i) {
    for (auto k = static_cast<std::size_t>(l0.start[i]); k < static_cast<std::size_t>(l0.start[i] + l0.count[i]); ++k) {
      const std::size_t j = l0.partner(k);
      std::size_t kk = 0;
      bool found = false;
      for (auto q = static_cast<std::size_t>(l0.start[j]); q < static_cast<std::size_t>(l0.start[j] + l0.count[j]); ++q)
        if (l0.partner(q) == i) {
          kk = q;
          found = true;
        }
      ASSERT_TRUE(found) << "the full list must hold both (i, j) and (j, i)";
      auto eval = [&](std::size_t a, std::size_t b, double delta) {
        const double wsum = s0.r[a] * s0.omega[a] + s0.r[b] * s0.omega[b];
        const double meff = s0.m[a] * s0.m[b] / (s0.m[a] + s0.m[b]);
        const auto f = kernels::pair_force<FullEffects, double>(p, s0.x[b] - s0.x[a], s0.y[b] - s0.y[a], s0.vx[a] - s0.vx[b],
                                                                s0.vy[a] - s0.vy[b], s0.r[a] + s0.r[b], wsum, meff, delta);
        return std::pair{f, delta};
      };
      const auto [fij, dij] = eval(i, j, l0.entry_delta(k));
      const auto [fji, dji] = eval(j, i, l0.entry_delta(kk));
      // == is bit-exact for non-zero values; a zero force (listed pair in the skin,
      // beyond the cutoff) may come out as +0 on one side and -0 on the other.
      EXPECT_EQ(fji.fx, -fij.fx) << "pair " << s0.id[i] << "-" << s0.id[j];
      EXPECT_EQ(fji.fy, -fij.fy) << "pair " << s0.id[i] << "-" << s0.id[j];
      EXPECT_EQ(fji.ft, fij.ft);
      EXPECT_TRUE(same_bits(dji, dij));
      scale[i] += std::fabs(fij.fx) + std::fabs(fij.fy);
      const double dd = std::hypot(s0.x[j] - s0.x[i], s0.y[j] - s0.y[i]);
      if (dd < s0.r[i] + s0.r[j]) ++contacts;
      else if (fij.fx != 0.0 || fij.fy != 0.0) ++attracting;
    }
  }
  EXPECT_GT(contacts, 200);    // the test must cover contacts ...
  EXPECT_GT(attracting, 200);  // ... and pure attraction
  // ... and both parts of a split list: pairs that may touch, and the far ones, which
  // kernels::far_pair_kernel evaluates.
  ASSERT_TRUE(l0.split());
  EXPECT_GT(l0.pairs(), 200u);
  EXPECT_GT(l0.far_pairs(), 200u);

  // (3) Kernel paths on copies of the same state and history: the scalar reference and
  // the SIMD kernel, each followed by the per-particle sums in partner-id order.
  auto run_kernel = [&](bool scalar) {
    ParticleStore s = s0;
    NeighborList l = l0;
    kernels::evaluate_pair_forces(s, l, p, key, scalar);
    return std::pair{std::move(s), std::move(l)};
  };
  const auto [ss, ls] = run_kernel(true);   // scalar reference
  const auto [sv, lv] = run_kernel(false);  // SIMD

  // SIMD = scalar, bit for bit (same IEEE operations per lane, same summation order).
  for (std::size_t i = 0; i < n; ++i) {
    EXPECT_TRUE(same_bits(ss.fx[i], sv.fx[i]) && same_bits(ss.fy[i], sv.fy[i]) && same_bits(ss.tq[i], sv.tq[i]))
        << "slot " << i;
  }
  ASSERT_EQ(ls.delta.size(), lv.delta.size());
  ASSERT_EQ(ls.pres.size(), lv.pres.size());
  for (std::size_t q = 0; q < ls.delta.size(); ++q) {
    EXPECT_TRUE(same_bits(ls.delta[q], lv.delta[q])) << "pair " << q;
    EXPECT_TRUE(same_bits(ls.pfx(q), lv.pfx(q)) && same_bits(ls.pfy(q), lv.pfy(q)) && same_bits(ls.pft(q), lv.pft(q)))
        << "pair " << q;
  }

  // Sum of all internal forces ~ 0. Every pair term cancels exactly against its mirror,
  // so only the rounding of the sums remains: per particle at most (entries) u * scale_i
  // (recursive summation bound), plus n u sum |f_i| for the total.
  for (const auto* st : {&ss, &sv}) {
    double sx = 0, sy = 0, ax = 0, ay = 0, bound = 0;
    for (std::size_t i = 0; i < n; ++i) {
      sx += st->fx[i];
      sy += st->fy[i];
      ax += std::fabs(st->fx[i]);
      ay += std::fabs(st->fy[i]);
      bound += static_cast<double>(l0.start[i + 1] - l0.start[i]) * kU * scale[i];
    }
    EXPECT_LE(std::fabs(sx), bound + n * kU * ax);
    EXPECT_LE(std::fabs(sy), bound + n * kU * ay);
    EXPECT_GT(ax, 0.0);
  }
}

// The SIMD kernel skips the contact law for a batch whose 8 pairs are all apart, and
// must still write the law's results and reset the elongations. Contacts only, those are
// signed zeros (their signs follow dx and dy); with the attraction, its force alone. A
// dense half (contacts) and a sparse half (disks 6 um apart, listed through a 3 um skin,
// never touching) give both kinds of batches; the sparse disks move in all directions,
// so every sign pattern of (dx, dy) occurs.
TEST(ContactNewton, ApartBatchesGiveTheLawsSignedZeros) {
  for (const bool attraction : {false, true})
  for (const bool friction : {true, false}) {
    SceneConfig sc = newton_scene();
    sc.effects.attraction = attraction;
    if (!attraction) sc.epsilon_min = 0.0;
    sc.effects.friction = friction;
    sc.effects.normal_damping = friction;  // one set with everything, one with nothing
    sc.skin = 3e-6;
    std::mt19937_64 rng(99);
    std::vector<ParticleInit> ps;
    for (int iy = 0; iy < 12; ++iy)
      for (int ix = 0; ix < 16; ++ix)
        ps.push_back(random_disk(rng, [&](ParticleInit& p, auto) {
          const double pitch = ix < 8 ? 3.7e-6 : 6.0e-6;
          p.x = ix < 8 ? 4e-6 + pitch * ix : 4e-6 + 3.7e-6 * 8 + pitch * (ix - 8);
          p.y = 4e-6 + pitch * iy;
        }));
    sc.width = 90e-6;
    sc.height = 80e-6;
    set_particles(sc, ps);
    Simulation sim(sc, sc.explicit_particles, one_thread());
    sim.run_steps(20);
    const auto key = sim.pair_key();
    ASSERT_EQ(key.attraction, attraction);
    ASSERT_EQ(key.friction, friction);
    const kernels::LawParams p = law_params(sc);
    auto run_kernel = [&](bool scalar) {
      ParticleStore st = sim.store();
      NeighborList l = sim.neighbors();
      kernels::evaluate_pair_forces(st, l, p, key, scalar);
      return std::pair{std::move(st), std::move(l)};
    };
    const auto [ss, ls] = run_kernel(true);
    const auto [sv, lv] = run_kernel(false);
    const NeighborList& l0 = sim.neighbors();
    const ParticleStore& s0 = sim.store();
    int apart = 0, mixed = 0, negative_zero = 0, attracted = 0;
    for (std::size_t b = 0; b < l0.pair_batches(); ++b) {
      bool all_apart = true;
      for (std::size_t q = b * simd::W; q < (b + 1) * simd::W; ++q) {
        const auto i = static_cast<std::size_t>(l0.pi[q]), j = static_cast<std::size_t>(l0.pj[q]);
        if (q >= l0.pairs()) continue;
        all_apart &= std::hypot(s0.x[j] - s0.x[i], s0.y[j] - s0.y[i]) > 1.001 * (s0.r[i] + s0.r[j]);
      }
      (all_apart ? apart : mixed) += 1;
    }
    // Every real pair: with the attraction the far ones too (a split list's second part).
    std::vector<std::size_t> real;
    for (std::size_t q = 0; q < l0.pairs(); ++q) real.push_back(q);
    for (std::size_t q = l0.far_q0; q < l0.far_q0 + l0.far_pairs(); ++q) real.push_back(q);
    EXPECT_EQ(l0.split(), attraction);
    if (attraction) {
      EXPECT_GT(l0.far_pairs(), 100u);
    }
    for (const std::size_t q : real) {
      ASSERT_TRUE(same_bits(ls.pfx(q), lv.pfx(q)) && same_bits(ls.pfy(q), lv.pfy(q)) && same_bits(ls.pft(q), lv.pft(q)))
          << "pair " << q << (friction ? " (all contact effects)" : " (no damping, no friction)") << ": " << ls.pfx(q) << " " << lv.pfx(q) << " " << ls.pfy(q) << " " << lv.pfy(q) << " " << ls.pft(q) << " " << lv.pft(q);
      ASSERT_TRUE(same_bits(ls.delta[q], lv.delta[q])) << "pair " << q;
      negative_zero += std::signbit(lv.pfx(q)) && lv.pfx(q) == 0.0;
      attracted += lv.pfx(q) != 0.0 && std::hypot(s0.x[l0.pj[q]] - s0.x[l0.pi[q]], s0.y[l0.pj[q]] - s0.y[l0.pi[q]]) >
                                           s0.r[l0.pi[q]] + s0.r[l0.pj[q]];
    }
    for (std::size_t i = 0; i < ss.n; ++i)
      ASSERT_TRUE(same_bits(ss.fx[i], sv.fx[i]) && same_bits(ss.fy[i], sv.fy[i]) && same_bits(ss.tq[i], sv.tq[i])) << i;
    EXPECT_GT(apart, 10) << "batches of pairs all apart";
    EXPECT_GT(mixed, 10) << "batches with contacts";
    if (attraction) EXPECT_GT(attracted, 100) << "pairs apart that attract";
    else EXPECT_GT(negative_zero, 0) << "the -0 results must occur";
  }
}

// The finish pass advances blocks of 8 particles in AVX-512 lanes and the rest with the
// scalar loop (kernels/integrate.cpp); the blocks must give the loop's bits. 13 x 12
// disks (4 left over for the loop) whose outer rows and columns press into the four
// walls, the left column moving away from its wall (its elongations are reset once it
// has left), with every effect on: pair sums, wall contacts with friction, gravity,
// background friction, rotation. Both paths advance copies of the same state for 60
// steps, each with its own pair evaluation, and must agree on every array and record,
// the wall histories and the motion that drives the rebuild rule.
TEST(ContactFinish, SimdBlocksMatchScalarLoopBitForBit) {
  SceneConfig sc = newton_scene();
  sc.gravity = 9.81;
  std::mt19937_64 rng(777);
  std::uniform_real_distribution<double> U(0.0, 1.0);
  std::vector<ParticleInit> ps;
  const double pitch = 3.7e-6, edge = 1.7e-6;  // first row/column centres 1.7 um from the walls
  for (int iy = 0; iy < 12; ++iy)
    for (int ix = 0; ix < 13; ++ix) {
      ParticleInit p;
      p.r = 1.5e-6 + 0.8e-6 * U(rng);
      p.x = edge + pitch * ix;
      p.y = edge + pitch * iy;
      p.vx = ix == 0 ? 0.3 : 0.02 * (U(rng) - 0.5);
      p.vy = 0.02 * (U(rng) - 0.5);
      p.omega = 4e3 * (U(rng) - 0.5);
      ps.push_back(p);
    }
  sc.width = 2 * edge + 12 * pitch;
  sc.height = 2 * edge + 11 * pitch;
  set_particles(sc, ps);
  Simulation sim(sc, sc.explicit_particles, one_thread());
  sim.run_steps(5);  // wall and pair histories
  const auto fin = kernels::select_finish_kernel(sim.finish_key());
  const auto pair = kernels::select_pair_kernel(sim.pair_key());
  ASSERT_TRUE(sim.finish_key().friction && sim.finish_key().rotation && sim.finish_key().gravity &&
              sim.finish_key().background);
  struct Copy {
    ParticleStore s;
    NeighborList l;
    std::atomic<bool> over{false};
    kernels::StepParams p = {};
  };
  Copy a{sim.store(), sim.neighbors()}, b{sim.store(), sim.neighbors()};
  for (Copy* c : {&a, &b}) {
    c->p = sim.step_params();
    c->p.pairs = &c->l;
    c->p.wall_overlap_flag = &c->over;
    c->p.dt_kick = sc.dt;
  }
  a.p.scalar = true;
  const std::size_t n = a.s.n;
  ASSERT_EQ(n % 8, 4u);
  auto same = [](const auto& u, const auto& v) {
    return u.size() == v.size() && std::memcmp(u.data(), v.data(), u.size() * sizeof(u[0])) == 0;
  };
  int near = 0, reset = 0;
  for (int step = 0; step < 60; ++step) {
    for (std::size_t i = 0; i < n; ++i) {
      const ParticleStore& s = a.s;
      const bool at_wall = s.x[i] < s.r[i] || s.x[i] > sc.width - s.r[i] || s.y[i] < s.r[i] || s.y[i] > sc.height - s.r[i];
      near += at_wall;
      reset += !at_wall && s.wall_any[i] != 0;
    }
    for (Copy* c : {&a, &b}) {  // the near part with the full kernel, the far part (split lists) with its own
      pair(c->s, c->l, c->p.law, 0, c->l.near_batches());
      kernels::far_pair_kernel(c->s, c->l, c->p.law, c->l.near_batches(), c->l.pair_batches());
    }
    const kernels::Motion ma = fin(a.s, a.p, 0, n), mb = fin(b.s, b.p, 0, n);
    ASSERT_TRUE(same(a.s.x, b.s.x) && same(a.s.y, b.s.y)) << "step " << step;
    ASSERT_TRUE(same(a.s.vx, b.s.vx) && same(a.s.vy, b.s.vy)) << "step " << step;
    ASSERT_TRUE(same(a.s.omega, b.s.omega) && same(a.s.theta, b.s.theta)) << "step " << step;
    ASSERT_TRUE(same(a.s.rec, b.s.rec)) << "step " << step;
    for (int w = 0; w < 4; ++w) ASSERT_TRUE(same(a.s.wall_delta[w], b.s.wall_delta[w])) << "step " << step << " wall " << w;
    ASSERT_TRUE(same(a.l.delta, b.l.delta)) << "step " << step;
    EXPECT_TRUE(same_bits(ma.max_d2, mb.max_d2) && same_bits(ma.second_d2, mb.second_d2)) << "step " << step;
    EXPECT_TRUE(same_bits(ma.dx_min, mb.dx_min) && same_bits(ma.dx_max, mb.dx_max)) << "step " << step;
    EXPECT_TRUE(same_bits(ma.dy_min, mb.dy_min) && same_bits(ma.dy_max, mb.dy_max)) << "step " << step;
    EXPECT_EQ(ma.bad, mb.bad);
    EXPECT_EQ(a.over.load(), b.over.load());
  }
  // The test covers what it claims: contacts at the walls, and elongations reset for
  // disks that left them.
  EXPECT_GT(near, 60 * 15);
  EXPECT_GT(reset, 0);
  double wall_hist = 0.0;
  for (int w = 0; w < 4; ++w)
    for (double d : a.s.wall_delta[w]) wall_hist += std::fabs(d);
  EXPECT_GT(wall_hist, 0.0);
}

// A split list's far pairs have two-double results (NeighborList::res_of): the finish
// pass is instantiated per layout (FinishKey::split) and refuses a list of the other one,
// and the full pair kernel refuses the far part, whose results it would overwrite.
TEST(ContactFinish, RefusesAPairListOfTheOtherLayout) {
  for (const bool attraction : {true, false}) {
    SceneConfig sc = newton_scene();
    sc.effects.attraction = attraction;
    if (!attraction) sc.epsilon_min = 0.0;
    Simulation sim(sc, sc.explicit_particles, one_thread());
    sim.run_steps(3);
    ASSERT_EQ(sim.neighbors().split(), attraction);
    ASSERT_EQ(sim.finish_key().split, attraction);
    ParticleStore s = sim.store();
    NeighborList l = sim.neighbors();
    kernels::StepParams p = sim.step_params();
    p.pairs = &l;
    kernels::FinishKey wrong = sim.finish_key();
    wrong.split = !attraction;
    EXPECT_THROW(kernels::select_finish_kernel(wrong)(s, p, 0, s.n), std::logic_error) << "attraction " << attraction;
    EXPECT_NO_THROW(kernels::select_finish_kernel(sim.finish_key())(s, p, 0, s.n));
    const auto pair = kernels::select_pair_kernel(sim.pair_key());
    if (attraction) {
      EXPECT_GT(l.far_pairs(), 0u);
      EXPECT_EQ(l.pres.size(), 3 * l.far_q0 + 2 * (l.pair_batches() * simd::W - l.far_q0) + 5);
      EXPECT_THROW(pair(s, l, p.law, 0, l.pair_batches()), std::logic_error);
    } else {
      EXPECT_EQ(l.pres.size(), 3 * l.pair_batches() * simd::W + 5);
      EXPECT_NO_THROW(pair(s, l, p.law, 0, l.pair_batches()));
    }
  }
}

// The finish pass sums aligned blocks of 8 particles in lanes (kernels::sum_pairs_lanes,
// the rebuild's lane tables): each lane must add its entries in its own list's order and
// give the one-particle loop's bits, whatever the counts in its block (the shorter lanes
// add -0.0 pads) and the sides of its entries (pj-side fx and fy negated), on both owner
// rules, with the attraction's long lists and with contacts only.
TEST(ContactFinish, LaneSumsMatchTheOneParticleSumBitForBit) {
#if defined(__AVX512F__) && defined(__AVX512VL__)
  for (const bool attraction : {true, false})
    for (const auto owner : {PairOwner::Id, PairOwner::Slot}) {
      SceneConfig sc = newton_scene();
      sc.effects.attraction = attraction;
      if (!attraction) sc.epsilon_min = 0.0;
      EngineOptions o = one_thread();
      o.pair_owner = owner;
      Simulation sim(sc, sc.explicit_particles, o);
      sim.run_steps(40);
      const NeighborList& l = sim.neighbors();
      ASSERT_EQ(l.by_slot, owner == PairOwner::Slot);
      const kernels::PairSumView view(l);
      const std::size_t n = sim.store().n;
      ASSERT_EQ(view.lane_blocks, n / 8) << "the lane tables must be current after a run";
      int padded = 0, flipped = 0, entries = 0;
      for (std::size_t b = 0; b < view.lane_blocks; ++b) {
        alignas(64) double fx[8], fy[8], ft[8];
        kernels::sum_pairs_lanes(view, b, fx, fy, ft);
        std::int32_t kmax = 0;
        for (std::size_t q = 0; q < 8; ++q) kmax = std::max(kmax, l.count[8 * b + q]);
        for (std::size_t q = 0; q < 8; ++q) {
          const std::size_t i = 8 * b + q;
          const auto ref = kernels::sum_pairs_of_scalar(view, i);
          ASSERT_TRUE(same_bits(fx[q], ref.fx) && same_bits(fy[q], ref.fy) && same_bits(ft[q], ref.ft))
              << (attraction ? "attraction, " : "contacts, ") << (l.by_slot ? "by slot" : "by id") << ", slot " << i
              << ": " << fx[q] << " " << ref.fx << " " << fy[q] << " " << ref.fy << " " << ft[q] << " " << ref.ft;
          padded += l.count[i] < kmax;
          entries += l.count[i];
          for (std::int32_t e = 0; e < l.count[i]; ++e) flipped += l.inc[static_cast<std::size_t>(l.start[i] + e)] & 1;
        }
      }
      EXPECT_GT(padded, 20) << "lanes shorter than their block's longest";
      EXPECT_GT(flipped, 100) << "pj-side entries";
      EXPECT_GT(entries, 400);
    }
#else
  GTEST_SKIP() << "the lane sums are an AVX-512 (F and VL) path";
#endif
}

// The engine's own step keeps the mirror histories identical over a longer run (with
// rebuilds and re-sorts), with and without --deterministic.
TEST(ContactNewton, MirrorHistoryAfterRun) {
  SceneConfig sc = newton_scene();
  sc.effects.background_friction = false;
  for (bool det : {false, true}) {
    EngineOptions o = one_thread();
    o.deterministic = det;
    Simulation sim(sc, sc.explicit_particles, o);
    sim.request_rebuild(true);
    sim.run_steps(150);
    std::map<std::pair<std::int64_t, std::int64_t>, double> hist;
    for (const auto& h : sim.pair_history()) hist[{h.a, h.b}] = h.delta;
    ASSERT_GT(hist.size(), 100u);
    for (const auto& [ab, delta] : hist) {
      const auto it = hist.find({ab.second, ab.first});
      ASSERT_NE(it, hist.end());
      EXPECT_TRUE(same_bits(delta, it->second));
    }
    // Total x momentum: no wall contacts (lattice well inside the box), background
    // friction off, gravity acts on y only, so it is conserved up to the rounding of the
    // velocity updates although the internal forces reach 1e5 N.
    const auto s = sim.id_ordered();
    double px = 0, scale = 0;
    for (std::size_t i = 0; i < s.x.size(); ++i) {
      px += s.m[i] * s.vx[i];
      scale += s.m[i] * std::fabs(s.vx[i]);
    }
    double px0 = 0;
    for (const auto& q : sc.explicit_particles) px0 += sc.mass_of(q.r) * q.vx;
    EXPECT_NEAR(px, px0, 1e-12 * scale);
  }
}

// ---------------------------------------------------------------------------------
// Friction on the floor
// ---------------------------------------------------------------------------------

// A disk resting on the floor at its static overlap m g / kn, sliding with vx = v0.
struct FloorDisk {
  SceneConfig sc;
  double r, m, v0;
};

FloorDisk floor_disk(double v0, bool rotation, double mu_s, double mu_d, double kt, double dt) {
  FloorDisk f;
  f.sc = bare_scene();
  f.sc.walls = {false, false, true, false};
  f.sc.effects.gravity = true;
  f.sc.effects.friction = true;
  f.sc.effects.rotation = rotation;
  f.sc.mu_s = mu_s;
  f.sc.mu_d = mu_d;
  f.sc.kt = kt;
  f.sc.gamma_t = 2.0;
  f.sc.dt = dt;
  f.sc.width = 3e-4;  // slides < 70 um; left/right walls are off anyway
  f.r = 2e-6;
  f.m = f.sc.mass_of(f.r);
  f.v0 = v0;
  const double y = f.r - f.m * f.sc.gravity / f.sc.kn;  // static equilibrium on the floor
  set_particles(f.sc, {ParticleInit{5e-5, y, f.r, v0, 0.0, 0.0, 0.0}});
  return f;
}

TEST(ContactFriction, SlidingDeceleratesAtMuDG) {
  // mu_s = 0.5, mu_d = 0.3, kt = 5e9 N/m, dt = 2 us. After a reset to the sliding force the
  // spring reloads by kt v dt per step; sliding is continuous (no stick-slip sawtooth)
  // while kt v dt > (mu_s - mu_d) m g, i.e. v > 3.1 mm/s here.
  FloorDisk f = floor_disk(0.02, false, 0.5, 0.3, 5e9, 2e-6);
  const double g = f.sc.gravity, dt = f.sc.dt;
  const double v_min = (f.sc.mu_s - f.sc.mu_d) * f.m * g / (f.sc.kt * dt);
  Simulation sim(f.sc, f.sc.explicit_particles, one_thread());
  sim.run_steps(100);
  const double v1 = sim.store().vx[0];
  sim.run_steps(1900);
  const double v2 = sim.store().vx[0];
  ASSERT_GT(v2, 1.5 * v_min);
  const double decel = (v1 - v2) / (1900 * dt);
  // The friction force is mu_d kn xi with xi = m g / kn up to the rounding of the
  // initial position (relative 1e-12): the deceleration is mu_d g to ~1e-12; the sums
  // of 1900 increments add ~1e-13.
  EXPECT_NEAR(decel / (f.sc.mu_d * g), 1.0, 1e-9);
  // No spin without rotation.
  EXPECT_EQ(sim.store().omega[0], 0.0);
  // The disk eventually stops (static friction holds it): after v0/(mu_d g) plus margin.
  sim.run_steps(static_cast<std::int64_t>(1.3 * f.v0 / (f.sc.mu_d * g) / dt));
  EXPECT_LT(std::fabs(sim.store().vx[0]), 0.02 * f.v0);

  // Slow sliding with the paper's kt = 5e8 N/m and dt = 1 us: kt v dt < (mu_s - mu_d) m g
  // (v < 6.3 cm/s for this disk), so after each reset to mu_d f_n the spring reloads over
  // several steps up to mu_s f_n before slipping again (the reset rule of SPEC 3). The
  // mean friction then lies between the two bounds, never outside them (measured 0.39 g).
  FloorDisk slow = floor_disk(0.02, false, 0.5, 0.3, 5e8, 1e-6);
  Simulation sim2(slow.sc, slow.sc.explicit_particles, one_thread());
  sim2.run_steps(20);
  const double w1 = sim2.store().vx[0];
  sim2.run_steps(2000);
  const double w2 = sim2.store().vx[0];
  ASSERT_GT(w2, 0.0);
  const double mean_decel = (w1 - w2) / (2000 * slow.sc.dt) / g;
  EXPECT_GE(mean_decel, slow.sc.mu_d * (1 - 1e-9));
  EXPECT_LE(mean_decel, slow.sc.mu_s * (1 + 1e-9));
}

TEST(ContactFriction, RollingStartsAtOneThirdOfSlideTime) {
  // mu_s = mu_d = 0.3: sliding is continuous down to v_t ~ 0 (no sawtooth before rolling
  // starts, see above), so the onset time is sharp.
  FloorDisk f = floor_disk(0.02, true, 0.3, 0.3, 5e9, 2e-6);
  const double g = f.sc.gravity, dt = f.sc.dt, r = f.r, m = f.m, v0 = f.v0, mu = f.sc.mu_d;
  const double inertia = m * r * r / 2;
  Simulation sim(f.sc, f.sc.explicit_particles, one_thread());
  const double t_roll = v0 / (3 * mu * g);
  const auto n_roll = static_cast<int>(t_roll / dt);
  // Angular momentum about the contact point, I omega - m R vx: friction acts at the
  // contact and the engine's torque is R F_t, so it is conserved exactly step by step.
  const double l0 = -m * r * v0;
  int onset = -1;
  double vx_before = 0, om_before = 0;
  double vx_sum = 0, vt_sum = 0, vx_dev = 0;
  int samples = 0;
  const int total = 3 * n_roll;
  for (int k = 1; k <= total; ++k) {
    sim.step();
    const double vx = sim.store().vx[0], om = sim.store().omega[0];
    const double vt = vx + r * om;
    // Rounding of the velocity updates only (~1e-16 relative per step).
    EXPECT_NEAR(inertia * om - m * r * vx, l0, 1e-12 * std::fabs(l0)) << "step " << k;
    if (onset < 0 && vt <= 0.0) onset = k;
    if (k == n_roll / 2) {
      vx_before = vx;
      om_before = om;
    }
    if (k > 2 * n_roll) {
      vx_sum += vx;
      vt_sum += vt;
      vx_dev = std::max(vx_dev, std::fabs(vx - 2 * v0 / 3));
      ++samples;
    }
  }
  // While sliding: dv/dt = -mu g, d omega/dt = -2 mu g / R (stored values are at t - dt/2).
  const double th = (n_roll / 2 - 0.5) * dt;
  EXPECT_NEAR(vx_before, v0 - mu * g * th, 1e-9 * v0);
  EXPECT_NEAR(om_before, -2 * mu * g / r * th, 1e-9 * v0 / r);
  // The stored v_t of step k is v_t((k - 1/2) dt): the first k with v_t <= 0 has
  // (k - 1/2) dt within one step after t_roll.
  ASSERT_GT(onset, 0);
  EXPECT_GE((onset - 0.5) * dt, t_roll - 1e-3 * dt);
  EXPECT_LT((onset - 0.5) * dt, t_roll + dt);
  // Afterwards the disk rolls at 2 v0 / 3. The stuck spring starts preloaded with
  // mu m g, so v_t oscillates in the tangential mode omega_t = sqrt(3 kt / m) with
  // amplitude mu g / omega_t * 3 (vx carries a third of it); the mean over many periods
  // (here ~11) is the rolling velocity.
  const double omega_t = std::sqrt(3 * f.sc.kt / m);
  const double amp_vx = mu * g / omega_t;
  EXPECT_LT(vx_dev, 1.1 * amp_vx);
  EXPECT_NEAR(vx_sum / samples, 2 * v0 / 3, 0.05 * amp_vx + 1e-6 * v0);
  EXPECT_NEAR(vt_sum / samples, 0.0, 0.15 * amp_vx + 1e-6 * v0);
}

TEST(ContactFriction, StaticFrictionHoldsBelowMuS) {
  // A resting disk given a small tangential velocity v0: the stuck spring (rotation off:
  // omega_t = sqrt(kt/m)) stops it within a quarter period with a peak force
  // v0 sqrt(kt m). Choose v0 so that this is half of mu_s m g: it must stay stuck.
  for (bool push_hard : {false, true}) {
    SceneConfig base = bare_scene();
    const double kt = 5e8, mu_s = 0.5, mu_d = 0.3, r = 2e-6, m = base.mass_of(r), g = base.gravity;
    const double omega_t = std::sqrt(kt / m);
    const double v0 = (push_hard ? 8.0 : 0.5) * mu_s * m * g / std::sqrt(kt * m);
    FloorDisk f = floor_disk(v0, false, mu_s, mu_d, kt, 1e-6);
    Simulation sim(f.sc, f.sc.explicit_particles, one_thread());
    const double x0 = f.sc.explicit_particles[0].x;
    const double amp = v0 / omega_t;  // stuck-oscillation amplitude of x
    const auto steps = static_cast<int>(20 * 2 * kPi / omega_t / f.sc.dt);  // 20 periods
    double max_dx = 0, max_force_ratio = 0;
    for (int k = 0; k < steps; ++k) {
      sim.step();
      const auto& s = sim.store();
      max_dx = std::max(max_dx, std::fabs(s.x[0] - x0));
      const double fn = f.sc.kn * (r - s.y[0]);
      max_force_ratio = std::max(max_force_ratio, kt * std::fabs(s.wall_delta[kWallBottom][0]) / (mu_s * fn));
    }
    if (!push_hard) {
      // Stuck: the excursion is the spring's amplitude (leapfrog changes it by
      // O((omega_t dt)^2) = 3e-5; 2% covers it), the elongation stays below the
      // Coulomb bound (half of it by construction), nothing slides.
      EXPECT_LT(max_dx, 1.02 * amp);
      EXPECT_LT(max_force_ratio, 0.55);
      EXPECT_GT(max_force_ratio, 0.45);
    } else {
      // Pushed with 8x the static limit: it slides, and travels much further than the
      // stuck amplitude (about v0^2 / (2 mu_d g) = 6.7 v0/omega_t here).
      EXPECT_GT(max_dx, 3.0 * amp);
      EXPECT_LE(max_force_ratio, 1.0 + 1e-9);  // Coulomb bound never exceeded
    }
  }
}

}  // namespace
}  // namespace dempack
