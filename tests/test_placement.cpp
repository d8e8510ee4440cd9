// Tests of the initial placement (SPEC 8, runtime/placement.hpp): random sequential
// addition without overlap, disks inside the box, the seed alone determining the state,
// the bias of accepted radii towards small disks, and the error when placement gives up.
#include "runtime/placement.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <numbers>
#include <string>
#include <vector>

#include "runtime/engine.hpp"
#include "runtime/scene.hpp"

namespace dempack {
namespace {

constexpr double kUm = 1e-6;

SceneConfig poly_scene(int count, double w_um, double h_um, std::uint64_t seed) {
  SceneConfig sc;
  sc.width = w_um * kUm;
  sc.height = h_um * kUm;
  sc.count = count;
  sc.radius_min = 1.0 * kUm;
  sc.radius_max = 7.0 * kUm;
  sc.seed = seed;
  return sc;
}

SceneConfig mono_scene(int count, double r_um, std::uint64_t seed) {
  SceneConfig sc;
  sc.width = 300 * kUm;
  sc.height = 500 * kUm;
  sc.count = count;
  sc.radius_min = sc.radius_max = r_um * kUm;
  sc.seed = seed;
  return sc;
}

// Bit pattern of every field, so "identical" means bit for bit (also -0.0 vs 0.0).
std::vector<std::uint64_t> bits_of(const std::vector<ParticleInit>& ps) {
  std::vector<std::uint64_t> b;
  for (const auto& p : ps)
    for (double v : {p.x, p.y, p.r, p.vx, p.vy, p.theta, p.omega}) b.push_back(std::bit_cast<std::uint64_t>(v));
  return b;
}

// Exhaustive O(N^2) overlap test, independent of the placement's cell grid.
void expect_no_overlap(const std::vector<ParticleInit>& ps) {
  std::size_t bad = 0;
  for (std::size_t i = 0; i < ps.size(); ++i)
    for (std::size_t j = i + 1; j < ps.size(); ++j) {
      const double dx = ps[j].x - ps[i].x, dy = ps[j].y - ps[i].y;
      const double d = std::sqrt(dx * dx + dy * dy);
      if (d < ps[i].r + ps[j].r) {
        if (++bad <= 5)
          ADD_FAILURE() << "disks " << i << " and " << j << " overlap: d = " << d << " m, R_i + R_j = "
                        << ps[i].r + ps[j].r << " m";
      }
    }
  EXPECT_EQ(bad, 0u) << "overlapping pairs";
}

void expect_inside(const std::vector<ParticleInit>& ps, const SceneConfig& sc) {
  std::size_t bad = 0;
  for (std::size_t i = 0; i < ps.size(); ++i) {
    const auto& p = ps[i];
    const bool inside = p.x - p.r >= 0.0 && p.x + p.r <= sc.width && p.y - p.r >= 0.0 && p.y + p.r <= sc.height;
    if (!inside && ++bad <= 5)
      ADD_FAILURE() << "disk " << i << " at (" << p.x << ", " << p.y << ") r = " << p.r << " is not inside the box";
  }
  EXPECT_EQ(bad, 0u) << "disks outside the box";
}

void expect_at_rest(const std::vector<ParticleInit>& ps) {
  for (std::size_t i = 0; i < ps.size(); ++i) {
    ASSERT_EQ(ps[i].vx, 0.0) << i;
    ASSERT_EQ(ps[i].vy, 0.0) << i;
    ASSERT_EQ(ps[i].theta, 0.0) << i;
    ASSERT_EQ(ps[i].omega, 0.0) << i;
  }
}

// The high-fill polydisperse packing of the brief: 2000 disks of 1-7 um in 300 x 500 um.
const PlacementResult& dense_poly() {
  static const PlacementResult r = place_particles(poly_scene(2000, 300, 500, 7));
  return r;
}

TEST(Placement, PolydisperseNoOverlapInsideBoxAtRest) {
  const SceneConfig sc = poly_scene(2000, 300, 500, 7);
  const PlacementResult& pr = dense_poly();
  ASSERT_EQ(pr.particles.size(), 2000u);
  EXPECT_GE(pr.attempts, 2000);
  expect_no_overlap(pr.particles);
  expect_inside(pr.particles, sc);
  expect_at_rest(pr.particles);
  for (const auto& p : pr.particles) {
    ASSERT_GE(p.r, sc.radius_min);
    ASSERT_LE(p.r, sc.radius_max);
  }
  // The fill is high enough that rejections actually happened (the bias test relies on it).
  double area = 0;
  for (const auto& p : pr.particles) area += std::numbers::pi * p.r * p.r;
  const double fill = area / (sc.width * sc.height);
  EXPECT_GT(fill, 0.35) << "fill " << fill;  // about 0.41 for this seed
  EXPECT_GT(pr.attempts, 4 * 2000) << "expected many rejected draws at this fill";
}

TEST(Placement, MonosizedRadiiExactNoOverlapInsideBox) {
  const SceneConfig sc = mono_scene(5000, 2.0, 3);
  const PlacementResult pr = place_particles(sc);
  ASSERT_EQ(pr.particles.size(), 5000u);
  for (const auto& p : pr.particles) ASSERT_EQ(p.r, 2.0 * kUm);  // exact, no arithmetic on the radius
  expect_no_overlap(pr.particles);
  expect_inside(pr.particles, sc);
  expect_at_rest(pr.particles);
}

TEST(Placement, DisksTouchingTheWallsAreAllowed) {
  // Centres are drawn from [r, W - r] x [r, H - r]: over many disks the extreme centres
  // approach r and W - r (within a few percent of the box), none goes beyond.
  const SceneConfig sc = mono_scene(5000, 2.0, 11);
  const PlacementResult pr = place_particles(sc);
  double xmin = 1, xmax = 0, ymin = 1, ymax = 0;
  for (const auto& p : pr.particles) {
    xmin = std::min(xmin, p.x - p.r);
    xmax = std::max(xmax, p.x + p.r);
    ymin = std::min(ymin, p.y - p.r);
    ymax = std::max(ymax, p.y + p.r);
  }
  EXPECT_GE(xmin, 0.0);
  EXPECT_LE(xmax, sc.width);
  EXPECT_LT(xmin, 1.0 * kUm);
  EXPECT_GT(xmax, sc.width - 1.0 * kUm);
  EXPECT_LT(ymin, 1.0 * kUm);
  EXPECT_GT(ymax, sc.height - 1.0 * kUm);
}

TEST(Placement, SameSeedIsBitwiseIdentical) {
  const SceneConfig sc = poly_scene(1500, 300, 500, 42);
  const PlacementResult a = place_particles(sc);
  const PlacementResult b = place_particles(sc);
  EXPECT_EQ(a.attempts, b.attempts);
  EXPECT_EQ(bits_of(a.particles), bits_of(b.particles));

  // The engine places the same disks (particle k = k-th placed disk), at rest.
  Simulation sim(sc, EngineOptions{1, true});
  const auto o = sim.id_ordered();
  ASSERT_EQ(o.x.size(), a.particles.size());
  for (std::size_t k = 0; k < o.x.size(); ++k) {
    ASSERT_EQ(std::bit_cast<std::uint64_t>(o.x[k]), std::bit_cast<std::uint64_t>(a.particles[k].x)) << k;
    ASSERT_EQ(std::bit_cast<std::uint64_t>(o.y[k]), std::bit_cast<std::uint64_t>(a.particles[k].y)) << k;
    ASSERT_EQ(std::bit_cast<std::uint64_t>(o.r[k]), std::bit_cast<std::uint64_t>(a.particles[k].r)) << k;
    ASSERT_EQ(o.vx[k], 0.0);
    ASSERT_EQ(o.omega[k], 0.0);
  }
  EXPECT_EQ(sim.placement_attempts(), a.attempts);
}

TEST(Placement, DifferentSeedsDiffer) {
  const PlacementResult a = place_particles(poly_scene(500, 300, 500, 1));
  const PlacementResult b = place_particles(poly_scene(500, 300, 500, 2));
  ASSERT_EQ(a.particles.size(), b.particles.size());
  // Not just some difference: essentially every disk is elsewhere.
  std::size_t same = 0;
  for (std::size_t k = 0; k < a.particles.size(); ++k)
    if (a.particles[k].x == b.particles[k].x || a.particles[k].y == b.particles[k].y ||
        a.particles[k].r == b.particles[k].r)
      ++same;
  EXPECT_LE(same, 2u);
  // Monosized too (only positions are random there).
  const PlacementResult c = place_particles(mono_scene(500, 2.0, 1));
  const PlacementResult d = place_particles(mono_scene(500, 2.0, 2));
  EXPECT_NE(bits_of(c.particles), bits_of(d.particles));
}

TEST(Placement, AcceptedRadiiSkewedTowardsSmallAtHighFill) {
  // Draws are uniform in [1, 7] um (midpoint 4 um); rejection of large disks at a high
  // fill skews what is accepted. The first disks are placed into an almost empty box, so
  // the effect builds up: the mean over all 2000 must be below 3.2 um (20% under the
  // midpoint; with 2000 uniform draws the standard error of the mean is 0.04 um, so an
  // unbiased placement would fail this by 10 standard errors).
  const PlacementResult& pr = dense_poly();
  const std::size_t n = pr.particles.size();
  double sum = 0;
  std::vector<int> hist(6, 0);  // classes [1,2), [2,3), ..., [6,7] um
  for (const auto& p : pr.particles) {
    sum += p.r;
    const int k = std::min(5, static_cast<int>(std::floor(p.r / kUm - 1.0)));
    ++hist[static_cast<std::size_t>(k)];
  }
  const double mean_um = sum / static_cast<double>(n) / kUm;
  EXPECT_LT(mean_um, 3.2) << "mean accepted radius " << mean_um << " um, midpoint 4 um";

  // Histogram: the smallest class clearly more frequent than the largest (uniform draws
  // would give 333 each, with a standard deviation of about 17; measured about 826 vs 96),
  // and the counts fall from class to class.
  EXPECT_GT(hist[0], 3 * hist[5]) << "class [1,2) um: " << hist[0] << ", class [6,7] um: " << hist[5];
  for (std::size_t k = 0; k + 1 < hist.size(); ++k) EXPECT_GT(hist[k], hist[k + 1]) << "class " << k + 1 << " um";
  // The disks placed last (box nearly full) are almost all small.
  double late = 0;
  for (std::size_t k = n - 200; k < n; ++k) late += pr.particles[k].r;
  EXPECT_LT(late / 200.0 / kUm, mean_um) << "the last disks placed should be smaller than the average";

  // Control: at a low fill the same rule accepts almost everything and the mean stays at
  // the midpoint (within 4 standard errors), so the skew above comes from rejection.
  const PlacementResult sparse = place_particles(poly_scene(300, 3000, 5000, 7));
  double s2 = 0;
  for (const auto& p : sparse.particles) s2 += p.r;
  const double sparse_mean_um = s2 / 300.0 / kUm;
  EXPECT_NEAR(sparse_mean_um, 4.0, 4 * (6.0 / std::sqrt(12.0)) / std::sqrt(300.0));
  EXPECT_GT(sparse_mean_um - mean_um, 0.3);
}

TEST(Placement, GivesUpWithSceneErrorAfterMaxAttempts) {
  SceneConfig sc = poly_scene(2000, 300, 500, 7);
  sc.max_attempts = 1500;  // fewer attempts than disks: cannot succeed
  try {
    place_particles(sc);
    FAIL() << "placement succeeded with max_attempts < count";
  } catch (const SceneError& e) {
    const std::string msg = e.what();
    EXPECT_NE(msg.find("max_attempts"), std::string::npos) << msg;
    EXPECT_NE(msg.find("2000"), std::string::npos) << "should say how many were asked for: " << msg;
    EXPECT_NE(msg.find("1500"), std::string::npos) << "should say how many attempts were made: " << msg;
  }

  // An impossible fill: 5000 disks of 7 um cannot fit in 300 x 500 um (> 100% area).
  SceneConfig full = mono_scene(5000, 7.0, 1);
  full.max_attempts = 200000;
  EXPECT_THROW(place_particles(full), SceneError);
  // The engine passes the error on unchanged (no partial state).
  EXPECT_THROW(Simulation(full, EngineOptions{1, false}), SceneError);

  // Exactly enough attempts for a sparse placement succeeds (each attempt counts once).
  SceneConfig ok = mono_scene(10, 2.0, 5);
  const PlacementResult pr = place_particles(ok);
  ok.max_attempts = pr.attempts;
  EXPECT_NO_THROW(place_particles(ok));
  ok.max_attempts = pr.attempts - 1;
  EXPECT_THROW(place_particles(ok), SceneError);
}

}  // namespace
}  // namespace dempack
