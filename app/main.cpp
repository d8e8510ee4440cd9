// The `dempack` command line: run, check.
#include <CLI/CLI.hpp>

#include <iostream>
#include <string>
#include <vector>

#include "dempack_build_info.hpp"
#include "runtime/check.hpp"
#include "runtime/driver.hpp"
#include "runtime/scene.hpp"

using namespace dempack;

namespace {

struct SceneArgs {
  std::string path;
  std::vector<std::string> sets;
  long long seed = -1;
};

void add_scene_args(CLI::App* cmd, SceneArgs& a) {
  cmd->add_option("scene", a.path, "scene file (TOML), e.g. scenes/demo.toml")->required();
  cmd->add_option("--set", a.sets, "override a scene key, e.g. --set contact.kn=\"1e12 N/m\" (repeatable)");
  cmd->add_option("--seed", a.seed, "placement seed (overrides particles.seed)")->check(CLI::NonNegativeNumber);
}

SceneConfig load(const SceneArgs& a) {
  std::vector<std::string> sets = a.sets;
  if (a.seed >= 0) sets.push_back("particles.seed=" + std::to_string(a.seed));
  return load_scene(a.path, sets);
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"dempack: 2D discrete-element simulation of granular packing (see README.md)"};
  app.require_subcommand(1);
  app.set_version_flag("--version", std::string("dempack ") + DEMPACK_VERSION);

  SceneArgs run_args;
  RunOptions run_opt;
  std::string out_dir;
  bool no_traj = false;
  auto* run = app.add_subcommand("run", "run a scene and write DIR/trajectory.h5 and DIR/summary.json");
  add_scene_args(run, run_args);
  run->add_option("--threads", run_opt.engine.threads, "worker threads (default: all cores)")->check(CLI::NonNegativeNumber);
  run->add_flag("--deterministic", run_opt.engine.deterministic,
                "canonical pair summation: identical bits for any thread count, skin and sort interval");
  run->add_option("--out", out_dir, "output folder (default: out/<scene>-s<seed>)");
  run->add_flag("--quiet", run_opt.quiet, "no progress output");
  run->add_flag("--force", run_opt.force, "run even if the scene check refuses the scene");
  run->add_flag("--no-trajectory", no_traj, "write summary.json only");

  SceneArgs check_args;
  auto* check = app.add_subcommand("check", "print the derived numbers of a scene; exit 3 if it would be refused");
  add_scene_args(check, check_args);

  CLI11_PARSE(app, argc, argv);

  try {
    if (*run) {
      const SceneConfig sc = load(run_args);
      run_opt.out_dir = out_dir.empty() ? "out/" + sc.name + "-s" + std::to_string(sc.seed) : out_dir;
      run_opt.write_trajectory = !no_traj;
      return run_scene(sc, run_opt).exit_code;
    }
    if (*check) {
      const SceneConfig sc = load(check_args);
      const CheckReport r = check_scene(sc);
      std::cout << format_check(sc, r);
      return r.ok() ? kExitOk : kExitCheckRefused;
    }
  } catch (const SceneError& e) {
    std::cerr << "dempack: " << e.what() << '\n';
    return kExitBadInput;
  } catch (const SimulationError& e) {
    std::cerr << "dempack: " << e.what() << '\n';
    return kExitSimulationError;
  } catch (const std::exception& e) {
    std::cerr << "dempack: error: " << e.what() << '\n';
    return kExitError;
  }
  return kExitOk;
}
