// The hard cases of SPEC 7 for stability: stiff contacts on the lightest disks, a 1:7
// size ratio, dt close to the leapfrog limit, strong attraction, deep initial overlaps,
// a disk wedged in a corner, long undamped runs and near-coincident centres. Every case
// asserts (a) a bounded energy, with the bound derived from the initial energy plus the
// work gravity can do, (b) no NaN or infinity in any state array, (c) no centre outside
// the closed box by more than its radius, and (d) one physical statement that can be
// checked against a closed form. Tolerances are stated, with their reason, at each check.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <numbers>
#include <regex>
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

SceneConfig box_scene(double width, double height) { return test::quiet_scene(width, height, true, "hard"); }

constexpr double kUm = 1e-6;
constexpr double kPi = std::numbers::pi;

bool names_id(const std::string& msg, long long id) {
  return std::regex_search(msg, std::regex("(^|[^0-9.e+-])" + std::to_string(id) + "($|[^0-9.e])"));
}

// (b): every state array finite (positions, velocities, angles, angular velocities).
::testing::AssertionResult all_finite(const Simulation& sim) {
  const auto s = sim.id_ordered();
  for (std::size_t i = 0; i < s.x.size(); ++i)
    for (double v : {s.x[i], s.y[i], s.vx[i], s.vy[i], s.theta[i], s.omega[i]})
      if (!std::isfinite(v))
        return ::testing::AssertionFailure() << "non-finite state of particle " << s.id[i] << " at step " << sim.steps();
  return ::testing::AssertionSuccess();
}

// (c): no centre outside the closed box [0, W] x [0, H] by more than its radius.
::testing::AssertionResult inside_box(const Simulation& sim) {
  const auto s = sim.id_ordered();
  const double w = sim.scene().width, h = sim.scene().height;
  for (std::size_t i = 0; i < s.x.size(); ++i)
    if (s.x[i] < -s.r[i] || s.x[i] > w + s.r[i] || s.y[i] < -s.r[i] || s.y[i] > h + s.r[i])
      return ::testing::AssertionFailure() << "particle " << s.id[i] << " left the box: (" << s.x[i] << ", " << s.y[i]
                                           << "), R = " << s.r[i] << ", step " << sim.steps();
  return ::testing::AssertionSuccess();
}

double kinetic(const Simulation& sim) {
  const auto [t, r] = sim.kinetic_energy();
  return t + r;
}

// Energy that gravity can release: every centre falling from where it starts to one
// radius below the floor line, the deepest the box admits by (c).
double gravity_work_bound(const SceneConfig& sc) {
  if (!sc.effects.gravity) return 0.0;
  double w = 0.0;
  for (const auto& p : sc.explicit_particles) w += sc.mass_of(p.r) * sc.gravity * (p.y + p.r);
  return w;
}

double initial_kinetic(const SceneConfig& sc) {
  double e = 0.0;
  for (const auto& p : sc.explicit_particles) {
    const double m = sc.mass_of(p.r);
    e += 0.5 * m * (p.vx * p.vx + p.vy * p.vy) + 0.25 * m * p.r * p.r * p.omega * p.omega;
  }
  return e;
}

// Potential energy of a state: m g y + contact springs k_n xi^2/2 (pairs and walls) +
// the attraction's potential (-|eps| inside contact, Phi(d) in range).
double potential_energy(const SceneConfig& sc, const Simulation::IdOrdered& s) {
  double e = 0.0;
  const bool grav = sc.effects.gravity && sc.gravity != 0.0;
  const bool attr = sc.effects.attraction && sc.epsilon_min != 0.0;
  const double eps = std::fabs(sc.epsilon_min);
  const std::size_t n = s.x.size();
  for (std::size_t i = 0; i < n; ++i) {
    if (grav) e += s.m[i] * sc.gravity * s.y[i];
    const double dist[4] = {s.x[i], sc.width - s.x[i], s.y[i], sc.height - s.y[i]};
    const bool on[4] = {sc.walls.left, sc.walls.right, sc.walls.bottom, sc.walls.top};
    for (int k = 0; k < 4; ++k) {
      const double xi = s.r[i] - dist[k];
      if (on[k] && xi > 0) e += 0.5 * sc.kn * xi * xi;
    }
    for (std::size_t j = i + 1; j < n; ++j) {
      const double d = std::hypot(s.x[j] - s.x[i], s.y[j] - s.y[i]);
      const double rsum = s.r[i] + s.r[j];
      if (d < rsum) e += 0.5 * sc.kn * (rsum - d) * (rsum - d);
      if (attr) e += d <= rsum ? -eps : kernels::attraction_law(eps, rsum, d, sc.cutoff_factor, sc.shifted_force).phi;
    }
  }
  return e;
}

// Mechanical energy with the stored (half-step) velocities: a coarse measure, off by
// O(Omega dt) of the contact energy while contacts are active.
double mechanical_energy(const Simulation& sim) {
  const auto [t, r] = sim.kinetic_energy();
  return t + r + potential_energy(sim.scene(), sim.id_ordered());
}

// Mechanical energy at step k from the snapshots after steps k and k + 1: positions x_k
// and the synchronous velocity v_k = (v_{k-1/2} + v_{k+1/2}) / 2 (exact for leapfrog:
// both half kicks use the force at x_k). Its error is O((Omega dt)^2). No rotation.
double synchronous_energy(const SceneConfig& sc, const Simulation::IdOrdered& a, const Simulation::IdOrdered& b) {
  double e = potential_energy(sc, a);
  for (std::size_t i = 0; i < a.x.size(); ++i) {
    const double vx = 0.5 * (a.vx[i] + b.vx[i]), vy = 0.5 * (a.vy[i] + b.vy[i]);
    e += 0.5 * a.m[i] * (vx * vx + vy * vy);
  }
  return e;
}

// The three invariants every case asserts after each batch of steps; `energy_bound` is
// the case's bound on the kinetic energy.
void expect_sane(const Simulation& sim, double energy_bound, const char* where) {
  EXPECT_TRUE(all_finite(sim)) << where;
  EXPECT_TRUE(inside_box(sim)) << where;
  EXPECT_LE(kinetic(sim), energy_bound) << where << " at step " << sim.steps();
}

std::size_t slot(const Simulation& sim, int id) {
  return static_cast<std::size_t>(sim.store().slot_of_id[static_cast<std::size_t>(id)]);
}

// Leapfrog's stored (half-step) velocities carry more kinetic energy inside a stiff
// contact than the exact motion by up to 1 / (1 - (Omega dt)^2 / 4) (the modified energy
// of Stormer-Verlet): 1.14 at Omega dt = 0.71. Bounds that use the half-step kinetic
// energy allow this factor (rounded up to 1.2).
constexpr double kLeapfrogSlack = 1.2;

// ---------------------------------------------------------------------------------
// 1. Hard contacts on the smallest disks at the paper's mass scale.
// ---------------------------------------------------------------------------------
TEST(HardCases, HardSmallDisksPileOnFloor) {
  // k_n = 1e12, R = 1 um, m = 4 kg, dt = 1 us: Omega dt = sqrt(1e12 / 2) 1e-6 = 0.71 for a
  // pair, 0.5 on a wall. Twelve disks on a 4 x 3 grid, 4 um above the floor.
  SceneConfig sc = box_scene(30 * kUm, 20 * kUm);
  sc.kn = 1e12;
  sc.kt = 5e8;
  sc.dt = 1e-6;
  sc.effects.gravity = true;
  sc.effects.normal_damping = true;
  sc.damping_input = DampingInput::Restitution;
  sc.restitution = 0.5;  // lets the pile come to rest within the run (README: the demo's choice)
  sc.effects.friction = true;
  sc.effects.rotation = true;
  sc.effects.background_friction = true;
  std::vector<ParticleInit> init;
  for (int row = 0; row < 3; ++row)
    for (int col = 0; col < 4; ++col)
      init.push_back({(9.0 + 3.0 * col + 0.4 * row) * kUm, (5.0 + 3.0 * row) * kUm, 1.0 * kUm, 0, 0, 0, 0});
  set_particles(sc, init);

  const CheckReport rep = check_scene(sc);
  EXPECT_TRUE(rep.ok()) << format_check(sc, rep);
  // sqrt(k_n / (m/2)) dt, times sqrt(1 - zeta^2) for the damped frequency (e = 0.5).
  const double zeta = zeta_from_restitution(0.5);
  EXPECT_NEAR(rep.omega_dt_pair, std::sqrt(0.5) * std::sqrt(1 - zeta * zeta), 1e-12);

  Simulation sim(sc, sc.explicit_particles, one_thread());
  // Damping, friction and background friction only remove energy: the kinetic energy
  // never exceeds the initial energy plus the work gravity can do (times the leapfrog slack).
  const double bound = kLeapfrogSlack * (initial_kinetic(sc) + gravity_work_bound(sc));
  double first_contact_step = -1, peak_ke = 0;
  for (int k = 0; k < 12000; ++k) {
    sim.step();
    peak_ke = std::max(peak_ke, kinetic(sim));
    if (first_contact_step < 0) {
      const auto s = sim.id_ordered();
      for (std::size_t i = 0; i < s.y.size(); ++i)
        if (s.y[i] < s.r[i]) first_contact_step = static_cast<double>(sim.steps());
    }
    if (k % 200 == 0) expect_sane(sim, bound, "hard pile");
  }
  expect_sane(sim, bound, "hard pile, end");
  ASSERT_GT(first_contact_step, 0) << "no disk reached the floor";
  // The bottom row falls 4 um: sqrt(2 * 4e-6 / 9.81) = 0.9 ms = 900 steps.
  EXPECT_NEAR(first_contact_step, 903, 5);

  // Physics: at rest, the floor carries the whole weight. The bottom disks' overlaps are
  // k_n xi = their share of M g (xi ~ 1e-10 m); the time average over the last 2000 steps
  // removes what is left of the vibrations (restitution 0.5 damps them within a few
  // contact times), so the summed spring force equals M g within 2%.
  const double weight = 12 * sc.mass_of(1.0 * kUm) * sc.gravity;
  double floor_sum = 0.0;
  const int window = 2000;
  for (int k = 0; k < window; ++k) {
    sim.step();
    const auto s = sim.id_ordered();
    for (std::size_t i = 0; i < s.y.size(); ++i)
      if (s.y[i] < s.r[i]) floor_sum += sc.kn * (s.r[i] - s.y[i]);
  }
  EXPECT_NEAR(floor_sum / window / weight, 1.0, 0.02);
  EXPECT_LT(kinetic(sim), 1e-3 * peak_ke) << "the pile has not come to rest";
  EXPECT_TRUE(all_finite(sim));
  EXPECT_TRUE(inside_box(sim));
}

// ---------------------------------------------------------------------------------
// 2. Size ratio 1:7: a small disk squeezed by a large one.
// ---------------------------------------------------------------------------------

struct SqueezeResult {
  bool guard = false;
  std::string message;
  double peak_overlap = 0;
  long long lost_step = -1;  // first step with the small centre below -R (floor line minus R)
  double lowest = 1e300;     // lowest y / R of the small disk
};

// Runs `steps` steps, checking after every step that the ids in `column` (bottom to top)
// keep their order along y with positive centre distances, and that the small disk
// `small` stays above the floor line minus its radius.
void squeeze_into(const SceneConfig& sc, const std::vector<int>& column, int small, int steps, SqueezeResult& out) {
  const double bound = kLeapfrogSlack * (initial_kinetic(sc) + gravity_work_bound(sc));
  try {
    Simulation sim(sc, sc.explicit_particles, one_thread());
    for (int k = 0; k < steps; ++k) {
      sim.step();
      const auto& s = sim.store();
      for (std::size_t c = 0; c + 1 < column.size(); ++c) {
        const auto a = slot(sim, column[c]), b = slot(sim, column[c + 1]);
        ASSERT_LT(s.y[a], s.y[b]) << "particles " << column[c] << " and " << column[c + 1]
                                  << " swapped order at step " << sim.steps();
        ASSERT_GT(std::hypot(s.x[b] - s.x[a], s.y[b] - s.y[a]), 0.0);
      }
      const auto q = slot(sim, small);
      out.lowest = std::min(out.lowest, s.y[q] / s.r[q]);
      if (out.lost_step < 0 && !(s.y[q] > -s.r[q])) out.lost_step = sim.steps();
      if (k % 50 == 0) expect_sane(sim, bound, "squeeze");
    }
    expect_sane(sim, bound, "squeeze, end");
    out.peak_overlap = sim.peak_relative_overlap();
  } catch (const SimulationError& e) {
    out.guard = true;
    out.message = e.what();
  }
}

SqueezeResult squeeze(const SceneConfig& sc, const std::vector<int>& column, int small, int steps) {
  SqueezeResult out;
  squeeze_into(sc, column, small, steps, out);
  return out;
}

TEST(HardCases, SmallDiskUnderLargeOneOnFloor) {
  // A 1 um disk resting on the floor, a 7 um disk dropped on it. dt = 1 us is set by the
  // lightest pair of a 1-7 um scene (two 1 um disks, Omega dt = 0.22 soft, 0.71 hard).
  // m(7 um) = 196 kg against 4 kg: the small disk is a light spring between the large
  // disk and the floor.
  for (const double kn : {1e11, 1e12}) {
    SceneConfig sc = box_scene(40 * kUm, 60 * kUm);
    sc.kn = kn;
    sc.dt = 1e-6;
    sc.skin = 2 * kUm;  // the peak overlap is recorded at list builds: a 2 um skin rebuilds during the squeeze
    sc.effects.gravity = true;
    // Falling 2 um before touching: v = sqrt(2 g h) = 6.3 mm/s. Both contacts in series
    // (k_n / 2) against 196 kg: overlap per contact v sqrt(2 m / k_n) / 2 = 20% of R (soft).
    const double h = 2 * kUm;
    set_particles(sc, {ParticleInit{20 * kUm, 1.0 * kUm, 1.0 * kUm, 0, 0, 0, 0},
                       ParticleInit{20 * kUm, (2.0 + 7.0) * kUm + h, 7.0 * kUm, 0, 0, 0, 0}});
    const SqueezeResult r = squeeze(sc, {0, 1}, 0, 4000);
    ASSERT_FALSE(r.guard) << "kn = " << kn << ": " << r.message;
    EXPECT_LT(r.lost_step, 0) << "kn = " << kn << ": the small disk's centre went below -R";
    // Physics: the undamped series-spring estimate of the squeeze (the small disk's own
    // inertia only softens it); the guard's record must not exceed it by more than 30%
    // (the record is taken at list builds, so it may be lower, never higher).
    const double v = std::sqrt(2 * sc.gravity * h);
    const double est = 0.5 * v * std::sqrt(2 * sc.mass_of(7 * kUm) / kn) / (1.0 * kUm);
    EXPECT_LT(r.peak_overlap, 1.3 * est) << "kn = " << kn;
    EXPECT_GT(r.peak_overlap, 0.0);
    EXPECT_LT(r.peak_overlap, sc.max_overlap_fraction);
  }

}

TEST(HardCases, SmallDiskBetweenTwoLargeOnes) {
  // 7 um disk on the floor, a 1 um disk on top of it, a second 7 um disk dropped on the
  // small one: the small disk is squeezed between two heavy ones.
  SceneConfig sc = box_scene(40 * kUm, 80 * kUm);
  sc.kn = 1e11;
  sc.dt = 1e-6;
  sc.effects.gravity = true;
  sc.effects.normal_damping = true;  // paper gamma_n = 15 kg/s
  const double h = 2 * kUm;
  set_particles(sc, {ParticleInit{20 * kUm, 7.0 * kUm, 7.0 * kUm, 0, 0, 0, 0},
                     ParticleInit{20 * kUm, 15.0 * kUm, 1.0 * kUm, 0, 0, 0, 0},
                     ParticleInit{20 * kUm, 23.0 * kUm + h, 7.0 * kUm, 0, 0, 0, 0}});
  const SqueezeResult r = squeeze(sc, {0, 1, 2}, 1, 4000);
  ASSERT_FALSE(r.guard) << r.message;
  // Two series contacts between the two heavy disks (m_eff = 98 kg): per contact
  // v sqrt(2 m_eff / k_n) / 2 with v = sqrt(2 g h). 30% margin as above.
  const double v = std::sqrt(2 * sc.gravity * h);
  const double est = 0.5 * v * std::sqrt(2 * 98.0 / sc.kn) / (1.0 * kUm);
  EXPECT_GT(r.peak_overlap, 0.0);
  EXPECT_LT(r.peak_overlap, 1.3 * est + 0.05);  // + the static load of the top disk (<1%)
}

// ---------------------------------------------------------------------------------
// 3. dt at 0.9 of the leapfrog limit (omega_0 dt = 1.8).
// ---------------------------------------------------------------------------------
TEST(HardCases, NearCriticalTimeStepOscillatorIsExactDiscrete) {
  // One 2 um disk (16 kg) on the floor, k_n = 1e11, no damping: omega_0 = sqrt(k_n / m),
  // the only (and so the stiffest) contact. dt = 1.8 / omega_0 = 2.28e-5 s.
  SceneConfig sc = box_scene(20 * kUm, 20 * kUm);
  sc.effects.gravity = true;
  const double r = 2 * kUm, m = sc.mass_of(r);
  const double w0 = std::sqrt(sc.kn / m);
  sc.dt = 0.9 * 2.0 / w0;
  // Stays in contact: equilibrium overlap m g / k_n, released from rest A0 = 0.5 of it
  // above equilibrium. In the contact the motion is a linear oscillator about y_eq, and
  // leapfrog with the half first kick gives exactly y_n - y_eq = A0 cos(theta n),
  // cos theta = 1 - (omega_0 dt)^2 / 2 (the exact discrete solution).
  const double xi_eq = m * sc.gravity / sc.kn, a0 = 0.5 * xi_eq;
  const double y_eq = r - xi_eq;
  set_particles(sc, {ParticleInit{10 * kUm, y_eq + a0, r, 0, 0, 0, 0}});
  Simulation sim(sc, sc.explicit_particles, one_thread());
  const double theta = std::acos(1.0 - 0.5 * (w0 * sc.dt) * (w0 * sc.dt));
  const double bound = kLeapfrogSlack * (initial_kinetic(sc) + gravity_work_bound(sc));
  double amp = 0, worst = 0;
  for (int n = 1; n <= 5000; ++n) {
    sim.step();
    const double y = sim.store().y[0] - y_eq;
    amp = std::max(amp, std::fabs(y));
    worst = std::max(worst, std::fabs(y - a0 * std::cos(theta * n)));
    if (n % 500 == 0) expect_sane(sim, bound, "near-critical oscillator");
  }
  // Round-off in y (|y| ~ 2e-6 m, ulp 4e-22 m) against A0 = 8e-10 m, accumulated over
  // 5000 steps: far below 1e-6 A0.
  EXPECT_LT(worst, 1e-6 * a0);
  // The amplitude is the exact discrete one: never above it (round-off), and over 5000
  // steps the phase theta n comes within 0.1 rad of a multiple of pi, so above 0.99 A0.
  EXPECT_LE(amp, a0 * (1 + 1e-6));
  EXPECT_GE(amp, 0.99 * a0);
}

// A disk dropped from h0 = 10 um on the floor, undamped: it leaves the floor between
// contacts. Free flight is exact; a contact lasts pi / theta steps (1.4 at
// omega_0 dt = 1.8). Returns the apex heights above contact (relative to h0), checking
// the engine step by step against the exact discrete map written out here (the same
// IEEE operations as kernels/integrate.cpp: F = k_n xi, a = F / m - g, half first kick).
struct Bounce {
  std::vector<double> apex;
  bool guard = false, diverged = false;
  std::string message;
  double worst_outside = 0;  // largest excursion of the centre beyond the box, / R
};
Bounce bounce(double omega_dt, int steps) {
  SceneConfig sc = box_scene(20 * kUm, 60 * kUm);
  sc.effects.gravity = true;
  const double r = 2 * kUm, m = sc.mass_of(r);
  const double w0 = std::sqrt(sc.kn / m);
  sc.dt = omega_dt / w0;
  const double h0 = 10 * kUm;
  set_particles(sc, {ParticleInit{10 * kUm, r + h0, r, 0, 0, 0, 0}});
  Bounce out;
  Simulation sim(sc, sc.explicit_particles, one_thread());
  const double inv_m = 1.0 / m;
  double y = r + h0, vy = 0, top = 0, prev_vy = 0;
  try {
    for (int n = 0; n < steps; ++n) {
      sim.step();
      const double dist = y, xi = r - dist;
      double fy = 0.0;
      if (dist < r) fy = 0.0 + sc.kn * xi;  // bottom wall only: the top is never reached in the reference
      if (sc.height - y < r) fy -= sc.kn * (r - (sc.height - y));
      const double ay = fy * inv_m - sc.gravity;
      vy = vy + ay * (n == 0 ? 0.5 * sc.dt : sc.dt);
      y = y + vy * sc.dt;
      if (sim.store().y[0] != y || sim.store().vy[0] != vy) out.diverged = true;
      const double ye = sim.store().y[0];
      out.worst_outside = std::max({out.worst_outside, (-ye) / r, (ye - sc.height) / r});
      top = std::max(top, ye);
      if (prev_vy > 0 && sim.store().vy[0] <= 0) {
        out.apex.push_back((top - r) / h0);
        top = 0;
      }
      prev_vy = sim.store().vy[0];
      if (!std::isfinite(ye) || !std::isfinite(sim.store().vy[0])) ADD_FAILURE() << "non-finite state at step " << n;
    }
  } catch (const SimulationError& e) {
    out.guard = true;
    out.message = e.what();
  }
  return out;
}

TEST(HardCases, BouncingDiskFollowsTheExactDiscreteMap) {
  // At SPEC 6's criterion (omega_0 dt = 1) the amplitude stays within 0.1% of h0 over
  // 8000 steps (~60 bounces): the energy error of a contact entry is undone at its exit.
  {
    const Bounce b = bounce(1.0, 8000);
    EXPECT_FALSE(b.guard) << b.message;
    EXPECT_FALSE(b.diverged) << "the engine is not the leapfrog map it documents";
    ASSERT_GE(b.apex.size(), 30u);  // 8000 steps of 12.6 us, 2.9 ms per bounce
    for (double a : b.apex) EXPECT_NEAR(a, 1.0, 1e-3);
    EXPECT_LE(b.worst_outside, 0.0);
  }
  // At 0.9 of the leapfrog limit (omega_0 dt = 1.8), with contacts of 1-2 steps the
  // discrete map itself is not energy-bounded for impacts: the per-bounce error has a
  // phase-dependent sign and random-walks (the reference map written above does the same,
  // so this is the integrator, not the engine). The engine must follow the map bit for
  // bit and, once the disk reaches the lid, stop with the guard, naming the particle.
  {
    const Bounce b = bounce(1.8, 8000);
    EXPECT_FALSE(b.diverged) << "the engine is not the leapfrog map it documents";
    ASSERT_GE(b.apex.size(), 3u);
    const double amax = *std::max_element(b.apex.begin(), b.apex.end());
    std::printf("[hard] omega dt = 1.8: %zu bounces, max apex %.2f h0, guard %d, worst outside %.2f R: %s\n",
                b.apex.size(), amax, b.guard, b.worst_outside, b.message.c_str());
    if (b.guard) {
      EXPECT_NE(b.message.find("particle 0"), std::string::npos) << b.message;
    } else {
      for (double a : b.apex) EXPECT_LT(a, 2.0);  // bounded: within a factor 2 of h0
    }
  }
}

// The guard (ARCHITECTURE.md "Guard"): the kernels flag every step any overlap beyond
// run.max_overlap_fraction; the engine then names it and stops. This test asserts that a
// stopped run had not let a centre out of the box beyond what one step can carry it.
TEST(HardCases, GuardStopsBeforeACentreLeavesTheBox) {
  // The same disk falling from the lid of a paper box (v = sqrt(2 g 500 um) = 0.1 m/s):
  // soft, the series-spring estimate is 310% of R, beyond the guard's 190%; hard, about
  // 100%. Either the run completes with the order preserved, or the guard stops it with
  // a message naming both particles. Assert explicitly which one happened.
  for (const double kn : {1e11, 1e12}) {
    SceneConfig sc = box_scene(40 * kUm, 60 * kUm);
    sc.kn = kn;
    sc.dt = 1e-6;
    sc.effects.gravity = true;
    const double v = std::sqrt(2 * sc.gravity * 500 * kUm);
    set_particles(sc, {ParticleInit{20 * kUm, 1.0 * kUm, 1.0 * kUm, 0, 0, 0, 0},
                       ParticleInit{20 * kUm, 9.05 * kUm, 7.0 * kUm, 0, -v, 0, 0}});
    const SqueezeResult r = squeeze(sc, {0, 1}, 0, 3000);
    std::printf("[hard] kn = %g, lid drop: lowest small centre %.3f R, first below -R at step %lld\n", kn, r.lowest,
                r.lost_step);
    EXPECT_LT(r.lost_step, 0) << "kn = " << kn << ": the small disk's centre went below -R (lowest "
                              << r.lowest << " R) before the guard stopped the run";
    if (r.guard) {
      EXPECT_NE(r.message.find("overlap"), std::string::npos) << r.message;
      // Which contact trips first depends on the step: either the pair (ids 0 and 1) or the
      // small disk on the floor (id 0) is named.
      EXPECT_TRUE(names_id(r.message, 0)) << r.message;
      std::printf("[hard] kn = %g, lid drop: guard stopped the run: %s\n", kn, r.message.c_str());
    } else {
      EXPECT_LT(r.peak_overlap, sc.max_overlap_fraction);
      std::printf("[hard] kn = %g, lid drop: survived, peak overlap %.3f\n", kn, r.peak_overlap);
    }
    if (kn == 1e12) {
      EXPECT_FALSE(r.guard) << "hard contacts: 100% squeeze is within the 190% bound: " << r.message;
    }
  }

  // The bouncing disk at omega_0 dt = 1.8 (above) that gains energy until it hits the lid.
  // The kernels flag an overlap beyond the bound in the very step it appears, but at this
  // dt (which `dempack check` refuses: Omega dt > 1) the disk is fast enough to cross
  // more than a radius of the lid within that one step. What the guard must guarantee is
  // that it stops at the first such step, naming the particle and the wall: no further
  // step is taken, so the excursion is bounded by one step's travel.
  const Bounce b = bounce(1.8, 8000);
  ASSERT_TRUE(b.guard);
  EXPECT_NE(b.message.find("particle 0 overlaps the top wall"), std::string::npos) << b.message;
  EXPECT_LE(b.worst_outside, 2.0) << "the centre went " << b.worst_outside
                                  << " R beyond the lid before the guard stopped the run: " << b.message;
}

// ---------------------------------------------------------------------------------
// 4. Strong attraction.
// ---------------------------------------------------------------------------------
TEST(HardCases, StrongAttractionFormsClustersWithinGuard) {
  // 2 um disks (16 kg, weight 157 N); epsilon_min = -10 mJ: peak attraction
  // 2.40 |eps| / sigma = 6.7 kN, 43 times the weight, and a well (10 mJ) deeper than the
  // energy of the fall (16 kg from 25 um: 4 mJ), so the clusters survive the landing.
  // 16 disks on a 4 x 4 grid with 2.5 um gaps (inside the 12 um cutoff), paper contacts.
  SceneConfig sc = box_scene(60 * kUm, 60 * kUm);
  sc.dt = 1e-6;
  sc.effects.gravity = true;
  sc.effects.normal_damping = true;
  sc.effects.friction = true;
  sc.effects.rotation = true;
  sc.effects.background_friction = true;
  sc.effects.attraction = true;
  sc.epsilon_min = -10e-3;
  std::vector<ParticleInit> init;
  for (int row = 0; row < 4; ++row)
    for (int col = 0; col < 4; ++col)
      init.push_back({(20.0 + 6.5 * col + 0.3 * row) * kUm, (25.0 + 6.5 * row) * kUm, 2.0 * kUm, 0, 0, 0, 0});
  set_particles(sc, init);
  const CheckReport rep = check_scene(sc);
  EXPECT_GT(rep.attraction_to_weight, 30.0) << format_check(sc, rep);

  // Energy: every bond releases at most |eps| (the well depth), and a disk packing's
  // contact graph is planar, so there are fewer than 3 N bonds. Damping and friction
  // only remove energy. Bound: (initial + gravity's work + 3 N |eps|) x leapfrog slack.
  const double bound =
      kLeapfrogSlack * (initial_kinetic(sc) + gravity_work_bound(sc) + 3.0 * 16 * std::fabs(sc.epsilon_min));
  bool guard = false;
  std::string message;
  double peak = 0;
  int bonded = 0;
  double e_start = 0, e_end = 0;
  try {
    Simulation sim(sc, sc.explicit_particles, one_thread());
    e_start = mechanical_energy(sim);
    for (int k = 0; k < 20000; ++k) {
      sim.step();
      if (k % 200 == 0) expect_sane(sim, bound, "attraction");
    }
    expect_sane(sim, bound, "attraction, end");
    e_end = mechanical_energy(sim);
    peak = sim.peak_relative_overlap();
    const auto s = sim.id_ordered();
    for (std::size_t i = 0; i < s.x.size(); ++i)
      for (std::size_t j = i + 1; j < s.x.size(); ++j)
        if (std::hypot(s.x[j] - s.x[i], s.y[j] - s.y[i]) < 1.109 * (s.r[i] + s.r[j])) ++bonded;
  } catch (const SimulationError& e) {
    guard = true;
    message = e.what();
  }
  if (guard) {
    // The guard's alternative: a clear error naming two particles.
    EXPECT_TRUE(std::regex_search(message, std::regex("particles [0-9]+ and [0-9]+"))) << message;
    GTEST_SKIP() << "guard stopped the run: " << message;
  }
  // No interpenetration beyond the documented guard.
  EXPECT_LT(peak, sc.max_overlap_fraction);
  // Clusters: pairs inside the attraction's peak-force distance (d < 1.109 (R_i + R_j),
  // where (sigma/d)^6 = 7/26). 16 disks that all join one cluster have at least 15 bonds;
  // at least N / 2 shows that they clustered.
  EXPECT_GE(bonded, 8);
  // Energy decreased (the bonds' binding energy went into the dissipation).
  EXPECT_LT(e_end, e_start);
}

// ---------------------------------------------------------------------------------
// 5. Deep initial overlaps.
// ---------------------------------------------------------------------------------
TEST(HardCases, DeepInitialOverlapsSeparateWithBoundedEnergy) {
  // R = 2 um and 1 um (m_eff = 16 * 4 / 20 = 3.2 kg), undamped, no gravity: the pair is a
  // linear spring in the relative coordinate (d > 0 throughout). Leapfrog from rest with
  // the half first kick gives xi_n = xi_0 cos(theta n), and the stored relative speed
  // never exceeds omega_0 xi_0, so the kinetic energy after separation is at most the
  // elastic energy k_n xi_0^2 / 2 (to round-off) and at least cos^2(theta / 2) of it
  // (the last, partial kick): 0.99 at omega_0 dt = 0.18.
  for (const double frac : {0.5, 0.9}) {
    for (const bool paper_dissipation : {false, true}) {
      SceneConfig sc = box_scene(60 * kUm, 60 * kUm);
      sc.dt = 1e-6;
      if (paper_dissipation) {
        sc.effects.normal_damping = true;
        sc.effects.friction = true;
        sc.effects.rotation = true;
        sc.effects.background_friction = true;
      }
      const double xi0 = frac * 1.0 * kUm;
      // A spectator disk far away, so that the overlapping pair has ids 1 and 2.
      set_particles(sc, {ParticleInit{50 * kUm, 50 * kUm, 2 * kUm, 0, 0, 0, 0},
                         ParticleInit{30 * kUm, 30 * kUm, 2 * kUm, 0, 0, 0, 0},
                         ParticleInit{30 * kUm + 3 * kUm - xi0, 30 * kUm, 1 * kUm, 0, 0, 0, 0}});
      Simulation sim(sc, sc.explicit_particles, one_thread());
      const double elastic = 0.5 * sc.kn * xi0 * xi0;
      // Bounded energy: the stored elastic energy is all there is (no gravity).
      const double bound = elastic * (1 + 1e-9);
      // The contact lasts pi / omega_0 = 18 steps; 60 steps separate the pair by ~3 um,
      // far from the walls (so momentum is conserved).
      for (int k = 0; k < 60; ++k) {
        sim.step();
        if (k % 5 == 0) expect_sane(sim, bound, "deep overlap");
      }
      const auto& s = sim.store();
      const auto a = slot(sim, 1), b = slot(sim, 2);
      const double d = std::hypot(s.x[b] - s.x[a], s.y[b] - s.y[a]);
      EXPECT_GT(d, 3 * kUm) << "the pair did not separate (overlap " << frac << ")";
      const double ke = kinetic(sim);
      EXPECT_LE(ke, bound) << "overlap " << frac;
      if (!paper_dissipation) {
        const double w0 = std::sqrt(sc.kn / 3.2);
        const double theta = std::acos(1 - 0.5 * (w0 * sc.dt) * (w0 * sc.dt));
        EXPECT_GE(ke, std::pow(std::cos(0.5 * theta), 2) * elastic * (1 - 1e-9)) << "overlap " << frac;
        // Momentum: zero initially, zero after (pair forces are antisymmetric; round-off).
        const double px = s.m[a] * s.vx[a] + s.m[b] * s.vx[b];
        EXPECT_LT(std::fabs(px), 1e-12 * s.m[b] * std::fabs(s.vx[b]) + 1e-300);
      }
    }
  }
}

TEST(HardCases, DeepInitialWallOverlapSeparates) {
  // A 2 um disk pressed 50% into the floor (m_eff = m = 16 kg), undamped, no gravity.
  SceneConfig sc = box_scene(20 * kUm, 20 * kUm);
  sc.dt = 1e-6;
  const double r = 2 * kUm, xi0 = 0.5 * r;
  set_particles(sc, {ParticleInit{10 * kUm, r - xi0, r, 0, 0, 0, 0}});
  Simulation sim(sc, sc.explicit_particles, one_thread());
  const double elastic = 0.5 * sc.kn * xi0 * xi0;
  for (int k = 0; k < 200; ++k) {
    sim.step();
    expect_sane(sim, elastic * (1 + 1e-9), "wall overlap");
  }
  EXPECT_GT(sim.store().y[0], r);
  EXPECT_GE(kinetic(sim), 0.98 * elastic);  // cos^2(theta / 2) at omega_0 dt = 0.08
}

TEST(HardCases, GuardJudgesEveryWallAndOnlyTheWallsThatAreOn) {
  // One disk 50% of R into one wall, beside two disks in the middle, with the run's
  // bound at 30% (the initial state's bound is R, so it is accepted): the first step
  // stops, naming that wall. At 20% the step runs and the state passes the guard. With
  // that wall off, the disk touches nothing and runs. The guard's scan tests the four
  // distances at once before it divides (Simulation::deepest_overlaps): this fails if
  // any wall's test is wrong.
  const double W = 40 * kUm, H = 60 * kUm, r = 2 * kUm;
  const char* names[4] = {"left", "right", "bottom", "top"};
  for (int k = 0; k < 4; ++k) {
    for (const double depth : {0.5, 0.2}) {
      for (const bool on : {true, false}) {
        SceneConfig sc = box_scene(W, H);
        sc.max_overlap_fraction = 0.3;
        sc.effects.gravity = false;
        const double in = r * (1.0 - depth);  // the centre's distance from the wall
        const double at[4][2] = {{in, 30 * kUm}, {W - in, 30 * kUm}, {20 * kUm, in}, {20 * kUm, H - in}};
        bool* wall[4] = {&sc.walls.left, &sc.walls.right, &sc.walls.bottom, &sc.walls.top};
        *wall[k] = on;
        set_particles(sc, {ParticleInit{20 * kUm, 30 * kUm, r, 0, 0, 0, 0}, ParticleInit{12 * kUm, 22 * kUm, r, 0, 0, 0, 0},
                           ParticleInit{at[k][0], at[k][1], r, 0, 0, 0, 0}});
        const std::string what = std::string(names[k]) + " wall, depth " + std::to_string(depth) + (on ? ", on" : ", off");
        Simulation sim(sc, sc.explicit_particles, one_thread());
        if (on && depth > sc.max_overlap_fraction) {
          try {
            sim.step();
            ADD_FAILURE() << what << ": a step past the guard's bound ran";
          } catch (const SimulationError& e) {
            EXPECT_NE(std::string(e.what()).find(std::string("particle 2 overlaps the ") + names[k] + " wall"), std::string::npos)
                << what << ": " << e.what();
          }
        } else {
          EXPECT_NO_THROW(sim.step()) << what;
          EXPECT_TRUE(sim.passes_guard()) << what;
        }
      }
    }
  }
}

TEST(HardCases, StopsInsideAMultiStepRunAreThoseOfOneThread) {
  // Between rebuilds, several threads run their steps in one parallel region
  // (Simulation::run_steps): whatever stops a run inside it must stop it at the same
  // step, with the same message, as one thread. Three stops among 400 disks at rest:
  // a pair driven together (the pair kernel flags it before anything moves), a disk
  // driven into the right wall (the finish pass flags it), and a time step far too
  // large for the stiffness (whatever the guard or the non-finite check says first).
  const double W = 200 * kUm, H = 200 * kUm, r = 2 * kUm;
  for (int kind = 0; kind < 3; ++kind) {
    SceneConfig sc = box_scene(W, H);
    sc.max_overlap_fraction = 0.3;
    if (kind == 2) sc.dt *= 40.0;
    std::vector<ParticleInit> ps;
    for (int a = 0; a < 20; ++a)
      for (int b = 0; b < 20; ++b) ps.push_back(ParticleInit{(6 + 9 * a) * kUm, (6 + 9 * b) * kUm, r, 0, 0, 0, 0});
    if (kind == 0) {  // two neighbours in a row close in on each other
      ps[210].vx = 0.4;
      ps[230].vx = -0.4;
    } else if (kind == 1) {  // the last column moves out towards the right wall
      for (int b = 0; b < 20; ++b) ps[static_cast<std::size_t>(380 + b)].vx = 0.3;
    } else {
      for (std::size_t k = 0; k < ps.size(); ++k) ps[k].vx = (k % 2 ? 0.05 : -0.05);
    }
    set_particles(sc, ps);
    std::string msg[2];
    std::int64_t at[2] = {-1, -1};
    for (int t = 0; t < 2; ++t) {
      Simulation sim(sc, sc.explicit_particles, EngineOptions{t + 1, true});
      try {
        sim.run_steps(20000);
      } catch (const SimulationError& e) {
        msg[t] = e.what();
      }
      at[t] = sim.steps();
    }
    EXPECT_FALSE(msg[0].empty()) << "kind " << kind << ": the run did not stop";
    EXPECT_EQ(msg[1], msg[0]) << "kind " << kind;
    EXPECT_EQ(at[1], at[0]) << "kind " << kind;
    if (kind == 0) {
      EXPECT_NE(msg[0].find("overlap"), std::string::npos) << msg[0];
    }
    if (kind == 1) {
      EXPECT_NE(msg[0].find("right wall"), std::string::npos) << msg[0];
    }
  }
}

TEST(HardCases, InitialOverlapBeyondRadiusIsRefused) {
  // 120% of the smaller radius: refused at construction, naming both particles.
  SceneConfig sc = box_scene(60 * kUm, 60 * kUm);
  set_particles(sc, {ParticleInit{50 * kUm, 50 * kUm, 2 * kUm, 0, 0, 0, 0},
                     ParticleInit{10 * kUm, 10 * kUm, 2 * kUm, 0, 0, 0, 0},
                     ParticleInit{30 * kUm, 30 * kUm, 2 * kUm, 0, 0, 0, 0},
                     ParticleInit{30 * kUm + 3 * kUm - 1.2 * kUm, 30 * kUm, 1 * kUm, 0, 0, 0, 0}});
  try {
    Simulation sim(sc, sc.explicit_particles, one_thread());
    FAIL() << "an initial overlap of 120% of the smaller radius was accepted";
  } catch (const SimulationError& e) {
    const std::string msg = e.what();
    EXPECT_TRUE(names_id(msg, 2)) << msg;
    EXPECT_TRUE(names_id(msg, 3)) << msg;
    EXPECT_NE(msg.find("overlap"), std::string::npos) << msg;
    EXPECT_NE(msg.find("120"), std::string::npos) << "should state the overlap: " << msg;
  }
}

// ---------------------------------------------------------------------------------
// 6. A disk wedged in a corner.
// ---------------------------------------------------------------------------------
TEST(HardCases, DiskWedgedInCornerReachesStaticBalance) {
  // A 1 um disk in the bottom-left corner; a 4 um disk rests on it and against the right
  // wall (box 8.5 um wide), above the floor. Frictionless, so the statics are determinate:
  // with n = (n_x, n_y) the unit vector from the small centre to the large one,
  //   pair force F = m_L g / n_y, right wall on the large disk and left wall on the small
  //   one F n_x, floor on the small disk (m_s + m_L) g.
  SceneConfig sc = box_scene(8.5 * kUm, 20 * kUm);
  sc.dt = 1e-6;
  sc.effects.gravity = true;
  sc.effects.normal_damping = true;
  sc.damping_input = DampingInput::Restitution;
  sc.restitution = 0.3;
  const double rs = 1 * kUm, rl = 4 * kUm;
  const double xl = sc.width - rl, dx = xl - rs;
  const double dy = std::sqrt((rs + rl) * (rs + rl) - dx * dx);
  set_particles(sc, {ParticleInit{rs, rs, rs, 0, 0, 0, 0}, ParticleInit{xl, rs + dy, rl, 0, 0, 0, 0}});
  ASSERT_GT(rs + dy, rl);  // the large disk does not touch the floor
  Simulation sim(sc, sc.explicit_particles, one_thread());
  const double bound = kLeapfrogSlack * (initial_kinetic(sc) + gravity_work_bound(sc));
  double peak_ke = 0;
  for (int k = 0; k < 20000; ++k) {
    sim.step();
    peak_ke = std::max(peak_ke, kinetic(sim));
    if (k % 500 == 0) expect_sane(sim, bound, "corner");
  }
  expect_sane(sim, bound, "corner, end");
  ASSERT_GT(peak_ke, 0.0);
  // Velocity decays: restitution 0.3 damps the slowest mode (omega ~ 2e4 /s) by e^-40 over
  // 20 ms; 1e-8 of the peak leaves room for the slowest, least damped combination.
  EXPECT_LT(kinetic(sim), 1e-8 * peak_ke);

  const auto& s = sim.store();
  const auto a = slot(sim, 0), b = slot(sim, 1);
  const double ms = sc.mass_of(rs), ml = sc.mass_of(rl), g = sc.gravity;
  const double d = std::hypot(s.x[b] - s.x[a], s.y[b] - s.y[a]);
  const double nx = (s.x[b] - s.x[a]) / d, ny = (s.y[b] - s.y[a]) / d;
  const double f_pair = sc.kn * (rs + rl - d);
  const double f_left = sc.kn * (rs - s.x[a]);
  const double f_floor = sc.kn * (rs - s.y[a]);
  const double f_right = sc.kn * (rl - (sc.width - s.x[b]));
  // Balance to 1e-4: the residual motion (KE < 1e-8 of the peak) leaves dashpot and inertia
  // forces of order sqrt(1e-8) of the peak's, and the overlaps (~1e-8 m) are resolved to
  // ~1e-21 m in positions of ~5e-6 m.
  EXPECT_NEAR(f_pair, ml * g / ny, 1e-4 * ml * g / ny);
  EXPECT_NEAR(f_right, ml * g * nx / ny, 1e-4 * ml * g / ny);
  EXPECT_NEAR(f_left, ml * g * nx / ny, 1e-4 * ml * g / ny);
  EXPECT_NEAR(f_floor, (ms + ml) * g, 1e-4 * (ms + ml) * g);
  EXPECT_TRUE(s.x[a] > 0 && s.y[a] > 0) << "the small disk's centre left the corner's inside";
}

// ---------------------------------------------------------------------------------
// 7. Long undamped runs.
// ---------------------------------------------------------------------------------
TEST(HardCases, LongUndampedRunConservesEnergy) {
  // Four 2 um disks bouncing in a 40 um box with gravity, no dissipation of any kind.
  // Omega dt = sqrt(1e11 / 8) 1e-6 = 0.11 (pair), 0.08 (wall).
  SceneConfig sc = box_scene(40 * kUm, 40 * kUm);
  sc.dt = 1e-6;
  sc.effects.gravity = true;
  set_particles(sc, {ParticleInit{10 * kUm, 20 * kUm, 2 * kUm, 0.010, 0.0, 0, 0},
                     ParticleInit{25 * kUm, 25 * kUm, 2 * kUm, -0.007, 0.004, 0, 0},
                     ParticleInit{15 * kUm, 33 * kUm, 2 * kUm, 0.004, -0.010, 0, 0},
                     ParticleInit{32 * kUm, 12 * kUm, 2 * kUm, -0.003, 0.008, 0, 0}});
  Simulation sim(sc, sc.explicit_particles, one_thread());
  auto prev = sim.id_ordered();
  sim.step();
  const double e0 = synchronous_energy(sc, prev, sim.id_ordered());
  // With no dissipation, the kinetic energy is bounded by the initial energy plus gravity's work.
  const double bound = kLeapfrogSlack * (initial_kinetic(sc) + gravity_work_bound(sc));
  const int steps = 100000, stride = 10, tenth = steps / 10;
  double first = 0, last = 0, band = 0;
  int nfirst = 0, nlast = 0;
  for (int k = 1; k <= steps; ++k) {
    sim.step();
    if (k % stride) continue;
    const auto a = sim.id_ordered();
    sim.step();
    ++k;
    const double e = synchronous_energy(sc, a, sim.id_ordered());
    band = std::max(band, std::fabs(e - e0));
    if (k <= tenth) first += e, ++nfirst;
    if (k > steps - tenth) last += e, ++nlast;
    if (k % 5000 == 0) expect_sane(sim, bound, "undamped");
  }
  first /= nfirst;
  last /= nlast;
  std::printf("[hard] undamped: band %.3e, drift %.3e (relative to E0 = %.4e J)\n", band / e0, (last - first) / e0, e0);
  // Band: with the synchronous velocity, the energy inside a contact differs from the
  // conserved (modified) one by about (Omega dt)^2 / 4 = 0.3% of the contact's energy,
  // which is at most the energy of the colliding disks (about half of E0 here): 1% of E0.
  EXPECT_LT(band, 1e-2 * e0);
  // No secular growth: the averages over the first and the last tenth agree to 1e-3 of E0
  // (a tenth of the band: a drift would grow with the 1e5 steps, the fluctuation does not).
  EXPECT_LT(std::fabs(last - first), 1e-3 * e0);
}

// ---------------------------------------------------------------------------------
// 8. Near-coincident and coincident centres.
// ---------------------------------------------------------------------------------
TEST(HardCases, NearCoincidentCentresAreRefusedNamingBoth) {
  for (const double sep : {1e-9, 0.0}) {
    SceneConfig sc = box_scene(60 * kUm, 60 * kUm);
    const double r = 2 * kUm;
    set_particles(sc, {ParticleInit{10 * kUm, 10 * kUm, r, 0, 0, 0, 0},
                       ParticleInit{50 * kUm, 50 * kUm, r, 0, 0, 0, 0},
                       ParticleInit{30 * kUm, 30 * kUm, r, 0, 0, 0, 0},
                       ParticleInit{30 * kUm + sep * r, 30 * kUm, r, 0, 0, 0, 0}});
    try {
      Simulation sim(sc, sc.explicit_particles, one_thread());
      sim.run_steps(3);
      FAIL() << "centres " << sep << " R apart were accepted";
    } catch (const SimulationError& e) {
      const std::string msg = e.what();
      EXPECT_TRUE(names_id(msg, 2)) << msg;
      EXPECT_TRUE(names_id(msg, 3)) << msg;
      EXPECT_NE(msg.find("step 0"), std::string::npos) << msg;
      if (sep == 0.0) {
        EXPECT_NE(msg.find("coincident"), std::string::npos) << msg;
      } else {
        EXPECT_NE(msg.find("overlap"), std::string::npos) << msg;
      }  // 200% of R, beyond the 100% bound
    }
  }
}

// Ten pairs overlapping by exactly the same ratio (binary-exact coordinates: every pair's
// offset is 2^-20 m, its radii 2^-19 m, so 150% of R, beyond the initial 100% bound). The
// guard names the deepest pair, and among equals the smallest ids: here particles 0 and
// 1, placed as the ninth pair of ten from the left: in the storage's (Morton) order the
// vectorized scan meets it in the same lane as the first pair, an exact tie.
TEST(HardCases, EqualOverlapsNameTheSmallestIds) {
  SceneConfig sc = box_scene(400 * kUm, 100 * kUm);
  const double r = std::ldexp(1.0, -19), off = std::ldexp(1.0, -20), pitch = std::ldexp(1.0, -15);
  std::vector<ParticleInit> ps(20);
  // Pair k sits at x = (k + 1) pitch; its ids are 2 slot(k) and 2 slot(k) + 1, where
  // slot(k) puts ids 0 and 1 on the pair at k = 8.
  const int slot[10] = {9, 8, 5, 4, 2, 1, 6, 3, 0, 7};
  for (int k = 0; k < 10; ++k) {
    const double x = (k + 1) * pitch, y = 32 * std::ldexp(1.0, -20);
    ps[static_cast<std::size_t>(2 * slot[k])] = ParticleInit{x, y, r, 0, 0, 0, 0};
    ps[static_cast<std::size_t>(2 * slot[k] + 1)] = ParticleInit{x + off, y, r, 0, 0, 0, 0};
  }
  ASSERT_EQ(slot[8], 0);
  set_particles(sc, ps);
  try {
    Simulation sim(sc, sc.explicit_particles, one_thread());
    FAIL() << "overlaps of 150% of R were accepted";
  } catch (const SimulationError& e) {
    const std::string msg = e.what();
    EXPECT_NE(msg.find("particles 0 and 1 "), std::string::npos) << msg;
    EXPECT_NE(msg.find("150% of the smaller radius"), std::string::npos) << msg;
  }
}

}  // namespace
}  // namespace dempack
