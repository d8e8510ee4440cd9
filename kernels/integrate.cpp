#include "kernels/integrate.hpp"

#include "kernels/pair_kernel.hpp"

#include <cmath>

namespace dempack::kernels {

namespace {

template <class E, bool Gravity, bool Background>
Motion finish(ParticleStore& s, const StepParams& p, std::size_t begin, std::size_t end) {
  const double dtk = p.dt_kick, dtd = p.dt_drift;
  // Enabled walls: signed-distance origin, sign, and the normal towards the wall.
  struct WallDef { int axis; double origin, sign, nx, ny; };
  WallDef defs[4];
  int nw = 0;
  if (p.walls[kWallLeft]) defs[nw++] = {0, 0.0, 1.0, -1.0, 0.0};
  if (p.walls[kWallRight]) defs[nw++] = {0, p.width, -1.0, 1.0, 0.0};
  if (p.walls[kWallBottom]) defs[nw++] = {1, 0.0, 1.0, 0.0, -1.0};
  if (p.walls[kWallTop]) defs[nw++] = {1, p.height, -1.0, 0.0, 1.0};
  int wall_index[4];
  {
    int w = 0;
    for (int k = 0; k < 4; ++k)
      if (p.walls[k]) wall_index[w++] = k;
  }
  double maxd2 = 0.0, secd2 = 0.0;
  double dx0 = 1e300, dx1 = -1e300, dy0 = 1e300, dy1 = -1e300;
  bool bad = false;
  for (std::size_t i = begin; i < end; ++i) {
    const double r = s.r[i];
    double fx, fy, tq;
    if (p.pairs) {
      const PairSum ps = sum_pairs_of(*p.pairs, i);
      fx = ps.fx;
      fy = ps.fy;
      tq = E::rotation ? r * ps.ft : 0.0;
    } else {
      fx = s.fx[i];
      fy = s.fy[i];
      tq = s.tq[i];
    }
    const double rw = E::rotation ? r * s.omega[i] : 0.0;
    double* rec = s.rec.data() + ParticleStore::kRec * i;  // the pair kernel's copy, and the wall flag
    // Most particles touch no wall: one test replaces the loop, which would only reset
    // their wall histories, and the record's flag says whether there is any to reset (so
    // that the four wall arrays are not written for every particle and step).
    const bool near = s.x[i] < r || s.x[i] > p.width - r || s.y[i] < r || s.y[i] > p.height - r;
    if (!near && rec[ParticleStore::kRecWall] != 0.0) {
      for (int w = 0; w < nw; ++w) s.wall_delta[static_cast<std::size_t>(wall_index[w])][i] = 0.0;
      rec[ParticleStore::kRecWall] = 0.0;
    }
    for (int w = 0; near && w < nw; ++w) {
      const WallDef& d = defs[w];
      const double c = d.axis == 0 ? s.x[i] : s.y[i];
      const double dist = (c - d.origin) * d.sign;
      double& delta = s.wall_delta[static_cast<std::size_t>(wall_index[w])][i];
      if (dist < r) {
        const auto f = wall_force<E>(p.law, dist, d.nx, d.ny, r, s.vx[i], s.vy[i], rw, s.m[i], delta);
        fx += f.fx;
        fy += f.fy;
        if constexpr (E::rotation) tq += r * f.ft;
      } else {
        delta = 0.0;
      }
    }
    if (near) rec[ParticleStore::kRecWall] = ParticleStore::wall_flag(s, i);
    if constexpr (Background) {
      fx -= p.gamma_b * s.vx[i];
      fy -= p.gamma_b * s.vy[i];
    }
    double ax = fx * s.inv_m[i], ay = fy * s.inv_m[i];
    if constexpr (Gravity) ay -= p.g;
    const double vx = s.vx[i] + ax * dtk, vy = s.vy[i] + ay * dtk;
    s.vx[i] = vx;
    s.vy[i] = vy;
    const double x = s.x[i] + vx * dtd, y = s.y[i] + vy * dtd;
    s.x[i] = x;
    s.y[i] = y;
    // Guard: flag a wall overlap beyond the bound at the *new* position, the one the
    // engine's check (runtime/engine.cpp) then examines: a disk flagged at its old
    // position could have bounced back within the bound unseen (a single disk never
    // triggers a list rebuild, whose check used to catch it).
    // Only a disk within r of a wall can overlap it at all, so one test (the same as
    // `near` above, at the new position) skips the loop for almost every disk: the loop
    // was a quarter of this pass.
    const bool near_new = x < r || x > p.width - r || y < r || y > p.height - r;
    for (int w = 0; near_new && w < nw; ++w) {
      const WallDef& d = defs[w];
      const double dist = ((d.axis == 0 ? x : y) - d.origin) * d.sign;
      if (r - dist > p.law.overlap_bound * r && p.wall_overlap_flag) p.wall_overlap_flag->store(true, std::memory_order_relaxed);
    }
    rec[ParticleStore::kRecX] = x;
    rec[ParticleStore::kRecY] = y;
    rec[ParticleStore::kRecVx] = vx;
    rec[ParticleStore::kRecVy] = vy;
    if constexpr (E::rotation) {
      const double om = s.omega[i] + tq * s.inv_I[i] * dtk;
      s.omega[i] = om;
      s.theta[i] += om * dtd;
      rec[ParticleStore::kRecOmega] = om;
    }
    const double ddx = x - s.x_ref[i], ddy = y - s.y_ref[i];
    const double d2 = ddx * ddx + ddy * ddy;
    bad |= !std::isfinite(d2) || !std::isfinite(vx) || !std::isfinite(vy);
    if (d2 > maxd2) {
      secd2 = maxd2;
      maxd2 = d2;
    } else if (d2 > secd2) {
      secd2 = d2;
    }
    dx0 = ddx < dx0 ? ddx : dx0;
    dx1 = ddx > dx1 ? ddx : dx1;
    dy0 = ddy < dy0 ? ddy : dy0;
    dy1 = ddy > dy1 ? ddy : dy1;
  }
  Motion m;
  m.bad = bad;
  m.max_d2 = maxd2;
  m.second_d2 = secd2;
  m.dx_min = dx0;
  m.dx_max = dx1;
  m.dy_min = dy0;
  m.dy_max = dy1;
  return m;
}

template <class E>
FinishFn pick_field(const FinishKey& k) {
  if (k.gravity && k.background) return &finish<E, true, true>;
  if (k.gravity) return &finish<E, true, false>;
  if (k.background) return &finish<E, false, true>;
  return &finish<E, false, false>;
}

template <Damping D>
FinishFn pick_contact(const FinishKey& k) {
  if (k.friction && k.rotation) return pick_field<PairEffects<D, true, true, false>>(k);
  if (k.friction) return pick_field<PairEffects<D, true, false, false>>(k);
  if (k.rotation) return pick_field<PairEffects<D, false, true, false>>(k);  // free spin
  return pick_field<PairEffects<D, false, false, false>>(k);
}

}  // namespace

FinishFn select_finish_kernel(const FinishKey& key) {
  switch (key.damping) {
    case Damping::None: return pick_contact<Damping::None>(key);
    case Damping::Gamma: return pick_contact<Damping::Gamma>(key);
    case Damping::Restitution: return pick_contact<Damping::Restitution>(key);
  }
  return nullptr;
}

}  // namespace dempack::kernels
