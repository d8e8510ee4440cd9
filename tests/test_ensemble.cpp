// `dempack ensemble`: seed-list and shard parsing, and small ensembles end to end through
// the real binary: the aggregate against values recomputed here from each seed's
// summary.json and trajectory.h5, resume (complete seeds are skipped, an incomplete one
// re-runs), shards merged into the same result as one run, refused merges, a failing
// seed, an interrupted ensemble, and bad input (exit 2, nothing written).
//
// Every run is the demo scene cut down to 100 disks and 1 ms (1000 steps), so a seed
// takes a few hundredths of a second.
#include <gtest/gtest.h>
#include <hdf5.h>
#include <fcntl.h>
#include <sched.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "runtime/ensemble.hpp"
#include "runtime/h5md.hpp"
#include "runtime/scene.hpp"
#include "tests/test_io.hpp"

extern char** environ;

namespace dempack {
namespace {

namespace fs = std::filesystem;
using testio::slurp;
using json = nlohmann::json;

const std::string kScene = std::string(DEMPACK_SOURCE_DIR) + "/scenes/demo.toml";
const std::vector<std::string> kSets = {"particles.count=100", "run.stop=duration", "run.duration=1 ms",
                                        "output.observables_interval=0.1 ms"};
// Keys whose values depend on the physics only (not on timing), hence equal for equal seeds.
const std::vector<std::string> kPhysicsKeys = {"packing_density",   "packing_density_overlap_corrected",
                                               "coordination_number", "kinetic_energy_J",
                                               "kinetic_energy_rotational_J", "top_height_m",
                                               "simulated_time_s", "steps"};

json read_json(const fs::path& p) { return json::parse(slurp(p)); }

std::vector<std::vector<std::string>> read_csv(const fs::path& p) {
  std::vector<std::vector<std::string>> rows;
  std::istringstream in(slurp(p));
  std::string line;
  while (std::getline(in, line)) {
    std::vector<std::string> cells;
    std::size_t pos = 0;
    while (true) {
      const auto c = line.find(',', pos);
      cells.push_back(line.substr(pos, c == std::string::npos ? std::string::npos : c - pos));
      if (c == std::string::npos) break;
      pos = c + 1;
    }
    rows.push_back(cells);
  }
  return rows;
}

int cores() {
  cpu_set_t set;
  CPU_ZERO(&set);
  if (sched_getaffinity(0, sizeof(set), &set) == 0 && CPU_COUNT(&set) > 0) return CPU_COUNT(&set);
  return static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
}

struct Spawned {
  pid_t pid = -1;
};

// Starts the dempack binary with `args` (argv[0] = argv0), stdout/stderr to files.
Spawned spawn_cli(const std::vector<std::string>& args, const fs::path& out, const fs::path& err,
                  const std::string& argv0 = DEMPACK_BINARY) {
  std::vector<std::string> all = {argv0};
  all.insert(all.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (auto& a : all) argv.push_back(a.data());
  argv.push_back(nullptr);
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_addopen(&fa, STDOUT_FILENO, out.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  posix_spawn_file_actions_addopen(&fa, STDERR_FILENO, err.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  Spawned s;
  if (posix_spawn(&s.pid, DEMPACK_BINARY, &fa, nullptr, argv.data(), environ) != 0) s.pid = -1;
  posix_spawn_file_actions_destroy(&fa);
  return s;
}

int exit_code_of(int status) { return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status); }

struct CliResult {
  int code = -1;
  std::string out, err;
};

CliResult cli(const std::vector<std::string>& args, const fs::path& scratch) {
  const fs::path o = scratch / "cli.stdout", e = scratch / "cli.stderr";
  const Spawned s = spawn_cli(args, o, e);
  CliResult r;
  if (s.pid < 0) return r;
  int status = 0;
  if (waitpid(s.pid, &status, 0) == s.pid) r.code = exit_code_of(status);
  r.out = slurp(o);
  r.err = slurp(e);
  return r;
}

std::vector<std::string> ensemble_args(const std::string& seeds, const fs::path& out,
                                       const std::vector<std::string>& extra = {}) {
  std::vector<std::string> a = {"ensemble", kScene, "--seeds", seeds, "--jobs", "2", "--out", out.string()};
  for (const auto& s : kSets) {
    a.push_back("--set");
    a.push_back(s);
  }
  a.insert(a.end(), extra.begin(), extra.end());
  return a;
}

struct MeanSem {
  double mean = 0, sem = 0;
};
MeanSem mean_sem(const std::vector<double>& v) {
  MeanSem m;
  double sum = 0;
  for (double x : v) sum += x;
  m.mean = sum / static_cast<double>(v.size());
  if (v.size() < 2) return m;
  double ss = 0;
  for (double x : v) ss += (x - m.mean) * (x - m.mean);
  m.sem = std::sqrt(ss / static_cast<double>(v.size() - 1)) / std::sqrt(static_cast<double>(v.size()));
  return m;
}

void expect_close(double got, double want, const std::string& what) {
  EXPECT_NEAR(got, want, 1e-12 * std::max(1.0, std::fabs(want)) + 1e-300) << what;
}

std::vector<double> read_h5_doubles(const fs::path& file, const std::string& dataset) {
  std::vector<double> v;
  const hid_t f = H5Fopen(file.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  if (f < 0) return v;
  const hid_t d = H5Dopen2(f, dataset.c_str(), H5P_DEFAULT);
  if (d >= 0) {
    const hid_t s = H5Dget_space(d);
    hsize_t n = 0;
    H5Sget_simple_extent_dims(s, &n, nullptr);
    v.resize(n);
    if (n) H5Dread(d, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, v.data());
    H5Sclose(s);
    H5Dclose(d);
  }
  H5Fclose(f);
  return v;
}

fs::path make_base(const std::string& tag) {
  const fs::path base = fs::temp_directory_path() / ("dempack-ens-" + tag + "-" + std::to_string(::getpid()));
  fs::remove_all(base);
  fs::create_directories(base);
  return base;
}

// A stand-in for the dempack binary: seed 2 fails with exit code 7, seed 1 sleeps (for the
// interrupt test) when `sleep_seed1`, every other seed runs the real binary.
fs::path write_fake_binary(const fs::path& dir, bool sleep_seed1) {
  const fs::path p = dir / "fake-dempack.sh";
  std::ofstream f(p);
  f << "#!/bin/sh\ncase \" $* \" in\n";
  if (sleep_seed1) f << "  *\" --seed 1 \"*) exec sleep 30 ;;\n";
  f << "  *\" --seed 2 \"*) echo \"injected failure for seed 2\" >&2; exit 7 ;;\nesac\n"
    << "exec '" << DEMPACK_BINARY << "' \"$@\"\n";
  f.close();
  fs::permissions(p, fs::perms::owner_all, fs::perm_options::replace);
  return p;
}

// ---- parsing ------------------------------------------------------------------

TEST(EnsembleParse, SeedLists) {
  using V = std::vector<std::uint64_t>;
  EXPECT_EQ(parse_seed_list("0-9"), (V{0, 1, 2, 3, 4, 5, 6, 7, 8, 9}));
  EXPECT_EQ(parse_seed_list("0,3,5-7"), (V{0, 3, 5, 6, 7}));
  EXPECT_EQ(parse_seed_list("42"), (V{42}));
  EXPECT_EQ(parse_seed_list("4-4"), (V{4}));
  EXPECT_EQ(parse_seed_list(" 9, 2 - 3 "), (V{9, 2, 3}));  // order kept: it decides the shards
  EXPECT_EQ(parse_seed_list("9223372036854775807"), (V{9223372036854775807ull}));
}

TEST(EnsembleParse, SeedListErrorsNameTheText) {
  for (const std::string bad : {"", " ", "-1", "5-3", "1,1", "0-3,2", "a", "1,", ",1", "1,,2", "1--2", "1-", "-",
                                "3/4", "1.5", "0x10", "9223372036854775808", "0-99999999999"}) {
    try {
      parse_seed_list(bad);
      ADD_FAILURE() << "accepted '" << bad << "'";
    } catch (const SceneError& e) {
      EXPECT_NE(std::string(e.what()).find("'" + bad + "'"), std::string::npos) << e.what();
    }
  }
}

TEST(EnsembleParse, Shards) {
  int k = -1, n = -1;
  parse_shard("0/2", k, n);
  EXPECT_EQ(k, 0);
  EXPECT_EQ(n, 2);
  parse_shard("3/4", k, n);
  EXPECT_EQ(k, 3);
  EXPECT_EQ(n, 4);
  parse_shard("0/1", k, n);
  EXPECT_EQ(k, 0);
  EXPECT_EQ(n, 1);
  for (const std::string bad : {"2/2", "5/2", "-1/2", "1/0", "0/0", "1", "", "a/b", "1/2/3", "1/-2", "/2", "1/"}) {
    int kk = 0, nn = 1;
    try {
      parse_shard(bad, kk, nn);
      ADD_FAILURE() << "accepted '" << bad << "'";
    } catch (const SceneError& e) {
      EXPECT_NE(std::string(e.what()).find("'" + bad + "'"), std::string::npos) << e.what();
    }
  }
}

// ---- one ensemble of four seeds, shared by the suite ------------------------------

class EnsembleCli : public testing::Test {
 protected:
  static void SetUpTestSuite() {
    base_ = make_base("cli");
    full_ = base_ / "full ensemble";  // a space: arguments go to the children unsplit
    result_ = cli(ensemble_args("0-3", full_), base_);
  }
  static void TearDownTestSuite() { fs::remove_all(base_); }

  static json summary(const fs::path& dir, int seed) {
    return read_json(dir / ("seed-" + std::to_string(seed)) / "summary.json");
  }

  static inline fs::path base_, full_;
  static inline CliResult result_;
};

TEST_F(EnsembleCli, AggregatesEverySeed) {
  ASSERT_EQ(result_.code, 0) << result_.err;
  EXPECT_EQ(result_.out, full_.string() + "\n");
  for (int s = 0; s < 4; ++s) EXPECT_TRUE(fs::exists(full_ / ("seed-" + std::to_string(s)) / "run.log"));
  const json e = read_json(full_ / "ensemble.json");
  EXPECT_EQ(e["scene"], "demo");
  EXPECT_EQ(e["n_seeds"], 4);
  EXPECT_EQ(e["seeds"], json({0, 1, 2, 3}));
  EXPECT_TRUE(e["failed_seeds"].empty());
  std::vector<json> sums;
  for (int s = 0; s < 4; ++s) sums.push_back(summary(full_, s));
  for (const std::string key : {"packing_density", "packing_density_overlap_corrected", "coordination_number",
                                "kinetic_energy_J", "top_height_m", "simulated_time_s", "steps", "wall_time_s",
                                "particle_steps_per_s"}) {
    ASSERT_TRUE(e["finals"].contains(key)) << key;
    std::vector<double> v;
    for (const auto& s : sums) v.push_back(s[key].get<double>());
    const MeanSem want = mean_sem(v);
    const json& got = e["finals"][key];
    EXPECT_EQ(got["n"], 4) << key;
    expect_close(got["mean"].get<double>(), want.mean, key + " mean");
    expect_close(got["sem"].get<double>(), want.sem, key + " sem");
  }
  // A duration run has no settle time.
  EXPECT_FALSE(e["finals"].contains("settle_time_s"));
  // The seeds really differ (otherwise the SEM test above proves little).
  EXPECT_GT(e["finals"]["packing_density"]["sem"].get<double>(), 0.0);
}

TEST_F(EnsembleCli, ConfigRecordsTheInvocation) {
  ASSERT_EQ(result_.code, 0) << result_.err;
  const json c = read_json(full_ / "ensemble_config.json");
  EXPECT_EQ(c["scene"], kScene);
  EXPECT_EQ(c["scene_name"], "demo");
  EXPECT_EQ(c["sets"], json(kSets));
  EXPECT_EQ(c["seeds"], json({0, 1, 2, 3}));
  EXPECT_EQ(c["shard"]["k"], 0);
  EXPECT_EQ(c["shard"]["n"], 1);
  EXPECT_EQ(c["jobs"], 2);
  EXPECT_EQ(c["threads_per_run"], std::max(1, cores() / 2));
  EXPECT_EQ(summary(full_, 0)["seed"], 0);
  EXPECT_EQ(summary(full_, 3)["seed"], 3);
}

TEST_F(EnsembleCli, FinalsCsvHasOneRowPerSeed) {
  ASSERT_EQ(result_.code, 0) << result_.err;
  const auto rows = read_csv(full_ / "finals.csv");
  ASSERT_EQ(rows.size(), 5u);
  ASSERT_EQ(rows[0][0], "seed");
  for (int s = 0; s < 4; ++s) {
    const auto& row = rows[static_cast<std::size_t>(s) + 1];
    ASSERT_EQ(row.size(), rows[0].size());
    EXPECT_EQ(row[0], std::to_string(s));
    const json sum = summary(full_, s);
    for (std::size_t c = 1; c < row.size(); ++c)
      EXPECT_EQ(std::stod(row[c]), sum[rows[0][c]].get<double>()) << rows[0][c] << " seed " << s;
  }
}

TEST_F(EnsembleCli, SeriesCsvMatchesTheTrajectories) {
  ASSERT_EQ(result_.code, 0) << result_.err;
  const auto rows = read_csv(full_ / "series.csv");
  ASSERT_GE(rows.size(), 2u);
  const auto& head = rows[0];
  ASSERT_EQ(head[0], "time");
  auto column = [&](const std::string& name) {
    for (std::size_t c = 0; c < head.size(); ++c)
      if (head[c] == name) return c;
    ADD_FAILURE() << "no column " << name;
    return std::size_t{0};
  };
  for (const std::string name : {"packing_density", "kinetic_energy", "top_height", "coordination_number"}) {
    std::vector<std::vector<double>> t(4), v(4);
    for (int s = 0; s < 4; ++s)
      ASSERT_TRUE(read_observable((full_ / ("seed-" + std::to_string(s)) / "trajectory.h5").string(), name,
                                  t[static_cast<std::size_t>(s)], v[static_cast<std::size_t>(s)]));
    // 1 ms sampled every 0.1 ms: 11 samples, at the same times in every seed.
    ASSERT_EQ(t[0].size(), 11u);
    ASSERT_EQ(rows.size(), t[0].size() + 1);
    const std::size_t cm = column(name + "_mean"), cs = column(name + "_sem"), cn = column(name + "_n");
    for (std::size_t i = 0; i < t[0].size(); ++i) {
      std::vector<double> at;
      for (int s = 0; s < 4; ++s) {
        EXPECT_NEAR(t[static_cast<std::size_t>(s)][i], t[0][i], 1e-12);
        at.push_back(v[static_cast<std::size_t>(s)][i]);
      }
      const auto& row = rows[i + 1];
      const MeanSem want = mean_sem(at);
      expect_close(std::stod(row[0]), t[0][i], "time");
      expect_close(std::stod(row[cm]), want.mean, name + " mean");
      expect_close(std::stod(row[cs]), want.sem, name + " sem");
      EXPECT_EQ(row[cn], "4");
    }
  }
}

TEST_F(EnsembleCli, Hdf5HoldsTheSameSeriesAndFinals) {
  ASSERT_EQ(result_.code, 0) << result_.err;
  const fs::path h5 = full_ / "ensemble.h5";
  const auto rows = read_csv(full_ / "series.csv");
  std::size_t cm = 0;
  for (std::size_t c = 0; c < rows[0].size(); ++c)
    if (rows[0][c] == "packing_density_mean") cm = c;
  const auto time = read_h5_doubles(h5, "/series/packing_density/time");
  const auto mean = read_h5_doubles(h5, "/series/packing_density/mean");
  const auto sem = read_h5_doubles(h5, "/series/packing_density/sem");
  const auto n = read_h5_doubles(h5, "/series/packing_density/n");
  ASSERT_EQ(mean.size(), rows.size() - 1);
  ASSERT_EQ(time.size(), mean.size());
  ASSERT_EQ(sem.size(), mean.size());
  ASSERT_EQ(n.size(), mean.size());
  for (std::size_t i = 0; i < mean.size(); ++i) {
    EXPECT_EQ(mean[i], std::stod(rows[i + 1][cm]));
    EXPECT_EQ(n[i], 4.0);
  }
  EXPECT_EQ(read_h5_doubles(h5, "/finals/seed"), (std::vector<double>{0, 1, 2, 3}));
  const auto pd = read_h5_doubles(h5, "/finals/packing_density");
  ASSERT_EQ(pd.size(), 4u);
  for (int s = 0; s < 4; ++s) EXPECT_EQ(pd[static_cast<std::size_t>(s)], summary(full_, s)["packing_density"].get<double>());
}

TEST_F(EnsembleCli, RerunSkipsCompleteSeedsAndRerunsIncompleteOnes) {
  ASSERT_EQ(result_.code, 0) << result_.err;
  const fs::path dir = base_ / "rerun";
  fs::copy(full_, dir, fs::copy_options::recursive);
  auto summary_path = [&](int s) { return dir / ("seed-" + std::to_string(s)) / "summary.json"; };
  std::map<int, fs::file_time_type> mtime;
  for (int s : {0, 1, 3}) mtime[s] = fs::last_write_time(summary_path(s));

  // Everything complete: nothing runs.
  const CliResult again = cli(ensemble_args("0-3", dir), base_);
  ASSERT_EQ(again.code, 0) << again.err;
  EXPECT_NE(again.err.find("4 already complete, 0 to run"), std::string::npos) << again.err;

  // seed 2 loses its summary (a killed run): only seed 2 runs again, from scratch.
  fs::remove(summary_path(2));
  std::ofstream(dir / "seed-2" / "stale.txt") << "left over\n";
  const CliResult r = cli(ensemble_args("0-3", dir), base_);
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.err.find("3 already complete, 1 to run"), std::string::npos) << r.err;
  for (int s : {0, 1, 3}) EXPECT_EQ(fs::last_write_time(summary_path(s)), mtime[s]) << "seed " << s << " re-ran";
  ASSERT_TRUE(fs::exists(summary_path(2)));
  EXPECT_FALSE(fs::exists(dir / "seed-2" / "stale.txt")) << "an incomplete folder is re-run from scratch";
  EXPECT_EQ(read_json(summary_path(2))["state_hash"], summary(full_, 2)["state_hash"]);
  // One seed to run: one job, with every core.
  const json c = read_json(dir / "ensemble_config.json");
  EXPECT_EQ(c["jobs"], 1);
  EXPECT_EQ(c["threads_per_run"], cores());
  const json e = read_json(dir / "ensemble.json");
  EXPECT_EQ(e["n_seeds"], 4);
  for (const auto& k : kPhysicsKeys) EXPECT_EQ(e["finals"][k], read_json(full_ / "ensemble.json")["finals"][k]) << k;

  // Extending the seed list runs only the new seed.
  const CliResult more = cli(ensemble_args("0-4", dir), base_);
  ASSERT_EQ(more.code, 0) << more.err;
  EXPECT_NE(more.err.find("4 already complete, 1 to run"), std::string::npos) << more.err;
  EXPECT_EQ(read_json(dir / "ensemble.json")["n_seeds"], 5);
}

TEST_F(EnsembleCli, RefusesToResumeIntoAnotherEnsemble) {
  ASSERT_EQ(result_.code, 0) << result_.err;
  const fs::path dir = base_ / "other";
  fs::copy(full_, dir, fs::copy_options::recursive);
  const CliResult r = cli(ensemble_args("0-3", dir, {"--set", "contact.mu_s=0.6"}), base_);
  EXPECT_EQ(r.code, 2) << r.err;
  EXPECT_NE(r.err.find("different ensemble"), std::string::npos) << r.err;
}

TEST_F(EnsembleCli, ShardsMergeIntoTheSameResult) {
  ASSERT_EQ(result_.code, 0) << result_.err;
  const fs::path a = base_ / "shard-a", b = base_ / "shard-b", c = base_ / "merged";
  const CliResult ra = cli(ensemble_args("0-3", a, {"--shard", "0/2", "--quiet"}), base_);
  ASSERT_EQ(ra.code, 0) << ra.err;
  const CliResult rb = cli(ensemble_args("0-3", b, {"--shard", "1/2", "--quiet"}), base_);
  ASSERT_EQ(rb.code, 0) << rb.err;
  EXPECT_TRUE(ra.err.empty()) << "--quiet: " << ra.err;
  for (int s = 0; s < 4; ++s) {
    EXPECT_EQ(fs::exists(a / ("seed-" + std::to_string(s))), s % 2 == 0) << s;
    EXPECT_EQ(fs::exists(b / ("seed-" + std::to_string(s))), s % 2 == 1) << s;
  }
  EXPECT_EQ(read_json(a / "ensemble.json")["seeds"], json({0, 2}));

  const CliResult m = cli({"ensemble", "merge", a.string(), b.string(), "--out", c.string()}, base_);
  ASSERT_EQ(m.code, 0) << m.err;
  const json got = read_json(c / "ensemble.json"), want = read_json(full_ / "ensemble.json");
  EXPECT_EQ(got["seeds"], json({0, 1, 2, 3}));
  for (const auto& k : kPhysicsKeys) EXPECT_EQ(got["finals"][k], want["finals"][k]) << k;
  EXPECT_EQ(slurp(c / "series.csv"), slurp(full_ / "series.csv"));
  for (int s = 0; s < 4; ++s) {
    EXPECT_EQ(summary(c, s)["state_hash"], summary(full_, s)["state_hash"]) << s;
    EXPECT_TRUE(fs::exists(c / ("seed-" + std::to_string(s)) / "trajectory.h5")) << s;
  }
  // The sources are left as they were.
  EXPECT_FALSE(fs::exists(a / "seed-1"));

  // The same folder twice, or two copies of one shard: duplicates are kept once, with a warning.
  const fs::path a2 = base_ / "shard-a copy", d = base_ / "dup";
  fs::copy(a, a2, fs::copy_options::recursive);
  const CliResult dup = cli({"ensemble", "merge", a.string(), a2.string(), "--out", d.string()}, base_);
  ASSERT_EQ(dup.code, 0) << dup.err;
  EXPECT_NE(dup.err.find("seed 0 is in both"), std::string::npos) << dup.err;
  EXPECT_EQ(read_json(d / "ensemble.json")["n_seeds"], 2);

  // A folder of another ensemble (other overrides) is refused, and nothing is written.
  const fs::path other = base_ / "shard-other", x = base_ / "mixed";
  fs::copy(b, other, fs::copy_options::recursive);
  json cfg = read_json(other / "ensemble_config.json");
  cfg["sets"].push_back("contact.mu_s=0.6");
  std::ofstream(other / "ensemble_config.json") << cfg.dump(2);
  const CliResult mixed = cli({"ensemble", "merge", a.string(), other.string(), "--out", x.string()}, base_);
  EXPECT_EQ(mixed.code, 2) << mixed.err;
  EXPECT_NE(mixed.err.find("different ensembles"), std::string::npos) << mixed.err;
  EXPECT_FALSE(fs::exists(x));

  // A run of another scene inside an otherwise matching folder is refused too.
  const fs::path renamed = base_ / "shard-renamed";
  fs::copy(b, renamed, fs::copy_options::recursive);
  fs::remove(renamed / "ensemble_config.json");
  json s1 = read_json(renamed / "seed-1" / "summary.json");
  s1["scene"] = "another-scene";
  std::ofstream(renamed / "seed-1" / "summary.json") << s1.dump(2);
  const CliResult mixed2 = cli({"ensemble", "merge", a.string(), renamed.string(), "--out", x.string()}, base_);
  EXPECT_EQ(mixed2.code, 2) << mixed2.err;
  EXPECT_NE(mixed2.err.find("another-scene"), std::string::npos) << mixed2.err;
  EXPECT_FALSE(fs::exists(x));
}

TEST_F(EnsembleCli, AggregatesAroundAnIncompleteSeed) {
  ASSERT_EQ(result_.code, 0) << result_.err;
  const fs::path dir = base_ / "hand-made";
  fs::copy(full_, dir, fs::copy_options::recursive);
  fs::remove(dir / "seed-3" / "summary.json");
  std::ofstream(dir / "seed-3" / "run.log") << "line 1\nline 2\ndempack: simulation stopped: boom\n";
  ASSERT_EQ(aggregate_ensemble(dir.string()), 0);
  const json e = read_json(dir / "ensemble.json");
  EXPECT_EQ(e["n_seeds"], 3);
  EXPECT_EQ(e["seeds"], json({0, 1, 2}));
  ASSERT_EQ(e["failed_seeds"].size(), 1u);
  EXPECT_EQ(e["failed_seeds"][0]["seed"], 3);
  EXPECT_NE(e["failed_seeds"][0]["log_tail"].get<std::string>().find("boom"), std::string::npos);
  EXPECT_EQ(e["finals"]["packing_density"]["n"], 3);
  std::vector<double> v;
  for (int s = 0; s < 3; ++s) v.push_back(summary(full_, s)["packing_density"].get<double>());
  expect_close(e["finals"]["packing_density"]["mean"].get<double>(), mean_sem(v).mean, "mean of 3");
  expect_close(e["finals"]["packing_density"]["sem"].get<double>(), mean_sem(v).sem, "sem of 3");
  EXPECT_EQ(read_csv(dir / "finals.csv").size(), 4u);
  EXPECT_EQ(read_csv(dir / "series.csv")[1].back(), "3");  // n at t = 0

  // One seed: sem 0.
  const fs::path one = base_ / "one";
  fs::create_directories(one);
  fs::copy(full_ / "seed-1", one / "seed-1", fs::copy_options::recursive);
  ASSERT_EQ(aggregate_ensemble(one.string()), 0);
  const json e1 = read_json(one / "ensemble.json");
  EXPECT_EQ(e1["finals"]["packing_density"]["n"], 1);
  EXPECT_EQ(e1["finals"]["packing_density"]["sem"], 0.0);

  // Nothing complete: 1; no folder: bad input.
  const fs::path empty = base_ / "empty";
  fs::create_directories(empty);
  EXPECT_EQ(aggregate_ensemble(empty.string()), 1);
  EXPECT_THROW(aggregate_ensemble((base_ / "missing").string()), SceneError);
}

// ---- failures, interruption, bad input ------------------------------------------

TEST(EnsembleRun, FailingSeedIsReportedAndTheOthersAggregate) {
  const fs::path base = make_base("fail");
  EnsembleOptions opt;
  opt.scene_path = kScene;
  opt.sets = kSets;
  opt.seeds = {0, 1, 2};
  opt.jobs = 2;
  opt.out_dir = (base / "ens").string();
  opt.quiet = true;
  opt.dempack_binary = write_fake_binary(base, false).string();
  testing::internal::CaptureStderr();
  testing::internal::CaptureStdout();
  const int rc = run_ensemble(opt);
  const std::string out = testing::internal::GetCapturedStdout();
  const std::string err = testing::internal::GetCapturedStderr();
  EXPECT_EQ(rc, 1) << err;
  EXPECT_NE(err.find("seed 2 failed (exit code 7)"), std::string::npos) << err;
  EXPECT_NE(err.find("injected failure for seed 2"), std::string::npos) << err;
  const json e = read_json(base / "ens" / "ensemble.json");
  EXPECT_EQ(e["seeds"], json({0, 1}));
  ASSERT_EQ(e["failed_seeds"].size(), 1u);
  EXPECT_EQ(e["failed_seeds"][0]["seed"], 2);
  EXPECT_EQ(e["failed_seeds"][0]["exit_code"], 7);
  EXPECT_EQ(e["finals"]["packing_density"]["n"], 2);
  EXPECT_FALSE(fs::exists(base / "ens" / "seed-2" / "summary.json"));
  fs::remove_all(base);
}

TEST(EnsembleRun, InterruptStopsTheRunsAndKeepsCompletedSeeds) {
  const fs::path base = make_base("int");
  const fs::path fake = write_fake_binary(base, true), dir = base / "ens";
  // argv[0] is what the ensemble launches for each seed: the stand-in.
  const Spawned p = spawn_cli(ensemble_args("0-1", dir), base / "stdout", base / "stderr", fake.string());
  ASSERT_GT(p.pid, 0);
  const auto t0 = std::chrono::steady_clock::now();
  auto waited = [&] { return std::chrono::steady_clock::now() - t0 > std::chrono::seconds(30); };
  while (!(fs::exists(dir / "seed-0" / "summary.json") && fs::exists(dir / "seed-1" / "run.log")) && !waited())
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
  ASSERT_EQ(kill(p.pid, SIGINT), 0);
  int status = 0;
  pid_t r = 0;
  const auto t1 = std::chrono::steady_clock::now();
  while ((r = waitpid(p.pid, &status, WNOHANG)) == 0 && std::chrono::steady_clock::now() - t1 < std::chrono::seconds(10))
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  if (r == 0) {
    kill(p.pid, SIGKILL);
    waitpid(p.pid, &status, 0);
    FAIL() << "the ensemble did not stop within 10 s of SIGINT: " << slurp(base / "stderr");
  }
  EXPECT_EQ(exit_code_of(status), 130) << slurp(base / "stderr");
  EXPECT_TRUE(fs::exists(dir / "seed-0" / "summary.json"));
  EXPECT_FALSE(fs::exists(dir / "seed-1" / "summary.json"));
  const json e = read_json(dir / "ensemble.json");
  EXPECT_EQ(e["seeds"], json({0}));
  EXPECT_NE(slurp(base / "stderr").find("interrupted"), std::string::npos);
  fs::remove_all(base);
}

TEST(EnsembleRun, BadInputExitsTwoAndWritesNothing) {
  const fs::path base = make_base("bad");
  const fs::path dir = base / "ens";
  for (const std::string seeds : {"3-1", "1,1", "-2", "", "x"}) {
    const CliResult r = cli(ensemble_args(seeds, dir), base);
    EXPECT_EQ(r.code, 2) << seeds << ": " << r.err;
    EXPECT_NE(r.err.find("'" + seeds + "'"), std::string::npos) << r.err;
  }
  for (const std::string shard : {"2/2", "1"}) {
    const CliResult r = cli(ensemble_args("0-3", dir, {"--shard", shard}), base);
    EXPECT_EQ(r.code, 2) << shard << ": " << r.err;
  }
  const CliResult key = cli(ensemble_args("0-1", dir, {"--set", "contact.kn_typo=1"}), base);
  EXPECT_EQ(key.code, 2) << key.err;
  EXPECT_NE(key.err.find("kn_typo"), std::string::npos) << key.err;
  EXPECT_FALSE(fs::exists(dir)) << "nothing may be written for bad input";
  const CliResult merge = cli({"ensemble", "merge", (base / "nope").string()}, base);
  EXPECT_EQ(merge.code, 2) << merge.err;
  fs::remove_all(base);
}

}  // namespace
}  // namespace dempack
