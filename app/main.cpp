// The `dempack` command line: run, check.
#include <CLI/CLI.hpp>

#include <csignal>
#include <cstdio>
#include <iostream>
#include <map>
#include <string>
#include <vector>

#include "dempack_build_info.hpp"
#include "analysis/analyze.hpp"
#include "runtime/accuracy.hpp"
#include "runtime/check.hpp"
#include "runtime/ensemble.hpp"
#include "runtime/study.hpp"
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
  // A file size limit (ulimit -f) must make writes fail with EFBIG, reported with the
  // path like a full disk, instead of killing the process with SIGXFSZ.
  std::signal(SIGXFSZ, SIG_IGN);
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
  run->add_option("--pair-owner", run_opt.engine.pair_owner,
                  "which particle of a pair owns it in the pair list: id, slot, or auto (slot from 12000 particles "
                  "on); the same results to the bit, only the speed differs")
      ->transform(CLI::CheckedTransformer(std::map<std::string, PairOwner>{{"auto", PairOwner::Auto}, {"id", PairOwner::Id}, {"slot", PairOwner::Slot}}, CLI::ignore_case));
  run->add_flag("--deterministic", run_opt.engine.deterministic,
                "accepted for scripts; results are always bit-identical for any thread count, skin and sort interval");
  run->add_option("--out", out_dir, "output folder (default: out/<scene>-s<seed>)");
  run->add_flag("--quiet", run_opt.quiet, "no progress output");
  run->add_flag("--force", run_opt.force, "run even if the scene check refuses the scene");
  run->add_flag("--no-trajectory", no_traj, "write summary.json only");
  run->add_option("--checkpoint-every", run_opt.checkpoint_every,
                  "write DIR/checkpoint.bin every T seconds of simulated time (atomic; the previous one is kept as "
                  "checkpoint.prev.bin); SIGINT/SIGTERM always write one")
      ->check(CLI::NonNegativeNumber);
  std::string resume_dir;
  run->add_option("--resume", resume_dir,
                  "continue the interrupted run in DIR from its checkpoint (no SCENE; bit-identical to an "
                  "uninterrupted run, any --threads)");
  // `run --resume DIR` has no scene: the positional is only required without --resume.
  run->get_option("scene")->required(false);

  SceneArgs check_args;
  auto* check = app.add_subcommand("check", "print the derived numbers of a scene; exit 3 if it would be refused");
  add_scene_args(check, check_args);

  AnalyzeOptions an;
  auto* analyze = app.add_subcommand("analyze", "compute RDFs, spectra, per-class z and dE_k/dt of a run (RUN_DIR/analysis.*)");
  analyze->add_option("run_dir", an.run_dir, "folder written by `dempack run`")->required();
  analyze->add_option("--frame", an.frame, "trajectory frame for the final-packing analyses (negative: from the end)");
  analyze->add_option("--margin", an.margin_m, "inner-box margin in m (default: the run's)");
  analyze->add_option("--time", an.time_s, "analyse the frame nearest this time in s (instead of --frame)");
  analyze->add_option("--dr", an.rdf_dr_m, "RDF ring width in m (default 0.1 um monosized, 1 um polydisperse)");
  analyze->add_option("--rings", an.rdf_rings, "number of RDF rings (default 210 monosized, 21 polydisperse)");
  analyze->add_option("--class-width", an.class_width_m, "radius class width in m (default 1 um)");
  analyze->add_flag("--quiet", an.quiet, "no summary line");

  std::string plot_dir;
  auto* plot = app.add_subcommand("plot", "write PNG figures of a run or an ensemble folder (matplotlib)");
  plot->add_option("dir", plot_dir, "RUN_DIR or ENSEMBLE_DIR")->required();

  std::string snap_dir;
  double snap_time = -1;
  std::string snap_out;
  auto* snapshot = app.add_subcommand("snapshot", "render the packing at a sampled time (disks, angles, top line, inner box)");
  snapshot->add_option("run_dir", snap_dir, "folder written by `dempack run`")->required();
  snapshot->add_option("--time", snap_time, "time in s (nearest frame; default: last)");
  snapshot->add_option("--out", snap_out, "PNG path (default: RUN_DIR/figures/snapshot_<t>.png)");

  EnsembleOptions ens;
  std::string seeds_text = "0-9";
  std::string shard_text;
  auto* ensemble = app.add_subcommand("ensemble", "run independent seeds of a scene and aggregate (mean, standard error)");
  ensemble->add_option("scene", ens.scene_path, "scene file")->required();
  ensemble->add_option("--seeds", seeds_text, "seed list, e.g. 0-9 or 0,3,5-7");
  ensemble->add_option("--jobs", ens.jobs, "concurrent runs (default: number of cores)");
  ensemble->add_option("--out", ens.out_dir, "ensemble folder (default: out/ensemble-<scene>)");
  ensemble->add_option("--shard", shard_text, "K/N: run only every N-th seed starting at the K-th (0-based)");
  ensemble->add_option("--set", ens.sets, "scene override for every seed (repeatable)");
  ensemble->add_flag("--deterministic", ens.deterministic, "run every seed in deterministic mode");
  ensemble->add_flag("--quiet", ens.quiet, "no progress output");
  std::vector<std::string> merge_dirs;
  std::string merge_out;
  auto* merge = ensemble->add_subcommand("merge", "aggregate the seeds of several ensemble folders (shards)");
  merge->add_option("dirs", merge_dirs, "ensemble folders")->required();
  merge->add_option("--out", merge_out, "merged folder (default: the first folder)");
  ensemble->require_subcommand(0, 1);
  // `ensemble merge DIR...` has no scene: the positional is only required without `merge`.
  ensemble->get_option("scene")->required(false);

  StudyOptions st;
  auto* study = app.add_subcommand("study", "run a whole study and write its report");
  study->add_option("name", st.name, "study name (paper)")->required();
  study->add_flag("--quick", st.quick, "small scenes: the same pipeline in a minute or two");
  study->add_option("--out", st.out_dir, "study folder (default: out/study-<name>[-quick])");
  study->add_option("--jobs", st.jobs, "concurrent runs (default: number of cores)");
  study->add_flag("--yes", st.yes, "do not ask before a long study");

  AccuracyOptions acc;
  auto* accuracy = app.add_subcommand("accuracy", "sweep dt, attraction cutoff, skin and sort interval: cost against error (DIR/accuracy.{csv,md,json,png})");
  accuracy->add_option("scene", acc.scene_path, "scene file")->required();
  accuracy->add_option("--set", acc.sets, "override a scene key (repeatable)");
  accuracy->add_option("--out", acc.out_dir, "output folder (default: out/accuracy-<scene>[-quick])");
  accuracy->add_flag("--quick", acc.quick, "small version of the scene (300 disks, 0.5 ms horizon): seconds");
  accuracy->add_option("--repeats", acc.repeats, "timed runs per setting, median (default 3)");
  accuracy->add_option("--threads", acc.threads, "worker threads (default: all cores)");
  accuracy->add_option("--horizon", acc.horizon, "simulated time of each run after the warm-up (default 1 ms, quick 0.5 ms)");
  accuracy->add_option("--warmup", acc.warmup, "simulated time at the scene's dt before the sweep (default: half the free-fall time of the box)");
  accuracy->add_option("--knobs", acc.knobs, "comma list of knobs to sweep: dt, cutoff, skin, sort, precision, mode (default all)");
  accuracy->add_flag("--no-plot", [&acc](std::int64_t) { acc.plot = false; }, "do not write accuracy.png");
  accuracy->add_flag("--quiet", acc.quiet, "no progress output");

  CLI11_PARSE(app, argc, argv);
  const std::string self = argv[0];

  try {
    if (*run) {
      run_opt.handle_signals = true;
      if (!resume_dir.empty()) {
        if (!run_args.path.empty() || !run_args.sets.empty() || run_args.seed >= 0 || !out_dir.empty() || no_traj ||
            run_opt.force)
          throw SceneError("run --resume DIR takes no SCENE, --set, --seed, --out, --no-trajectory or --force: "
                           "the run continues with the settings recorded in its checkpoint");
        run_opt.out_dir = resume_dir;
        if (run->count("--checkpoint-every") == 0) run_opt.checkpoint_every = -1.0;  // keep the original interval
        return resume_run(run_opt).exit_code;
      }
      if (run_args.path.empty()) throw SceneError("run: a scene file is required (or --resume DIR)");
      run_opt.scene_overrides = run_args.sets;
      if (run_args.seed >= 0) run_opt.scene_overrides.push_back("particles.seed=" + std::to_string(run_args.seed));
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
    if (*analyze) return analyze_run(an);
    if (*plot) return run_plot_script("dempack_plot.py", {plot_dir});
    if (*snapshot) {
      std::vector<std::string> a = {snap_dir};
      if (snap_time >= 0) {
        char t[32];
        std::snprintf(t, sizeof t, "%.9g", snap_time);
        a.insert(a.end(), {"--time", t});
      }
      if (!snap_out.empty()) a.insert(a.end(), {"--out", snap_out});
      return run_plot_script("dempack_snapshot.py", a);
    }
    if (*ensemble) {
      ens.dempack_binary = self;
      if (*merge) return merge_ensembles(merge_dirs, merge_out);
      if (ens.scene_path.empty()) throw SceneError("ensemble: a scene file is required (or `ensemble merge DIR...`)");
      ens.seeds = parse_seed_list(seeds_text);
      if (!shard_text.empty()) parse_shard(shard_text, ens.shard_k, ens.shard_n);
      return run_ensemble(ens);
    }
    if (*study) {
      st.dempack_binary = self;
      return run_study(st);
    }
    if (*accuracy) return run_accuracy(acc);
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
