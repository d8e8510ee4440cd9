// Golden state hashes of small reference scenes.
//
// A change of these hashes is a change of results: it must be deliberate and reviewed
// (update the constants in the same commit and say why). What can legitimately change
// them without a change of dempack: the compiler or its version, and the C library's
// pow/log used for set-up constants (ARCHITECTURE.md, Determinism). The SIMD width and the
// thread count cannot: lanes compute what the scalar path computes and sums run in
// partner-id order.
#include <gtest/gtest.h>

#include <string>
#include <vector>

#include "runtime/driver.hpp"
#include "runtime/engine.hpp"
#include "runtime/scene.hpp"

using namespace dempack;

namespace {

struct Golden {
  const char* scene;
  std::vector<std::string> sets;
  int steps;
  const char* hash;
};

std::string run_hash(const Golden& g, int threads) {
  SceneConfig sc = load_scene(std::string(DEMPACK_SOURCE_DIR) + "/scenes/" + g.scene, g.sets);
  EngineOptions o;
  o.threads = threads;
  Simulation sim(sc, o);
  sim.run_steps(g.steps);
  return hash_hex(sim.state_hash());
}

// Small, short boxes at about the paper's fill, so that the bed reaches the floor and
// contacts, friction history and (where on) attraction all act within 3000 steps.
const Golden kGolden[] = {
    {"paper-poly-soft-eps10.toml",
     {"particles.count=250", "box.width=\"100 um\"", "box.height=\"80 um\""}, 3000, "04d228ac20b50e80"},
    {"paper-mono-hard.toml",
     {"particles.count=120", "box.width=\"60 um\"", "box.height=\"60 um\"", "contact.restitution=0.7"}, 3000,
     "1b8ae233175d15a4"},
};

}  // namespace

TEST(Golden, StateHashesOfReferenceScenes) {
  for (const auto& g : kGolden) {
    const std::string h = run_hash(g, 1);
    EXPECT_EQ(h, g.hash) << g.scene << ": the results changed. If the change is intended, update the golden "
                         << "hash in tests/test_golden.cpp and say why in the commit message.";
    EXPECT_EQ(run_hash(g, 2), h) << g.scene << ": thread count changed the result";
  }
}
