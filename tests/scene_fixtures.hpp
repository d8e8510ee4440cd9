// Hand-made scenes for the physics tests: every effect off, so each test switches on
// exactly what it examines, and explicit particle lists.
#pragma once

#include <algorithm>
#include <string>
#include <vector>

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

inline EngineOptions one_thread() {
  EngineOptions o;
  o.threads = 1;
  return o;
}

}  // namespace dempack::test
