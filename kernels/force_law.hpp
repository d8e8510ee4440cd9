// The pair and wall force laws of SPEC sections 3-5, written once.
//
// Every function here is a stateless template over the lane type T: `double` for the
// scalar reference path and `simd::Vd` for the vectorized kernels. Both run the same
// sequence of IEEE operations, so a lane of the wide path equals the scalar result
// bit for bit. The formulation is antisymmetric by construction: evaluating the pair
// (j, i) negates dx and dv exactly, every product and sum that mixes i and j is
// commutative, so the force on j is exactly minus the force on i and both particles
// advance the same tangential elongation (each stores its own copy of it).
#pragma once

#include <cmath>

#include "kernels/simd.hpp"

namespace dempack::kernels {

enum class Damping { None, Gamma, Restitution };

// Compile-time set of effects acting between particles. One instantiation per set in use.
template <Damping D, bool Friction, bool Rotation, bool Attraction>
struct PairEffects {
  static constexpr Damping damping = D;
  static constexpr bool friction = Friction;
  static constexpr bool rotation = Rotation;
  static constexpr bool attraction = Attraction;
};

// Runtime constants of the laws (SI), shared by pairs and walls.
struct LawParams {
  double kn = 0, kt = 0, inv_kt = 0;  // inv_kt = 0 when kt = 0 (no spring history)
  double gamma_n = 0;                 // Damping::Gamma
  double zeta2_sqrt_kn = 0;           // Damping::Restitution: gamma_n = this * sqrt(m_eff)
  double gamma_t = 0, mu_s = 0, mu_d = 0;
  double dt = 0;
  double eps24 = 0;         // 24 |epsilon_min|
  double sigma2_factor = 0; // sigma^2 = sigma2_factor (R_i + R_j)^2 = 2^(-1/3) (R_i+R_j)^2
  double cut2_factor = 9;   // r_c^2 = cut2_factor (R_i + R_j)^2
  double shift_k = 0;       // shifted force: F(r_c) = shift_k / (R_i + R_j); 0 = plain truncation
  // Guard: an overlap beyond overlap_bound x the smaller radius (pairs) or the radius
  // (walls) is flagged by the kernels every step; the engine then names it and stops.
  double overlap_bound = 1.9;
};

// ---- lane-generic helpers ------------------------------------------------------
inline double sel(bool m, double a, double b) { return m ? a : b; }
inline double vmax(double a, double b) { return a > b ? a : b; }
inline double vabs(double a) { return std::fabs(a); }
inline double vsqrt(double a) { return std::sqrt(a); }
inline double vcopysign(double mag, double s) { return std::copysign(mag, s); }

inline simd::Vd sel(const simd::Md& m, const simd::Vd& a, const simd::Vd& b) { return xsimd::select(m, a, b); }
inline simd::Vd vmax(const simd::Vd& a, const simd::Vd& b) { return xsimd::max(a, b); }
inline simd::Vd vabs(const simd::Vd& a) { return xsimd::abs(a); }
inline simd::Vd vsqrt(const simd::Vd& a) { return xsimd::sqrt(a); }
inline simd::Vd vcopysign(const simd::Vd& mag, const simd::Vd& s) { return xsimd::copysign(mag, s); }

// Result of one pair evaluation, seen from particle i.
template <class T>
struct PairForce {
  T fx, fy;  // force on i
  T ft;      // signed tangential component along t (torque on i is R_i ft)
};

// The attraction's force along n on i, divided by d, for a pair at d^2 (zero beyond the
// cutoff): the force on i is this times (dx, dy). F(d) n = F(d) (dx, dy) / d, and F(d) / d
// holds only even powers of d, so the law needs one division (1 / d^2) and no square root
// (with n as (dx, dy) / d it took a square root and two divisions, half the far pairs'
// kernel: docs/performance.md, "Session 19"). The shifted
// force subtracts F(r_c) / d = shift_k / (rsum d), which needs d itself: only when on.
template <class T>
inline T attraction_over_d(const LawParams& p, T d2, T rsum) {
  const T inv_d2 = T(1.0) / d2;
  const T s2 = T(p.sigma2_factor) * rsum * rsum * inv_d2;
  const T s6 = s2 * s2 * s2;
  T g = T(p.eps24) * s6 * (T(1.0) - T(2.0) * s6) * inv_d2;
  if (p.shift_k != 0.0) g = g - T(p.shift_k) / (rsum * vsqrt(d2));
  const auto in_range = d2 < T(p.cut2_factor) * rsum * rsum;
  return sel(in_range, g, T(0.0));
}

// Pair (i, j): dx = x_j - x_i, dv = v_i - v_j, rsum = R_i + R_j,
// wsum = R_i omega_i + R_j omega_j, meff = m_i m_j / (m_i + m_j) (restitution only).
// `delta` is the tangential elongation of this pair, updated in place (0 when apart).
template <class E, class T>
inline PairForce<T> pair_force(const LawParams& p, T dx, T dy, T dvx, T dvy, T rsum, T wsum,
                               T meff, T& delta) {
  const T d2 = dx * dx + dy * dy;
  const T d = vsqrt(d2);
  const T inv_d = d * (T(1.0) / d2);  // 1 / d, its division beside the square root instead of after it
  const T nx = dx * inv_d, ny = dy * inv_d;
  const T xi = rsum - d;
  const auto contact = xi > T(0.0);

  T fn = T(p.kn) * xi;
  if constexpr (E::damping != Damping::None) {
    const T vn = dvx * nx + dvy * ny;
    T gn;
    if constexpr (E::damping == Damping::Gamma) gn = T(p.gamma_n);
    else gn = T(p.zeta2_sqrt_kn) * vsqrt(meff);
    fn = fn + gn * vn;
  }
  const T fnormal = sel(contact, -fn, T(0.0));  // along n, on i

  T ft = T(0.0);
  if constexpr (E::friction) {
    T vt = dvy * nx - dvx * ny;
    if constexpr (E::rotation) vt = vt + wsum;
    T dnew = delta + vt * T(p.dt);
    T test = -(T(p.kt) * dnew) - T(p.gamma_t) * vt;
    const T fnp = vmax(fn, T(0.0));
    const auto slip = vabs(test) > T(p.mu_s) * fnp;
    const T fslide = vcopysign(T(p.mu_d) * fnp, test);
    test = sel(slip, fslide, test);
    dnew = sel(slip, -(fslide + T(p.gamma_t) * vt) * T(p.inv_kt), dnew);
    ft = sel(contact, test, T(0.0));
    delta = sel(contact, dnew, T(0.0));
  } else {
    (void)wsum;
  }
  (void)meff;
  T fx = fnormal * nx - ft * ny, fy = fnormal * ny + ft * nx;
  if constexpr (E::attraction) {
    // Apart, the attraction alone (ft is +0 there): g (dx, dy), as apart_attraction_force.
    const T g = attraction_over_d(p, d2, rsum);
    fx = sel(contact, fx, g * dx);
    fy = sel(contact, fy, g * dy);
  }
  return {fx, fy, ft};
}

// pair_force for a pair known to be apart (d >= R_i + R_j), with the attraction on: the
// same operations on the values that reach the result, so the same bits, without the
// contact, damping and friction terms that the law would select away. Its elongation is
// zero, as pair_force leaves it.
template <class T>
inline PairForce<T> apart_attraction_force(const LawParams& p, T dx, T dy, T rsum) {
  const T g = attraction_over_d(p, dx * dx + dy * dy, rsum);
  return {g * dx, g * dy, T(0.0)};
}

// Wall contact of a particle (scalar; four walls per particle at most).
// `s` is the signed distance of the centre from the wall plane (positive inside),
// (nx, ny) the unit normal from the particle towards the wall, v the particle's
// velocity, `rw` = R_i omega_i. The wall is an infinite-mass, non-rotating body: m_eff = m_i.
template <class E>
inline PairForce<double> wall_force(const LawParams& p, double s, double nx, double ny,
                                    double r, double vx, double vy, double rw, double m,
                                    double& delta) {
  const double xi = r - s;
  if (!(xi > 0.0)) {
    delta = 0.0;
    return {0.0, 0.0, 0.0};
  }
  double fn = p.kn * xi;
  if constexpr (E::damping != Damping::None) {
    const double vn = vx * nx + vy * ny;
    const double gn = E::damping == Damping::Gamma ? p.gamma_n : p.zeta2_sqrt_kn * std::sqrt(m);
    fn = fn + gn * vn;
  }
  double ft = 0.0;
  if constexpr (E::friction) {
    double vt = vy * nx - vx * ny;
    if constexpr (E::rotation) vt = vt + rw;
    double dnew = delta + vt * p.dt;
    double test = -(p.kt * dnew) - p.gamma_t * vt;
    const double fnp = fn > 0.0 ? fn : 0.0;
    if (std::fabs(test) > p.mu_s * fnp) {
      const double fslide = std::copysign(p.mu_d * fnp, test);
      dnew = -(fslide + p.gamma_t * vt) * p.inv_kt;
      test = fslide;
    }
    ft = test;
    delta = dnew;
  } else {
    (void)rw;
  }
  return {-fn * nx - ft * ny, -fn * ny + ft * nx, ft};
}

// Pair potential and force magnitude of the attraction alone (SPEC 4), for the pair-law
// table, tests and the scene check: phi(d) and F(d) along n (positive = towards j).
struct AttractionLaw {
  double phi, force;
};
inline AttractionLaw attraction_law(double eps, double rsum, double d, double cutoff_factor = 3.0,
                                    bool shifted = false) {
  if (!(d > rsum) || !(d < cutoff_factor * rsum) || eps == 0.0) return {0.0, 0.0};
  const double sigma = std::pow(2.0, -1.0 / 6.0) * rsum;
  const double s6 = std::pow(sigma / d, 6);
  double phi = 4.0 * eps * (s6 * s6 - s6);
  double f = 24.0 * eps * s6 * (1.0 - 2.0 * s6) / d;
  if (shifted) {
    const double rc = cutoff_factor * rsum;
    const double c6 = std::pow(sigma / rc, 6);
    const double fc = 24.0 * eps * c6 * (1.0 - 2.0 * c6) / rc;
    const double phic = 4.0 * eps * (c6 * c6 - c6);
    // F_sf = F - F(rc); Phi_sf = Phi - Phi(rc) - (d - rc) F(rc), so that F_sf = dPhi_sf/dd.
    f -= fc;
    phi = phi - phic - (d - rc) * fc;
  }
  return {phi, f};
}

}  // namespace dempack::kernels
