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
};

// Exit codes of the command line.
enum ExitCode : int { kExitOk = 0, kExitError = 1, kExitBadInput = 2, kExitCheckRefused = 3, kExitSimulationError = 4 };

struct RunOutcome {
  int exit_code = kExitOk;
  nlohmann::json summary;  // what was written to summary.json (empty on failure)
};

RunOutcome run_scene(const SceneConfig& scene, const RunOptions& opt);

// Hex string of a state hash (16 digits).
std::string hash_hex(std::uint64_t h);

}  // namespace dempack
