// `dempack ensemble`: independent seeds of one scene, run as separate processes of the
// dempack binary (one per core), then aggregated: mean and standard error of every
// observable time series on a common time grid and of every final value.
//
// Layout of an ensemble folder DIR:
//   DIR/seed-<k>/            one `dempack run` output each (summary.json marks completion)
//   DIR/ensemble.json        scene, seeds used, per-key mean/stderr/n of final values
//   DIR/finals.csv           one row per seed: seed and final values
//   DIR/series.csv           time, then <name>_mean, <name>_sem, <name>_n per observable
//   DIR/ensemble.h5          the same series as datasets (/series/<name>/{time,mean,sem,n})
// Seeds whose summary.json exists are skipped, so a killed ensemble resumes; --shard K/N
// runs seeds k with index % N == K, so shards can run as a Slurm array or under GNU
// parallel, and `ensemble merge` aggregates their folders.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace dempack {

struct EnsembleOptions {
  std::string scene_path;
  std::vector<std::string> sets;     // --set overrides passed to every run
  std::vector<std::uint64_t> seeds;
  int jobs = 0;                      // 0 = number of cores
  std::string out_dir;               // "" = out/ensemble-<scene>
  int shard_k = 0, shard_n = 1;
  bool deterministic = false;
  bool quiet = false;
  std::string dempack_binary;        // path of the running dempack executable
};

// "0-9", "0,3,5-7" -> seeds; throws SceneError on malformed text.
std::vector<std::uint64_t> parse_seed_list(const std::string& text);
// "K/N" with 0 <= K < N; throws SceneError otherwise.
void parse_shard(const std::string& text, int& k, int& n);

int run_ensemble(const EnsembleOptions& opt);
int merge_ensembles(const std::vector<std::string>& dirs, const std::string& out_dir);
// Aggregates whatever completed seeds DIR holds (used by run_ensemble and merge).
int aggregate_ensemble(const std::string& dir);

}  // namespace dempack
