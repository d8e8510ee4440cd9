// `dempack study paper`: SPEC 10 end to end -- ensembles of every scene, analyses,
// figures and report.md.
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

namespace dempack {

struct StudyOptions {
  std::string name;
  bool quick = false;
  std::string out_dir;
  int jobs = 0;
  bool yes = false;
  std::string dempack_binary;
};

int run_study(const StudyOptions& opt);

// The failed seeds of one ensemble folder and why each stopped, for the study's report.
// They come from DIR/ensemble.json when some seed completed; when none did there is no
// ensemble.json, and the seeds' own failed.json and run.log are read (only the seeds in
// `planned`). `note` is "seed K: REASON (the run's stop line)".
struct SeedFailure {
  std::uint64_t seed = 0;
  std::string note;
};
std::vector<SeedFailure> read_seed_failures(const std::filesystem::path& dir, const std::vector<std::uint64_t>& planned);

}  // namespace dempack
