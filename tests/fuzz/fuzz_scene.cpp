// libFuzzer target: the scene reader (parse_scene), TOML text plus `--set` overrides.
//
// Input: the scene's TOML text, optionally followed by NUL-separated overrides
// ("text\0contact.kn=1e12 N/m\0run.stop=settled"). Includes are resolved relative to the
// shipped scenes/ folder, so `include = "paper-base.toml"` reaches the real base scene.
//
// SceneError is the expected way to refuse input. Anything else is a bug: another
// exception type (the CLI would exit 1 instead of 2) escapes and aborts, and a scene that
// is accepted must satisfy the documented ranges, checked below.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "runtime/scene.hpp"

#ifndef DEMPACK_SOURCE_DIR
#define DEMPACK_SOURCE_DIR "."
#endif

namespace {

[[noreturn]] void violated(const char* what) {
  std::fprintf(stderr, "fuzz_scene: accepted scene violates: %s\n", what);
  std::abort();
}

#define REQUIRE(cond) \
  do {                \
    if (!(cond)) violated(#cond); \
  } while (0)

void check_accepted(const dempack::SceneConfig& c) {
  using std::isfinite;
  REQUIRE(!c.name.empty());
  REQUIRE(isfinite(c.width) && c.width > 0 && isfinite(c.height) && c.height > 0);
  REQUIRE(c.count >= 1);
  REQUIRE(isfinite(c.radius_min) && c.radius_min > 0);
  REQUIRE(isfinite(c.radius_max) && c.radius_min <= c.radius_max);
  REQUIRE(2 * c.radius_max <= c.width && 2 * c.radius_max <= c.height);
  REQUIRE(isfinite(c.areal_density) && c.areal_density > 0);
  REQUIRE(isfinite(c.kn) && c.kn > 0 && isfinite(c.kt) && c.kt >= 0);
  REQUIRE(isfinite(c.gamma_n) && c.gamma_n >= 0 && isfinite(c.gamma_t) && c.gamma_t >= 0);
  REQUIRE(c.restitution > 0 && c.restitution <= 1);
  REQUIRE(isfinite(c.mu_s) && c.mu_d >= 0 && c.mu_d <= c.mu_s);
  REQUIRE(isfinite(c.epsilon_min) && c.epsilon_min <= 0);
  REQUIRE(isfinite(c.cutoff_factor) && c.cutoff_factor > 1);
  REQUIRE(isfinite(c.gravity) && isfinite(c.gamma_b) && c.gamma_b >= 0);
  REQUIRE(isfinite(c.dt) && c.dt > 0 && isfinite(c.duration) && c.duration > 0);
  REQUIRE(c.settle_fraction > 0 && c.settle_fraction < 1);
  REQUIRE(isfinite(c.settle_max_time) && c.settle_max_time > 0);
  REQUIRE(isfinite(c.settle_check_interval) && c.settle_check_interval > 0);
  REQUIRE(c.max_overlap_fraction >= 1 && c.max_overlap_fraction < 2);
  REQUIRE(isfinite(c.trajectory_interval) && c.trajectory_interval >= 0);
  REQUIRE(isfinite(c.observables_interval) && c.observables_interval >= 0);
  REQUIRE(isfinite(c.skin) && c.skin >= 0 && c.sort_every >= 1);
  REQUIRE(isfinite(c.inner_margin) && c.inner_margin >= 0);
  REQUIRE(c.max_attempts >= 1);
  if (!c.explicit_particles.empty()) {
    REQUIRE(c.count == static_cast<long long>(c.explicit_particles.size()));
    for (const auto& p : c.explicit_particles) {
      REQUIRE(isfinite(p.x) && isfinite(p.y) && isfinite(p.r) && p.r > 0);
      REQUIRE(isfinite(p.vx) && isfinite(p.vy) && isfinite(p.theta) && isfinite(p.omega));
      REQUIRE(p.x - p.r >= 0 && p.x + p.r <= c.width && p.y - p.r >= 0 && p.y + p.r <= c.height);
      REQUIRE(p.r >= c.radius_min && p.r <= c.radius_max);
    }
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string input(reinterpret_cast<const char*>(data), size);
  std::vector<std::string> parts;
  for (std::size_t start = 0;;) {
    const std::size_t nul = input.find('\0', start);
    parts.push_back(input.substr(start, nul == std::string::npos ? std::string::npos : nul - start));
    if (nul == std::string::npos) break;
    start = nul + 1;
  }
  const std::string text = parts.front();
  const std::vector<std::string> overrides(parts.begin() + 1, parts.end());
  try {
    check_accepted(dempack::parse_scene(text, DEMPACK_SOURCE_DIR "/scenes/fuzz.toml", overrides));
  } catch (const dempack::SceneError&) {
  }
  return 0;
}
