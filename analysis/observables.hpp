// Observables of SPEC section 9 computed from plain arrays (any order, SI units).
//
// These functions are independent of the engine's storage: they take positions and
// radii of one configuration, so they serve the live run, `dempack analyze` on a
// trajectory frame, and the tests alike.
#pragma once

#include <cstddef>
#include <limits>
#include <span>
#include <vector>

namespace dempack::analysis {

struct Config {  // one configuration, borrowed arrays of length n
  std::size_t n = 0;
  const double* x = nullptr;
  const double* y = nullptr;
  const double* r = nullptr;
  double width = 0, height = 0;  // box [0,W] x [0,H]
};

// Highest occupied point h = max_i (y_i + R_i); 0 for an empty configuration.
double top_height(const Config& c);

struct PackingDensity {
  double plain = 0;        // sum of disk areas / (W h)
  double overlap_corrected = 0;  // (sum of disk areas - sum of pair lens areas) / (W h)
  double height = 0;       // h used
};
PackingDensity packing_density(const Config& c);

// Area of the lens where two disks of radii r1, r2 at centre distance d overlap
// (0 when apart, the smaller disk's area when one contains the other).
double lens_area(double r1, double r2, double d);

struct InnerBox {  // centres with margin < x < W - margin, margin < y < h - margin
  double x0 = 0, x1 = 0, y0 = 0, y1 = 0;
};
InnerBox inner_box(const Config& c, double margin);

struct Coordination {
  double mean = 0;          // mean particle-particle contacts (xi > 0) over inner-box particles
  std::size_t counted = 0;  // number of inner-box particles
  std::size_t contacts = 0; // total contacts (each pair once) in the whole configuration
};
Coordination coordination(const Config& c, double margin);

// Contacts per particle (xi > 0, particle-particle), all particles, same order as input.
std::vector<int> contact_counts(const Config& c);

// ---- radial distribution function (P13, P14) ----------------------------------------
//
// Reference particles are those whose centres lie in inner_box(c, margin); neighbours are
// all particles of the configuration (the reference itself excluded). n(r_k) counts the
// neighbour centres at distance d in ring k = [k dr, (k+1) dr), summed over references.
// With the ring centre r_k = (k + 1/2) dr the ring area is exactly 2 pi r_k dr, so both
// normalisations below divide by the same shell area:
//   g_paper(r_k) = n(r_k) / (2 pi r_k dr Z),  Z = sum_k n(r_k) / (2 pi r_k dr)  (sums to 1)
//   g(r_k)       = n(r_k) / (N_ref rho 2 pi r_k dr),  rho = N / (W h)
// rho is the number density of the whole configuration (all N particles over the box
// width times the top height h), so g -> 1 at large r for a homogeneous packing whose
// references stay at least n_rings dr away from the walls and the top (margin >= reach).
struct RdfParams {
  double dr = 0.1e-6;        // ring width (m); SPEC default for monosized packings
  std::size_t rings = 210;   // number of rings; the reach is rings * dr
};

struct Rdf {
  std::vector<double> r;             // ring centres r_k = (k + 1/2) dr
  std::vector<std::size_t> count;    // n(r_k), summed over references
  std::vector<double> g_paper;       // paper normalisation, sums to 1 (all 0 if no counts)
  std::vector<double> g;             // ideal-gas normalisation, -> 1 at large r
  std::size_t references = 0;        // N_ref
  double density = 0;                // rho = N / (W h)
};

// RDF with reference particles restricted to radii r_lo <= R < r_hi.
// Throws std::invalid_argument unless dr > 0 and finite.
Rdf radial_distribution(const Config& c, double margin, const RdfParams& p = {},
                        double r_lo = 0,
                        double r_hi = std::numeric_limits<double>::infinity());

// ---- radius classes (spectra) ---------------------------------------------------------

// Classes [r0, r0 + w), [r0 + w, r0 + 2w), ..., [r0 + (count-1) w, r0 + count w]; the top
// edge is inclusive. Defaults: [1,2), [2,3), ..., [6,7] um.
struct RadiusClasses {
  double r0 = 1e-6;
  double width = 1e-6;
  std::size_t count = 6;
};

// Class index of radius r, or -1 when r lies outside every class. A radius within
// 1e-9 w of an edge counts as lying on it, so round values (2 um) open their class
// whatever the rounding of r0 + k w.
int radius_class(double r, const RadiusClasses& classes = {});

// Particles per class (frequency histogram), all particles of the configuration;
// radii outside every class are not counted.
std::vector<std::size_t> class_histogram(const Config& c, const RadiusClasses& classes = {});

struct ClassCoordination {
  std::vector<double> mean;          // mean contacts per inner-box particle of the class (0 if none)
  std::vector<std::size_t> counted;  // inner-box particles of the class
};
// Per-class mean coordination number over inner-box particles (contacts with any class).
ClassCoordination coordination_by_class(const Config& c, double margin,
                                        const RadiusClasses& classes = {});

// Spectral RDFs: element k has reference particles of class k (inner box), neighbours of
// any class; rho and the normalisations are as in radial_distribution.
std::vector<Rdf> spectral_rdf(const Config& c, double margin, const RdfParams& p = {},
                              const RadiusClasses& classes = {});

// ---- kinetic energy and its time derivative -------------------------------------------

struct KineticEnergy {
  double translational = 0;  // sum m |v|^2 / 2
  double rotational = 0;     // sum I omega^2 / 2
  double total() const { return translational + rotational; }
};
// mass, vx, vy have one entry per particle; inertia and omega likewise, or are both
// empty (no rotational part). Throws std::invalid_argument on mismatched lengths.
KineticEnergy kinetic_energy(std::span<const double> mass, std::span<const double> vx,
                             std::span<const double> vy, std::span<const double> inertia = {},
                             std::span<const double> omega = {});

// df/dt of a series sampled at increasing times t (any spacing): three-point central
// differences inside, three-point one-sided differences at the ends (both exact for
// quadratics; on a uniform grid the inner formula is (f[i+1] - f[i-1]) / (2 dt)); two
// samples give their difference quotient at both, fewer give zeros.
// Throws std::invalid_argument when t and f differ in length.
std::vector<double> time_derivative(std::span<const double> t, std::span<const double> f);

}  // namespace dempack::analysis
