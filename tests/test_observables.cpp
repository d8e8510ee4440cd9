// Known-answer tests of the observables (SPEC section 9): lattices with exact
// coordination, densities and RDF peaks; closed-form lens areas; brute-force O(N^2)
// references for the cell-grid searches; analytic series for dE/dt.
#include "analysis/observables.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <numbers>
#include <numeric>
#include <random>
#include <stdexcept>
#include <vector>

namespace {

using namespace dempack::analysis;
constexpr double kPi = std::numbers::pi;
constexpr double kSqrt3 = std::numbers::sqrt3;

struct Disks {
  std::vector<double> x, y, r;
  double width = 0, height = 0;

  void add(double xi, double yi, double ri) {
    x.push_back(xi);
    y.push_back(yi);
    r.push_back(ri);
  }
  Config config() const { return {x.size(), x.data(), y.data(), r.data(), width, height}; }
};

// Equal disks of radius R on a hexagonal lattice, neighbours at d = 2R(1 - 1e-9) so that
// touching disks count as contacts; odd rows shifted by d/2. The box is the tight one.
Disks hex_patch(std::size_t cols, std::size_t rows, double R, double d) {
  Disks p;
  const double row = d * kSqrt3 / 2;
  for (std::size_t j = 0; j < rows; ++j)
    for (std::size_t i = 0; i < cols; ++i)
      p.add(R + static_cast<double>(i) * d + (j % 2 ? d / 2 : 0), R + static_cast<double>(j) * row, R);
  p.width = R + (static_cast<double>(cols) - 0.5) * d + R;
  p.height = 2 * p.width;
  return p;
}

Disks square_patch(std::size_t cols, std::size_t rows, double R, double d) {
  Disks p;
  for (std::size_t j = 0; j < rows; ++j)
    for (std::size_t i = 0; i < cols; ++i)
      p.add(R + static_cast<double>(i) * d, R + static_cast<double>(j) * d, R);
  p.width = static_cast<double>(cols) * d;
  p.height = 2 * p.width;
  return p;
}

// Uniform random centres and radii, overlaps allowed; a few particles outside the box.
Disks random_disks(std::size_t n, double W, double H, double r_lo, double r_hi, unsigned seed) {
  std::mt19937_64 gen(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  Disks p;
  p.width = W;
  p.height = H;
  for (std::size_t i = 0; i < n; ++i) p.add(W * u(gen), H * u(gen), r_lo + (r_hi - r_lo) * u(gen));
  return p;
}

std::vector<int> brute_contacts(const Disks& p) {
  std::vector<int> z(p.x.size(), 0);
  for (std::size_t i = 0; i < p.x.size(); ++i)
    for (std::size_t j = i + 1; j < p.x.size(); ++j) {
      const double dx = p.x[j] - p.x[i], dy = p.y[j] - p.y[i];
      if (p.r[i] + p.r[j] - std::sqrt(dx * dx + dy * dy) > 0) ++z[i], ++z[j];
    }
  return z;
}

std::size_t brute_inside(const Disks& p, const InnerBox& b) {
  std::size_t n = 0;
  for (std::size_t i = 0; i < p.x.size(); ++i)
    n += p.x[i] > b.x0 && p.x[i] < b.x1 && p.y[i] > b.y0 && p.y[i] < b.y1;
  return n;
}

long double textbook_lens(long double r1, long double r2, long double d) {
  const long double a = r1 * r1 * std::acos((d * d + r1 * r1 - r2 * r2) / (2 * d * r1));
  const long double b = r2 * r2 * std::acos((d * d + r2 * r2 - r1 * r1) / (2 * d * r2));
  const long double c = std::sqrt((-d + r1 + r2) * (d + r1 - r2) * (d - r1 + r2) * (d + r1 + r2));
  return a + b - c / 2;
}

// ---- top height, inner box --------------------------------------------------------------

TEST(Observables, TopHeight) {
  Disks p;
  p.width = 10;
  p.height = 10;
  EXPECT_EQ(top_height(p.config()), 0.0);
  p.add(1, 1, 0.5);
  p.add(5, 3, 2.0);
  p.add(8, 4, 0.25);
  EXPECT_DOUBLE_EQ(top_height(p.config()), 5.0);
  const InnerBox b = inner_box(p.config(), 1.5);
  EXPECT_DOUBLE_EQ(b.x0, 1.5);
  EXPECT_DOUBLE_EQ(b.x1, 8.5);
  EXPECT_DOUBLE_EQ(b.y0, 1.5);
  EXPECT_DOUBLE_EQ(b.y1, 3.5);
}

// ---- lens areas -----------------------------------------------------------------------

TEST(LensArea, MatchesClosedForm) {
  const double pairs[][2] = {{1, 1}, {1, 0.5}, {0.5, 1}, {3, 1}, {2e-6, 7e-6}};
  for (const auto& pr : pairs) {
    const double r1 = pr[0], r2 = pr[1];
    const double lo = std::abs(r1 - r2), hi = r1 + r2;
    const double scale = kPi * std::min(r1, r2) * std::min(r1, r2);
    for (int k = 1; k < 100; ++k) {
      const double d = lo + (hi - lo) * k / 100.0;
      EXPECT_NEAR(lens_area(r1, r2, d), static_cast<double>(textbook_lens(r1, r2, d)), 1e-12 * scale)
          << "r1=" << r1 << " r2=" << r2 << " d=" << d;
    }
  }
  EXPECT_NEAR(lens_area(1, 1, 1), 2 * kPi / 3 - kSqrt3 / 2, 1e-15);
}

TEST(LensArea, ContainedApartAndContinuous) {
  EXPECT_DOUBLE_EQ(lens_area(1, 1, 0), kPi);
  EXPECT_DOUBLE_EQ(lens_area(1, 0.5, 0.3), kPi * 0.25);
  EXPECT_DOUBLE_EQ(lens_area(0.5, 1, 0.5), kPi * 0.25);  // internally tangent
  EXPECT_EQ(lens_area(1, 1, 2), 0.0);                    // touching: no overlap
  EXPECT_EQ(lens_area(1, 0.5, 2.5), 0.0);
  EXPECT_NEAR(lens_area(1, 0.5, 0.5 + 1e-9), kPi * 0.25, 1e-12);
  EXPECT_NEAR(lens_area(1, 0.5, 1.5 - 1e-9), 0.0, 1e-12);
  for (double d : {0.6, 0.9, 1.2, 1.45}) EXPECT_EQ(lens_area(1, 0.5, d), lens_area(0.5, 1, d));
}

TEST(LensArea, ThinOverlapAsymptotics) {
  // Equal disks overlapping by xi << R: A = (4/3) sqrt(R) xi^(3/2) (1 + O(xi/R)).
  const double R = 1;
  for (double nominal : {1e-9, 1e-7, 1e-5}) {
    const double d = 2 * R - nominal;
    const double xi = 2 * R - d;  // exact (Sterbenz), unlike nominal
    const double expected = 4.0 / 3.0 * std::sqrt(R) * std::pow(xi, 1.5);
    EXPECT_NEAR(lens_area(R, R, d), expected, 2 * xi * expected) << "xi=" << xi;
  }
}

// ---- contacts and coordination ---------------------------------------------------------

TEST(Coordination, HexagonalLatticeHasSixContacts) {
  const double R = 2e-6, d = 2 * R * (1 - 1e-9);
  const Disks p = hex_patch(40, 40, R, d);
  const Coordination z = coordination(p.config(), 3 * d);
  EXPECT_EQ(z.counted, brute_inside(p, inner_box(p.config(), 3 * d)));
  EXPECT_GT(z.counted, 900u);
  EXPECT_DOUBLE_EQ(z.mean, 6.0);
  // Each row has 39 horizontal bonds, each of the 39 row gaps 79 diagonal ones.
  EXPECT_EQ(z.contacts, 40u * 39u + 39u * 79u);
  const std::vector<int> counts = contact_counts(p.config());
  EXPECT_EQ(*std::max_element(counts.begin(), counts.end()), 6);
  EXPECT_EQ(counts, brute_contacts(p));
}

TEST(Coordination, SquareLatticeHasFourContacts) {
  const double R = 1.5e-6, d = 2 * R * (1 - 1e-9);
  const Disks p = square_patch(30, 30, R, d);
  const Coordination z = coordination(p.config(), 2.5 * d);
  EXPECT_GT(z.counted, 500u);
  EXPECT_DOUBLE_EQ(z.mean, 4.0);
  EXPECT_EQ(z.contacts, 2u * 30u * 29u);
}

TEST(Coordination, ApartDisksAreNotInContact) {
  const double R = 1;
  for (double gap : {0.0, 1e-12, 0.5}) {  // touching exactly (xi = 0) is not a contact
    Disks p = square_patch(5, 5, R, 2 * R + gap);
    EXPECT_EQ(coordination(p.config(), 0).contacts, 0u) << "gap=" << gap;
  }
}

TEST(Coordination, InnerBoxExcludesWallParticles) {
  // A touching chain on the floor and one free disk high up: the chain's contacts count
  // in the total, but z averages only over the inner box, which holds the free disk.
  const double R = 1, d = 2 * R * (1 - 1e-9);
  Disks p;
  p.width = 30;
  p.height = 30;
  for (int i = 0; i < 10; ++i) p.add(R + i * d, R, R);
  p.add(15, 20, R);
  const Coordination z = coordination(p.config(), 3 * R);
  EXPECT_EQ(z.contacts, 9u);
  EXPECT_EQ(z.counted, 0u);  // h = 21, inner box y < 18: the free disk (y = 20) is out too
  EXPECT_EQ(z.mean, 0.0);

  p.add(15, 27, R);  // raises h to 28, so the disk at y = 20 enters the inner box
  const Coordination z2 = coordination(p.config(), 3 * R);
  EXPECT_EQ(z2.counted, 1u);
  EXPECT_EQ(z2.mean, 0.0);
  EXPECT_EQ(z2.contacts, 9u);

  // Without a margin the lattice edge disks (fewer than 6 contacts) pull z below 6.
  const Disks hex = hex_patch(20, 20, R, d);
  EXPECT_LT(coordination(hex.config(), 0).mean, 5.8);
  EXPECT_EQ(coordination(hex.config(), 0).counted, 400u);
  EXPECT_DOUBLE_EQ(coordination(hex.config(), 2 * d).mean, 6.0);
}

TEST(Coordination, GridMatchesBruteForceOnPolydisperseMixture) {
  Disks p = random_disks(3000, 300e-6, 500e-6, 1e-6, 7e-6, 7);
  p.add(-20e-6, 100e-6, 3e-6);  // outside the box, touching nothing
  p.add(-18e-6, 101e-6, 2e-6);  // ... but this one
  p.add(5.0, 5.0, 1e-6);        // a far outlier: the grid must stay small
  const std::vector<int> brute = brute_contacts(p);
  EXPECT_EQ(contact_counts(p.config()), brute);
  EXPECT_EQ(brute[3000], 1);

  double lenses = 0, disks = 0;
  for (std::size_t i = 0; i < p.x.size(); ++i) {
    disks += kPi * p.r[i] * p.r[i];
    for (std::size_t j = i + 1; j < p.x.size(); ++j)
      lenses += lens_area(p.r[i], p.r[j], std::hypot(p.x[j] - p.x[i], p.y[j] - p.y[i]));
  }
  const PackingDensity s = packing_density(p.config());
  EXPECT_DOUBLE_EQ(s.height, 5.0 + 1e-6);
  EXPECT_NEAR(s.overlap_corrected, (disks - lenses) / (p.width * s.height), 1e-12 * s.plain);
}

// ---- packing density --------------------------------------------------------------------

TEST(PackingDensity, LargeHexPatchApproachesClosePacking) {
  // 10^6 disks: also exercises the O(N) grid at the largest configurations.
  const std::size_t n = 1000;
  const double R = 2e-6, d = 2 * R * (1 - 1e-9);
  const Disks p = hex_patch(n, n, R, d);
  const PackingDensity s = packing_density(p.config());
  const double h = 2 * R + static_cast<double>(n - 1) * d * kSqrt3 / 2;
  EXPECT_NEAR(s.height, h, 1e-12 * h);
  const double exact = static_cast<double>(n * n) * kPi * R * R / (p.width * h);
  EXPECT_NEAR(s.plain, exact, 1e-10);  // rounding of a 10^6-term sum
  // Finite-size factor of the tight box: (1 - 1/(2n)) (1 - 0.155/n), so within 1e-3.
  EXPECT_NEAR(s.plain, kPi / std::sqrt(12.0), 1e-3);
  EXPECT_NEAR(s.overlap_corrected, s.plain, 1e-12);  // the 1e-9 overlaps are negligible
  EXPECT_DOUBLE_EQ(coordination(p.config(), 3 * d).mean, 6.0);
}

TEST(PackingDensity, SquareLattice) {
  const double R = 1e-6, d = 2 * R * (1 - 1e-9);
  const Disks p = square_patch(200, 200, R, d);
  const PackingDensity s = packing_density(p.config());
  EXPECT_NEAR(s.plain, kPi / 4, 1e-8);
}

TEST(PackingDensity, OverlapCorrected) {
  Disks two;
  two.width = 10;
  two.height = 10;
  two.add(3, 1, 1);
  two.add(4.5, 1, 1);
  const PackingDensity s = packing_density(two.config());
  EXPECT_DOUBLE_EQ(s.height, 2.0);
  EXPECT_DOUBLE_EQ(s.plain, 2 * kPi / 20);
  EXPECT_NEAR(s.overlap_corrected, (2 * kPi - textbook_lens(1, 1, 1.5)) / 20, 1e-15);

  // Strongly compressed hex patch: every contact removes one lens.
  const double R = 1, d = 1.8 * R;
  const Disks p = hex_patch(12, 12, R, d);
  const PackingDensity sh = packing_density(p.config());
  const std::size_t contacts = coordination(p.config(), 0).contacts;
  EXPECT_EQ(contacts, 12u * 11u + 11u * 23u);
  const double area = p.width * sh.height;
  EXPECT_NEAR(sh.overlap_corrected,
              (144 * kPi * R * R - static_cast<double>(contacts) * lens_area(R, R, d)) / area, 1e-14);
  EXPECT_LT(sh.overlap_corrected, sh.plain);
}

// ---- radius classes -----------------------------------------------------------------------

TEST(RadiusClasses, IndexEdges) {
  EXPECT_EQ(radius_class(0.9999e-6), -1);
  EXPECT_EQ(radius_class(1e-6), 0);
  EXPECT_EQ(radius_class(1.9999e-6), 0);
  EXPECT_EQ(radius_class(2e-6), 1);
  EXPECT_EQ(radius_class(3e-6), 2);
  EXPECT_EQ(radius_class(4e-6), 3);
  EXPECT_EQ(radius_class(5e-6), 4);
  EXPECT_EQ(radius_class(6e-6), 5);
  EXPECT_EQ(radius_class(6.5e-6), 5);
  EXPECT_EQ(radius_class(7e-6), 5);  // top edge inclusive
  EXPECT_EQ(radius_class(7.0001e-6), -1);
  EXPECT_EQ(radius_class(std::nan("")), -1);
  const RadiusClasses quarter{0.5, 0.25, 4};
  EXPECT_EQ(radius_class(0.5, quarter), 0);
  EXPECT_EQ(radius_class(0.8, quarter), 1);
  EXPECT_EQ(radius_class(1.5, quarter), 3);
  EXPECT_EQ(radius_class(1.6, quarter), -1);
}

TEST(RadiusClasses, HistogramAndCoordinationOfAMixture) {
  const double um = 1e-6, tight = 1 - 1e-9;
  Disks p;
  p.width = 100 * um;
  p.height = 100 * um;
  p.add(50 * um, 50 * um, 6.5 * um);  // a big disk touched by four small ones
  for (const auto& [ux, uy] : std::vector<std::pair<int, int>>{{1, 0}, {-1, 0}, {0, 1}, {0, -1}})
    p.add((50 + 8 * tight * ux) * um, (50 + 8 * tight * uy) * um, 1.5 * um);
  p.add(20 * um, 30 * um, 2.5 * um);  // a touching pair
  p.add((20 + 5 * tight) * um, 30 * um, 2.5 * um);
  p.add(75 * um, 30 * um, 3.5 * um);  // alone
  p.add(50 * um, 93 * um, 7.0 * um);  // sets h = 100 um, outside the inner box
  p.add(80 * um, 70 * um, 0.5 * um);  // radii outside every class
  p.add(20 * um, 70 * um, 7.5 * um);

  const auto hist = class_histogram(p.config());
  EXPECT_EQ(hist, (std::vector<std::size_t>{4, 2, 1, 0, 0, 2}));

  const ClassCoordination z = coordination_by_class(p.config(), 10 * um);
  EXPECT_EQ(z.counted, (std::vector<std::size_t>{4, 2, 1, 0, 0, 1}));
  EXPECT_EQ(z.mean, (std::vector<double>{1, 1, 0, 0, 0, 4}));
  EXPECT_EQ(coordination(p.config(), 10 * um).counted, 10u);
}

// ---- radial distribution function ------------------------------------------------------

TEST(Rdf, HexagonalLatticePeaks) {
  const double R = 1, d = 2 * R * (1 - 1e-9);
  const Disks p = hex_patch(40, 40, R, d);
  const RdfParams params{d / 10.3, 26};  // peaks fall inside rings 10, 17 and 20
  const Rdf g = radial_distribution(p.config(), 3 * d, params);
  ASSERT_EQ(g.r.size(), 26u);
  EXPECT_EQ(g.references, coordination(p.config(), 3 * d).counted);
  for (std::size_t k = 0; k < 26; ++k) {
    const bool peak = k == 10 || k == 17 || k == 20;
    EXPECT_EQ(g.count[k], peak ? 6 * g.references : 0u) << "ring " << k;
  }
  EXPECT_NEAR(g.r[10], d, params.dr / 2);
  EXPECT_NEAR(g.r[17], kSqrt3 * d, params.dr / 2);
  EXPECT_NEAR(g.r[20], 2 * d, params.dr / 2);
  EXPECT_NEAR(std::accumulate(g.g_paper.begin(), g.g_paper.end(), 0.0), 1.0, 1e-14);
  EXPECT_GT(g.g_paper[10], g.g_paper[17]);  // same counts, weighted by 1/r
  EXPECT_GT(g.g_paper[17], g.g_paper[20]);
  EXPECT_DOUBLE_EQ(g.density, 1600.0 / (p.width * top_height(p.config())));
}

TEST(Rdf, IdealGasNormalisationOfUniformPoints) {
  // Poisson points in the unit square; refs 0.2 from the edges, rings reach 0.2.
  const Disks p = random_disks(20000, 1, 1, 1e-7, 1e-7, 11);
  const Rdf g = radial_distribution(p.config(), 0.2, {0.01, 20});
  EXPECT_GT(g.references, 6500u);
  for (std::size_t k = 0; k < g.g.size(); ++k) EXPECT_NEAR(g.g[k], 1.0, 0.03) << "ring " << k;
  EXPECT_NEAR(std::accumulate(g.g_paper.begin(), g.g_paper.end(), 0.0), 1.0, 1e-14);
}

TEST(Rdf, SpectralRdfsAddUpAndMatchRadiusFilter) {
  const Disks p = random_disks(4000, 300e-6, 500e-6, 1e-6, 7e-6, 3);
  const RdfParams params{1e-6, 21};
  const double margin = 25e-6;
  const Rdf all = radial_distribution(p.config(), margin, params);
  const std::vector<Rdf> by_class = spectral_rdf(p.config(), margin, params);
  ASSERT_EQ(by_class.size(), 6u);
  std::size_t refs = 0;
  std::vector<std::size_t> sum(21, 0);
  for (const Rdf& g : by_class) {
    refs += g.references;
    for (std::size_t k = 0; k < 21; ++k) sum[k] += g.count[k];
    if (g.references > 0) {
      EXPECT_NEAR(std::accumulate(g.g_paper.begin(), g.g_paper.end(), 0.0), 1.0, 1e-14);
    }
  }
  EXPECT_EQ(refs, all.references);
  EXPECT_EQ(sum, all.count);
  const Rdf filtered = radial_distribution(p.config(), margin, params, 2e-6, 3e-6);
  EXPECT_EQ(filtered.count, by_class[1].count);
  EXPECT_EQ(filtered.references, by_class[1].references);
}

TEST(Rdf, EmptyAndInvalid) {
  Disks p;
  p.width = 1;
  p.height = 1;
  const Rdf g = radial_distribution(p.config(), 0.1, {0.1, 5});
  EXPECT_EQ(g.references, 0u);
  EXPECT_EQ(g.g, std::vector<double>(5, 0.0));
  EXPECT_EQ(g.g_paper, std::vector<double>(5, 0.0));
  EXPECT_THROW(radial_distribution(p.config(), 0.1, {0.0, 5}), std::invalid_argument);
}

// ---- kinetic energy and dE/dt ------------------------------------------------------------

TEST(KineticEnergy, TranslationalAndRotational) {
  const std::vector<double> m{2, 3}, vx{1, 0}, vy{2, -1}, inertia{0.5, 1}, omega{2, -3};
  const KineticEnergy e = kinetic_energy(m, vx, vy, inertia, omega);
  EXPECT_DOUBLE_EQ(e.translational, 6.5);
  EXPECT_DOUBLE_EQ(e.rotational, 5.5);
  EXPECT_DOUBLE_EQ(e.total(), 12.0);
  EXPECT_EQ(kinetic_energy(m, vx, vy).rotational, 0.0);
  EXPECT_THROW(kinetic_energy(m, vx, std::vector<double>{1.0}), std::invalid_argument);
  EXPECT_THROW(kinetic_energy(m, vx, vy, inertia, {}), std::invalid_argument);
}

TEST(TimeDerivative, QuadraticOnUniformGrid) {
  std::vector<double> t, e;
  for (int k = 0; k <= 100; ++k) {
    t.push_back(k * 1e-4);
    e.push_back(t.back() * t.back());
  }
  const std::vector<double> de = time_derivative(t, e);
  ASSERT_EQ(de.size(), t.size());
  for (std::size_t k = 0; k < t.size(); ++k) EXPECT_NEAR(de[k], 2 * t[k], 1e-12) << "k=" << k;
}

TEST(TimeDerivative, QuadraticOnIrregularGridAndSmoothSeries) {
  std::mt19937_64 gen(5);
  std::uniform_real_distribution<double> step(0.5e-3, 2e-3);
  std::vector<double> t{0.0}, f, s;
  while (t.size() < 200) t.push_back(t.back() + step(gen));
  for (double ti : t) {
    f.push_back(3 * ti * ti - 2 * ti + 1);
    s.push_back(std::sin(10 * ti));
  }
  const std::vector<double> df = time_derivative(t, f);
  const std::vector<double> ds = time_derivative(t, s);
  for (std::size_t k = 0; k < t.size(); ++k) {
    EXPECT_NEAR(df[k], 6 * t[k] - 2, 1e-9) << "k=" << k;
    EXPECT_NEAR(ds[k], 10 * std::cos(10 * t[k]), 3e-3) << "k=" << k;  // O(h^2) error
  }
}

TEST(TimeDerivative, ShortSeries) {
  EXPECT_TRUE(time_derivative(std::vector<double>{}, std::vector<double>{}).empty());
  EXPECT_EQ(time_derivative(std::vector<double>{1.0}, std::vector<double>{5.0}),
            std::vector<double>{0.0});
  EXPECT_EQ(time_derivative(std::vector<double>{1, 3}, std::vector<double>{2, 6}),
            (std::vector<double>{2, 2}));
  EXPECT_THROW(time_derivative(std::vector<double>{1, 2}, std::vector<double>{1}),
               std::invalid_argument);
}

}  // namespace
