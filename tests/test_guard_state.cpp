// A guard stop saves the last good state (issue 5): when the engine's guard stops
// `dempack run` (exit 4), DIR/last_good.bin holds the full state of a step before the
// failing one, in the checkpoint format, and DIR/failure.json says what happened (message,
// kind, step, time, particle ids, likely cause). The saved state loads, is finite and has
// every overlap within the guard's bound; copied to checkpoint.bin it resumes and replays
// the failure at the same step (the engine is deterministic). Frames written before the
// stop stay readable.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "runtime/checkpoint.hpp"
#include "runtime/driver.hpp"
#include "runtime/engine.hpp"
#include "runtime/h5md.hpp"
#include "runtime/scene.hpp"
#include "tests/scene_fixtures.hpp"
#include "tests/test_io.hpp"

namespace dempack {
namespace {

namespace fs = std::filesystem;
using testio::slurp;
using testio::Cli;
using testio::run_cli;
using testio::quote;
const std::string kScenes = std::string(DEMPACK_SOURCE_DIR) + "/scenes/";

// Two soft 2 um disks flying at each other at 0.5 m/s each, 196 um apart: they meet
// after about 200 steps, and the contact (m_eff = 8 kg, k_n = 1e11 N/m) would squeeze
// them by v_rel sqrt(m_eff / k_n) = 8.9 um, 450% of the radius: the guard stops the run
// a few steps into the impact, beyond its 190% bound.
const char* kCollision = R"(
include = "@SCENES@paper-mono-soft.toml"
[run]
duration = "2 ms"
[output]
trajectory_interval = "50 us"
observables_interval = "10 us"
[[particles.list]]
x = "50 um"
y = "100 um"
r = "2 um"
vx = "0.5 m/s"
[[particles.list]]
x = "250 um"
y = "100 um"
r = "2 um"
vx = "-0.5 m/s"
)";

class GuardState : public testing::Test {
 protected:
  void SetUp() override {
    tmp_ = fs::temp_directory_path() / ("dempack-guardstate-" + std::to_string(::getpid()));
    fs::remove_all(tmp_);
    fs::create_directories(tmp_);
    std::string text = kCollision;
    text.replace(text.find("@SCENES@"), 8, kScenes);
    std::ofstream(tmp_ / "collision.toml") << text;
    out_ = tmp_ / "run";
  }
  void TearDown() override { fs::remove_all(tmp_); }
  fs::path tmp_, out_;
};

TEST_F(GuardState, GuardStopSavesALoadableLastGoodState) {
  const Cli r = run_cli({"run", (tmp_ / "collision.toml").string(), "--out", out_.string(), "--quiet", "--threads", "1"}, tmp_);
  ASSERT_EQ(r.status, kExitSimulationError) << r.err;
  EXPECT_FALSE(fs::exists(out_ / "summary.json"));
  // The message names the saved file and the description.
  EXPECT_NE(r.err.find((out_ / "last_good.bin").string()), std::string::npos) << r.err;
  EXPECT_NE(r.err.find((out_ / "failure.json").string()), std::string::npos) << r.err;

  // failure.json: what stopped the run, where, and which state was saved.
  ASSERT_TRUE(fs::exists(out_ / "failure.json"));
  const auto f = nlohmann::json::parse(slurp(out_ / "failure.json"));
  EXPECT_EQ(f["kind"], "pair_overlap") << f.dump(2);
  const auto fail_step = f["step"].get<std::int64_t>();
  EXPECT_GT(fail_step, 150) << "the disks meet after about 200 steps";
  EXPECT_LT(fail_step, 260);
  EXPECT_NEAR(f["time_s"].get<double>(), fail_step * 1e-6, 1e-12);
  EXPECT_EQ(f["particle_ids"], nlohmann::json::array({0, 1}));
  EXPECT_FALSE(f["likely_cause"].get<std::string>().empty());
  EXPECT_NE(f["message"].get<std::string>().find("overlap"), std::string::npos);
  ASSERT_TRUE(f["last_good_state"].is_object()) << f.dump(2);
  EXPECT_EQ(f["last_good_state"]["file"], "last_good.bin");

  // last_good.bin: a valid checkpoint of this build, before the failing step.
  ASSERT_TRUE(fs::exists(out_ / "last_good.bin"));
  const Checkpoint ck = decode_checkpoint(slurp(out_ / "last_good.bin"), "last_good.bin");
  EXPECT_EQ(build_mismatch(ck.meta), "");
  EXPECT_EQ(ck.engine.steps, f["last_good_state"]["step"].get<std::int64_t>());
  EXPECT_LT(ck.engine.steps, fail_step);
  EXPECT_GT(ck.engine.steps, 0) << "chunks are at most a few hundred steps: the saved state is recent";
  EXPECT_GE(ck.engine.steps, fail_step - 250);
  // It loads into a simulation of the same scene; its state is finite and every overlap
  // is within the guard's bound.
  const SceneConfig sc = load_scene((tmp_ / "collision.toml").string());
  Simulation sim(sc, ck.engine, EngineOptions{1, false});
  EXPECT_EQ(sim.steps(), ck.engine.steps);
  const auto o = sim.id_ordered();
  for (std::size_t i = 0; i < o.x.size(); ++i)
    for (double v : {o.x[i], o.y[i], o.vx[i], o.vy[i], o.theta[i], o.omega[i]}) EXPECT_TRUE(std::isfinite(v)) << "particle " << i;
  EXPECT_LE(sim.max_relative_overlap(), sc.max_overlap_fraction);
  EXPECT_TRUE(sim.passes_guard()) << "the driver keeps only a state that passes the guard";
  for (std::size_t i = 0; i < o.x.size(); ++i) {
    EXPECT_GT(o.x[i], 0.0);
    EXPECT_LT(o.x[i], sc.width);
    EXPECT_GT(o.y[i], 0.0);
    EXPECT_LT(o.y[i], sc.height);
  }

  // The frames written before the stop stay readable and finite.
  const TrajectoryInfo info = read_trajectory_info((out_ / "trajectory.h5").string());
  EXPECT_GE(info.n_frames, 4u) << "a frame every 50 steps until the stop";
  const Frame last = read_frame((out_ / "trajectory.h5").string(), -1);
  // (The frame of the failing step itself may be there: it was written after the step
  // that produced it, before the next step's guard rejected its positions.)
  EXPECT_LE(last.step, fail_step);
  for (double v : last.x) EXPECT_TRUE(std::isfinite(v));

  // Resuming from it (copied to checkpoint.bin; --resume itself reads only that name)
  // replays the last steps and stops again at the same step: the state is complete.
  fs::copy_file(out_ / "last_good.bin", out_ / "checkpoint.bin", fs::copy_options::overwrite_existing);
  const Cli again = run_cli({"run", "--resume", out_.string(), "--quiet", "--threads", "2"}, tmp_);
  EXPECT_EQ(again.status, kExitSimulationError) << again.err;
  const auto f2 = nlohmann::json::parse(slurp(out_ / "failure.json"));
  EXPECT_EQ(f2["step"], f["step"]);
  EXPECT_EQ(f2["message"], f["message"]);
}

// passes_guard() says in advance what the guard will say: a state it accepts is never
// the one the guard stops at, which is what lets the driver keep a single last good
// copy. Over a list due for a rebuild it decides only when no pair beyond the list can
// have come within the bound.
TEST_F(GuardState, PassesGuardPredictsTheGuardStop) {
  const SceneConfig sc = load_scene((tmp_ / "collision.toml").string());
  Simulation sim(sc, EngineOptions{1, false});
  int accepted = 0, rejected = 0, over_stale = 0;
  std::int64_t stopped_at = -1;
  for (int k = 0; k < 400 && stopped_at < 0; ++k) {
    const bool valid = sim.list_valid();
    const double peak = sim.peak_relative_overlap();
    const bool pass = sim.passes_guard();
    EXPECT_EQ(sim.peak_relative_overlap(), peak) << "passes_guard changes nothing";
    if (pass) ++accepted;
    else ++rejected;
    if (!valid) ++over_stale;
    const std::int64_t at = sim.steps();
    try {
      sim.step();
    } catch (const SimulationError& e) {
      stopped_at = at;
      EXPECT_EQ(e.details().kind, "pair_overlap");
      EXPECT_FALSE(pass) << "the guard stopped at step " << at << ", whose state passes_guard accepted";
    }
  }
  EXPECT_GT(stopped_at, 150) << "the disks meet after about 200 steps";
  EXPECT_GT(accepted, 50);
  EXPECT_GT(rejected + accepted, 100);
  EXPECT_GT(over_stale, 0) << "some verdicts were given over a list due for a rebuild";
}

// By slot on one thread the pair phase runs inside the finish pass's sweep, so a pair
// beyond the bound is found after some particles have already moved. The guard must
// still name the state at the step's start: the same step, particles and numbers as
// the two-phase step (owner by id), whose check ran before anything moved.
TEST_F(GuardState, FusedSweepStopsAtTheSameStepWithTheSameMessage) {
  const SceneConfig sc = load_scene((tmp_ / "collision.toml").string());
  std::vector<std::string> messages;
  std::vector<std::int64_t> steps;
  // Two threads run both phases in one parallel region, which must stop before the
  // finish pass moves anything: the same step and message again.
  for (const auto& [threads, owner] : {std::pair{1, PairOwner::Id}, {1, PairOwner::Slot}, {2, PairOwner::Id}, {2, PairOwner::Slot}}) {
    Simulation sim(sc, EngineOptions{threads, false, owner});
    ASSERT_EQ(sim.pairs_owned_by_slot(), owner == PairOwner::Slot);
    try {
      sim.run_steps(400);
      FAIL() << "the collision should have stopped the run";
    } catch (const SimulationError& e) {
      EXPECT_EQ(e.details().kind, "pair_overlap");
      messages.push_back(e.what());
      steps.push_back(e.details().step);
    }
  }
  ASSERT_EQ(messages.size(), 4u);
  for (std::size_t k = 1; k < messages.size(); ++k) {
    EXPECT_EQ(steps[k], steps[0]) << "run " << k;
    EXPECT_EQ(messages[k], messages[0]) << "run " << k;
  }
  EXPECT_GT(steps[0], 150);
}

// `run --pair-owner` reaches the engine, is recorded in summary.json, changes no bit of
// the result, and a wrong value is refused with the allowed ones named.
TEST_F(GuardState, PairOwnerOptionChangesNoBit) {
  std::vector<std::string> hashes;
  for (const std::string owner : {"id", "slot"}) {
    const fs::path out = tmp_ / ("owner-" + owner);
    const Cli r = run_cli({"run", "scenes/paper-mono-soft.toml", "--set", "particles.count=400", "--set",
                           "run.duration=0.4 ms", "--threads", "1", "--pair-owner", owner, "--no-trajectory", "--quiet",
                           "--out", out.string()},
                          tmp_);
    ASSERT_EQ(r.status, 0) << r.err;
    const auto j = nlohmann::json::parse(slurp(out / "summary.json"));
    EXPECT_EQ(j["neighbor"]["pair_owner"], owner);
    // By slot one thread fuses the two phases; their split is still reported.
    EXPECT_GT(j["phase_times_s"]["pair"].get<double>(), 0.0) << owner;
    EXPECT_GT(j["phase_times_s"]["integrate"].get<double>(), 0.0) << owner;
    hashes.push_back(j["state_hash"].get<std::string>());
  }
  EXPECT_EQ(hashes[1], hashes[0]);
  const Cli bad = run_cli({"run", "scenes/paper-mono-soft.toml", "--pair-owner", "fastest", "--out", (tmp_ / "bad").string()}, tmp_);
  EXPECT_NE(bad.status, 0);
  EXPECT_NE(bad.err.find("--pair-owner"), std::string::npos) << bad.err;
  EXPECT_NE(bad.err.find("slot"), std::string::npos) << bad.err;
  EXPECT_FALSE(fs::exists(tmp_ / "bad" / "summary.json"));
}

TEST_F(GuardState, UnstableTimeStepStopSavesAFiniteState) {
  // Forced past the check: two disks colliding with dt = 30 us (Omega dt = 3.35 > 2,
  // leapfrog unstable), as in test_pathological. In-process through run_scene.
  const SceneConfig sc = test::unstable_head_on_pair();
  const RunOptions o = test::forced_run(out_.string());
  const RunOutcome r = run_scene(sc, o);
  ASSERT_EQ(r.exit_code, kExitSimulationError);
  ASSERT_TRUE(fs::exists(out_ / "failure.json"));
  const auto f = nlohmann::json::parse(slurp(out_ / "failure.json"));
  const auto fail_step = f["step"].get<std::int64_t>();
  EXPECT_FALSE(f["kind"].get<std::string>().empty()) << f.dump(2);
  EXPECT_FALSE(f["particle_ids"].empty()) << f.dump(2);
  ASSERT_TRUE(fs::exists(out_ / "last_good.bin"));
  const Checkpoint ck = decode_checkpoint(slurp(out_ / "last_good.bin"), "last_good.bin");
  EXPECT_LT(ck.engine.steps, fail_step);
  Simulation sim(sc, ck.engine, EngineOptions{1, false});
  const auto s = sim.id_ordered();
  for (std::size_t i = 0; i < s.x.size(); ++i)
    for (double v : {s.x[i], s.y[i], s.vx[i], s.vy[i]}) EXPECT_TRUE(std::isfinite(v));
  EXPECT_LE(sim.max_relative_overlap(), sc.max_overlap_fraction);
}

TEST_F(GuardState, CompletedRunLeavesNoFailureFiles) {
  // A stale failure.json / last_good.bin from an earlier stop in the same folder is
  // removed when a run starts, so they always describe the latest run.
  fs::create_directories(out_);
  std::ofstream(out_ / "failure.json") << "{}\n";
  std::ofstream(out_ / "last_good.bin") << "stale";
  const Cli r = run_cli({"run", "scenes/demo.toml", "--set", "particles.count=50", "--set", "run.stop=duration", "--set",
                         "run.duration=0.2 ms", "--out", out_.string(), "--quiet", "--no-trajectory"},
                        tmp_);
  ASSERT_EQ(r.status, 0) << r.err;
  EXPECT_TRUE(fs::exists(out_ / "summary.json"));
  EXPECT_FALSE(fs::exists(out_ / "failure.json"));
  EXPECT_FALSE(fs::exists(out_ / "last_good.bin"));
}

}  // namespace
}  // namespace dempack
