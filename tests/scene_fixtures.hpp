// Hand-made scenes for the physics tests: every effect off, so each test switches on
// exactly what it examines, and explicit particle lists.
#pragma once

#include <algorithm>
#include <string>
#include <vector>

#include "runtime/driver.hpp"
#include "runtime/engine.hpp"
#include "runtime/scene.hpp"

namespace dempack::test {

// Box [0, width] x [0, height] with or without walls, every effect off, the paper's
// mass scale m = 4 (R / 1 um)^2 kg (the SceneConfig default), no output intervals.
inline SceneConfig quiet_scene(double width, double height, bool walls, const std::string& name = "test") {
  SceneConfig sc;
  sc.name = name;
  sc.width = width;
  sc.height = height;
  sc.walls = {walls, walls, walls, walls};
  sc.effects.gravity = false;
  sc.effects.normal_damping = false;
  sc.effects.friction = false;
  sc.effects.rotation = false;
  sc.effects.attraction = false;
  sc.effects.background_friction = false;
  sc.epsilon_min = 0.0;
  sc.stop = StopRule::Duration;
  sc.trajectory_interval = 0;
  sc.observables_interval = 0;
  return sc;
}

// Installs an explicit particle list (count and radius range follow from it).
inline void set_particles(SceneConfig& sc, const std::vector<ParticleInit>& p) {
  sc.explicit_particles = p;
  sc.count = static_cast<int>(p.size());
  double rmin = p.front().r, rmax = p.front().r;
  for (const auto& q : p) {
    rmin = std::min(rmin, q.r);
    rmax = std::max(rmax, q.r);
  }
  sc.radius_min = rmin;
  sc.radius_max = rmax;
}

// Two R = 2 um disks of paper-mono-soft colliding head-on at 0.02 m/s with dt = 30 us
// (Omega dt = 3.35 > 2: the leapfrog is unstable), frames every 20 steps and observables
// every step: a run that the guard must stop (test_pathological, test_guard_state).
inline SceneConfig unstable_head_on_pair() {
  SceneConfig sc =
      load_scene(std::string(DEMPACK_SOURCE_DIR) + "/scenes/paper-mono-soft.toml", {"particles.count=2"});
  ParticleInit a;
  a.x = 100e-6;
  a.y = 100e-6;
  a.r = 2e-6;
  a.vx = 0.01;
  ParticleInit b = a;
  b.x = 104.01e-6;
  b.vx = -0.01;
  sc.explicit_particles = {a, b};
  sc.count = 2;
  sc.dt = 30e-6;
  sc.stop = StopRule::Duration;
  sc.duration = 2000 * sc.dt;
  sc.trajectory_interval = 20 * sc.dt;
  sc.observables_interval = sc.dt;
  return sc;
}

// In-process run options for such a scene: quiet, past the stability check, one thread.
inline RunOptions forced_run(const std::string& out_dir) {
  RunOptions o;
  o.out_dir = out_dir;
  o.quiet = true;
  o.force = true;
  o.engine = {1, false};
  return o;
}

inline EngineOptions one_thread() {
  EngineOptions o;
  o.threads = 1;
  return o;
}

}  // namespace dempack::test
