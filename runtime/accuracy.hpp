// `dempack accuracy SCENE`: what accuracy costs in time (issue 5, part 1).
//
// The sweep varies, one at a time and from the scene's own settings, the knobs that trade
// accuracy for speed:
//   dt         fractions of the paper's bound dt_P = 1/Omega (SPEC 6; Omega of the
//              lightest pair or wall contact, as `dempack check` derives it): 1.5 (beyond
//              the bound), 1, 1/2, 1/4, ... down to the first one at or below half the
//              scene's dt, plus the scene's dt itself;
//   cutoff     attraction.cutoff_factor 3, 2.5, 2 (only when the attraction is on);
//   skin       neighbor.skin: the automatic (or the scene's) skin times 1/4, 1/2, 2, 4;
//   sort       neighbor.sort_every 1, 4, 16 and never;
//   precision  double only (no float or mixed kernel exists: the row says so);
//   mode       deterministic only (no fast mode exists: the row says so).
//
// Every setting starts from the same warm state: the scene run at its own dt for a
// warm-up (default: half the free-fall time of the box height, when the bed is
// landing and full of contacts), converted to a synchronous state (v(t) from the two
// half-step velocities around t, step count 0, so that each run's first step is the
// leapfrog half kick with its own dt). Each run then covers the same horizon, with
// K = 20 samples on a common time grid (every row's step count is a multiple of K).
//
// Measured per setting: cost (particle-steps per second and wall seconds per simulated
// ms, medians of the repeats, stepping only) and, against the reference run (the
// smallest dt, everything else as in the scene): packing density and mean coordination
// number at the horizon (analysis/observables), the RMS and max-abs difference of the
// final RDFs (conventional normalisation), the relative L2 error of the kinetic-energy
// history on the grid, the RMS position difference / R_min at H/10 and at H; and, for
// the dt and cutoff rows, the relative energy drift |E(H) - E(0)| / E(0) of an undamped
// copy of the scene (no normal damping, friction, background friction or gravity, so
// that E = kinetic + contact springs + attraction is conserved by the exact dynamics).
//
// Output (DIR, default out/accuracy-<scene>[-quick]): accuracy.csv, accuracy.md (a
// Markdown table with notes), accuracy.json (settings and rows) and accuracy.png
// (scripts/dempack_accuracy_plot.py: cost against error, Pareto front marked).
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "runtime/scene.hpp"

namespace dempack {

// The knobs, in sweep order.
const std::vector<std::string>& accuracy_knobs();

// What the command line gives (times as text with units, e.g. "1 ms"; "" = default).
struct AccuracyOptions {
  std::string scene_path;
  std::vector<std::string> sets;  // --set overrides
  std::string out_dir;            // "" = out/accuracy-<scene>[-quick]
  bool quick = false;             // 300 disks in a box scaled to the same fill, short horizon
  int repeats = 3;                // timed runs per setting (median)
  int threads = 0;                // 0 = all cores
  std::string horizon;            // "" = 1 ms (quick: 0.5 ms)
  std::string warmup;             // "" = automatic (half the free-fall time of the box height)
  std::vector<std::string> knobs; // empty = all of accuracy_knobs()
  bool plot = true;               // write accuracy.png (needs python3 + matplotlib)
  bool quiet = false;             // no progress on stderr
};

// Validated settings of a sweep (SI).
struct AccuracySettings {
  double horizon = 1e-3;    // s (rounded up to a multiple of K scene steps)
  double warmup = -1.0;     // s; < 0 = automatic
  int repeats = 3;
  int threads = 0;
  int samples = 20;         // K, grid intervals over the horizon
  std::vector<std::string> knobs;  // subset of accuracy_knobs(); empty = all
  bool quiet = false;
};

struct AccuracyRow {
  std::string knob, setting, status = "ok", note;
  bool reference = false, scene_row = false;
  double dt = 0, omega0_dt = 0, paper_dt = 0;  // paper_dt = Omega dt (<= 1 is the paper's bound)
  double cutoff_factor = 0, skin = 0;
  int sort_every = 1;
  std::int64_t steps = 0;
  int repeats = 0;
  bool repeats_identical = true;          // every repeat gave the same state hash
  double particle_steps_per_s = 0, wall_s = 0, wall_s_per_sim_ms = 0;  // medians
  double packing_density = 0, coordination = 0;  // at the horizon
  // Errors against the reference (NaN when the run failed).
  double err_packing = 0, err_coordination = 0, rdf_rms = 0, rdf_max = 0, ke_rel_l2 = 0;
  double divergence_short = 0, divergence_end = 0;  // RMS |r - r_ref| / R_min at H/10 and H
  // RMS |r - r_scene| / R_min at H/10 against the scene row: the knob's own effect (0 for
  // bit-identical knobs), which the error against the reference can hide under dt's.
  double divergence_vs_scene = 0;
  // Undamped copy (NaN when not run): |E(H) - E(0)| / E(0) and max over the grid.
  double energy_drift = 0, energy_dev_max = 0;
  std::string hash;        // state hash at the horizon (16 hex digits)
  int same_as_scene = -1;  // 1: hash equals the scene row's, 0: differs, -1: n/a
};

struct AccuracyReport {
  std::string scene, scene_file;
  bool quick = false;
  std::size_t n = 0;
  double horizon = 0, warmup = 0, dt_scene = 0, dt_paper = 0, omega0 = 0, omega = 0, r_min = 0;
  double auto_skin = 0;
  int threads = 0, repeats = 0, samples = 0;
  bool attraction = false;
  double warm_coordination = 0, warm_kinetic = 0;
  double wall_total_s = 0;
  std::int64_t planned_steps = 0;
  std::vector<AccuracyRow> rows;
};

// The small version of a scene used by --quick: 300 disks (when it has more), the box
// scaled by sqrt(300/N) to keep its fill, the inner margin two maximum diameters.
SceneConfig accuracy_quick_scene(const SceneConfig& sc);

// Runs the sweep on `sc` (in-process, no trajectory). Throws SceneError for bad
// settings, SimulationError when the warm-up or the reference run is stopped by the guard.
AccuracyReport accuracy_sweep(const SceneConfig& sc, const AccuracySettings& s);

// accuracy.csv, accuracy.md and accuracy.json in `dir` (created), each written atomically.
void write_accuracy_files(const AccuracyReport& r, const std::filesystem::path& dir);

// Column names of accuracy.csv, in order.
const std::vector<std::string>& accuracy_csv_columns();

// The command: parses and validates (SceneError -> exit 2 in the CLI), refuses a scene
// that `dempack check` refuses (exit 3), runs, writes, plots. Returns the exit code and
// prints the output folder on stdout.
int run_accuracy(const AccuracyOptions& opt);

}  // namespace dempack
