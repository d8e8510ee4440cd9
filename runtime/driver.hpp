// `dempack run`: a scene from start to summary.
//
// Order of work: check the scene (refuse unless forced), create the output folder,
// build the initial state, then step in chunks up to the next event (trajectory
// frame, observable sample, settle check, progress line). The trajectory is flushed
// after every frame; summary.json is written last, atomically, so its presence means
// the run completed.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "runtime/engine.hpp"
#include "runtime/scene.hpp"

namespace dempack {

struct RunOptions {
  EngineOptions engine;
  std::string out_dir = "out/run";
  bool quiet = false;
  bool force = false;      // run even if `dempack check` refuses the scene
  bool write_trajectory = true;
  // Checkpoints (runtime/checkpoint.hpp): every `checkpoint_every` s of simulated time
  // (0 = only at a signal; on resume, < 0 = keep the interval of the original run), into
  // out_dir/checkpoint.bin.
  double checkpoint_every = 0.0;
  // Install SIGINT/SIGTERM handlers for the run: finish the current step, write a
  // checkpoint, close the trajectory, print how to resume, exit 130 / 143.
  bool handle_signals = false;
  // The --set/--seed overrides the scene was loaded with (recorded in checkpoints so
  // that --resume reloads the same scene).
  std::vector<std::string> scene_overrides;
};

// Exit codes of the command line.
enum ExitCode : int {
  kExitOk = 0,
  kExitError = 1,
  kExitBadInput = 2,
  kExitCheckRefused = 3,
  kExitSimulationError = 4,
  kExitRunInterrupted = 130,  // SIGINT (128 + 2); a checkpoint was written
  kExitRunTerminated = 143, // SIGTERM (128 + 15); a checkpoint was written
};

struct RunOutcome {
  int exit_code = kExitOk;
  nlohmann::json summary;  // what was written to summary.json (empty on failure)
};

RunOutcome run_scene(const SceneConfig& scene, const RunOptions& opt);

// `dempack run --resume DIR`: loads DIR/checkpoint.bin (or checkpoint.prev.bin when that
// is invalid), reloads the scene it records (path + overrides, verified by fingerprint;
// the text stored in the checkpoint is used, with its includes resolved from the
// original folder), reopens DIR/trajectory.h5 cut back to the checkpoint's frame count
// and continues. Uses opt.engine.threads, opt.quiet, opt.handle_signals and
// opt.checkpoint_every (< 0: the original interval); out_dir must be DIR. The result is
// bit-identical to the uninterrupted run. Exit 2 if no checkpoint is valid, the build
// differs or the scene changed.
RunOutcome resume_run(const RunOptions& opt);

// Hex string of a state hash (16 digits).
std::string hash_hex(std::uint64_t h);

}  // namespace dempack
