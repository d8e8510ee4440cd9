// Initial state of SPEC 8: random sequential placement without overlap.
//
// Disks are placed one by one: draw a radius (fixed, or uniform in [R_min, R_max]) and
// a centre uniform over the positions that keep the disk inside the box; on overlap
// with a placed disk, reject and redraw both. The accepted radii are therefore skewed
// towards small ones. The generator is SplitMix64 seeded by the scene seed, and the
// conversion to doubles is our own, so the state depends on the seed alone (not on the
// standard library's distribution algorithms).
#pragma once

#include <cstdint>
#include <vector>

#include "runtime/scene.hpp"

namespace dempack {

class SplitMix64 {
 public:
  explicit SplitMix64(std::uint64_t seed) : s_(seed) {}
  std::uint64_t next() {
    std::uint64_t z = (s_ += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
  }
  double uniform() { return static_cast<double>(next() >> 11) * 0x1.0p-53; }  // [0, 1)
  double uniform(double a, double b) { return a + (b - a) * uniform(); }

 private:
  std::uint64_t s_;
};

struct PlacementResult {
  std::vector<ParticleInit> particles;
  long long attempts = 0;
};

// Throws SceneError when `max_attempts` draws do not place all disks.
PlacementResult place_particles(const SceneConfig& scene);

}  // namespace dempack
