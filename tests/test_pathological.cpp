// VALIDATION case 10: pathological states (coincident centres, an overlap deeper than the
// smaller radius, a NaN in the state) give a clear error naming the particles, never NaN
// in the output, and no summary.json; plus the command line's refusals: `check` of the
// literal-density scene, a dt beyond the stability bound (exit 3, nothing written) and
// bad input (exit 2, the key named on stderr).
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <regex>
#include <sstream>
#include <string>
#include <vector>

#include "runtime/driver.hpp"
#include "runtime/engine.hpp"
#include "runtime/h5md.hpp"
#include "runtime/scene.hpp"
#include "tests/scene_fixtures.hpp"
#include "tests/test_io.hpp"

namespace dempack {
namespace {

namespace fs = std::filesystem;
using testio::quote;
constexpr double kUm = 1e-6;
const std::string kScenes = std::string(DEMPACK_SOURCE_DIR) + "/scenes/";

// A per-test scratch folder, removed at the end.
class Scratch {
 public:
  explicit Scratch(const std::string& tag)
      : dir_(fs::temp_directory_path() / ("dempack-patho-" + tag + "-" + std::to_string(::getpid()))) {
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  ~Scratch() { fs::remove_all(dir_); }
  fs::path operator/(const std::string& p) const { return dir_ / p; }

 private:
  fs::path dir_;
};

std::string read_text(const fs::path& p) {
  std::ifstream f(p);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

std::string lower(std::string s) {
  for (auto& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

// True if `msg` contains `id` as a whole number (not as part of another number).
bool names_id(const std::string& msg, long long id) {
  return std::regex_search(msg, std::regex("(^|[^0-9.e+-])" + std::to_string(id) + "($|[^0-9.e])"));
}

// Nine disks of 2 um on a 20 um grid (no contacts), with the soft monosized paper
// parameters; tests then break one or two of them.
SceneConfig grid_scene() {
  SceneConfig sc = load_scene(kScenes + "paper-mono-soft.toml", {"particles.count=9"});
  sc.explicit_particles.clear();
  for (int k = 0; k < 9; ++k) {
    ParticleInit p;
    p.x = (50.0 + 20.0 * (k % 3)) * kUm;
    p.y = (50.0 + 20.0 * (k / 3)) * kUm;
    p.r = 2.0 * kUm;
    sc.explicit_particles.push_back(p);
  }
  sc.count = 9;
  return sc;
}

struct Outcome {
  bool simulation_error = false, scene_error = false;
  std::string message;
};

// Builds the simulation and runs a few steps; reports what was thrown.
Outcome construct_and_step(const SceneConfig& sc, const EngineOptions& opt = {1, false}, int steps = 3) {
  Outcome o;
  try {
    Simulation sim(sc, opt);
    sim.run_steps(steps);
  } catch (const SimulationError& e) {
    o.simulation_error = true;
    o.message = e.what();
  } catch (const SceneError& e) {
    o.scene_error = true;
    o.message = e.what();
  }
  return o;
}

TEST(Pathological, CoincidentCentresNameBothParticles) {
  for (const bool det : {false, true})
    for (const int threads : {1, 2}) {
      SceneConfig sc = grid_scene();
      sc.explicit_particles[7].x = sc.explicit_particles[3].x;
      sc.explicit_particles[7].y = sc.explicit_particles[3].y;
      const Outcome o = construct_and_step(sc, {threads, det});
      ASSERT_TRUE(o.simulation_error) << "no SimulationError for coincident centres; message: " << o.message;
      EXPECT_NE(lower(o.message).find("coincident"), std::string::npos) << o.message;
      EXPECT_TRUE(names_id(o.message, 3)) << o.message;
      EXPECT_TRUE(names_id(o.message, 7)) << o.message;
      EXPECT_NE(o.message.find("step 0"), std::string::npos) << "should name the step: " << o.message;
    }
  // Different radii at the same centre: still coincident, not "just" a deep overlap.
  SceneConfig sc = grid_scene();
  sc.explicit_particles[8] = sc.explicit_particles[5];
  sc.explicit_particles[8].r = 1.0 * kUm;
  const Outcome o = construct_and_step(sc);
  ASSERT_TRUE(o.simulation_error) << o.message;
  EXPECT_NE(lower(o.message).find("coincident"), std::string::npos) << o.message;
  EXPECT_TRUE(names_id(o.message, 5) && names_id(o.message, 8)) << o.message;
}

TEST(Pathological, InitialOverlapBeyondSmallerRadiusIsRefused) {
  // R = 2 um and 1 um at d = 1.5 um: overlap 1.5 um, 150% of the smaller radius.
  SceneConfig sc = grid_scene();
  sc.explicit_particles[6].r = 1.0 * kUm;
  sc.explicit_particles[6].x = sc.explicit_particles[2].x + 1.5 * kUm;
  sc.explicit_particles[6].y = sc.explicit_particles[2].y;
  const Outcome o = construct_and_step(sc);
  ASSERT_TRUE(o.simulation_error) << "no SimulationError for an overlap of 150% of the smaller radius; " << o.message;
  EXPECT_TRUE(names_id(o.message, 2)) << o.message;
  EXPECT_TRUE(names_id(o.message, 6)) << o.message;
  EXPECT_NE(lower(o.message).find("overlap"), std::string::npos) << o.message;

  // Just beyond the bound (overlap 1.01 R_min) is refused; just inside (0.8 R_min) is a
  // valid, if violent, initial state and runs.
  sc.explicit_particles[6].x = sc.explicit_particles[2].x + 1.99 * kUm;
  EXPECT_TRUE(construct_and_step(sc).simulation_error);
  sc.explicit_particles[6].x = sc.explicit_particles[2].x + 2.2 * kUm;
  const Outcome ok = construct_and_step(sc, {1, false}, 5);
  EXPECT_FALSE(ok.simulation_error || ok.scene_error) << ok.message;
}

TEST(Pathological, NonFiniteInitialStateIsAClearError) {
  const double nan = std::numeric_limits<double>::quiet_NaN(), inf = std::numeric_limits<double>::infinity();
  struct Case {
    const char* what;
    int id;
    void (*apply)(ParticleInit&, double, double);
  };
  const Case cases[] = {
      {"x = NaN", 4, [](ParticleInit& p, double n, double) { p.x = n; }},
      {"y = inf", 1, [](ParticleInit& p, double, double i) { p.y = i; }},
      {"vx = NaN", 8, [](ParticleInit& p, double n, double) { p.vx = n; }},
      {"vy = -inf", 3, [](ParticleInit& p, double, double i) { p.vy = -i; }},
      {"theta = NaN", 5, [](ParticleInit& p, double n, double) { p.theta = n; }},
      {"omega = NaN", 6, [](ParticleInit& p, double n, double) { p.omega = n; }},
      {"r = NaN", 2, [](ParticleInit& p, double n, double) { p.r = n; }},
  };
  for (const auto& c : cases) {
    SceneConfig sc = grid_scene();
    c.apply(sc.explicit_particles[static_cast<std::size_t>(c.id)], nan, inf);
    const Outcome o = construct_and_step(sc);
    ASSERT_TRUE(o.simulation_error || o.scene_error) << c.what << ": no error";
    EXPECT_TRUE(names_id(o.message, c.id)) << c.what << ": the message should name particle " << c.id << ": " << o.message;
    const std::string m = lower(o.message);
    EXPECT_TRUE(m.find("finite") != std::string::npos || m.find("nan") != std::string::npos) << c.what << ": " << o.message;
  }
}

// Every value of every frame and observable in a trajectory file; counts NaN and inf.
struct NonFinite {
  std::size_t nan = 0, inf = 0;
  std::string first;
};
NonFinite scan_trajectory(const std::string& path) {
  NonFinite r;
  auto check = [&](double v, const std::string& where) {
    if (std::isnan(v)) ++r.nan;
    else if (std::isinf(v)) ++r.inf;
    else return;
    if (r.first.empty()) r.first = where;
  };
  const TrajectoryInfo info = read_trajectory_info(path);
  for (std::size_t f = 0; f < info.n_frames; ++f) {
    const Frame fr = read_frame(path, static_cast<long long>(f));
    for (std::size_t k = 0; k < fr.x.size(); ++k)
      for (double v : {fr.x[k], fr.y[k], fr.vx[k], fr.vy[k], fr.theta[k], fr.omega[k], fr.radius[k]})
        check(v, "frame " + std::to_string(f) + ", particle " + std::to_string(k));
  }
  for (const char* name : {"kinetic_energy", "kinetic_energy_rotational", "packing_density",
                           "packing_density_overlap_corrected", "top_height", "coordination_number"}) {
    std::vector<double> t, v;
    if (!read_observable(path, name, t, v)) continue;
    for (std::size_t k = 0; k < v.size(); ++k) check(v[k], std::string("observable ") + name + "[" + std::to_string(k) + "]");
  }
  return r;
}

TEST(Pathological, RunSceneOnInvalidStateFailsWithoutSummary) {
  Scratch tmp("runscene");
  SceneConfig coincident = grid_scene();
  coincident.explicit_particles[7] = coincident.explicit_particles[3];
  SceneConfig deep = grid_scene();
  deep.explicit_particles[6].r = 1.0 * kUm;
  deep.explicit_particles[6].x = deep.explicit_particles[2].x + 1.5 * kUm;
  deep.explicit_particles[6].y = deep.explicit_particles[2].y;
  SceneConfig nan = grid_scene();
  nan.explicit_particles[4].vx = std::numeric_limits<double>::quiet_NaN();
  const std::pair<const char*, SceneConfig*> cases[] = {{"coincident", &coincident}, {"deep", &deep}, {"nan", &nan}};
  for (const auto& [name, sc] : cases) {
    RunOptions o;
    o.out_dir = (tmp / name).string();
    o.quiet = true;
    o.engine = {1, false};
    // A summary left by an earlier run must not survive: its presence means "completed".
    fs::create_directories(o.out_dir);
    std::ofstream(tmp / name / "summary.json") << "{}\n";
    int code = kExitOk;
    try {
      code = run_scene(*sc, o).exit_code;
    } catch (const SimulationError&) {
      code = kExitSimulationError;  // construction-time errors propagate; the CLI maps them to 4
    } catch (const SceneError&) {
      code = kExitBadInput;
    }
    EXPECT_NE(code, kExitOk) << name;
    EXPECT_FALSE(fs::exists(tmp / name / "summary.json")) << name << ": summary.json written or left behind";
    const fs::path traj = tmp / name / "trajectory.h5";
    if (fs::exists(traj)) {
      EXPECT_EQ(scan_trajectory(traj.string()).nan, 0u) << name;
    }
  }
}

// Two disks colliding head-on with dt = 30 us (Omega dt = 3.35 > 2: leapfrog is unstable),
// forced past the check, frames and observables written often: the run must stop with
// a SimulationError and leave only finite numbers in the file. (The pair flies apart and
// each disk then hits a wall, where the contact is unstable as well; the disks must not
// escape through the walls to astronomical distances while the run goes on.)
TEST(Pathological, UnstableRunStopsBeforeWritingNonFiniteOutput) {
  Scratch tmp("blowup");
  const SceneConfig sc = test::unstable_head_on_pair();
  const RunOptions o = test::forced_run((tmp / "out").string());
  const RunOutcome r = run_scene(sc, o);
  EXPECT_EQ(r.exit_code, kExitSimulationError);
  EXPECT_FALSE(fs::exists(tmp / "out" / "summary.json"));
  ASSERT_TRUE(fs::exists(tmp / "out" / "trajectory.h5"));
  const NonFinite nf = scan_trajectory((tmp / "out" / "trajectory.h5").string());
  EXPECT_EQ(nf.nan, 0u) << "NaN in the output, first at " << nf.first;
  EXPECT_EQ(nf.inf, 0u) << "infinite values in the output, first at " << nf.first;
  // The frames that were written show a state the engine still accepted: both disks
  // inside (or at most a radius outside) the box.
  const TrajectoryInfo info = read_trajectory_info((tmp / "out" / "trajectory.h5").string());
  ASSERT_GT(info.n_frames, 0u);
  const Frame last = read_frame((tmp / "out" / "trajectory.h5").string(), -1);
  for (std::size_t k = 0; k < last.x.size(); ++k) {
    EXPECT_GT(last.x[k], -sc.width) << "particle " << k << " at step " << last.step;
    EXPECT_LT(last.x[k], 2 * sc.width) << "particle " << k << " at step " << last.step;
  }
}

// ---------------------------------------------------------------- command line

struct CliResult {
  int status = -1;
  std::string out, err;
};

CliResult run_cli(const std::vector<std::string>& args, const Scratch& tmp) {
  std::string cmd = "cd ";
  cmd += quote(DEMPACK_SOURCE_DIR);
  cmd += " && ";
  cmd += quote(DEMPACK_BINARY);
  for (const auto& a : args) {
    cmd += ' ';
    cmd += quote(a);
  }
  const fs::path out = tmp / "cli.out", err = tmp / "cli.err";
  cmd += " >";
  cmd += quote(out.string());
  cmd += " 2>";
  cmd += quote(err.string());
  const int raw = std::system(cmd.c_str());
  CliResult r;
  r.status = WIFEXITED(raw) ? WEXITSTATUS(raw) : -1;
  r.out = read_text(out);
  r.err = read_text(err);
  return r;
}

TEST(Pathological, CliCheckRefusesLiteralDensity) {
  Scratch tmp("literal");
  const CliResult r = run_cli({"check", "scenes/paper-literal.toml"}, tmp);
  EXPECT_NE(r.status, 0) << r.out << r.err;
  const std::string all = r.out + r.err;
  // The explanation: the contacts are overdamped at that density, or dt is far beyond 1/Omega.
  EXPECT_TRUE(all.find("overdamped") != std::string::npos || all.find("dt") != std::string::npos) << all;
  EXPECT_NE(all.find("m_eff"), std::string::npos) << "should give the mass behind the verdict: " << all;

  // Without normal damping the remaining reason is the time step: exit 3, Omega*dt named
  // and the literal density explained.
  const CliResult nd = run_cli({"check", "scenes/paper-literal.toml", "--set", "effects.normal_damping=false"}, tmp);
  EXPECT_EQ(nd.status, kExitCheckRefused) << nd.out << nd.err;
  const std::string all2 = nd.out + nd.err;
  EXPECT_NE(all2.find("Omega*dt"), std::string::npos) << all2;
  EXPECT_NE(all2.find("run.dt"), std::string::npos) << all2;
  EXPECT_NE(all2.find("100/pi"), std::string::npos) << "should say which density reading fails: " << all2;
}

TEST(Pathological, CliCheckAcceptsMonoSoft) {
  Scratch tmp("monosoft");
  const CliResult r = run_cli({"check", "scenes/paper-mono-soft.toml"}, tmp);
  EXPECT_EQ(r.status, 0) << r.out << r.err;
  EXPECT_NE(r.out.find("Omega*dt"), std::string::npos) << r.out;
  EXPECT_EQ(r.out.find("refused"), std::string::npos) << r.out;
}

TEST(Pathological, CliRunRefusesUnstableDtAndWritesNothing) {
  Scratch tmp("bigdt");
  const fs::path out = tmp / "run";
  const CliResult r = run_cli({"run", "scenes/paper-mono-soft.toml", "--set", "run.dt=1 ms", "--out", out.string(), "--quiet"}, tmp);
  EXPECT_EQ(r.status, kExitCheckRefused) << r.err;
  EXPECT_FALSE(fs::exists(out)) << "a refused run must not create its output folder";
  EXPECT_NE(r.err.find("run.dt"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("--force"), std::string::npos) << "should say how to run anyway: " << r.err;
  EXPECT_EQ(r.out, "") << "nothing on stdout (it carries the output folder of a completed run)";
}

TEST(Pathological, CliBadInputExitsTwoNamingTheKey) {
  Scratch tmp("badinput");
  const fs::path out = tmp / "run";
  struct Case {
    std::vector<std::string> args;
    std::string key;
  };
  std::ofstream(tmp / "typo.toml") << "include = \"" << kScenes << "paper-mono-soft.toml\"\n"
                                   << "[contact]\nkappa_n = \"1e11 N/m\"\n";
  const Case cases[] = {
      {{"run", "scenes/paper-mono-soft.toml", "--set", "contact.knn=1e11 N/m", "--out", out.string(), "--quiet"}, "contact.knn"},
      {{"run", "scenes/paper-mono-soft.toml", "--set", "contact.kn=-1 N/m", "--out", out.string(), "--quiet"}, "contact.kn"},
      {{"check", "scenes/paper-mono-soft.toml", "--set", "contact.kn=-1 N/m"}, "contact.kn"},
      {{"run", (tmp / "typo.toml").string(), "--out", out.string(), "--quiet"}, "contact.kappa_n"},
  };
  for (const auto& c : cases) {
    const CliResult r = run_cli(c.args, tmp);
    std::string shown;
    for (const auto& a : c.args) shown += a + " ";
    EXPECT_EQ(r.status, kExitBadInput) << shown << "\n" << r.err;
    EXPECT_NE(r.err.find(c.key), std::string::npos) << shown << ": stderr should name " << c.key << ":\n" << r.err;
    EXPECT_FALSE(fs::exists(out)) << shown << ": bad input must not create the output folder";
  }
  // The negative stiffness: the message says what is allowed.
  const CliResult r = run_cli({"check", "scenes/paper-mono-soft.toml", "--set", "contact.kn=-1 N/m"}, tmp);
  EXPECT_NE(r.err.find("> 0"), std::string::npos) << r.err;
}

TEST(Pathological, CliRunOfInvalidInitialStateExitsFour) {
  Scratch tmp("cliinvalid");
  const fs::path scene = tmp / "coincident.toml";
  {
    std::ofstream f(scene);
    f << "include = \"" << kScenes << "paper-mono-soft.toml\"\n";
    for (const char* xy : {"x = \"50 um\"\ny = \"50 um\"", "x = \"80 um\"\ny = \"50 um\"", "x = \"80 um\"\ny = \"50 um\""})
      f << "[[particles.list]]\n" << xy << "\nr = \"2 um\"\n";
  }
  const fs::path out = tmp / "run";
  fs::create_directories(out);
  std::ofstream(out / "summary.json") << "{}\n";  // stale
  const CliResult r = run_cli({"run", scene.string(), "--out", out.string(), "--quiet"}, tmp);
  EXPECT_EQ(r.status, kExitSimulationError) << r.err;
  EXPECT_NE(lower(r.err).find("coincident"), std::string::npos) << r.err;
  EXPECT_TRUE(names_id(r.err, 1) && names_id(r.err, 2)) << r.err;
  EXPECT_FALSE(fs::exists(out / "summary.json"));
  EXPECT_EQ(r.out, "");
}

}  // namespace
}  // namespace dempack
