// Checkpoint and resume: engine-level restore, the CLI's --checkpoint-every / --resume,
// SIGINT and SIGKILL in the middle of a run, and refusal of damaged checkpoints.
// A resumed run must be bit-identical (state_hash, summary.json) to an uninterrupted
// one, also with another thread count, and its trajectory must have no gap and no
// duplicated frame.
#include <gtest/gtest.h>
#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <bit>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "runtime/checkpoint.hpp"
#include "runtime/driver.hpp"
#include "runtime/engine.hpp"
#include "runtime/h5md.hpp"
#include "runtime/scene.hpp"
#include "tests/test_io.hpp"

namespace dempack {
namespace {

namespace fs = std::filesystem;
using testio::slurp;
using testio::spit;

const std::vector<std::string> kSmall = {"particles.count=250", "box.width=\"100 um\"", "box.height=\"80 um\""};
const std::string kScene = std::string(DEMPACK_SOURCE_DIR) + "/scenes/paper-poly-soft-eps10.toml";

// ---- engine level -------------------------------------------------------------

TEST(CheckpointEngine, RestoredStateContinuesBitIdentically) {
  const SceneConfig sc = load_scene(kScene, kSmall);
  EngineOptions one, two;
  one.threads = 1;
  two.threads = 2;
  Simulation ref(sc, one);
  ref.run_steps(3000);
  EXPECT_EQ(hash_hex(ref.state_hash()), "04d228ac20b50e80") << "the golden run of tests/test_golden.cpp";
  for (const int split : {1, 777, 1500, 2999}) {
    Simulation a(sc, two);
    a.run_steps(split);
    Checkpoint c;
    c.engine = a.save_state();
    EXPECT_FALSE(c.engine.history.empty() && split > 1500) << "the scene should have friction history by then";
    const Checkpoint back = decode_checkpoint(encode_checkpoint(c), "memory");
    Simulation b(sc, back.engine, split % 2 ? one : two);
    EXPECT_EQ(b.steps(), split);
    EXPECT_EQ(b.state_hash(), a.state_hash()) << "restore changed the state at step " << split;
    b.run_steps(3000 - split);
    EXPECT_EQ(b.state_hash(), ref.state_hash()) << "split at step " << split;
    EXPECT_EQ(b.list_builds(), ref.list_builds()) << "rebuild schedule differs after restore at " << split;
    EXPECT_EQ(b.peak_relative_overlap(), ref.peak_relative_overlap());
    EXPECT_EQ(b.max_relative_overlap(), ref.max_relative_overlap());
  }
}

// The driver's last good state: a snapshot that each thread takes of its own particles,
// turned into an EngineState after a stop, must be save_state's compact copy to the bit
// (arrays in id order, the non-zero wall elongations by id, the history by ids), on
// both owner rules and on one and two threads, with friction history and wall contacts.
TEST(CheckpointEngine, SnapshotIsTheCompactSaveState) {
  const SceneConfig sc = load_scene(kScene, kSmall);
  for (const auto owner : {PairOwner::Id, PairOwner::Slot})
    for (const int threads : {1, 2}) {
      EngineOptions o;
      o.threads = threads;
      o.pair_owner = owner;
      Simulation a(sc, o);
      for (const int steps : {1, 1499, 1500}) {
        a.run_steps(steps);
        const std::string what = std::string(owner == PairOwner::Id ? "by id" : "by slot") + ", " + std::to_string(threads) +
                                 " thread(s), step " + std::to_string(a.steps());
        Simulation::SparseWalls w_ref, w_got;
        const EngineState ref = a.save_state(&w_ref);
        const EngineState got = a.state_of(a.snapshot(), w_got);
        auto bits = [](const std::vector<double>& v) {
          std::vector<std::uint64_t> b(v.size());
          for (std::size_t k = 0; k < v.size(); ++k) b[k] = std::bit_cast<std::uint64_t>(v[k]);
          return b;
        };
        EXPECT_EQ(got.steps, ref.steps) << what;
        for (const auto& [g, r] : {std::pair{&got.x, &ref.x}, {&got.y, &ref.y}, {&got.vx, &ref.vx}, {&got.vy, &ref.vy},
                                   {&got.theta, &ref.theta}, {&got.omega, &ref.omega}, {&got.x_ref, &ref.x_ref},
                                   {&got.y_ref, &ref.y_ref}})
          EXPECT_EQ(bits(*g), bits(*r)) << what;
        ASSERT_EQ(got.history.size(), ref.history.size()) << what;
        for (std::size_t k = 0; k < ref.history.size(); ++k) {
          EXPECT_EQ(got.history[k].a, ref.history[k].a) << what;
          EXPECT_EQ(got.history[k].b, ref.history[k].b) << what;
          EXPECT_EQ(std::bit_cast<std::uint64_t>(got.history[k].delta), std::bit_cast<std::uint64_t>(ref.history[k].delta)) << what;
        }
        std::size_t walls = 0;
        for (std::size_t w = 0; w < 4; ++w) {
          walls += w_ref[w].size();
          ASSERT_EQ(w_got[w].size(), w_ref[w].size()) << what << ", wall " << w;
          for (std::size_t k = 0; k < w_ref[w].size(); ++k) {
            EXPECT_EQ(w_got[w][k].first, w_ref[w][k].first) << what;
            EXPECT_EQ(std::bit_cast<std::uint64_t>(w_got[w][k].second), std::bit_cast<std::uint64_t>(w_ref[w][k].second)) << what;
          }
        }
        EXPECT_EQ(got.need_rebuild, ref.need_rebuild) << what;
        EXPECT_EQ(got.list_builds, ref.list_builds) << what;
        EXPECT_EQ(got.builds_since_sort, ref.builds_since_sort) << what;
        EXPECT_EQ(got.peak_overlap, ref.peak_overlap) << what;
        if (a.steps() > 1500) {
          EXPECT_GT(ref.history.size(), 10u) << what << ": the scene should have friction history by then";
          EXPECT_GT(walls, 0u) << what << ": the bed should touch the walls by then";
        }
      }
    }
}

TEST(CheckpointEngine, HistoryOfAnUnlistedPairIsRefused) {
  const SceneConfig sc = load_scene(kScene, kSmall);
  EngineOptions o;
  o.threads = 1;
  Simulation a(sc, o);
  a.run_steps(10);
  EngineState st = a.save_state();
  st.history.push_back({0, 249, 1e-9});  // far apart at the start
  std::sort(st.history.begin(), st.history.end(), [](auto& l, auto& r) { return std::pair(l.a, l.b) < std::pair(r.a, r.b); });
  EXPECT_THROW(Simulation(sc, st, o), SimulationError);
}

// ---- command line -------------------------------------------------------------

// Spawns the dempack binary (stdout/stderr to files in `log_dir`), returns the pid.
pid_t spawn(const std::vector<std::string>& args, const fs::path& log_dir) {
  fs::create_directories(log_dir);
  const std::string out = (log_dir / "stdout").string(), err = (log_dir / "stderr").string();
  const pid_t pid = ::fork();
  if (pid == 0) {
    if (::chdir(DEMPACK_SOURCE_DIR) != 0) ::_exit(127);
    const int fo = ::open(out.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    const int fe = ::open(err.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    ::dup2(fo, 1);
    ::dup2(fe, 2);
    std::vector<char*> argv;
    std::string bin = DEMPACK_BINARY;
    argv.push_back(bin.data());
    std::vector<std::string> copy = args;
    for (auto& a : copy) argv.push_back(a.data());
    argv.push_back(nullptr);
    ::execv(bin.c_str(), argv.data());
    ::_exit(127);
  }
  return pid;
}

int wait_exit(pid_t pid, int* signal_out = nullptr) {
  int status = 0;
  ::waitpid(pid, &status, 0);
  if (signal_out) *signal_out = WIFSIGNALED(status) ? WTERMSIG(status) : 0;
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

int run_sync(const std::vector<std::string>& args, const fs::path& log_dir) { return wait_exit(spawn(args, log_dir)); }

bool wait_for_file(const fs::path& p, pid_t pid, double timeout_s) {
  const auto t0 = std::chrono::steady_clock::now();
  while (std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() < timeout_s) {
    if (fs::exists(p)) return true;
    int status;
    if (::waitpid(pid, &status, WNOHANG) == pid) return false;  // exited first
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  return false;
}

std::vector<std::string> run_args(const fs::path& out, const std::string& duration, int threads) {
  std::vector<std::string> a = {"run", "scenes/paper-poly-soft-eps10.toml"};
  for (const auto& s : kSmall) a.insert(a.end(), {"--set", s});
  a.insert(a.end(), {"--set", "run.duration=\"" + duration + "\"", "--set", "output.trajectory_interval=\"0.5 ms\"",
                     "--threads", std::to_string(threads), "--out", out.string(), "--quiet"});
  return a;
}

// Every key of summary.json except the timing fields, the thread count and the engine's
// memory (buffer capacities, which depend on the sizes a run has passed through).
void expect_same_summary(const fs::path& a, const fs::path& b) {
  auto ja = nlohmann::json::parse(slurp(a / "summary.json")), jb = nlohmann::json::parse(slurp(b / "summary.json"));
  for (const char* k : {"wall_time_s", "setup_time_s", "loop_time_s", "particle_steps_per_s", "phase_times_s", "threads", "engine_memory_bytes"}) {
    ja.erase(k);
    jb.erase(k);
  }
  EXPECT_EQ(ja, jb) << "summary.json of the resumed run differs from the uninterrupted one";
}

void expect_clean_trajectory(const fs::path& run, const fs::path& ref) {
  const TrajectoryInfo t = read_trajectory_info((run / "trajectory.h5").string());
  const TrajectoryInfo r = read_trajectory_info((ref / "trajectory.h5").string());
  EXPECT_EQ(t.n_frames, r.n_frames);
  for (std::size_t k = 1; k < t.times.size(); ++k) EXPECT_LT(t.times[k - 1], t.times[k]) << "frame " << k;
  EXPECT_EQ(t.times, r.times);
  const Frame fa = read_frame((run / "trajectory.h5").string(), -1), fb = read_frame((ref / "trajectory.h5").string(), -1);
  EXPECT_EQ(fa.x, fb.x);
  std::vector<double> ta, va, tb, vb;
  ASSERT_TRUE(read_observable((run / "trajectory.h5").string(), "kinetic_energy", ta, va));
  ASSERT_TRUE(read_observable((ref / "trajectory.h5").string(), "kinetic_energy", tb, vb));
  EXPECT_EQ(ta, tb);
  EXPECT_EQ(va, vb);
}

class CheckpointCli : public testing::Test {
 protected:
  static void SetUpTestSuite() {
    base_ = fs::temp_directory_path() / ("dempack-ckpt-" + std::to_string(::getpid()));
    fs::remove_all(base_);
    fs::create_directories(base_);
    ASSERT_EQ(run_sync(run_args(base_ / "full", "30 ms", 1), base_ / "full-log"), 0) << slurp(base_ / "full-log/stderr");
    ASSERT_EQ(run_sync(run_args(base_ / "short", "4 ms", 1), base_ / "short-log"), 0);
  }
  static void TearDownTestSuite() { fs::remove_all(base_); }
  static inline fs::path base_;
};

TEST_F(CheckpointCli, SigintWritesCheckpointAndResumeIsBitIdentical) {
  const fs::path dir = base_ / "int";
  auto args = run_args(dir, "30 ms", 2);
  args.insert(args.end(), {"--checkpoint-every", "0.002"});
  const pid_t pid = spawn(args, base_ / "int-log");
  ASSERT_TRUE(wait_for_file(dir / "checkpoint.bin", pid, 30)) << slurp(base_ / "int-log/stderr");
  ::kill(pid, SIGINT);
  const int rc = wait_exit(pid);
  const std::string err = slurp(base_ / "int-log/stderr");
  ASSERT_EQ(rc, 130) << err;
  EXPECT_NE(err.find("dempack: interrupted at step "), std::string::npos) << err;
  EXPECT_NE(err.find("resume with: dempack run --resume " + dir.string()), std::string::npos) << err;
  EXPECT_FALSE(fs::exists(dir / "summary.json"));
  // The trajectory is readable as left.
  EXPECT_GT(read_trajectory_info((dir / "trajectory.h5").string()).n_frames, 0u);

  const int rc2 = run_sync({"run", "--resume", dir.string(), "--threads", "1", "--quiet"}, base_ / "int-log2");
  ASSERT_EQ(rc2, 0) << slurp(base_ / "int-log2/stderr");
  expect_same_summary(dir, base_ / "full");
  expect_clean_trajectory(dir, base_ / "full");
}

TEST_F(CheckpointCli, SigtermExits143) {
  const fs::path dir = base_ / "term";
  const pid_t pid = spawn(run_args(dir, "30 ms", 1), base_ / "term-log");  // no --checkpoint-every
  ASSERT_TRUE(wait_for_file(dir / "trajectory.h5", pid, 30));
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
  ::kill(pid, SIGTERM);
  ASSERT_EQ(wait_exit(pid), 143) << slurp(base_ / "term-log/stderr");
  EXPECT_TRUE(fs::exists(dir / "checkpoint.bin"));
  ASSERT_EQ(run_sync({"run", "--resume", dir.string(), "--threads", "2", "--quiet"}, base_ / "term-log2"), 0)
      << slurp(base_ / "term-log2/stderr");
  expect_same_summary(dir, base_ / "full");
  expect_clean_trajectory(dir, base_ / "full");
}

TEST_F(CheckpointCli, SigkillAtRandomMomentsThenResume) {
  std::mt19937 rng(12345);
  for (int trial = 0; trial < 3; ++trial) {
    const fs::path dir = base_ / ("kill" + std::to_string(trial));
    auto args = run_args(dir, "4 ms", 1 + trial % 2);
    args.insert(args.end(), {"--checkpoint-every", "0.0003"});
    const fs::path log = base_ / ("kill-log" + std::to_string(trial));
    const pid_t pid = spawn(args, log);
    ASSERT_TRUE(wait_for_file(dir / "checkpoint.bin", pid, 30)) << slurp(log / "stderr");
    std::this_thread::sleep_for(std::chrono::microseconds(std::uniform_int_distribution<int>(0, 60000)(rng)));
    ::kill(pid, SIGKILL);
    wait_exit(pid);
    const LoadedCheckpoint lc = load_checkpoint(dir);  // the last checkpoint loads
    EXPECT_GT(lc.checkpoint.engine.steps, 0);
    ASSERT_EQ(run_sync({"run", "--resume", dir.string(), "--threads", "2", "--quiet"}, log / "r"), 0)
        << slurp(log / "r/stderr");
    expect_same_summary(dir, base_ / "short");
    expect_clean_trajectory(dir, base_ / "short");
  }
}

// A run interrupted by SIGINT with two checkpoints on disk, copied for each damage case.
class CheckpointDamage : public CheckpointCli {
 protected:
  static fs::path fresh_copy(const std::string& name) {
    const fs::path src = base_ / "damage-src";
    if (!fs::exists(src / "checkpoint.prev.bin")) {
      auto args = run_args(src, "30 ms", 1);
      args.insert(args.end(), {"--checkpoint-every", "0.001"});
      const pid_t pid = spawn(args, base_ / "damage-log");
      EXPECT_TRUE(wait_for_file(src / "checkpoint.prev.bin", pid, 30));
      ::kill(pid, SIGINT);
      EXPECT_EQ(wait_exit(pid), 130);
    }
    const fs::path dst = base_ / name;
    fs::remove_all(dst);
    fs::copy(src, dst, fs::copy_options::recursive);
    return dst;
  }
  static std::string resume_err(const fs::path& dir, int expect_rc) {
    const fs::path log = dir.string() + "-log";
    EXPECT_EQ(run_sync({"run", "--resume", dir.string(), "--threads", "2", "--quiet"}, log), expect_rc)
        << slurp(log / "stderr");
    return slurp(log / "stderr");
  }
};

TEST_F(CheckpointDamage, FlippedByteFallsBackToPrevious) {
  const fs::path d = fresh_copy("flip");
  std::string b = slurp(d / "checkpoint.bin");
  b[b.size() / 2] ^= 0x10;
  spit(d / "checkpoint.bin", b);
  const LoadedCheckpoint lc = load_checkpoint(d);
  EXPECT_EQ(lc.path, (d / "checkpoint.prev.bin").string());
  ASSERT_EQ(lc.refused.size(), 1u);
  EXPECT_NE(lc.refused[0].find("checksum mismatch"), std::string::npos) << lc.refused[0];
  // A frame and a sample written after the checkpoint (before a crash) must be dropped.
  {
    const std::string traj = (d / "trajectory.h5").string();
    const TrajectoryInfo info = read_trajectory_info(traj);
    std::vector<double> t, v;
    ASSERT_TRUE(read_observable(traj, "kinetic_energy", t, v));
    auto w = H5mdWriter::reopen(traj, info.n_particles, info.n_frames, t.size());
    Frame f = read_frame(traj, -1);
    FrameView fv{f.step + 1, f.time + 1e-9, f.x.data(), f.y.data(), f.vx.data(), f.vy.data(),
                 f.theta.data(), f.omega.data(), f.radius.data(), f.id.data()};
    w->append_frame(fv);
    w->append_observable("kinetic_energy", "J", f.step + 1, f.time + 1e-9, 1.0);
    w->close();
    EXPECT_GT(read_trajectory_info(traj).n_frames, lc.checkpoint.driver.frames);
  }
  const std::string err = resume_err(d, 0);
  EXPECT_NE(err.find("checksum mismatch"), std::string::npos) << err;
  expect_same_summary(d, base_ / "full");
  expect_clean_trajectory(d, base_ / "full");
}

TEST_F(CheckpointDamage, TruncatedWrongMagicWrongVersionAreRefused) {
  const fs::path d = fresh_copy("trunc");
  const std::string good = slurp(d / "checkpoint.bin");
  EXPECT_THROW(decode_checkpoint(good.substr(0, good.size() - 100), "x"), CheckpointError);
  try {
    decode_checkpoint(good.substr(0, good.size() / 3), "x");
    ADD_FAILURE();
  } catch (const CheckpointError& e) {
    EXPECT_NE(std::string(e.what()).find("truncated"), std::string::npos) << e.what();
  }
  std::string magic = good;
  magic[0] = 'X';
  try {
    decode_checkpoint(magic, "x");
    ADD_FAILURE();
  } catch (const CheckpointError& e) {
    EXPECT_NE(std::string(e.what()).find("bad magic"), std::string::npos) << e.what();
  }
  std::string version = good;
  version[12] = 99;
  try {
    decode_checkpoint(version, "x");
    ADD_FAILURE();
  } catch (const CheckpointError& e) {
    EXPECT_NE(std::string(e.what()).find("format version 99"), std::string::npos) << e.what();
  }
  // Both damaged: exit 2 with both reasons.
  spit(d / "checkpoint.bin", good.substr(0, good.size() / 3));
  spit(d / "checkpoint.prev.bin", magic);
  const std::string err = resume_err(d, 2);
  EXPECT_NE(err.find("truncated"), std::string::npos) << err;
  EXPECT_NE(err.find("bad magic"), std::string::npos) << err;
  // Missing current one (crash between the two renames): the previous one is used.
  const fs::path m = fresh_copy("missing");
  fs::remove(m / "checkpoint.bin");
  resume_err(m, 0);
  expect_same_summary(m, base_ / "full");
}

TEST_F(CheckpointDamage, OtherBuildIsRefused) {
  const fs::path d = fresh_copy("build");
  for (const char* f : {"checkpoint.bin", "checkpoint.prev.bin"}) {
    Checkpoint c = decode_checkpoint(slurp(d / f), f);
    c.meta.build = "some other compiler -O0";
    spit(d / f, encode_checkpoint(c));
  }
  const std::string err = resume_err(d, 2);
  EXPECT_NE(err.find("some other compiler -O0"), std::string::npos) << err;
  EXPECT_NE(err.find("refused"), std::string::npos) << err;
}

TEST_F(CheckpointDamage, ResumeRequiresNoScene) {
  const fs::path d = fresh_copy("args");
  const fs::path log = base_ / "args-log";
  EXPECT_EQ(run_sync({"run", "scenes/demo.toml", "--resume", d.string()}, log), 2);
  EXPECT_NE(slurp(log / "stderr").find("takes no SCENE"), std::string::npos) << slurp(log / "stderr");
  EXPECT_EQ(run_sync({"run", "--resume", (base_ / "nowhere").string()}, log), 2);
  EXPECT_NE(slurp(log / "stderr").find("no valid checkpoint"), std::string::npos) << slurp(log / "stderr");
}

}  // namespace
}  // namespace dempack
