// `dempack check`: the derived numbers a user needs to trust a scene (SPEC 6, 7).
//
// Everything here follows from the scene's parameters alone (no simulation): masses,
// the stability number Omega*dt of the lightest particle pair and particle-wall
// contact, steps per contact, restitution, the static overlap of the settled pile and
// the impact overlap of a disk falling the height of the box, and the peak attraction
// relative to a particle's weight. Refusals (dt beyond SPEC 6's criterion, a pile that
// would tunnel) are errors; `dempack run` applies the same check and needs --force.
#pragma once

#include <string>
#include <vector>

#include "runtime/scene.hpp"

namespace dempack {

struct CheckItem {
  std::string label, value, note;
};

struct CheckReport {
  std::vector<CheckItem> items;
  std::vector<std::string> errors, warnings;
  // Key numbers (also used by tests and summary.json).
  double mass_min = 0, mass_max = 0;
  double omega_dt_pair = 0, omega_dt_wall = 0, omega_t_dt = 0;
  double steps_per_contact = 0;
  double restitution_pair = 1, restitution_wall = 1;
  double static_overlap_pair = 0, static_overlap_wall = 0;  // relative to R
  double impact_overlap = 0;                                // worst, relative to the smaller R
  double attraction_to_weight = 0;                          // peak attraction / weight, worst particle
  bool ok() const { return errors.empty(); }
};

CheckReport check_scene(const SceneConfig& sc);
std::string format_check(const SceneConfig& sc, const CheckReport& r);

// Restitution of a linear spring-dashpot with no force clamp: exp(-zeta pi / sqrt(1 - zeta^2)).
double restitution_from_zeta(double zeta);
// Damping ratio for a target restitution e in (0, 1].
double zeta_from_restitution(double e);

}  // namespace dempack
