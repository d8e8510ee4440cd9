// End-to-end test of `dempack run`: a short demo run through the real binary, then the
// files it wrote: the output folder printed on stdout, a readable trajectory.h5 with the
// expected frames, and a summary.json with every documented key and consistent values.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <regex>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "runtime/driver.hpp"
#include "runtime/h5md.hpp"
#include "runtime/scene.hpp"
#include "tests/test_io.hpp"

namespace dempack {
namespace {

namespace fs = std::filesystem;
using testio::slurp;

std::string sh_quote(const std::string& s) {
  std::string q = "'";
  for (char c : s) {
    if (c == '\'') q += "'\\''";
    else q += c;
  }
  q += '\'';
  return q;
}

class CliRun : public testing::Test {
 protected:
  // One run shared by the tests of this suite (it is the expensive part).
  static void SetUpTestSuite() {
    base_ = fs::temp_directory_path() / ("dempack-clirun-" + std::to_string(::getpid()));
    fs::remove_all(base_);
    fs::create_directories(base_);
    out_ = base_ / "demo run";  // a space in the path: the CLI must not split it
    std::string cmd = "cd " + sh_quote(DEMPACK_SOURCE_DIR) + " && " + sh_quote(DEMPACK_BINARY) +
                      " run scenes/demo.toml --set particles.count=200 --set run.stop=duration"
                      " --set 'run.duration=2 ms' --threads 2 --out " +
                      sh_quote(out_.string()) + " --quiet >" + sh_quote((base_ / "stdout").string()) + " 2>" +
                      sh_quote((base_ / "stderr").string());
    const int raw = std::system(cmd.c_str());
    status_ = WIFEXITED(raw) ? WEXITSTATUS(raw) : -1;
    stdout_ = slurp(base_ / "stdout");
    stderr_ = slurp(base_ / "stderr");
  }
  static void TearDownTestSuite() { fs::remove_all(base_); }

  static nlohmann::json summary() { return nlohmann::json::parse(slurp(out_ / "summary.json")); }

  static inline fs::path base_, out_;
  static inline int status_ = -1;
  static inline std::string stdout_, stderr_;
};

TEST_F(CliRun, ExitsZeroAndPrintsTheFolder) {
  EXPECT_EQ(status_, 0) << stderr_;
  EXPECT_EQ(stdout_, out_.string() + "\n") << "stdout should be exactly the output folder";
  EXPECT_TRUE(fs::is_directory(out_));
  // --quiet: no progress lines.
  EXPECT_EQ(stderr_.find("progress"), std::string::npos) << stderr_;
}

TEST_F(CliRun, TrajectoryIsReadable) {
  ASSERT_EQ(status_, 0) << stderr_;
  const std::string path = (out_ / "trajectory.h5").string();
  ASSERT_TRUE(fs::exists(path));
  const TrajectoryInfo info = read_trajectory_info(path);
  EXPECT_EQ(info.n_particles, 200u);
  // demo.toml writes a frame every 2 ms: the initial frame and the one at 2 ms.
  ASSERT_EQ(info.n_frames, 2u);
  ASSERT_EQ(info.times.size(), 2u);
  EXPECT_EQ(info.times[0], 0.0);
  EXPECT_NEAR(info.times[1], 2e-3, 1e-12);
  EXPECT_DOUBLE_EQ(info.width, 150e-6);
  EXPECT_DOUBLE_EQ(info.height, 250e-6);
  const Frame first = read_frame(path, 0), last = read_frame(path, -1);
  EXPECT_EQ(first.step, 0);
  EXPECT_EQ(last.step, 2000);
  ASSERT_EQ(last.x.size(), 200u);
  for (std::size_t k = 0; k < 200; ++k) {
    EXPECT_EQ(last.id[k], static_cast<std::int64_t>(k));
    EXPECT_EQ(first.vx[k], 0.0);  // SPEC 8: at rest initially
    EXPECT_GE(first.radius[k], 1e-6);
    EXPECT_LE(first.radius[k], 3e-6);
    EXPECT_EQ(first.radius[k], last.radius[k]);
    EXPECT_TRUE(std::isfinite(last.x[k]) && std::isfinite(last.y[k]));
  }
  // Gravity acted for 2 ms (free fall: about 20 um): almost every disk moved down; only
  // the few placed at or near the floor can have been stopped or pushed up.
  std::size_t fell = 0;
  for (std::size_t k = 0; k < 200; ++k) fell += last.y[k] < first.y[k];
  EXPECT_GT(fell, 180u);
  std::vector<double> t, ek;
  ASSERT_TRUE(read_observable(path, "kinetic_energy", t, ek));
  EXPECT_GE(ek.size(), 2u);
  EXPECT_EQ(ek.front(), 0.0);
  EXPECT_GT(ek.back(), 0.0);
}

TEST_F(CliRun, SummaryHasEveryKey) {
  ASSERT_EQ(status_, 0) << stderr_;
  const nlohmann::json j = summary();
  for (const char* key : {"scene", "seed", "threads", "deterministic", "n_particles", "steps", "dt_s",
                          "simulated_time_s", "wall_time_s", "setup_time_s", "loop_time_s", "particle_steps_per_s", "packing_density",
                          "coordination_number", "kinetic_energy_J", "state_hash"})
    EXPECT_TRUE(j.contains(key)) << "summary.json lacks " << key;
  EXPECT_EQ(j["scene"], "demo");
  EXPECT_EQ(j["seed"], 0);
  EXPECT_EQ(j["threads"], 2);
  EXPECT_EQ(j["deterministic"], false);
  EXPECT_EQ(j["n_particles"], 200);
  EXPECT_TRUE(std::regex_match(j["state_hash"].get<std::string>(), std::regex("[0-9a-f]{16}"))) << j["state_hash"];
}

TEST_F(CliRun, SummaryValuesAreConsistent) {
  ASSERT_EQ(status_, 0) << stderr_;
  const nlohmann::json j = summary();
  const double dt = j["dt_s"].get<double>();
  EXPECT_DOUBLE_EQ(dt, 1e-6);
  EXPECT_EQ(j["steps"].get<std::int64_t>(), std::llround(2e-3 / dt)) << "steps == duration / dt";
  EXPECT_NEAR(j["simulated_time_s"].get<double>(), 2e-3, 1e-12);
  EXPECT_GT(j["wall_time_s"].get<double>(), 0.0);
  EXPECT_GT(j["particle_steps_per_s"].get<double>(), 0.0);
  // The engine holds at least its 12 per-particle doubles and 4 wall elongations, and a
  // 200-disk scene's lists and buffers stay within a few kB per disk.
  const double mem = j["engine_memory_bytes"].get<double>() / j["n_particles"].get<double>();
  EXPECT_GE(mem, 16.0 * 8.0);
  EXPECT_LT(mem, 4096.0);
  const double pd = j["packing_density"].get<double>();
  EXPECT_GT(pd, 0.0);
  EXPECT_LT(pd, 0.9069);  // below the densest packing of disks
  EXPECT_GE(j["coordination_number"].get<double>(), 0.0);
  EXPECT_GT(j["kinetic_energy_J"].get<double>(), 0.0);  // falling for 2 ms

  // The summary's hash is the engine's: the same scene run in-process gives it.
  const SceneConfig sc = load_scene(std::string(DEMPACK_SOURCE_DIR) + "/scenes/demo.toml",
                                    {"particles.count=200", "run.stop=duration", "run.duration=2 ms"});
  Simulation sim(sc, EngineOptions{1, false});
  sim.run_steps(2000);
  EXPECT_EQ(j["state_hash"].get<std::string>(), hash_hex(sim.state_hash()));
  const auto [et, er] = sim.kinetic_energy();
  EXPECT_DOUBLE_EQ(j["kinetic_energy_J"].get<double>(), et + er);
}

// phase_times_s splits the wall time: the stepping phases (the re-sorts of the storage
// apart from the list builds), the output (frames at 0 and 2 ms, observables samples),
// and the rest; particle_steps_per_s counts the stepping loop (loop_time_s).
TEST_F(CliRun, PhaseTimesSplitTheWallTime) {
  ASSERT_EQ(status_, 0) << stderr_;
  const nlohmann::json j = summary();
  const auto& pt = j["phase_times_s"];
  double sum = 0.0;
  for (const char* k : {"pair", "neighbor", "sort", "integrate", "output", "other"}) {
    ASSERT_TRUE(pt.contains(k)) << "phase_times_s lacks " << k;
    EXPECT_GE(pt[k].get<double>(), 0.0) << k;
    sum += pt[k].get<double>();
  }
  // 2000 steps of a falling bed rebuild its lists dozens of times, every 4th with a re-sort.
  EXPECT_GT(pt["sort"].get<double>(), 0.0);
  EXPECT_GT(pt["neighbor"].get<double>(), 0.0);
  EXPECT_GT(pt["output"].get<double>(), 0.0);
  const double wall = j["wall_time_s"].get<double>();
  EXPECT_NEAR(sum, wall, 1e-9 * wall + 1e-12) << "the phases and the rest add up to the wall time";
  // loop_time_s, the stepping loop less its output, and setup_time_s, the time before it
  // less its output (with the engine's first list build, counted as neighbor and sort
  // time), hold the four phases between them and lie within the wall time less the
  // output; particle_steps_per_s is taken over the loop. (The loop alone need not hold
  // the phases: on 200 disks the first build is a few percent of a 5 ms loop.)
  const double phases = pt["pair"].get<double>() + pt["neighbor"].get<double>() + pt["sort"].get<double>() +
                        pt["integrate"].get<double>();
  ASSERT_TRUE(j.contains("loop_time_s"));
  ASSERT_TRUE(j.contains("setup_time_s"));
  const double loop = j["loop_time_s"].get<double>();
  const double setup = j["setup_time_s"].get<double>();
  EXPECT_GT(loop, 0.0);
  EXPECT_GT(setup, 0.0);
  EXPECT_GE(setup + loop, phases);
  EXPECT_LE(setup + loop, wall - pt["output"].get<double>() + 1e-9 * wall);
  EXPECT_NEAR(j["particle_steps_per_s"].get<double>(), 2000.0 * 200.0 / loop, 1e-6 * 2000.0 * 200.0 / loop);
}

// Without --quiet a run ends with the phase table on stderr, as LAMMPS's runs do: the
// same six phases as summary.json, each with its share of the wall time.
TEST(CliRunTable, EndsWithThePhaseTable) {
  const fs::path tmp = fs::temp_directory_path() / ("dempack-phasetable-" + std::to_string(::getpid()));
  fs::remove_all(tmp);
  fs::create_directories(tmp);
  const testio::Cli r = testio::run_cli({"run", "scenes/demo.toml", "--set", "particles.count=100", "--set",
                                         "run.stop=duration", "--set", "run.duration=0.3 ms", "--threads", "1",
                                         "--no-trajectory", "--out", (tmp / "run").string()},
                                        tmp);
  ASSERT_EQ(r.status, 0) << r.err;
  const std::size_t head = r.err.find("phase          time (s)  % of wall");
  ASSERT_NE(head, std::string::npos) << r.err;
  const auto j = nlohmann::json::parse(slurp(tmp / "run" / "summary.json"));
  const double wall = j["wall_time_s"].get<double>();
  double percent = 0.0;
  std::size_t at = head;
  for (const char* k : {"pair", "neighbor", "sort", "integrate", "output", "other"}) {
    const std::regex row(std::string("\\n  ") + k + " +([0-9.]+) +([0-9.]+)\\n");
    std::smatch m;
    const std::string rest = r.err.substr(at);
    ASSERT_TRUE(std::regex_search(rest, m, row)) << k << " row missing:\n" << r.err;
    EXPECT_NEAR(std::stod(m[1].str()), j["phase_times_s"][k].get<double>(), 1e-6) << k;
    percent += std::stod(m[2].str());
    at += static_cast<std::size_t>(m.position(0)) + 1;
  }
  EXPECT_NEAR(percent, 100.0, 0.35) << "the rows' shares of " << wall << " s";
  fs::remove_all(tmp);
}

}  // namespace
}  // namespace dempack
