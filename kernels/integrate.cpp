#include "kernels/integrate.hpp"

#include "kernels/pair_kernel.hpp"

#include <cmath>

namespace dempack::kernels {

namespace {

template <class E, bool Gravity, bool Background>
Motion finish(ParticleStore& s, const StepParams& p, std::size_t begin, std::size_t end) {
  // Everything the loop reads or writes through a local: the parameters by value and
  // the arrays through restrict pointers (they never overlap). Otherwise each store
  // through a double* may alias the parameters and the vectors' own pointers, and the
  // compiler reloads them for every particle (the box size alone was 8% of the pass).
  const double dtk = p.dt_kick, dtd = p.dt_drift;
  const double width = p.width, height = p.height, g = p.g, gamma_b = p.gamma_b;
  const double bound = p.law.overlap_bound;
  const LawParams law = p.law;
  // Enabled walls: signed-distance origin, sign, and the normal towards the wall.
  struct WallDef { int axis; double origin, sign, nx, ny; double* delta; };
  WallDef defs[4];
  int nw = 0;
  if (p.walls[kWallLeft]) defs[nw++] = {0, 0.0, 1.0, -1.0, 0.0, s.wall_delta[kWallLeft].data()};
  if (p.walls[kWallRight]) defs[nw++] = {0, width, -1.0, 1.0, 0.0, s.wall_delta[kWallRight].data()};
  if (p.walls[kWallBottom]) defs[nw++] = {1, 0.0, 1.0, 0.0, -1.0, s.wall_delta[kWallBottom].data()};
  if (p.walls[kWallTop]) defs[nw++] = {1, height, -1.0, 0.0, 1.0, s.wall_delta[kWallTop].data()};
  double* __restrict xs = s.x.data();
  double* __restrict ys = s.y.data();
  double* __restrict vxs = s.vx.data();
  double* __restrict vys = s.vy.data();
  double* __restrict oms = s.omega.data();
  double* __restrict ths = s.theta.data();
  double* __restrict recs = s.rec.data();
  const double* __restrict rs = s.r.data();
  const double* __restrict ms = s.m.data();
  const double* __restrict inv_ms = s.inv_m.data();
  const double* __restrict inv_Is = s.inv_I.data();
  const double* __restrict xrs = s.x_ref.data();
  const double* __restrict yrs = s.y_ref.data();
  const double* __restrict fxs = s.fx.data();
  const double* __restrict fys = s.fy.data();
  const double* __restrict tqs = s.tq.data();
  const bool pairs = p.pairs != nullptr;
  const PairSumView view = pairs ? PairSumView(*p.pairs) : PairSumView();
  double maxd2 = 0.0, secd2 = 0.0;
  double dx0 = 1e300, dx1 = -1e300, dy0 = 1e300, dy1 = -1e300;
  bool bad = false, wall_over = false;
  for (std::size_t i = begin; i < end; ++i) {
    const double r = rs[i];
    double fx, fy, tq;
    if (pairs) {
      const PairSum ps = sum_pairs_of(view, i);
      fx = ps.fx;
      fy = ps.fy;
      tq = E::rotation ? r * ps.ft : 0.0;
    } else {
      fx = fxs[i];
      fy = fys[i];
      tq = tqs[i];
    }
    const double x0 = xs[i], y0 = ys[i], vx0 = vxs[i], vy0 = vys[i];
    const double rw = E::rotation ? r * oms[i] : 0.0;
    double* rec = recs + ParticleStore::kRec * i;  // the pair kernel's copy, and the wall flag
    // Most particles touch no wall: one test replaces the loop, which would only reset
    // their wall histories, and the record's flag says whether there is any to reset (so
    // that the four wall arrays are not written for every particle and step).
    const bool near = x0 < r || x0 > width - r || y0 < r || y0 > height - r;
    if (!near && rec[ParticleStore::kRecWall] != 0.0) {
      for (int w = 0; w < nw; ++w) defs[w].delta[i] = 0.0;
      rec[ParticleStore::kRecWall] = 0.0;
    }
    if (near) {
      for (int w = 0; w < nw; ++w) {
        const WallDef& d = defs[w];
        const double c = d.axis == 0 ? x0 : y0;
        const double dist = (c - d.origin) * d.sign;
        double& delta = d.delta[i];
        if (dist < r) {
          const auto f = wall_force<E>(law, dist, d.nx, d.ny, r, vx0, vy0, rw, ms[i], delta);
          fx += f.fx;
          fy += f.fy;
          if constexpr (E::rotation) tq += r * f.ft;
        } else {
          delta = 0.0;
        }
      }
      rec[ParticleStore::kRecWall] = ParticleStore::wall_flag(s, i);
    }
    if constexpr (Background) {
      fx -= gamma_b * vx0;
      fy -= gamma_b * vy0;
    }
    double ax = fx * inv_ms[i], ay = fy * inv_ms[i];
    if constexpr (Gravity) ay -= g;
    const double vx = vx0 + ax * dtk, vy = vy0 + ay * dtk;
    vxs[i] = vx;
    vys[i] = vy;
    const double x = x0 + vx * dtd, y = y0 + vy * dtd;
    xs[i] = x;
    ys[i] = y;
    // Guard: flag a wall overlap beyond the bound at the *new* position, the one the
    // engine's check (runtime/engine.cpp) then examines: a disk flagged at its old
    // position could have bounced back within the bound unseen (a single disk never
    // triggers a list rebuild, whose check used to catch it).
    // Only a disk within r of a wall can overlap it at all, so one test (the same as
    // `near` above, at the new position) skips the loop for almost every disk: the loop
    // was a quarter of this pass.
    const bool near_new = x < r || x > width - r || y < r || y > height - r;
    for (int w = 0; near_new && w < nw; ++w) {
      const WallDef& d = defs[w];
      const double dist = ((d.axis == 0 ? x : y) - d.origin) * d.sign;
      wall_over |= r - dist > bound * r;
    }
    rec[ParticleStore::kRecX] = x;
    rec[ParticleStore::kRecY] = y;
    rec[ParticleStore::kRecVx] = vx;
    rec[ParticleStore::kRecVy] = vy;
    if constexpr (E::rotation) {
      const double om = oms[i] + tq * inv_Is[i] * dtk;
      oms[i] = om;
      ths[i] += om * dtd;
      rec[ParticleStore::kRecOmega] = om;
    }
    const double ddx = x - xrs[i], ddy = y - yrs[i];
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
  if (wall_over && p.wall_overlap_flag) p.wall_overlap_flag->store(true, std::memory_order_relaxed);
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
