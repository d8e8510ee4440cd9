// libFuzzer target: the particle CSV reader (parse_particle_csv, the text entry point
// that read_particle_csv and the scene's particles.csv use).
//
// SceneError is the expected way to refuse input; any other exception escapes and aborts.
// Rows that are accepted must hold finite numbers and a positive radius.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string>

#include "runtime/scene.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  try {
    for (const auto& p : dempack::parse_particle_csv(text, "fuzz.csv")) {
      const bool ok = std::isfinite(p.x) && std::isfinite(p.y) && std::isfinite(p.r) && p.r > 0 &&
                      std::isfinite(p.vx) && std::isfinite(p.vy) && std::isfinite(p.theta) &&
                      std::isfinite(p.omega);
      if (!ok) {
        std::fprintf(stderr, "fuzz_csv: accepted a row with a non-finite value or r <= 0\n");
        std::abort();
      }
    }
  } catch (const dempack::SceneError&) {
  }
  return 0;
}
