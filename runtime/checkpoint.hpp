// Checkpoints: the full state of a `dempack run`, so that `dempack run --resume DIR`
// continues bit-identically to an uninterrupted run (for any thread count).
//
// File format (little-endian as the host writes it; refused on a big-endian reader),
// version 1:
//   "DEMPACKCKPT\0"   12 bytes magic
//   u32  format version (kCheckpointFormat)
//   u64  total file size in bytes, checksum included
//   str  dempack version, str build flags (DEMPACK_VERSION, DEMPACK_BUILD_FLAGS)
//   str  scene file as given, str its absolute path, u32 count + str overrides,
//   str  text of the top-level scene file, u64 scene fingerprint (scene_fingerprint)
//   u64  seed, u64 n, i64 step
//   driver state: f64 peak E_k, f64 its time, u64 frames written, u64 observable
//        samples written, u8 trajectory on, u8 forced, u8 deterministic, f64 checkpoint
//        interval (s)
//   engine state (EngineState): arrays of n f64 in id order x, y, vx, vy, theta, omega,
//        r, x_ref, y_ref, 4 wall elongations; u64 count + (i64 a, i64 b, f64 delta)
//        pair history with a < b; u8 need_rebuild, u8 force_resort, u64 list builds,
//        u64 builds since sort, f64 peak overlap, i64 placement attempts
//   u64  FNV-1a 64 of every byte before it
// (str = u64 length + bytes.)
//
// Writing is atomic: DIR/checkpoint.tmp is written and fsynced, the current
// DIR/checkpoint.bin becomes DIR/checkpoint.prev.bin, the new file is renamed to
// DIR/checkpoint.bin and the folder is fsynced. Loading tries checkpoint.bin, then
// checkpoint.prev.bin.
#pragma once

#include <cstdint>
#include <filesystem>
#include <stdexcept>
#include <string>
#include <vector>

#include "runtime/engine.hpp"
#include "runtime/scene.hpp"

namespace dempack {

inline constexpr std::uint32_t kCheckpointFormat = 1;
inline constexpr char kCheckpointMagic[12] = {'D', 'E', 'M', 'P', 'A', 'C', 'K', 'C', 'K', 'P', 'T', '\0'};

class CheckpointError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct CheckpointMeta {
  std::string version, build;        // of the dempack that wrote it
  std::string scene_file;            // as given on the command line (summary.json's scene_file)
  std::string scene_abs;             // absolute path, used to reload the scene
  std::vector<std::string> overrides;  // --set (and --seed) overrides, in order
  std::string scene_text;            // text of the top-level scene file when written
  std::uint64_t scene_fingerprint = 0;
  std::uint64_t seed = 0;
};

struct DriverState {
  double peak_kinetic = 0.0, peak_time = 0.0;  // settle rule
  std::uint64_t frames = 0, samples = 0;       // trajectory frames, observable samples written
  bool write_trajectory = true, force = false, deterministic = false;
  double checkpoint_every = 0.0;               // s; 0 = only at a signal
};

struct Checkpoint {
  CheckpointMeta meta;
  DriverState driver;
  EngineState engine;
};

// Hash of every scene parameter that affects results or the driver (so a changed scene
// file or include is detected on resume).
std::uint64_t scene_fingerprint(const SceneConfig& sc);

std::string encode_checkpoint(const Checkpoint& c);
// Throws CheckpointError (message names `origin` and the reason: magic, format
// version, size/truncation, checksum, malformed payload).
Checkpoint decode_checkpoint(const std::string& bytes, const std::string& origin);

// Atomic write into `dir` (see above). Throws CheckpointError.
void write_checkpoint(const std::filesystem::path& dir, const Checkpoint& c);

struct LoadedCheckpoint {
  Checkpoint checkpoint;
  std::string path;                  // the file used
  std::vector<std::string> refused;  // reasons for files tried before it
};
// Loads DIR/checkpoint.bin, or DIR/checkpoint.prev.bin when that is missing or invalid.
// Throws CheckpointError with both reasons when neither is valid.
LoadedCheckpoint load_checkpoint(const std::filesystem::path& dir);

// Empty if `meta` was written by this build, else a message saying what differs.
std::string build_mismatch(const CheckpointMeta& meta);

}  // namespace dempack
