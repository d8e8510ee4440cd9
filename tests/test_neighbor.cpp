// Tests of the neighbour search (runtime/neighbor.hpp) and of how the engine uses it:
// the Verlet list against an independent brute force on a dense polydisperse packing
// (attraction on and off, with and without a skin), validity of a list while particles
// have moved less than skin/2, the Morton storage order, and tangential history carried
// across re-sorts (and, in deterministic mode, independence of sort interval and skin).
#include "runtime/neighbor.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <numbers>
#include <numeric>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include <tbb/task_arena.h>

#include "kernels/simd.hpp"
#include "runtime/engine.hpp"
#include "runtime/placement.hpp"
#include "runtime/scene.hpp"
#include "runtime/store.hpp"

namespace dempack {
namespace {

constexpr double kUm = 1e-6;
const std::string kScenes = std::string(DEMPACK_SOURCE_DIR) + "/scenes/";

// The polydisperse paper scene (R 1-7 um, attraction -10 uJ, friction), with 2200 disks
// in a 300 x 200 um box: random sequential placement reaches a fill of about 0.58 there.
SceneConfig dense_scene(std::vector<std::string> extra = {}) {
  std::vector<std::string> o = {"particles.count=2200", "box.height=200 um", "particles.seed=3"};
  o.insert(o.end(), extra.begin(), extra.end());
  return load_scene(kScenes + "paper-poly-soft-eps10.toml", o);
}

// Placement plus random velocities (|v| < v_max) and spins. Under gravity alone the disks
// would move only nanometres in the few hundred steps a test can afford; the random
// velocities make them collide at once, forming contacts with tangential history.
std::vector<ParticleInit> agitated(const SceneConfig& sc, double v_max, std::uint64_t seed) {
  std::vector<ParticleInit> ps = place_particles(sc).particles;
  SplitMix64 g(seed);
  for (auto& p : ps) {
    const double a = g.uniform(0.0, 2.0 * std::numbers::pi), s = v_max * g.uniform();
    p.vx = s * std::cos(a);
    p.vy = s * std::sin(a);
    p.omega = g.uniform(-1.0, 1.0) * v_max / p.r;
  }
  return ps;
}

// A settled-like state: the dense packing after 300 steps of agitation (hundreds of
// touching and overlapping pairs). Built once.
const ParticleStore& dense_store() {
  static const ParticleStore s = [] {
    const SceneConfig sc = dense_scene();
    Simulation sim(sc, agitated(sc, 0.01, 5), EngineOptions{2, false});
    sim.run_steps(300);
    return sim.store();
  }();
  return s;
}

double r_max_of(const ParticleStore& s) {
  return *std::max_element(s.r.begin(), s.r.begin() + static_cast<std::ptrdiff_t>(s.n));
}

ListPolicy policy_for(const ParticleStore& s, bool attraction, double skin, double w = 300 * kUm,
                      double h = 200 * kUm) {
  ListPolicy p;
  p.attraction = attraction;
  p.cutoff_factor = 3.0;
  p.skin = skin;
  p.width = w;
  p.height = h;
  p.r_max = r_max_of(s);
  return p;
}

// True list cutoff of a pair, written out from the header's definition.
double cutoff(const ListPolicy& p, double ri, double rj, double skin) {
  return (p.attraction ? p.cutoff_factor * (ri + rj) : ri + rj) + skin;
}

// Independent reference: for each slot, partner slots with d < cutoff + skin, sorted by id.
std::vector<std::vector<std::int32_t>> reference_neighbors(const ParticleStore& s, const ListPolicy& p, double skin) {
  std::vector<std::vector<std::int32_t>> out(s.n);
  for (std::size_t i = 0; i < s.n; ++i)
    for (std::size_t j = i + 1; j < s.n; ++j) {
      const double dx = s.x[j] - s.x[i], dy = s.y[j] - s.y[i];
      const double c = cutoff(p, s.r[i], s.r[j], skin);
      if (std::sqrt(dx * dx + dy * dy) < c) {
        out[i].push_back(static_cast<std::int32_t>(j));
        out[j].push_back(static_cast<std::int32_t>(i));
      }
    }
  for (auto& v : out)
    std::sort(v.begin(), v.end(), [&](std::int32_t a, std::int32_t b) {
      return s.id[static_cast<std::size_t>(a)] < s.id[static_cast<std::size_t>(b)];
    });
  return out;
}

std::vector<std::int32_t> listed_partners(const NeighborList& l, std::size_t i) {
  std::vector<std::int32_t> out;
  for (auto k = l.start[i]; k < l.start[i] + l.count[i]; ++k) out.push_back(static_cast<std::int32_t>(l.partner(static_cast<std::size_t>(k))));
  return out;
}

// Checks the list's layout and that it lists exactly `ref` for every particle.
void expect_list_equals(const ParticleStore& s, const NeighborList& l,
                        const std::vector<std::vector<std::int32_t>>& ref, const std::string& what, const ListPolicy& p) {
  ASSERT_EQ(l.start.size(), s.n + 1) << what;
  ASSERT_EQ(l.count.size(), s.n) << what;
  ASSERT_EQ(l.inc.size(), static_cast<std::size_t>(l.start.back())) << what;
  // Pair view: every listed pair exactly once, in the row of its owner (the smaller slot
  // or the smaller id, by the list's rule), its sides
  // (pi, pj) = (smaller id, larger id), and each full-list entry points at its pair from
  // the right side.
  ASSERT_EQ(l.pair_start.size(), s.n + 1) << what;
  ASSERT_EQ(l.pi.size() % simd::W, 0u) << what;
  ASSERT_EQ(l.delta.size(), l.pi.size()) << what;
  // With the attraction the list is split (ListPolicy::split_far): the near pairs in
  // [0, pairs()), the far ones (beyond R_i + R_j + skin, which cannot touch before the
  // next build) from far_q0, each part in its owners' rows.
  const bool split = p.attraction && p.split_far;
  ASSERT_EQ(l.split(), split) << what;
  // Without the attraction, with a loose part (ListPolicy::loose_gap): the pairs apart by
  // more than loose_gap at the build from loose_q0, the others in [0, pairs()).
  const bool loose = !p.attraction && p.loose_gap >= 0.0;
  ASSERT_EQ(l.has_loose(), loose) << what;
  // Either second part: n + 1 row offsets, from q0 (a whole batch), right after the
  // first part padded to one batch at most, and the arrays' end within a batch of its own.
  auto second_part = [&](const std::vector<std::int32_t>& rows, std::size_t q0, std::size_t count) {
    ASSERT_EQ(rows.size(), s.n + 1) << what;
    ASSERT_EQ(q0 % simd::W, 0u) << what;
    ASSERT_GE(q0, l.pairs()) << what;
    ASSERT_LT(q0, l.pairs() + simd::W) << what << ": the first part is padded to one batch at most";
    ASSERT_GE(l.pi.size(), q0 + count) << what;
    ASSERT_LT(l.pi.size(), q0 + count + simd::W) << what;
  };
  if (split) second_part(l.far_start, l.far_q0, l.far_pairs());
  if (loose) second_part(l.loose_start, l.loose_q0, l.loose_pairs());
  std::size_t real_entries = 0, far_seen = 0, loose_seen = 0;
  // Each side of each pair is named by exactly one full-list entry (the partners are
  // derived from inc and the pair's sides, so this is what ties the two views together).
  std::vector<std::uint8_t> side_seen(2 * l.pi.size(), 0);
  for (std::size_t i = 0; i < s.n; ++i) {
    real_entries += static_cast<std::size_t>(l.count[i]);
    for (auto k = l.start[i]; k < l.start[i] + l.count[i]; ++k) {
      const auto c = static_cast<std::size_t>(l.inc[static_cast<std::size_t>(k)]);
      ASSERT_LT(c, side_seen.size()) << what;
      ASSERT_EQ(side_seen[c]++, 0) << what << ": pair " << (c >> 1) << " side " << (c & 1) << " named twice";
    }
    for (auto k = l.start[i]; k < l.start[i] + l.count[i]; ++k) {
      const auto c = l.inc[static_cast<std::size_t>(k)];
      const auto q = static_cast<std::size_t>(c >> 1);
      const auto partner = static_cast<std::int32_t>(l.partner(static_cast<std::size_t>(k)));
      const bool far = split && q >= l.far_q0;
      const bool in_loose = loose && q >= l.loose_q0;
      ASSERT_LT(q, far ? l.far_q0 + l.far_pairs() : in_loose ? l.loose_q0 + l.loose_pairs() : l.pairs()) << what;
      const auto first = (c & 1) ? partner : static_cast<std::int32_t>(i);
      const auto second = (c & 1) ? static_cast<std::int32_t>(i) : partner;
      ASSERT_EQ(l.pi[q], first) << what << ": pair " << q;
      ASSERT_EQ(l.pj[q], second) << what << ": pair " << q;
      ASSERT_LT(s.id[static_cast<std::size_t>(first)], s.id[static_cast<std::size_t>(second)]) << what;
      const auto owner = static_cast<std::size_t>(l.by_slot ? std::min(first, second) : first);
      const std::size_t row0 = far        ? l.far_q0 + static_cast<std::size_t>(l.far_start[owner])
                               : in_loose ? l.loose_q0 + static_cast<std::size_t>(l.loose_start[owner])
                                          : static_cast<std::size_t>(l.pair_start[owner]);
      const std::size_t row1 = far        ? l.far_q0 + static_cast<std::size_t>(l.far_start[owner + 1])
                               : in_loose ? l.loose_q0 + static_cast<std::size_t>(l.loose_start[owner + 1])
                                          : static_cast<std::size_t>(l.pair_start[owner + 1]);
      ASSERT_GE(q, row0) << what << ": pair " << q << " outside its owner's row";
      ASSERT_LT(q, row1) << what << ": pair " << q << " outside its owner's row";
      if (split) {  // far exactly when beyond R_i + R_j + skin (the margin: 1e-9 of it)
        const auto a = static_cast<std::size_t>(first), b = static_cast<std::size_t>(second);
        const double d = std::hypot(s.x[b] - s.x[a], s.y[b] - s.y[a]), touch = s.r[a] + s.r[b] + p.skin;
        if (far) {
          EXPECT_GT(d, touch) << what << ": far pair " << q;
          EXPECT_EQ(l.delta[q], 0.0) << what;
        } else {
          EXPECT_LE(d, touch * (1.0 + 1e-8)) << what << ": near pair " << q;
        }
        far_seen += far;
      }
      if (loose) {  // loose exactly when the gap exceeds loose_gap (the rounding aside)
        const auto a = static_cast<std::size_t>(first), b = static_cast<std::size_t>(second);
        const double d = std::hypot(s.x[b] - s.x[a], s.y[b] - s.y[a]), bound = s.r[a] + s.r[b] + p.loose_gap;
        if (in_loose) EXPECT_GT(d, bound * (1.0 - 1e-12)) << what << ": loose pair " << q;
        else EXPECT_LE(d, bound * (1.0 + 1e-12)) << what << ": first-part pair " << q;
        loose_seen += in_loose;
      }
    }
    // An owner's rows in both parts are each in ascending partner id.
    auto ascending = [&](const std::vector<std::int32_t>& rows, std::size_t q0) {
      if (rows.empty()) return;
      for (auto q = q0 + static_cast<std::size_t>(rows[i]); q + 1 < q0 + static_cast<std::size_t>(rows[i + 1]); ++q) {
        const auto other = [&](std::size_t k) { return static_cast<std::size_t>(l.pi[k]) == i ? l.pj[k] : l.pi[k]; };
        ASSERT_LT(s.id[static_cast<std::size_t>(other(q))], s.id[static_cast<std::size_t>(other(q + 1))]) << what << ": row of slot " << i;
      }
    };
    ascending(l.pair_start, 0);
    ascending(l.far_start, l.far_q0);
    ascending(l.loose_start, l.loose_q0);
  }
  ASSERT_EQ(2 * (l.pairs() + l.far_pairs() + l.loose_pairs()), real_entries) << what;
  if (split) {
    ASSERT_EQ(far_seen, 2 * l.far_pairs()) << what;
  }
  if (loose) {
    ASSERT_EQ(loose_seen, 2 * l.loose_pairs()) << what;
  }
  std::size_t missed = 0, extra = 0, reported = 0;
  for (std::size_t i = 0; i < s.n; ++i) {
    // Segments are back to back, unpadded.
    ASSERT_EQ(l.start[i + 1] - l.start[i], l.count[i]) << what << ", slot " << i;
    const auto got = listed_partners(l, i);
    for (std::size_t k = 1; k < got.size(); ++k)
      ASSERT_LT(s.id[static_cast<std::size_t>(got[k - 1])], s.id[static_cast<std::size_t>(got[k])])
          << what << ": partners of id " << s.id[i] << " not in ascending id order";
    if (got == ref[i]) continue;
    const std::set<std::int32_t> g(got.begin(), got.end()), r(ref[i].begin(), ref[i].end());
    for (auto j : r)
      if (!g.count(j)) {
        ++missed;
        if (reported++ < 5) ADD_FAILURE() << what << ": missed pair ids " << s.id[i] << "-" << s.id[static_cast<std::size_t>(j)];
      }
    for (auto j : g)
      if (!r.count(j)) {
        ++extra;
        if (reported++ < 5) ADD_FAILURE() << what << ": extra pair ids " << s.id[i] << "-" << s.id[static_cast<std::size_t>(j)];
      }
  }
  EXPECT_EQ(missed, 0u) << what;
  EXPECT_EQ(extra, 0u) << what;
}

std::size_t total(const std::vector<std::vector<std::int32_t>>& v) {
  std::size_t t = 0;
  for (const auto& a : v) t += a.size();
  return t;
}

TEST(Neighbor, DenseStateHasContacts) {
  // The fixture the other tests use must really be dense: many overlapping pairs.
  const ParticleStore& s = dense_store();
  const auto touching = reference_neighbors(s, policy_for(s, false, 0.0), 0.0);
  EXPECT_GT(total(touching) / 2, 150u) << "pairs in contact";  // about 220
}

TEST(Neighbor, ListEqualsBruteForceAttractionOnAndOff) {
  // keys64: the candidates' sort on 64-bit keys, as beyond 32768 disks where a split
  // list's far flag no longer fits the 32-bit keys (the flag rides in the slot's sign bit).
  // loose: without the attraction, the pairs apart by more than 0 or 0.1 um in a part
  // of their own (ListPolicy::loose_gap); -1 = one part.
  for (const bool keys64 : {false, true})
  for (const bool by_slot : {false, true})
  for (const bool attraction : {true, false})
  for (const double loose : {-1.0, 0.0, 0.1 * kUm})
    for (const double skin : {0.0, 0.5 * kUm, 2.0 * kUm})
      for (const bool resort : {false, true}) {
        if (attraction && loose >= 0.0) continue;  // the same list as loose = -1
        const std::string what = std::string("attraction ") + (attraction ? "on" : "off") + ", skin " +
                                 std::to_string(skin / kUm) + " um, resort " + (resort ? "yes" : "no") +
                                 (by_slot ? ", owner by slot" : ", owner by id") + (keys64 ? ", 64-bit keys" : "") +
                                 ", loose gap " + std::to_string(loose / kUm) + " um";
        ParticleStore s = dense_store();
        ListPolicy p = policy_for(s, attraction, skin);
        p.own_by_slot = by_slot;
        p.sort_keys64 = keys64;
        p.loose_gap = loose;
        NeighborList l;
        rebuild_neighbors(s, l, p, resort);
        const auto ref = reference_neighbors(s, p, skin);
        ASSERT_GT(total(ref), 0u);
        expect_list_equals(s, l, ref, what, p);
        // The library's own brute force agrees with ours.
        EXPECT_EQ(brute_force_neighbors(s, p), ref) << what;
        // Reference positions are recorded at the build.
        for (std::size_t i = 0; i < s.n; ++i) {
          ASSERT_EQ(s.x_ref[i], s.x[i]);
          ASSERT_EQ(s.y_ref[i], s.y[i]);
        }
      }
}

// One thread writes the partner-owned entries in a serial visit by id, several threads
// by each owner's rank in its partner's list, and each thread builds the blocks of its
// own range (NeighborScratch::parts), its candidates and its fill by splits of their own
// (NeighborScratch::cand_frac, fill_frac). Whatever the splits, the list, the carried history and the
// store come out the same to the bit: builds in arenas of 1 and 2 threads, with partition
// hints and candidate splits that fit, that are skewed, and that are stale (the wrong size).
TEST(Neighbor, OneAndTwoThreadBuildsAreIdentical) {
  for (const bool by_slot : {false, true})
    for (const bool attraction : {false, true})
    for (const bool loose : {false, true})
      for (const bool resort : {false, true}) {
        if (attraction && loose) continue;  // a loose part is for contact lists only
        const ParticleStore base = dense_store();
        const std::size_t n = base.n;
        ASSERT_GT(n, 200u);
        ListPolicy p = policy_for(base, attraction, 0.5 * kUm);
        p.own_by_slot = by_slot;
        p.loose_gap = loose ? 0.05 * kUm : -1.0;
        struct Built {
          ParticleStore s;
          NeighborList l;
        };
        // Two builds: the first gives every pair a distinct elongation, then the disks
        // are shifted (less than the skin) and the second build carries the history.
        auto build = [&](int threads, const std::vector<std::size_t>& hint, const std::vector<double>& cand_frac) {
          Built b{base, {}};
          NeighborScratch scratch;
          scratch.parts = hint;
          scratch.cand_frac = cand_frac;
          scratch.fill_frac = cand_frac;  // the fill's split likewise (NeighborScratch::fill_frac)
          tbb::task_arena arena(threads);
          arena.execute([&] {
            rebuild_neighbors(b.s, b.l, p, false, scratch);
            b.l.for_each_contact_range([&](std::size_t q0, std::size_t q1) {
              for (std::size_t q = q0; q < q1; ++q) b.l.delta[q] = 1e-9 * static_cast<double>(b.s.id[static_cast<std::size_t>(b.l.pi[q])] * 7919 + b.s.id[static_cast<std::size_t>(b.l.pj[q])]);
            });
            for (std::size_t i = 0; i < n; ++i) {
              b.s.x[i] += 0.1 * kUm * std::sin(static_cast<double>(b.s.id[i]));
              b.s.y[i] += 0.1 * kUm * std::cos(static_cast<double>(b.s.id[i]));
            }
            rebuild_neighbors(b.s, b.l, p, resort, scratch);
          });
          return b;
        };
        const Built ref = build(1, {}, {});
        const std::vector<std::vector<std::size_t>> hints = {{}, {0, n / 2, n}, {0, 7, n}, {0, n - 3, n}, {0, n / 3}};
        // The candidate pass's own split of the blocks (adapted after each build): even,
        // skewed, all blocks on one thread, and a stale one (the wrong size).
        const std::vector<std::vector<double>> cand_fracs = {{}, {0.97, 0.03}, {0.0, 1.0}, {1.0, 0.0}, {1.0}};
        for (std::size_t h = 0; h < hints.size(); ++h) {
          const std::string what = std::string(by_slot ? "by slot" : "by id") + (attraction ? ", attraction" : "") +
                                   (loose ? ", loose part" : "") + (resort ? ", re-sorted" : "") + ", hint " + std::to_string(h);
          const Built got = build(2, hints[h], cand_fracs[h]);
          EXPECT_EQ(got.l.start, ref.l.start) << what;
          EXPECT_EQ(got.l.count, ref.l.count) << what;
          EXPECT_EQ(got.l.pair_start, ref.l.pair_start) << what;
          EXPECT_EQ(got.l.loose_start, ref.l.loose_start) << what;
          EXPECT_EQ(got.l.partner_id, ref.l.partner_id) << what;
          EXPECT_TRUE(std::equal(got.l.inc.begin(), got.l.inc.end(), ref.l.inc.begin(), ref.l.inc.end())) << what;
          EXPECT_TRUE(std::equal(got.l.pi.begin(), got.l.pi.end(), ref.l.pi.begin(), ref.l.pi.end())) << what;
          EXPECT_TRUE(std::equal(got.l.pj.begin(), got.l.pj.end(), ref.l.pj.begin(), ref.l.pj.end())) << what;
          ASSERT_EQ(got.l.delta.size(), ref.l.delta.size()) << what;
          std::size_t carried = 0;
          for (std::size_t q = 0; q < ref.l.delta.size(); ++q) {
            ASSERT_EQ(std::bit_cast<std::uint64_t>(got.l.delta[q]), std::bit_cast<std::uint64_t>(ref.l.delta[q])) << what << ", pair " << q;
            carried += ref.l.delta[q] != 0.0;
          }
          EXPECT_GT(carried, ref.l.contact_pairs() / 2) << what << ": the history was not carried";
          EXPECT_EQ(got.s.id, ref.s.id) << what;
          for (std::size_t i = 0; i <= n; ++i) {
            ASSERT_EQ(got.s.x[i], ref.s.x[i]) << what;
            ASSERT_EQ(got.s.x_ref[i], ref.s.x_ref[i]) << what;
          }
          EXPECT_TRUE(std::equal(got.s.rec.begin(), got.s.rec.end(), ref.s.rec.begin(), ref.s.rec.end())) << what;
          expect_list_equals(got.s, got.l, reference_neighbors(got.s, p, 0.5 * kUm), what, p);
        }
      }
}

// The candidate pass's split follows the threads' measured times; a thread left without
// blocks (a share rounded to none) has no time to go by, and its share goes half-way back
// to even at each build, so that it gets blocks again.
TEST(Neighbor, CandidateSplitGivesEveryThreadBlocksAgain) {
  ParticleStore s = dense_store();
  const ListPolicy p = policy_for(s, false, 0.5 * kUm);
  NeighborList l;
  NeighborScratch scratch;
  scratch.cand_frac = {1.0, 0.0};
  tbb::task_arena arena(2);
  arena.execute([&] { rebuild_neighbors(s, l, p, false, scratch); });
  ASSERT_EQ(scratch.cand_frac.size(), 2u);
  EXPECT_EQ(scratch.cand_frac[0], 0.75);
  EXPECT_EQ(scratch.cand_frac[1], 0.25);
  // From there both threads have blocks, and the shares stay a split of the whole.
  for (int k = 0; k < 3; ++k) arena.execute([&] { rebuild_neighbors(s, l, p, false, scratch); });
  EXPECT_GT(scratch.cand_frac[1], 0.0);
  EXPECT_NEAR(scratch.cand_frac[0] + scratch.cand_frac[1], 1.0, 1e-12);
  expect_list_equals(s, l, reference_neighbors(s, p, 0.5 * kUm), "after the split's recovery", p);
}

// Every length of a particle's list, 0 to 100, through every path of the rebuild's
// candidate sort (the register networks on 64-bit keys for up to 8 items, on 32-bit keys
// for up to 16, 32 and 64, or on 64-bit keys for all of them as beyond 65536 particles;
// the rank count to 96, std::sort beyond): a 2 um disk with k tiny disks on a ring inside its reach, the ids shuffled
// against the ring's order (so the grid hands the candidates over out of id order),
// on both owner rules, with and without a re-sort.
TEST(Neighbor, EveryListLengthComesOutSortedAndComplete) {
  for (std::size_t k = 0; k <= 100; ++k)  // every sort path: registers to 64, ranks to 96, std::sort beyond
    for (const bool by_slot : {false, true})
      for (const bool resort : {false, true})
       for (const bool keys64 : {false, true}) {
        const std::string what = std::to_string(k) + " ring disks" + (by_slot ? ", owner by slot" : ", owner by id") +
                                 (resort ? ", re-sorted" : "") + (keys64 ? ", 64-bit keys" : "");
        ParticleStore s;
        s.resize(k + 1);
        std::vector<std::size_t> slot_of(k + 1);
        for (std::size_t q = 0; q <= k; ++q) slot_of[q] = q;
        SplitMix64 g(11 + k);
        for (std::size_t q = k; q > 1; --q) std::swap(slot_of[q], slot_of[1 + g.next() % q]);  // slot 0: the centre
        for (std::size_t q = 0; q <= k; ++q) {
          const std::size_t i = slot_of[q];
          const double a = 2.0 * 3.141592653589793 * static_cast<double>(q) / static_cast<double>(std::max<std::size_t>(k, 1));
          s.x[i] = q == 0 ? 100 * kUm : 100 * kUm + 2.4 * kUm * std::cos(a);
          s.y[i] = q == 0 ? 100 * kUm : 100 * kUm + 2.4 * kUm * std::sin(a);
          s.r[i] = q == 0 ? 2.0 * kUm : 0.05 * kUm;
          s.m[i] = 1.0;
          s.inv_m[i] = 1.0;
          s.inv_I[i] = 1.0;
        }
        s.set_ghost();
        ListPolicy p = policy_for(s, false, 0.5 * kUm);
        p.own_by_slot = by_slot;
        p.sort_keys64 = keys64;
        NeighborList l;
        rebuild_neighbors(s, l, p, resort);
        const auto ref = reference_neighbors(s, p, 0.5 * kUm);
        std::size_t centre = 0;
        while (s.id[centre] != 0) ++centre;
        ASSERT_EQ(ref[centre].size(), k) << what;
        expect_list_equals(s, l, ref, what, p);
      }
}

TEST(Neighbor, AttractionCutoffIsThreeTimesTheRadiusSum) {
  // With the attraction on, pairs out to 3 (R_i + R_j) are listed; off, only contacts.
  ParticleStore s = dense_store();
  NeighborList on, off;
  rebuild_neighbors(s, on, policy_for(s, true, 0.0), false);
  rebuild_neighbors(s, off, policy_for(s, false, 0.0), false);
  std::size_t far_pairs = 0;
  for (std::size_t i = 0; i < s.n; ++i)
    for (auto j : listed_partners(on, i)) {
      const auto js = static_cast<std::size_t>(j);
      const double d = std::hypot(s.x[js] - s.x[i], s.y[js] - s.y[i]);
      const double rs = s.r[i] + s.r[js];
      ASSERT_LT(d, 3.0 * rs);
      if (d > 2.0 * rs) ++far_pairs;
    }
  EXPECT_GT(far_pairs, 1000u);
  EXPECT_GT(on.entries(), 5 * off.entries());
  for (std::size_t i = 0; i < s.n; ++i)
    for (auto j : listed_partners(off, i)) {
      const auto js = static_cast<std::size_t>(j);
      ASSERT_LT(std::hypot(s.x[js] - s.x[i], s.y[js] - s.y[i]), s.r[i] + s.r[js]);
    }
}

TEST(Neighbor, ParticlesOutsideTheBoxAndTinyBoxes) {
  // Centres pushed past a wall (SPEC 5 keeps such particles) must still find partners;
  // a box smaller than one cell gives a single cell.
  for (const double w : {300 * kUm, 10 * kUm}) {
    ParticleStore s;
    s.resize(6);
    const double xs[6] = {-0.5, 0.5, w / kUm + 0.7, w / kUm - 1.2, 2.0, w / kUm + 3.0};
    const double ys[6] = {-0.3, 0.4, 5.0, 5.2, -2.0, -2.5};
    for (std::size_t i = 0; i < 6; ++i) {
      s.x[i] = xs[i] * kUm;
      s.y[i] = ys[i] * kUm;
      s.r[i] = 1.0 * kUm;
    }
    for (const bool attraction : {false, true}) {
      const ListPolicy p = policy_for(s, attraction, 0.3 * kUm, w, 50 * kUm);
      NeighborList l;
      rebuild_neighbors(s, l, p, false);
      const auto ref = reference_neighbors(s, p, 0.3 * kUm);
      EXPECT_GT(total(ref), 0u);
      expect_list_equals(s, l, ref, "box width " + std::to_string(w / kUm) + " um", p);
    }
  }
}

// The size classes (radii within 2x of each other share a grid) are found in blocks of 8
// slots and a scalar tail, and each class's reach is that of its largest radius. Here
// each class's largest disk (1.95, 3.9, 7 um; the classes are [1, 2), [2, 4), [4, 8) um)
// sits, in turn, in the first slots and in the tail (35 slots: 4 blocks of 8 and 3 left),
// ringed by 8 disks of 1 um just inside the pair's list cut; the classes' other members
// (1, 2 and 4 um) are far away. Scanned with a smaller largest radius, a class hides its
// big disk from some of the ring (which ones depends on the cells).
TEST(Neighbor, EveryClassesLargestDiskIsFoundAtHeadAndTail) {
  for (const bool at_head : {true, false})
    for (const bool attraction : {false, true}) {
      const std::size_t n = 35;
      ParticleStore s;
      s.resize(n);
      const double big[3] = {1.95, 3.9, 7.0};
      std::vector<std::size_t> slots(n);
      std::iota(slots.begin(), slots.end(), std::size_t{0});
      if (!at_head) std::rotate(slots.begin(), slots.end() - 3, slots.end());  // the big disks last
      std::size_t next = 0;
      auto put = [&](double x, double y, double r) {
        const std::size_t i = slots[next++];
        s.x[i] = x * kUm;
        s.y[i] = y * kUm;
        s.r[i] = r * kUm;
        s.m[i] = s.inv_m[i] = s.inv_I[i] = 1.0;
      };
      for (int c = 0; c < 3; ++c) put(50.0 + 100.0 * c, 60.0, big[c]);
      for (int c = 0; c < 3; ++c) {
        const double d = (attraction ? 3.0 : 1.0) * (1.0 + big[c]) * (1.0 - 1e-9);
        for (int k = 0; k < 8; ++k) {
          const double a = 2.0 * std::numbers::pi * (k + 0.3 * c + 0.1) / 8.0;
          put(50.0 + 100.0 * c + d * std::cos(a), 60.0 + d * std::sin(a), 1.0);
        }
      }
      // The classes' other members, far from the rings: 2 um and 4 um disks, and 1 um ones.
      for (int k = 0; k < 2; ++k) put(20.0 + 40.0 * k, 180.0, 2.0);
      for (int k = 0; k < 2; ++k) put(120.0 + 40.0 * k, 180.0, 4.0);
      for (int k = 0; next < n; ++k) put(220.0 + 40.0 * k, 180.0, 1.0);
      const ListPolicy p = policy_for(s, attraction, 0.0, 400 * kUm, 250 * kUm);
      NeighborList l;
      rebuild_neighbors(s, l, p, false);
      const auto ref = reference_neighbors(s, p, 0.0);
      ASSERT_EQ(total(ref), 48u) << "the set-up lists the 24 ring pairs and no other";
      expect_list_equals(s, l, ref, std::string(at_head ? "largest disks first" : "largest disks last") +
                                        (attraction ? ", attraction" : ""), p);
    }
}

TEST(Neighbor, ListStaysValidWhileMovesAreBelowHalfSkin) {
  const double skin = 1.0 * kUm;
  for (const bool attraction : {true, false}) {
    ParticleStore s = dense_store();
    const ListPolicy p = policy_for(s, attraction, skin);
    NeighborList l;
    rebuild_neighbors(s, l, p, true);
    const auto at_build = reference_neighbors(s, p, 0.0);

    // Move every particle by just under skin/2 in a random direction.
    auto moved = [&](double step) {
      ParticleStore m = s;
      SplitMix64 g(17);
      for (std::size_t i = 0; i < m.n; ++i) {
        const double a = g.uniform(0.0, 2.0 * std::numbers::pi);
        m.x[i] += step * std::cos(a);
        m.y[i] += step * std::sin(a);
      }
      return m;
    };
    auto missing_and_new = [&](const ParticleStore& m) {
      const auto now = reference_neighbors(m, p, 0.0);
      std::size_t missing = 0, fresh = 0;
      for (std::size_t i = 0; i < m.n; ++i) {
        const auto listed = listed_partners(l, i);
        const std::set<std::int32_t> g(listed.begin(), listed.end()), before(at_build[i].begin(), at_build[i].end());
        for (auto j : now[i]) {
          missing += g.count(j) == 0;
          fresh += before.count(j) == 0;
        }
      }
      return std::pair{missing, fresh};
    };
    const auto [missing, fresh] = missing_and_new(moved(0.499 * skin));
    EXPECT_EQ(missing, 0u) << "pairs within the true cutoff absent from a list built < skin/2 ago";
    // The moves were large enough to matter: pairs entered the cutoff that were outside
    // it at the build (only the skin made them listed).
    EXPECT_GT(fresh, 20u);
    // Control: moves of two skins do lose pairs, so the check above can fail.
    EXPECT_GT(missing_and_new(moved(2.0 * skin)).first, 0u);
  }
}

// Every pair that the engine's pair kernel sees must be in its list: at the start of
// each step, either the list is complete for the current positions, or the engine has
// detected a move beyond skin/2 and rebuilds before evaluating forces.
TEST(Neighbor, EngineRebuildsBeforeAnyPairIsMissed) {
  SceneConfig sc = dense_scene({"particles.count=1200"});
  Simulation sim(sc, agitated(sc, 0.02, 9), EngineOptions{2, false});
  const double half = 0.5 * sim.skin();
  ListPolicy p = policy_for(sim.store(), sim.effects().attraction, 0.0);
  ASSERT_TRUE(p.attraction);
  std::size_t checked = 0, pending = 0;
  // Sweep over x: an O(N log N) reference that shares nothing with the cell grid.
  auto check_complete = [&](const ParticleStore& s, const NeighborList& l, std::int64_t step) {
    std::vector<std::size_t> by_x(s.n);
    std::iota(by_x.begin(), by_x.end(), 0);
    std::sort(by_x.begin(), by_x.end(), [&](auto a, auto b) { return s.x[a] < s.x[b]; });
    const double reach = 6.0 * r_max_of(s);
    for (std::size_t a = 0; a < s.n; ++a)
      for (std::size_t b = a + 1; b < s.n && s.x[by_x[b]] - s.x[by_x[a]] < reach; ++b) {
        const std::size_t i = by_x[a], j = by_x[b];
        if (std::hypot(s.x[j] - s.x[i], s.y[j] - s.y[i]) >= cutoff(p, s.r[i], s.r[j], 0.0)) continue;
        const auto li = listed_partners(l, i), lj = listed_partners(l, j);
        ASSERT_TRUE(std::find(li.begin(), li.end(), static_cast<std::int32_t>(j)) != li.end())
            << "step " << step << ": pair ids " << s.id[i] << "-" << s.id[j] << " within the cutoff but not listed";
        ASSERT_TRUE(std::find(lj.begin(), lj.end(), static_cast<std::int32_t>(i)) != lj.end())
            << "step " << step << ": the list is not symmetric for ids " << s.id[j] << "-" << s.id[i];
      }
  };
  // The invariant: whenever the engine holds its list valid (no rebuild pending), every
  // pair within its cutoff is listed. The rebuild rule (two largest displacements, or the
  // displacements' bounding box) may keep a list beyond the classic max |d| <= skin/2, so
  // such steps are checked too and counted.
  std::size_t beyond_classic = 0;
  // Until the engine has rebuilt several times (the automatic skin sets how often).
  for (int k = 0; k < 1200 && (k < 150 || pending < 6); ++k) {
    const ParticleStore& s = sim.store();
    double m2 = 0.0;
    for (std::size_t i = 0; i < s.n; ++i) {
      const double dx = s.x[i] - s.x_ref[i], dy = s.y[i] - s.y_ref[i];
      m2 = std::max(m2, dx * dx + dy * dy);
    }
    if (sim.list_valid()) {
      check_complete(s, sim.neighbors(), sim.steps());
      if (testing::Test::HasFatalFailure()) return;
      ++checked;
      if (std::sqrt(m2) > half) ++beyond_classic;
    } else {
      ++pending;
      const std::size_t before = sim.list_builds();
      sim.step();
      ASSERT_EQ(sim.list_builds(), before + 1) << "a pending rebuild was not done at step " << k;
      continue;
    }
    sim.step();
  }
  RecordProperty("steps_kept_beyond_classic_rule", static_cast<int>(beyond_classic));
  EXPECT_GT(checked, 100u);
  EXPECT_GT(pending, 3u) << "the run should have needed several rebuilds";
  EXPECT_LT(sim.list_builds(), static_cast<std::size_t>(sim.steps()) / 2) << "the list should not be rebuilt every step";
}

// Bit interleave written out: bit b of x goes to bit 2b, bit b of y to bit 2b+1.
std::uint32_t interleave(std::uint32_t x, std::uint32_t y) {
  std::uint32_t k = 0;
  for (int b = 0; b < 16; ++b) k |= ((x >> b) & 1u) << (2 * b) | ((y >> b) & 1u) << (2 * b + 1);
  return k;
}

TEST(Neighbor, MortonKeyInterleavesBits) {
  EXPECT_EQ(morton_key(0, 0), 0u);
  EXPECT_EQ(morton_key(1, 0), 1u);
  EXPECT_EQ(morton_key(0, 1), 2u);
  EXPECT_EQ(morton_key(1, 1), 3u);
  EXPECT_EQ(morton_key(2, 0), 4u);
  EXPECT_EQ(morton_key(3, 5), 0b100111u);
  for (int x : {0, 1, 7, 100, 255, 1023, 32767})
    for (int y : {0, 2, 9, 77, 512, 20000, 32767})
      EXPECT_EQ(morton_key(x, y), interleave(static_cast<std::uint32_t>(x), static_cast<std::uint32_t>(y))) << x << "," << y;
}

TEST(Neighbor, MaxListCutoffIsLargestPairPlusSkin) {
  ListPolicy p;
  p.r_max = 7 * kUm;
  p.skin = 0.4 * kUm;
  p.attraction = true;
  EXPECT_DOUBLE_EQ(max_list_cutoff(p), 3.0 * 14 * kUm + 0.4 * kUm);
  p.attraction = false;
  EXPECT_DOUBLE_EQ(max_list_cutoff(p), 14 * kUm + 0.4 * kUm);
}

// Mean distance between particles that are consecutive in storage order `order`.
double mean_step(const ParticleStore& s, const std::vector<std::int32_t>& order) {
  double sum = 0;
  for (std::size_t k = 1; k < order.size(); ++k) {
    const auto a = static_cast<std::size_t>(order[k - 1]), b = static_cast<std::size_t>(order[k]);
    sum += std::hypot(s.x[b] - s.x[a], s.y[b] - s.y[a]);
  }
  return sum / static_cast<double>(order.size() - 1);
}

std::vector<std::int32_t> identity(std::size_t n) {
  std::vector<std::int32_t> v(n);
  std::iota(v.begin(), v.end(), 0);
  return v;
}

// The cell grid behind the Morton key is the module's choice (the header fixes only
// "(Morton key of the particle's cell, id)"), so these tests do not rebuild the keys:
// they check that the order is a permutation, idempotent (sorting a sorted storage
// changes nothing), that ties are broken by id, and that it has the locality Z-order
// exists for.
TEST(Neighbor, MortonOrderIsSortedPermutation) {
  ParticleStore s = dense_store();
  // Scramble the storage first so that ids and slots are unrelated.
  std::vector<std::int32_t> shuffle = identity(s.n);
  SplitMix64 g(4);
  for (std::size_t k = s.n - 1; k > 0; --k) std::swap(shuffle[k], shuffle[g.next() % (k + 1)]);
  s.permute(shuffle);
  for (std::size_t k = 0; k < s.n; ++k) ASSERT_EQ(s.slot_of_id[static_cast<std::size_t>(s.id[k])], static_cast<std::int32_t>(k));

  for (const bool attraction : {true, false}) {
    const ListPolicy p = policy_for(s, attraction, 0.5 * kUm);
    const auto order = morton_order(s, p);
    ASSERT_EQ(order.size(), s.n);
    std::vector<std::int32_t> sorted = order;
    std::sort(sorted.begin(), sorted.end());
    ASSERT_EQ(sorted, identity(s.n)) << "not a permutation";
    // Locality: consecutive particles are neighbours, not random pairs across the box.
    const double random_step = mean_step(s, identity(s.n)), morton_step = mean_step(s, order);
    EXPECT_LT(morton_step, 0.1 * random_step) << "mean step " << morton_step / kUm << " um vs " << random_step / kUm
                                              << " um in scrambled order";

    // Re-sorting moves every per-particle array with its particle.
    ParticleStore t = s;
    NeighborList l;
    rebuild_neighbors(t, l, p, true);
    std::size_t moved = 0;
    for (std::size_t k = 0; k < t.n; ++k) {
      ASSERT_EQ(t.id[k], s.id[static_cast<std::size_t>(order[k])]);
      const auto o = static_cast<std::size_t>(s.slot_of_id[static_cast<std::size_t>(t.id[k])]);
      ASSERT_EQ(t.slot_of_id[static_cast<std::size_t>(t.id[k])], static_cast<std::int32_t>(k));
      moved += o != k;
      for (auto v : {&ParticleStore::x, &ParticleStore::y, &ParticleStore::vx, &ParticleStore::vy,
                     &ParticleStore::omega, &ParticleStore::r, &ParticleStore::m, &ParticleStore::inv_I})
        ASSERT_EQ((t.*v)[k], (s.*v)[o]);
      for (std::size_t w = 0; w < 4; ++w) ASSERT_EQ(t.wall_delta[w][k], s.wall_delta[w][o]);
    }
    EXPECT_GT(moved, s.n / 2);
    // Sorted storage stays as it is.
    EXPECT_EQ(morton_order(t, p), identity(t.n));
    // The ghost slot stays last and untouched.
    EXPECT_EQ(t.id[t.n], -1);
    EXPECT_EQ(t.r[t.n], 0.0);
  }
}

// The Morton order as ids does not depend on the storage order it starts from: from the
// last sort's order with a few disks moved across the box (keys that jump far along the
// Z-curve, the pass that sets keys aside) and from a scrambled store (nearly every key
// set aside) it is the same.
TEST(Neighbor, MortonOrderIsTheSameFromAnyStorageOrder) {
  ParticleStore s = dense_store();
  const ListPolicy p = policy_for(s, false, 0.5 * kUm);
  s.permute(morton_order(s, p));
  ASSERT_EQ(morton_order(s, p), identity(s.n));
  SplitMix64 g(21);
  std::size_t jumped = 0;
  for (std::size_t i = 0; i < s.n; i += 29, ++jumped) {  // about 3% of the disks
    s.x[i] = p.width * static_cast<double>(g.next() % 1000) / 1000.0;
    s.y[i] = p.height * static_cast<double>(g.next() % 1000) / 1000.0;
  }
  ASSERT_GT(jumped, 10u);
  auto ids_of = [](const ParticleStore& st, const std::vector<std::int32_t>& order) {
    std::vector<std::int64_t> ids;
    for (const auto k : order) ids.push_back(st.id[static_cast<std::size_t>(k)]);
    return ids;
  };
  const auto near = ids_of(s, morton_order(s, p));
  EXPECT_NE(near, ids_of(s, identity(s.n))) << "the moved disks should have changed the order";
  ParticleStore t = s;
  std::vector<std::int32_t> shuffle = identity(t.n);
  for (std::size_t k = t.n - 1; k > 0; --k) std::swap(shuffle[k], shuffle[g.next() % (k + 1)]);
  t.permute(shuffle);
  EXPECT_EQ(ids_of(t, morton_order(t, p)), near);
}

// Ids too wide for the radix sort's 64-bit keys (Morton key, id and slot together) take
// the comparison sort, which gives the same order: only the ids' order matters.
TEST(Neighbor, MortonOrderOfWideIdsIsThatOfTheirOrder) {
  ParticleStore s = dense_store();
  const ListPolicy p = policy_for(s, false, 0.5 * kUm);
  std::vector<std::int32_t> shuffle = identity(s.n);
  SplitMix64 g(31);
  for (std::size_t k = s.n - 1; k > 0; --k) std::swap(shuffle[k], shuffle[g.next() % (k + 1)]);
  s.permute(shuffle);
  const auto narrow = morton_order(s, p);
  ParticleStore w = s;
  for (std::size_t k = 0; k < w.n; ++k) w.id[k] = (w.id[k] << 40) + 7;  // the same order, 53-bit ids
  EXPECT_EQ(morton_order(w, p), narrow);
}

// The in-place permutation (cycle by cycle, each thread the cycles inside its range and
// its pieces of the ones that cross) moves every array as a plain copy new[k] = old[order[k]]
// does: on one and two threads, with an even split and a skewed one, for a scrambled
// order (cycles across the ranges), a nearly sorted one (short local cycles) and the
// identity.
TEST(Neighbor, PermuteInPlaceEqualsTheCopy) {
  ParticleStore base = dense_store();
  for (std::size_t i = 0; i < base.n; ++i) {
    base.theta[i] = 0.01 * static_cast<double>(i);
    base.x_ref[i] = base.x[i] + 1e-9;
    base.wall_delta[i % 4][i] = 1e-8 * static_cast<double>(i + 1);
  }
  base.refresh_records();
  const std::size_t n = base.n;
  SplitMix64 g(23);
  std::vector<std::vector<std::int32_t>> orders;
  orders.push_back(identity(n));
  std::vector<std::int32_t> scrambled = identity(n);
  for (std::size_t k = n - 1; k > 0; --k) std::swap(scrambled[k], scrambled[g.next() % (k + 1)]);
  orders.push_back(scrambled);
  std::vector<std::int32_t> near = identity(n);
  for (std::size_t k = 0; k + 3 < n; k += 5) std::swap(near[k], near[k + 1 + g.next() % 3]);
  std::swap(near[1], near[n - 2]);  // one cycle across the ranges
  orders.push_back(near);
  for (const auto& order : orders)
    for (const int threads : {1, 2})
      for (const bool skewed : {false, true}) {
        SCOPED_TRACE(std::to_string(threads) + " thread(s), " + (skewed ? "skewed" : "even") + " split");
        ParticleStore ref = base;
        for (auto v : {&ParticleStore::x, &ParticleStore::y, &ParticleStore::vx, &ParticleStore::vy, &ParticleStore::theta,
                       &ParticleStore::omega, &ParticleStore::r, &ParticleStore::m, &ParticleStore::inv_m, &ParticleStore::inv_I,
                       &ParticleStore::x_ref, &ParticleStore::y_ref})
          for (std::size_t k = 0; k < n; ++k) (ref.*v)[k] = (base.*v)[static_cast<std::size_t>(order[k])];
        for (std::size_t w = 0; w < 4; ++w)
          for (std::size_t k = 0; k < n; ++k) ref.wall_delta[w][k] = base.wall_delta[w][static_cast<std::size_t>(order[k])];
        for (std::size_t k = 0; k < n; ++k) ref.id[k] = base.id[static_cast<std::size_t>(order[k])];
        for (std::size_t k = 0; k < n; ++k) ref.slot_of_id[static_cast<std::size_t>(ref.id[k])] = static_cast<std::int32_t>(k);
        ref.refresh_records();
        ParticleStore got = base;
        std::vector<std::size_t> parts;
        if (threads == 2) parts = {0, skewed ? n / 5 : n / 2, n};
        tbb::task_arena arena(threads);
        arena.execute([&] { got.permute(order, parts); });
        ASSERT_EQ(got.id, ref.id);
        ASSERT_EQ(got.slot_of_id, ref.slot_of_id);
        for (auto v : {&ParticleStore::x, &ParticleStore::y, &ParticleStore::vx, &ParticleStore::vy, &ParticleStore::theta,
                       &ParticleStore::omega, &ParticleStore::r, &ParticleStore::m, &ParticleStore::inv_m, &ParticleStore::inv_I,
                       &ParticleStore::x_ref, &ParticleStore::y_ref, &ParticleStore::rec})
          ASSERT_EQ(got.*v, ref.*v);
        for (std::size_t w = 0; w < 4; ++w) ASSERT_EQ(got.wall_delta[w], ref.wall_delta[w]);
      }
  // An order that is no permutation (a repeated slot, a slot out of range, a wrong
  // length) is refused, not walked forever.
  ParticleStore bad = base;
  std::vector<std::int32_t> dup = near;
  dup[3] = dup[4];
  EXPECT_THROW(bad.permute(dup), std::invalid_argument);
  std::vector<std::int32_t> off = near;
  off[5] = static_cast<std::int32_t>(n);
  EXPECT_THROW(bad.permute(off), std::invalid_argument);
  EXPECT_THROW(bad.permute(std::vector<std::int32_t>(n - 1, 0)), std::invalid_argument);
}

TEST(Neighbor, MortonOrderBreaksTiesById) {
  // Groups of disks at one position each share a cell whatever the grid: every group
  // must come out contiguous and in ascending id order.
  const std::size_t groups = 12, per = 7;
  ParticleStore s;
  s.resize(groups * per);
  std::vector<std::int32_t> shuffle = identity(s.n);
  SplitMix64 g(8);
  for (std::size_t k = s.n - 1; k > 0; --k) std::swap(shuffle[k], shuffle[g.next() % (k + 1)]);
  for (std::size_t i = 0; i < s.n; ++i) {
    const std::size_t grp = i % groups;
    s.x[i] = (10.0 + 23.0 * static_cast<double>(grp % 4)) * kUm;
    s.y[i] = (10.0 + 31.0 * static_cast<double>(grp / 4)) * kUm;
    s.r[i] = (1.0 + static_cast<double>(i % 3)) * kUm;
  }
  s.permute(shuffle);
  const ListPolicy p = policy_for(s, false, 0.2 * kUm, 100 * kUm, 100 * kUm);
  const auto order = morton_order(s, p);
  std::vector<bool> closed(groups, false);
  for (std::size_t k = 0; k < order.size(); ++k) {
    const auto i = static_cast<std::size_t>(order[k]);
    if (k > 0) {
      const auto prev = static_cast<std::size_t>(order[k - 1]);
      if (s.x[prev] == s.x[i] && s.y[prev] == s.y[i]) {
        EXPECT_LT(s.id[prev], s.id[i]) << "ties at one position not in id order";
        continue;
      }
    }
    const std::size_t grp = static_cast<std::size_t>(s.id[i]) % groups;
    EXPECT_FALSE(closed[grp]) << "group " << grp << " is not contiguous";
    closed[grp] = true;
  }
}

TEST(Neighbor, EngineStorageIsInMortonOrder) {
  const SceneConfig sc = dense_scene();
  Simulation sim(sc, EngineOptions{2, true});
  const ParticleStore& s = sim.store();
  const ListPolicy p = policy_for(s, sim.effects().attraction, sim.skin());
  EXPECT_EQ(morton_order(s, p), identity(s.n)) << "the engine's storage is not in the order morton_order gives";
  std::size_t displaced = 0;
  for (std::size_t k = 0; k < s.n; ++k) {
    ASSERT_EQ(s.slot_of_id[static_cast<std::size_t>(s.id[k])], static_cast<std::int32_t>(k));
    displaced += s.id[k] != static_cast<std::int64_t>(k);
  }
  EXPECT_GT(displaced, s.n / 2) << "placement order is not Morton order; the sort should have moved most disks";
}

// (id, partner id, delta bits) for every non-zero history entry, from a store and list.
std::vector<std::tuple<std::int64_t, std::int64_t, std::uint64_t>> history_by_id(const ParticleStore& s, const NeighborList& l) {
  std::vector<std::tuple<std::int64_t, std::int64_t, std::uint64_t>> h;
  for (std::size_t i = 0; i < s.n; ++i)
    for (auto k = l.start[i]; k < l.start[i] + l.count[i]; ++k) {
      const double d = l.entry_delta(static_cast<std::size_t>(k));
      if (d != 0.0) h.emplace_back(s.id[i], s.id[l.partner(static_cast<std::size_t>(k))], std::bit_cast<std::uint64_t>(d));
    }
  std::sort(h.begin(), h.end());
  return h;
}

std::vector<std::tuple<std::int64_t, std::int64_t, std::uint64_t>> history_of(const Simulation& sim) {
  std::vector<std::tuple<std::int64_t, std::int64_t, std::uint64_t>> h;
  for (const auto& e : sim.pair_history()) h.emplace_back(e.a, e.b, std::bit_cast<std::uint64_t>(e.delta));
  return h;
}

TEST(Neighbor, TangentialHistorySurvivesResort) {
  for (const PairOwner owner : {PairOwner::Id, PairOwner::Slot}) {
  SCOPED_TRACE(owner == PairOwner::Id ? "owner by id" : "owner by slot");
  const SceneConfig sc = dense_scene();
  ASSERT_GT(sc.mu_s, 0.0);
  const auto init = agitated(sc, 0.01, 5);
  Simulation sim(sc, init, EngineOptions{2, true, owner});
  ASSERT_EQ(sim.pairs_owned_by_slot(), owner == PairOwner::Slot);
  ASSERT_TRUE(sim.effects().friction);
  sim.run_steps(300);
  const auto before = history_of(sim);
  ASSERT_GT(before.size(), 300u) << "too few contacts with tangential history to test anything";
  EXPECT_EQ(before, history_by_id(sim.store(), sim.neighbors()));
  // History is kept per pair, once from each side (full list).
  std::size_t mirrored = 0;
  for (const auto& [a, b, d] : before)
    mirrored += std::binary_search(before.begin(), before.end(), std::tuple{b, a, d});
  EXPECT_EQ(mirrored, before.size()) << "every history entry should have its mirror entry with the same delta";

  // Re-sort a copy of the storage exactly as the engine would, with its policy.
  ParticleStore s = sim.store();
  NeighborList l = sim.neighbors();
  ListPolicy p = policy_for(s, sim.effects().attraction, sim.skin(), sc.width, sc.height);
  p.own_by_slot = sim.pairs_owned_by_slot();
  rebuild_neighbors(s, l, p, true);
  std::size_t moved = 0;
  for (std::size_t k = 0; k < s.n; ++k) moved += s.id[k] != sim.store().id[k];
  EXPECT_GT(moved, 0u) << "the re-sort should have changed the storage order";
  EXPECT_EQ(history_by_id(s, l), before);
  // And a rebuild without re-sort as well.
  rebuild_neighbors(s, l, p, false);
  EXPECT_EQ(history_by_id(s, l), before);

  // Through the engine: a forced re-sort, then continuing, equals continuing without it.
  Simulation other(sc, init, EngineOptions{2, true, owner});
  other.run_steps(300);
  ASSERT_EQ(other.state_hash(), sim.state_hash());
  const std::size_t builds = sim.list_builds();
  sim.request_rebuild(true);
  EXPECT_EQ(history_of(sim), before) << "requesting a rebuild must not touch the history";
  sim.step();
  other.step();
  EXPECT_EQ(sim.list_builds(), builds + 1);
  EXPECT_EQ(sim.state_hash(), other.state_hash());
  sim.run_steps(150);
  other.run_steps(150);
  EXPECT_EQ(sim.state_hash(), other.state_hash());
  EXPECT_FALSE(history_of(sim).empty());
  }
}

// A contact list's loose part (ListPolicy::loose_gap) splits each owner's pairs between
// two rows; the history must follow every pair whichever part it was in and goes to:
// rebuilds that switch between one part, a loose part of gap 0 and one of 0.2 um (pairs
// change parts), with and without re-sorts, under both owner rules, all keep the
// engine's history to the bit, and the lists stay exact.
TEST(Neighbor, LoosePartCarriesTheHistoryAcrossLayouts) {
  for (const PairOwner owner : {PairOwner::Id, PairOwner::Slot}) {
    SCOPED_TRACE(owner == PairOwner::Id ? "owner by id" : "owner by slot");
    const SceneConfig sc = dense_scene({"attraction.epsilon_min=\"0 uJ\""});
    EngineOptions o{1, true, owner};
    o.loose_min_pairs_per_disk = 0.0;  // a loose part at every build after the first
    o.loose_by_slot = true;
    Simulation sim(sc, agitated(sc, 0.01, 5), o);
    ASSERT_FALSE(sim.effects().attraction);
    sim.run_steps(300);
    ASSERT_TRUE(sim.neighbors().has_loose()) << "the engine's contact lists have a loose part";
    ASSERT_GT(sim.neighbors().loose_pairs(), 100u);
    ASSERT_GT(sim.neighbors().pairs(), 100u);
    const auto before = history_of(sim);
    ASSERT_GT(before.size(), 300u);
    EXPECT_EQ(history_by_id(sim.store(), sim.neighbors()), before);
    ParticleStore s = sim.store();
    NeighborList l = sim.neighbors();
    ListPolicy p = policy_for(s, false, sim.skin(), sc.width, sc.height);
    p.own_by_slot = sim.pairs_owned_by_slot();
    std::size_t step = 0;
    for (const double gap : {-1.0, 0.2 * kUm, 0.0, -1.0, 0.0, 0.2 * kUm, 0.2 * kUm})
      for (const bool resort : {false, true}) {
        const std::string what = "gap " + std::to_string(gap / kUm) + " um, resort " + (resort ? "yes" : "no") + ", build " + std::to_string(step++);
        p.loose_gap = gap;
        rebuild_neighbors(s, l, p, resort);
        EXPECT_EQ(l.has_loose(), gap >= 0.0) << what;
        EXPECT_EQ(history_by_id(s, l), before) << what;
        expect_list_equals(s, l, reference_neighbors(s, p, p.skin), what, p);
      }
  }
}

// The owner rule changes where each pair's result lies and, by slot on one thread, runs
// the pair phase and the finish pass as one sweep; the results must be the same bits:
// with and without the attraction, on one and two threads, across forced re-sorts
// (where pairs change owner by slot), and through a checkpoint restore.
TEST(Neighbor, OwnerRuleAndFusedSweepChangeNoBit) {
  for (const bool attraction : {false, true}) {
    SCOPED_TRACE(attraction ? "attraction on" : "attraction off");
    const SceneConfig sc = attraction ? dense_scene() : dense_scene({"attraction.epsilon_min=\"0 uJ\""});
    const auto init = agitated(sc, 0.01, 5);
    std::vector<std::uint64_t> hashes;
    std::vector<std::vector<std::tuple<std::int64_t, std::int64_t, double>>> histories;
    for (const PairOwner owner : {PairOwner::Id, PairOwner::Slot})
      for (const int threads : {1, 2}) {
        Simulation sim(sc, init, EngineOptions{threads, true, owner});
        ASSERT_EQ(sim.effects().attraction, attraction);
        ASSERT_EQ(sim.pairs_owned_by_slot(), owner == PairOwner::Slot);
        sim.run_steps(130);
        sim.request_rebuild(true);
        sim.run_steps(140);
        // A restored copy continues on the other rule.
        Simulation cont(sc, sim.save_state(), EngineOptions{threads, true, owner == PairOwner::Id ? PairOwner::Slot : PairOwner::Id});
        sim.run_steps(130);
        cont.run_steps(130);
        EXPECT_EQ(cont.state_hash(), sim.state_hash()) << "restored on the other rule, threads " << threads;
        hashes.push_back(sim.state_hash());
        std::vector<std::tuple<std::int64_t, std::int64_t, double>> h;
        for (const auto& e : sim.pair_history()) h.emplace_back(e.a, e.b, e.delta);
        histories.push_back(h);
      }
    ASSERT_FALSE(histories[0].empty());
    for (std::size_t k = 1; k < hashes.size(); ++k) {
      EXPECT_EQ(hashes[k], hashes[0]) << "variant " << k << " (owner " << (k < 2 ? "id" : "slot") << ", threads "
                                      << (k % 2 ? 2 : 1) << ")";
      EXPECT_EQ(histories[k], histories[0]) << "variant " << k;
    }
  }
}

TEST(Neighbor, DeterministicModeIndependentOfSortIntervalAndSkin) {
  // Same scene and initial state; only the list's bookkeeping differs.
  struct Variant {
    const char* skin;
    const char* sort_every;
  };
  const Variant variants[] = {{"0.3 um", "1"}, {"1 um", "5"}, {"2.5 um", "3"}};
  std::vector<std::uint64_t> hashes;
  std::vector<std::size_t> builds;
  std::vector<std::size_t> entries;
  const auto init = agitated(dense_scene(), 0.01, 5);
  for (const auto& v : variants) {
    const SceneConfig sc =
        dense_scene({std::string("neighbor.skin=") + v.skin, std::string("neighbor.sort_every=") + v.sort_every});
    Simulation sim(sc, init, EngineOptions{2, true});
    sim.run_steps(400);
    hashes.push_back(sim.state_hash());
    builds.push_back(sim.list_builds());
    entries.push_back(sim.neighbors().entries());
    EXPECT_FALSE(sim.pair_history().empty());
  }
  EXPECT_EQ(hashes[0], hashes[1]) << "skin 0.3 um / sort every 1 vs skin 1 um / sort every 5";
  EXPECT_EQ(hashes[0], hashes[2]) << "skin 0.3 um / sort every 1 vs skin 2.5 um / sort every 3";
  // The variants really did different work.
  EXPECT_GT(builds[0], builds[1]);
  EXPECT_GT(builds[1], builds[2]);
  EXPECT_LT(entries[0], entries[2]);
  // And the state did evolve (the hash is not that of the initial state).
  const SceneConfig sc = dense_scene();
  Simulation fresh(sc, init, EngineOptions{2, true});
  EXPECT_NE(fresh.state_hash(), hashes[0]);
}


// The pair kernel's packed records (ParticleStore::rec) must hold exactly what the arrays
// hold, for every slot and after every kind of step (lists rebuilt or reused, re-sorts),
// and the wall flag must be set for every particle whose wall elongations are not all
// zero: the finish pass skips the wall arrays of particles whose flag is clear.
TEST(Records, MatchTheArraysAndFlagEveryWallHistory) {
  const SceneConfig sc = dense_scene();
  Simulation sim(sc, agitated(sc, 0.02, 11), EngineOptions{2, true});
  std::size_t flagged = 0, wall_contacts = 0;
  for (int chunk = 0; chunk < 6; ++chunk) {
    sim.run_steps(40);
    const ParticleStore& s = sim.store();
    ASSERT_GE(s.rec.size(), ParticleStore::kRec * (s.n + 1));
    for (std::size_t i = 0; i <= s.n; ++i) {  // the ghost slot too
      const double* q = s.rec.data() + ParticleStore::kRec * i;
      ASSERT_EQ(std::bit_cast<std::uint64_t>(q[ParticleStore::kRecX]), std::bit_cast<std::uint64_t>(s.x[i])) << "slot " << i;
      ASSERT_EQ(std::bit_cast<std::uint64_t>(q[ParticleStore::kRecY]), std::bit_cast<std::uint64_t>(s.y[i])) << "slot " << i;
      ASSERT_EQ(std::bit_cast<std::uint64_t>(q[ParticleStore::kRecVx]), std::bit_cast<std::uint64_t>(s.vx[i])) << "slot " << i;
      ASSERT_EQ(std::bit_cast<std::uint64_t>(q[ParticleStore::kRecVy]), std::bit_cast<std::uint64_t>(s.vy[i])) << "slot " << i;
      ASSERT_EQ(std::bit_cast<std::uint64_t>(q[ParticleStore::kRecOmega]), std::bit_cast<std::uint64_t>(s.omega[i])) << "slot " << i;
      ASSERT_EQ(q[ParticleStore::kRecR], s.r[i]) << "slot " << i;
      ASSERT_EQ(q[ParticleStore::kRecM], s.m[i]) << "slot " << i;
      if (i == s.n) continue;
      const bool any = ParticleStore::wall_flag(s, i) != 0;
      ASSERT_EQ(q[ParticleStore::kRecPad], 0.0) << "slot " << i;
      if (any) {
        ASSERT_EQ(s.wall_any[i], 1) << "slot " << i << " has a wall history but no flag";
      }
      flagged += s.wall_any[i] != 0;
      wall_contacts += any;
    }
  }
  // The test must see wall contacts, or it checks nothing about the flag.
  EXPECT_GT(wall_contacts, 20u);
  EXPECT_GE(flagged, wall_contacts);
}

// The automatic skin (runtime/engine.cpp): exactly R for a monosized bed; otherwise the
// area-weighted mean radius sum R^3 / sum R^2, at most twice the mean radius and four
// smallest radii. A scene's own skin wins.
TEST(Neighbor, AutomaticSkinFollowsTheSizeDistribution) {
  {
    const SceneConfig mono = load_scene(kScenes + "paper-mono-soft.toml", {"particles.count=300"});
    const Simulation sim(mono, EngineOptions{1, false});
    EXPECT_EQ(sim.skin(), 2 * kUm) << "monosized: exactly R";
  }
  {
    const SceneConfig poly = dense_scene({"particles.count=600"});
    const Simulation sim(poly, EngineOptions{1, false});
    const ParticleStore& s = sim.store();
    double r1 = 0, r2 = 0, r3 = 0, rmin = s.r[0];
    for (std::size_t i = 0; i < s.n; ++i) {
      r1 += s.r[i];
      r2 += s.r[i] * s.r[i];
      r3 += s.r[i] * s.r[i] * s.r[i];
      rmin = std::min(rmin, s.r[i]);
    }
    const double expected = std::min({r3 / r2, 2.0 * r1 / static_cast<double>(s.n), 4.0 * rmin});
    EXPECT_NEAR(sim.skin(), expected, 1e-12 * expected);
    EXPECT_GT(sim.skin(), 2.5 * kUm) << "the 1-7 um disks: well above two smallest radii";
    EXPECT_LE(sim.skin(), 4.0 * rmin);
  }
  {
    const SceneConfig fixed = dense_scene({"particles.count=600", "neighbor.skin=1.5 um"});
    const Simulation sim(fixed, EngineOptions{1, false});
    EXPECT_EQ(sim.skin(), 1.5 * kUm);
  }
}

}  // namespace
}  // namespace dempack
