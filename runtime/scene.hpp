// Scene description: everything a run needs, in SI units.
//
// A scene is read from a TOML file (see README.md "Scene files" and scenes/*.toml),
// with `--set key=value` overrides applied on top, validated, and turned into a
// SceneConfig. The engine never sees units or strings: every number here is SI.
// Bad input throws SceneError, whose message names the file, line, key, value and
// what is allowed; the CLI turns it into exit status 2 before anything is written.
#pragma once

#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

namespace dempack {

class SceneError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

enum class StopRule { Duration, Settled };
enum class DampingInput { Gamma, Restitution };  // how the normal damping was given

struct Walls {
  bool left = true, right = true, bottom = true, top = true;
};

// One explicitly listed particle (scene `[[particles.list]]` or a CSV file).
struct ParticleInit {
  double x = 0, y = 0, r = 0;
  double vx = 0, vy = 0, theta = 0, omega = 0;
};

// Effects the scene switches on. The engine additionally treats an effect whose
// parameter is zero (gamma_b = 0, epsilon_min = 0, g = 0, ...) as off.
struct EffectSwitches {
  bool gravity = true;
  bool normal_damping = true;
  bool friction = true;  // tangential spring + Coulomb
  bool rotation = true;  // integrate omega/theta and apply torques
  bool attraction = true;
  bool background_friction = true;
};

struct SceneConfig {
  std::string name;         // scene name (file stem unless `name` is given)
  std::string source_path;  // file it came from ("" if built in code)

  // [box]
  double width = 300e-6, height = 500e-6;  // m
  Walls walls;

  // [particles]
  int count = 0;                 // N (equals explicit.size() when a list is given)
  double radius_min = 2e-6;      // m; equal to radius_max for monosized scenes
  double radius_max = 2e-6;      // m
  double areal_density = 4e12 / 3.14159265358979323846;  // rho_A, kg/m^2 (m = rho_A pi R^2)
  std::vector<ParticleInit> explicit_particles;  // non-empty: use these, no placement
  std::uint64_t seed = 0;
  long long max_attempts = 10000000;  // placement attempts before giving up

  // [contact]
  double kn = 1e11;        // N/m
  double kt = 5e8;         // N/m
  DampingInput damping_input = DampingInput::Gamma;
  double gamma_n = 15.0;   // kg/s (used when damping_input == Gamma)
  double restitution = 1;  // target e in (0, 1] (used when damping_input == Restitution)
  double gamma_t = 2.0;    // kg/s
  double mu_s = 0.5, mu_d = 0.3;

  // [attraction]
  double epsilon_min = 0.0;    // J, <= 0 (paper's sign); 0 = off
  double cutoff_factor = 3.0;  // r_c = cutoff_factor (R_i + R_j)
  bool shifted_force = false;  // shifted-force variant (force and energy -> 0 at r_c)

  // [field]
  double gravity = 9.81;  // m/s^2, towards -y
  double gamma_b = 5.0;   // kg/s, background friction

  EffectSwitches effects;

  // [run]
  double dt = 1e-6;          // s
  double duration = 15e-3;   // s (StopRule::Duration)
  StopRule stop = StopRule::Duration;
  double settle_fraction = 0.01;  // stop when E_k < fraction * peak, after the peak
  double settle_max_time = 200e-3;  // s, time cap of the settled rule
  double settle_check_interval = 1e-4;  // s, how often E_k is checked
  // Guard: a pair overlap beyond this fraction of the smaller radius (or a wall overlap
  // beyond this fraction of the radius) stops the run; the kernels check it every step. The paper scenes reach about 1.45 in their impacts (SPEC 7: 1 um disks hit by
  // 7 um ones); 1.9 leaves room for that and stops while two equal centres are still
  // 0.1 R apart, before the contact normal degenerates.
  double max_overlap_fraction = 1.9;

  // [output]
  double trajectory_interval = 1e-3;   // s between trajectory frames; 0 = first and last only
  double observables_interval = 1e-4;  // s between observable samples; 0 = none

  // [neighbor]
  double skin = 0.0;       // m; 0 = automatic (documented in ARCHITECTURE.md)
  int sort_every = 8;      // Morton re-sort every this many list rebuilds (docs/performance.md, sessions 6 and 19)

  // [analysis]
  double inner_margin = 0.0;  // m; 0 = automatic (4 * 2 R_max)

  bool monosized() const { return radius_min == radius_max; }
  double mass_of(double r) const { return areal_density * 3.14159265358979323846 * r * r; }
};

// Reads and validates a scene file; `overrides` are "key=value" strings with dotted keys
// (e.g. "contact.kn=1e12 N/m", "run.stop=settled"). Throws SceneError.
SceneConfig load_scene(const std::string& path, const std::vector<std::string>& overrides = {});

// Same, from TOML text (tests); `origin` is used in messages in place of a file name.
SceneConfig parse_scene(const std::string& toml_text, const std::string& origin,
                        const std::vector<std::string>& overrides = {});

// Reads a particle CSV (header line with columns x,y,r and optionally vx,vy,theta,omega,
// SI units). Throws SceneError naming the file and line.
std::vector<ParticleInit> read_particle_csv(const std::string& path);

// Same, from CSV text; `origin` names it in messages in place of a file name.
std::vector<ParticleInit> parse_particle_csv(const std::string& text, const std::string& origin);

}  // namespace dempack
