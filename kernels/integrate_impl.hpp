// The finish pass's body (kernels/integrate.hpp), included by the two units that
// instantiate it: integrate.cpp (unsplit pair lists) and integrate_split.cpp (split lists:
// ListPolicy::split_far), so that the two halves compile in parallel.
#pragma once

#include <cmath>
#include <cstdint>
#include <cstring>
#include <stdexcept>
#include <string>
#if defined(__AVX512F__)
#include <immintrin.h>
#endif

#include "kernels/integrate.hpp"
#include "kernels/pair_kernel.hpp"

namespace dempack::kernels::detail {

// Bit l set where byte l of `bytes` is not zero (eight disks' wall flags).
inline unsigned flag_mask(std::uint64_t bytes) {
#if defined(__AVX512BW__) && defined(__AVX512VL__)
  const __m128i v = _mm_cvtsi64_si128(static_cast<long long>(bytes));
  return static_cast<unsigned>(_mm_test_epi8_mask(v, v)) & 0xFFu;
#else
  unsigned m = 0;
  for (unsigned l = 0; l < 8; ++l) m |= (((bytes >> (8 * l)) & 0xFFu) != 0 ? 1u : 0u) << l;
  return m;
#endif
}

template <class E, bool Gravity, bool Background, bool Split>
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
  std::uint8_t* __restrict wall_any = s.wall_any.data();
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
  // One instantiation per layout of the pair results (a split list's far pairs have two
  // doubles each): the contact beds' pass keeps the loop it had before the split.
  if ((pairs && p.pairs->split() != Split) || (p.sweep_fn && p.sweep_list->split() != Split))
    throw std::logic_error(std::string("finish pass: selected for ") + (Split ? "a split" : "an unsplit") +
                           " pair list but given " + (Split ? "an unsplit" : "a split") + " one (FinishKey::split)");
  const PairSumView view = pairs ? PairSumView(*p.pairs) : PairSumView();
  // Wall contacts of particle i (near: within r of a wall), added to its force and
  // torque in wall order; a particle that is not near only has its elongations reset.
  // The particle's flag (ParticleStore::wall_any) says whether any elongation may be
  // non-zero.
  auto walls = [&](std::size_t i, bool near, double r, double x0, double y0, double vx0, double vy0, double rw,
                   double& fx, double& fy, double& tq) __attribute__((always_inline)) {
    if (!near) {
      for (int w = 0; w < nw; ++w) defs[w].delta[i] = 0.0;
      wall_any[i] = 0;
      return;
    }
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
    wall_any[i] = ParticleStore::wall_flag(s, i);
  };
  // Guard: a wall overlap beyond the bound at the *new* position (x, y).
  auto over_wall = [&](double r, double x, double y) __attribute__((always_inline)) {
    bool over = false;
    for (int w = 0; w < nw; ++w) {
      const WallDef& d = defs[w];
      const double dist = ((d.axis == 0 ? x : y) - d.origin) * d.sign;
      over |= r - dist > bound * r;
    }
    return over;
  };
  // The fused sweep: sweep_to(i) evaluates every batch not yet done that holds a pair of
  // the rows below i, before particles up to i - 1 are advanced. Batches go out in runs
  // that also cover the next kAhead particles' rows, so that the kernel's call and
  // set-up are paid once per run.
  constexpr std::size_t kAhead = 64;
  const PairKernelFn sweep_fn = p.sweep_fn;
  std::size_t swept = p.sweep_b0;
  const std::size_t sweep_end = p.sweep_b1;
  const std::int32_t* __restrict row_start = p.sweep_list ? p.sweep_list->pair_start.data() : nullptr;
  // The far part's rows (split lists): batches [far_swept, far_end), from far_q0.
  const PairKernelFn far_fn = Split && p.sweep_fn ? p.sweep_far_fn : nullptr;
  const std::int32_t* __restrict far_start = far_fn ? p.sweep_list->far_start.data() : nullptr;
  const std::size_t far_q0 = far_fn ? p.sweep_list->far_q0 : 0;
  std::size_t far_swept = far_fn ? far_q0 / simd::W : 0;
  const std::size_t far_end = far_fn ? p.sweep_list->pair_batches() : 0;
  auto sweep_to = [&](std::size_t upto) __attribute__((always_inline)) {
    if (!sweep_fn) return;
    constexpr std::size_t W = simd::W;
    const std::size_t ahead = upto + kAhead < end ? upto + kAhead : end;
    if (far_fn && (far_q0 + static_cast<std::size_t>(far_start[upto]) + W - 1) / W > far_swept) {
      std::size_t to = (far_q0 + static_cast<std::size_t>(far_start[ahead]) + W - 1) / W;
      to = to < far_end ? to : far_end;
      far_fn(s, *p.sweep_list, law, far_swept, to);  // far pairs never overlap
      far_swept = to;
    }
    if ((static_cast<std::size_t>(row_start[upto]) + W - 1) / W <= swept) return;
    std::size_t to = (static_cast<std::size_t>(row_start[ahead]) + W - 1) / W;
    to = to < sweep_end ? to : sweep_end;
    if (sweep_fn(s, *p.sweep_list, law, swept, to) && p.on_deep) p.on_deep(p.deep_ctx, swept, to);
    swept = to;
  };
  double maxd2 = 0.0, secd2 = 0.0;
  double dx0 = 1e300, dx1 = -1e300, dy0 = 1e300, dy1 = -1e300;
  bool bad = false, wall_over = false;
  std::size_t i0 = begin;
#if defined(__AVX512F__)
  // On AVX-512, whole blocks of 8 particles first, one particle per lane (the scalar
  // loop below takes the rest, other targets, and the tests' reference path,
  // p.scalar). Each particle's pair sum stays per particle (its order is canonical), and
  // so do its wall contacts (walls) and the wall guard (over_wall), only for the lanes
  // that need them. The rest is the scalar loop's arithmetic lane by lane, the same
  // operations in the same order, so the same bits.
  Motion lanes_motion;
  {
    const __m512d vdtk = _mm512_set1_pd(dtk), vdtd = _mm512_set1_pd(dtd);
    const __m512d vwidth = _mm512_set1_pd(width), vheight = _mm512_set1_pd(height);
    const __m512d vg = _mm512_set1_pd(g), vgamma_b = _mm512_set1_pd(gamma_b);
    const __m512d zero = _mm512_setzero_pd();
    __m512d m1 = zero, m2 = zero;
    __m512d bx0 = _mm512_set1_pd(1e300), bx1 = _mm512_set1_pd(-1e300), by0 = bx0, by1 = bx1;
    __mmask8 vbad = 0;
    std::size_t i = begin;
    for (; !p.scalar && i + 8 <= end; i += 8) {
      sweep_to(i + 8);
      alignas(64) double sfx[8], sfy[8], stq[8];
      const __m512d r = _mm512_loadu_pd(rs + i);
      if (pairs) {
        auto sums = [&](auto sum) __attribute__((always_inline)) {
          for (std::size_t l = 0; l < 8; ++l) {
            const PairSum ps = sum(view, i + l);
            sfx[l] = ps.fx;
            sfy[l] = ps.fy;
            stq[l] = ps.ft;
          }
        };
        if (i % 8 == 0 && i / 8 < view.lane_blocks) sum_pairs_lanes_t<Split>(view, i / 8, sfx, sfy, stq);
        else if (Split || view.by_slot) sums(sum_pairs_by_slot_t<Split>);
        else sums(sum_pairs_by_id);
        _mm512_store_pd(stq, E::rotation ? _mm512_mul_pd(r, _mm512_load_pd(stq)) : zero);
      } else {
        _mm512_store_pd(sfx, _mm512_loadu_pd(fxs + i));
        _mm512_store_pd(sfy, _mm512_loadu_pd(fys + i));
        _mm512_store_pd(stq, _mm512_loadu_pd(tqs + i));
      }
      const __m512d x0 = _mm512_loadu_pd(xs + i), y0 = _mm512_loadu_pd(ys + i);
      const __m512d vx0 = _mm512_loadu_pd(vxs + i), vy0 = _mm512_loadu_pd(vys + i);
      const __m512d wr = _mm512_sub_pd(vwidth, r), hr = _mm512_sub_pd(vheight, r);
      const __mmask8 near = _mm512_cmp_pd_mask(x0, r, _CMP_LT_OQ) | _mm512_cmp_pd_mask(x0, wr, _CMP_GT_OQ) |
                            _mm512_cmp_pd_mask(y0, r, _CMP_LT_OQ) | _mm512_cmp_pd_mask(y0, hr, _CMP_GT_OQ);
      // The 8 disks' wall flags: one 64-bit load of their bytes.
      std::uint64_t flags8;
      std::memcpy(&flags8, wall_any + i, 8);
      const auto todo = static_cast<unsigned>(near) | flag_mask(flags8);
      for (unsigned t = todo; t != 0; t &= t - 1) {
        const auto l = static_cast<std::size_t>(__builtin_ctz(t));
        const std::size_t k = i + l;
        const double rk = rs[k];
        const double rw = E::rotation ? rk * oms[k] : 0.0;
        walls(k, ((near >> l) & 1u) != 0, rk, xs[k], ys[k], vxs[k], vys[k], rw, sfx[l], sfy[l], stq[l]);
      }
      __m512d fx = _mm512_load_pd(sfx), fy = _mm512_load_pd(sfy);
      if constexpr (Background) {
        fx = _mm512_sub_pd(fx, _mm512_mul_pd(vgamma_b, vx0));
        fy = _mm512_sub_pd(fy, _mm512_mul_pd(vgamma_b, vy0));
      }
      const __m512d im = _mm512_loadu_pd(inv_ms + i);
      const __m512d ax = _mm512_mul_pd(fx, im);
      __m512d ay = _mm512_mul_pd(fy, im);
      if constexpr (Gravity) ay = _mm512_sub_pd(ay, vg);
      const __m512d vx = _mm512_add_pd(vx0, _mm512_mul_pd(ax, vdtk)), vy = _mm512_add_pd(vy0, _mm512_mul_pd(ay, vdtk));
      _mm512_storeu_pd(vxs + i, vx);
      _mm512_storeu_pd(vys + i, vy);
      const __m512d x = _mm512_add_pd(x0, _mm512_mul_pd(vx, vdtd)), y = _mm512_add_pd(y0, _mm512_mul_pd(vy, vdtd));
      _mm512_storeu_pd(xs + i, x);
      _mm512_storeu_pd(ys + i, y);
      const auto near_new =
          static_cast<unsigned>(_mm512_cmp_pd_mask(x, r, _CMP_LT_OQ) | _mm512_cmp_pd_mask(x, wr, _CMP_GT_OQ) |
                                _mm512_cmp_pd_mask(y, r, _CMP_LT_OQ) | _mm512_cmp_pd_mask(y, hr, _CMP_GT_OQ));
      if (near_new) {
        alignas(64) double lx[8], ly[8];
        _mm512_store_pd(lx, x);
        _mm512_store_pd(ly, y);
        for (unsigned t = near_new; t != 0; t &= t - 1) {
          const auto l = static_cast<std::size_t>(__builtin_ctz(t));
          wall_over |= over_wall(rs[i + l], lx[l], ly[l]);
        }
      }
      // The 8 records, whole: the new x, y, v and omega, and the fields they already hold
      // (R, m, the wall flag, which walls() may just have changed).
      __m512d f[8];
      f[ParticleStore::kRecX] = x;
      f[ParticleStore::kRecY] = y;
      f[ParticleStore::kRecVx] = vx;
      f[ParticleStore::kRecVy] = vy;
      f[ParticleStore::kRecR] = r;
      f[ParticleStore::kRecM] = _mm512_loadu_pd(ms + i);
      f[ParticleStore::kRecPad] = zero;
      if constexpr (E::rotation) {
        const __m512d tq = _mm512_load_pd(stq);
        const __m512d om = _mm512_add_pd(_mm512_loadu_pd(oms + i), _mm512_mul_pd(_mm512_mul_pd(tq, _mm512_loadu_pd(inv_Is + i)), vdtk));
        _mm512_storeu_pd(oms + i, om);
        _mm512_storeu_pd(ths + i, _mm512_add_pd(_mm512_loadu_pd(ths + i), _mm512_mul_pd(om, vdtd)));
        f[ParticleStore::kRecOmega] = om;
      } else {
        f[ParticleStore::kRecOmega] = _mm512_loadu_pd(oms + i);
      }
      simd::transpose_store8(recs + ParticleStore::kRec * i, f);
      const __m512d ddx = _mm512_sub_pd(x, _mm512_loadu_pd(xrs + i)), ddy = _mm512_sub_pd(y, _mm512_loadu_pd(yrs + i));
      const __m512d d2 = _mm512_add_pd(_mm512_mul_pd(ddx, ddx), _mm512_mul_pd(ddy, ddy));
      // Not finite: NaN or an infinity (fpclass categories 0x01, 0x80, 0x08, 0x10).
      vbad |= _mm512_fpclass_pd_mask(d2, 0x99) | _mm512_fpclass_pd_mask(vx, 0x99) | _mm512_fpclass_pd_mask(vy, 0x99);
      // Per lane, the two largest |d|^2 and the box, as the scalar loop keeps them.
      const __mmask8 gt1 = _mm512_cmp_pd_mask(d2, m1, _CMP_GT_OQ), gt2 = _mm512_cmp_pd_mask(d2, m2, _CMP_GT_OQ);
      m2 = _mm512_mask_blend_pd(gt1, _mm512_mask_blend_pd(gt2, m2, d2), m1);
      m1 = _mm512_mask_blend_pd(gt1, m1, d2);
      bx0 = _mm512_mask_blend_pd(_mm512_cmp_pd_mask(ddx, bx0, _CMP_LT_OQ), bx0, ddx);
      bx1 = _mm512_mask_blend_pd(_mm512_cmp_pd_mask(ddx, bx1, _CMP_GT_OQ), bx1, ddx);
      by0 = _mm512_mask_blend_pd(_mm512_cmp_pd_mask(ddy, by0, _CMP_LT_OQ), by0, ddy);
      by1 = _mm512_mask_blend_pd(_mm512_cmp_pd_mask(ddy, by1, _CMP_GT_OQ), by1, ddy);
    }
    i0 = i;
    alignas(64) double a1[8], a2[8], ax0[8], ax1[8], ay0[8], ay1[8];
    _mm512_store_pd(a1, m1);
    _mm512_store_pd(a2, m2);
    _mm512_store_pd(ax0, bx0);
    _mm512_store_pd(ax1, bx1);
    _mm512_store_pd(ay0, by0);
    _mm512_store_pd(ay1, by1);
    for (std::size_t l = 0; l < 8; ++l) {
      Motion lm;
      lm.max_d2 = a1[l];
      lm.second_d2 = a2[l];
      lm.dx_min = ax0[l];
      lm.dx_max = ax1[l];
      lm.dy_min = ay0[l];
      lm.dy_max = ay1[l];
      lanes_motion = Motion::combine(lanes_motion, lm);
    }
    lanes_motion.bad = vbad != 0;
  }
#endif
  for (std::size_t i = i0; i < end; ++i) {
    sweep_to(i + 1);
    const double r = rs[i];
    double fx, fy, tq;
    if (pairs) {
      const PairSum ps = Split || view.by_slot ? sum_pairs_by_slot_t<Split>(view, i) : sum_pairs_by_id(view, i);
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
    double* rec = recs + ParticleStore::kRec * i;  // the pair kernel's copy
    // Most particles touch no wall: one test replaces the loop, which would only reset
    // their wall histories, and the record's flag says whether there is any to reset (so
    // that the four wall arrays are not written for every particle and step).
    const bool near = x0 < r || x0 > width - r || y0 < r || y0 > height - r;
    if (near || wall_any[i] != 0) walls(i, near, r, x0, y0, vx0, vy0, rw, fx, fy, tq);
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
    if (near_new) wall_over |= over_wall(r, x, y);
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
  // The batches left: padding, or pairs of rows beyond `end` that this range was given.
  if (sweep_fn && swept < sweep_end) {
    if (sweep_fn(s, *p.sweep_list, law, swept, sweep_end) && p.on_deep) p.on_deep(p.deep_ctx, swept, sweep_end);
    swept = sweep_end;
  }
  if (far_fn && far_swept < far_end) {
    far_fn(s, *p.sweep_list, law, far_swept, far_end);
    far_swept = far_end;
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
#if defined(__AVX512F__)
  m = Motion::combine(m, lanes_motion);
#endif
  return m;
}

template <class E, bool Split>
FinishFn pick_field(const FinishKey& k) {
  if (k.gravity && k.background) return &finish<E, true, true, Split>;
  if (k.gravity) return &finish<E, true, false, Split>;
  if (k.background) return &finish<E, false, true, Split>;
  return &finish<E, false, false, Split>;
}

template <Damping D, bool Split>
FinishFn pick_contact(const FinishKey& k) {
  if (k.friction && k.rotation) return pick_field<PairEffects<D, true, true, false>, Split>(k);
  if (k.friction) return pick_field<PairEffects<D, true, false, false>, Split>(k);
  if (k.rotation) return pick_field<PairEffects<D, false, true, false>, Split>(k);  // free spin
  return pick_field<PairEffects<D, false, false, false>, Split>(k);
}

template <bool Split>
FinishFn select_finish_kernel_for(const FinishKey& key) {
  switch (key.damping) {
    case Damping::None: return pick_contact<Damping::None, Split>(key);
    case Damping::Gamma: return pick_contact<Damping::Gamma, Split>(key);
    case Damping::Restitution: return pick_contact<Damping::Restitution, Split>(key);
  }
  return nullptr;
}

}  // namespace dempack::kernels::detail
