// A full disk and an unwritable output folder. As root, permissions do not make a folder
// unwritable, so these tests use failures that hold for root too:
//  - an output path below a regular file (ENOTDIR), and a trajectory path that is a folder;
//  - a full disk simulated by a file size limit (RLIMIT_FSIZE, set in the child before it
//    runs dempack, with SIGXFSZ at its default action: dempack must ignore the signal
//    itself and see EFBIG, as it would see ENOSPC on a full disk).
// Required: the failure is reported at the start or at the failing write, naming the path;
// the exit status is 1; completed trajectory frames stay readable (and equal those of a run
// without the limit); summary.json is not written; a checkpoint write that fails leaves the
// previous checkpoint valid, and the run resumes from it once there is space.
#include <gtest/gtest.h>
#include <fcntl.h>
#include <hdf5.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "runtime/checkpoint.hpp"
#include "runtime/files.hpp"
#include "runtime/h5md.hpp"
#include "tests/test_io.hpp"

namespace dempack {
namespace {

namespace fs = std::filesystem;
using testio::slurp;
using testio::spit;

#define EXPECT_HAS(text, part) EXPECT_NE((text).find(part), std::string::npos) << "lacks \"" << (part) << "\":\n" << (text)

struct Result {
  int status = -1;  // exit status, -1 if killed by a signal
  int signal = 0;
  std::string out, err;
};

// Runs the dempack binary in `cwd` with a file size limit of `limit` bytes (0 = none);
// stdout and stderr go to files beside `log`.
Result run_cli(const std::vector<std::string>& args, const fs::path& cwd, const fs::path& log, rlim_t limit = 0) {
  fs::create_directories(log);
  const std::string out = (log / "stdout").string(), err = (log / "stderr").string();
  const pid_t pid = ::fork();
  if (pid == 0) {
    if (::chdir(cwd.c_str()) != 0) ::_exit(127);
    const int fo = ::open(out.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    const int fe = ::open(err.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    ::dup2(fo, 1);
    ::dup2(fe, 2);
    ::signal(SIGXFSZ, SIG_DFL);  // dempack itself must ignore it
    if (limit > 0) {
      const rlimit rl{limit, limit};
      if (::setrlimit(RLIMIT_FSIZE, &rl) != 0) ::_exit(126);
    }
    std::vector<std::string> copy = args;
    std::string bin = DEMPACK_BINARY;
    std::vector<char*> argv{bin.data()};
    for (auto& a : copy) argv.push_back(a.data());
    argv.push_back(nullptr);
    ::execv(bin.c_str(), argv.data());
    ::_exit(127);
  }
  int status = 0;
  ::waitpid(pid, &status, 0);
  Result r;
  r.status = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  r.signal = WIFSIGNALED(status) ? WTERMSIG(status) : 0;
  r.out = slurp(out);
  r.err = slurp(err);
  return r;
}

// 40 disks falling in a 60 x 60 um box; a frame and an observable sample every 0.1 ms.
const std::string kTiny =
    "[box]\nwidth = \"60 um\"\nheight = \"60 um\"\n"
    "[particles]\ncount = 40\nradius = \"2 um\"\n"
    "[run]\nstop = \"duration\"\nduration = \"20 ms\"\n"
    "[output]\ntrajectory_interval = \"0.1 ms\"\nobservables_interval = \"0.1 ms\"\n";
// 100 disks: a checkpoint of this scene is about 12 KB.
const std::string kCheckpointed =
    "[box]\nwidth = \"100 um\"\nheight = \"100 um\"\n"
    "[particles]\ncount = 100\nradius = \"2 um\"\n"
    "[run]\nstop = \"duration\"\nduration = \"5 ms\"\n";

class DiskErrors : public testing::Test {
 protected:
  static void SetUpTestSuite() {
    base_ = fs::temp_directory_path() / ("dempack-disk-" + std::to_string(::getpid()));
    fs::remove_all(base_);
    fs::create_directories(base_);
    spit(base_ / "tiny.toml", kTiny);
    spit(base_ / "ckpt.toml", kCheckpointed);
  }
  static void TearDownTestSuite() { fs::remove_all(base_); }
  static Result run(const std::vector<std::string>& args, const std::string& log, rlim_t limit = 0) {
    return run_cli(args, base_, base_ / ("log-" + log), limit);
  }
  static inline fs::path base_;
};

// ---- unwritable output folder (reported at the start) ---------------------------

TEST_F(DiskErrors, OutputFolderBelowARegularFile) {
  spit(base_ / "plain-file", "not a folder\n");
  const fs::path out = base_ / "plain-file" / "run";
  const Result r = run({"run", "tiny.toml", "--out", out.string(), "--quiet"}, "enotdir");
  EXPECT_EQ(r.status, 1) << r.err;
  EXPECT_HAS(r.err, "cannot create output folder");
  EXPECT_HAS(r.err, out.string());
  EXPECT_HAS(r.err, "Not a directory");
  EXPECT_EQ(r.out, "");
  EXPECT_EQ(slurp(base_ / "plain-file"), "not a folder\n");
}

TEST_F(DiskErrors, TrajectoryPathIsAFolder) {
  const fs::path out = base_ / "traj-is-dir";
  fs::create_directories(out / "trajectory.h5");
  const Result r = run({"run", "tiny.toml", "--out", out.string(), "--quiet"}, "trajdir");
  EXPECT_EQ(r.status, 1) << r.err;
  EXPECT_HAS(r.err, (out / "trajectory.h5").string());
  EXPECT_HAS(r.err, "cannot create");
  EXPECT_FALSE(fs::exists(out / "summary.json"));
}

TEST_F(DiskErrors, NoSpaceAtAllIsReportedAtTheStart) {
  // A limit below the 4 KiB write probe: nothing can be written, not even with
  // --no-trajectory, where the first write would otherwise be summary.json at the end.
  for (const bool traj : {true, false}) {
    const fs::path out = base_ / (traj ? "full-at-start" : "full-at-start-notraj");
    std::vector<std::string> args = {"run", "tiny.toml", "--out", out.string(), "--quiet"};
    if (!traj) args.push_back("--no-trajectory");
    const Result r = run(args, out.filename().string(), 1024);
    EXPECT_EQ(r.signal, 0) << "killed by signal " << r.signal << " (SIGXFSZ must be ignored)";
    EXPECT_EQ(r.status, 1) << r.err;
    EXPECT_HAS(r.err, "output folder " + out.string() + " is not writable");
    EXPECT_HAS(r.err, "File too large");
    EXPECT_FALSE(fs::exists(out / "trajectory.h5"));
    EXPECT_FALSE(fs::exists(out / "summary.json"));
    EXPECT_TRUE(fs::is_empty(out)) << "the write probe must not stay behind";
  }
}

// ---- full disk during the run ---------------------------------------------------

TEST_F(DiskErrors, FullDiskDuringTheRunKeepsCompletedFrames) {
  const fs::path ref = base_ / "unlimited", out = base_ / "limited";
  const Result full = run({"run", "tiny.toml", "--out", ref.string(), "--quiet", "--threads", "1"}, "unlimited");
  ASSERT_EQ(full.status, 0) << full.err;
  const std::string ref_traj = (ref / "trajectory.h5").string();
  const TrajectoryInfo ri = read_trajectory_info(ref_traj);
  ASSERT_EQ(ri.n_frames, 201u);
  // The reservation the writer makes before each append is cut off at the end: the file
  // ends where HDF5's allocated space ends.
  {
    const hid_t f = H5Fopen(ref_traj.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
    ASSERT_GE(f, 0);
    haddr_t eoa = 0;
    ASSERT_GE(H5Fget_eoa(f, &eoa), 0);
    H5Fclose(f);
    EXPECT_EQ(static_cast<std::uintmax_t>(eoa), fs::file_size(ref_traj));
  }

  // 1.5 MB: the run reaches a few dozen frames, then the disk is "full".
  const Result r = run({"run", "tiny.toml", "--out", out.string(), "--quiet", "--threads", "1"}, "limited", 1500 * 1024);
  EXPECT_EQ(r.signal, 0) << "killed by signal " << r.signal << " (SIGXFSZ must be ignored)";
  EXPECT_EQ(r.status, 1) << r.err;
  const std::string traj = (out / "trajectory.h5").string();
  EXPECT_HAS(r.err, "HDF5 file '" + traj + "'");
  EXPECT_HAS(r.err, "cannot write frame");
  EXPECT_HAS(r.err, "File too large");
  EXPECT_HAS(r.err, "stay readable");
  EXPECT_EQ(r.out, "") << "the folder is printed only for a completed run";
  EXPECT_FALSE(fs::exists(out / "summary.json")) << "summary.json means a completed run";

  // Every frame written before the failure reads back, equal to the unlimited run's.
  const TrajectoryInfo info = read_trajectory_info(traj);
  EXPECT_EQ(info.n_particles, 40u);
  EXPECT_GE(info.n_frames, 5u);
  EXPECT_LT(info.n_frames, 201u);
  for (std::size_t k = 0; k < info.n_frames; ++k) {
    const Frame a = read_frame(traj, static_cast<long long>(k)), b = read_frame(ref_traj, static_cast<long long>(k));
    ASSERT_EQ(a.step, static_cast<std::int64_t>(100 * k));
    EXPECT_EQ(a.x, b.x) << "frame " << k;
    EXPECT_EQ(a.vy, b.vy) << "frame " << k;
    EXPECT_EQ(a.omega, b.omega) << "frame " << k;
    EXPECT_EQ(a.id, b.id) << "frame " << k;
  }
  EXPECT_HAS(r.err, "The " + std::to_string(info.n_frames) + " frame(s) written before stay readable");
  std::vector<double> t, ek, rt, rek;
  ASSERT_TRUE(read_observable(traj, "kinetic_energy", t, ek));
  ASSERT_TRUE(read_observable(ref_traj, "kinetic_energy", rt, rek));
  ASSERT_GE(ek.size(), info.n_frames - 1);
  for (std::size_t k = 0; k < ek.size(); ++k) EXPECT_EQ(ek[k], rek[k]) << "sample " << k;
}

// The writer alone: appends until the file size limit stops it, in a child process;
// the file then holds exactly the frames whose append returned, and can be reopened for
// appending (as --resume does) once there is space.
TEST_F(DiskErrors, WriterStopsCleanlyAtTheLimit) {
  const std::string path = (base_ / "writer.h5").string();
  constexpr std::size_t n = 1000;
  auto frame_data = [](int k) {
    std::vector<double> v(n);
    for (std::size_t i = 0; i < n; ++i) v[i] = k + 1e-3 * static_cast<double>(i);
    return v;
  };
  std::vector<std::int64_t> ids(n);
  for (std::size_t i = 0; i < n; ++i) ids[i] = static_cast<std::int64_t>(i);
  auto append = [&](H5mdWriter& w, int k) {
    const std::vector<double> v = frame_data(k);
    FrameView f{k, 1e-3 * k, v.data(), v.data(), v.data(), v.data(), v.data(), v.data(), v.data(), ids.data()};
    w.append_frame(f);
    w.append_observable("kinetic_energy", "J", k, 1e-3 * k, 0.5 * k);
  };

  int fds[2];
  ASSERT_EQ(::pipe(fds), 0);
  const pid_t pid = ::fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    ::close(fds[0]);
    ::signal(SIGXFSZ, SIG_IGN);
    const rlimit rl{3u << 20, 3u << 20};
    ::setrlimit(RLIMIT_FSIZE, &rl);
    std::string report;
    int k = 0;
    try {
      H5mdWriter w(path, n, 1.0, 1.0, "test");
      for (; k < 1000; ++k) append(w, k);
      report = "no failure";
    } catch (const std::exception& e) {
      report = std::to_string(k) + " " + e.what();
    }
    if (::write(fds[1], report.data(), report.size()) < 0) ::_exit(2);
    ::_exit(0);
  }
  ::close(fds[1]);
  std::string report;
  char buf[512];
  for (ssize_t got; (got = ::read(fds[0], buf, sizeof buf)) > 0;) report.append(buf, static_cast<std::size_t>(got));
  ::close(fds[0]);
  int status = 0;
  ::waitpid(pid, &status, 0);
  ASSERT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << report;
  const int written = std::atoi(report.c_str());
  ASSERT_GT(written, 2) << report;
  EXPECT_HAS(report, "HDF5 file '" + path + "'");
  EXPECT_HAS(report, "File too large");

  // The failing append is the frame itself or the observable after it.
  const TrajectoryInfo info = read_trajectory_info(path);
  ASSERT_TRUE(info.n_frames == static_cast<std::size_t>(written) || info.n_frames == static_cast<std::size_t>(written) + 1)
      << info.n_frames << " frames, " << report;
  for (std::size_t k = 0; k < info.n_frames; ++k) {
    const Frame f = read_frame(path, static_cast<long long>(k));
    ASSERT_EQ(f.step, static_cast<std::int64_t>(k));
    EXPECT_EQ(f.x, frame_data(static_cast<int>(k))) << "frame " << k;
    EXPECT_EQ(f.id, ids);
  }
  std::vector<double> t, e;
  ASSERT_TRUE(read_observable(path, "kinetic_energy", t, e));
  ASSERT_EQ(e.size(), static_cast<std::size_t>(written));
  for (int k = 0; k < written; ++k) EXPECT_EQ(e[static_cast<std::size_t>(k)], 0.5 * k);

  // Space again: reopen cut back to `written` frames and continue.
  {
    auto w = H5mdWriter::reopen(path, n, static_cast<std::size_t>(written), static_cast<std::size_t>(written));
    append(*w, written);
    w->close();
  }
  EXPECT_EQ(read_trajectory_info(path).n_frames, static_cast<std::size_t>(written) + 1);
  EXPECT_EQ(read_frame(path, -1).x, frame_data(written));
}

// ---- checkpoints under the size limit -------------------------------------------

TEST_F(DiskErrors, FailingCheckpointKeepsThePreviousOneAndResumes) {
  const fs::path dir = base_ / "ckpt";
  // A completed run with checkpoints at 2 and 4 ms (of 5).
  const Result a = run({"run", "ckpt.toml", "--out", dir.string(), "--quiet", "--no-trajectory", "--threads", "1",
                        "--checkpoint-every", "0.002"},
                       "ckpt-a");
  ASSERT_EQ(a.status, 0) << a.err;
  const std::string hash = nlohmann::json::parse(slurp(dir / "summary.json"))["state_hash"];
  const std::string cur = slurp(dir / "checkpoint.bin"), prev = slurp(dir / "checkpoint.prev.bin");
  ASSERT_GT(cur.size(), 10000u);
  ASSERT_EQ(load_checkpoint(dir).checkpoint.engine.steps, 4000);

  // Resumed at 4 ms with a checkpoint every 0.2 ms under an 8 KiB limit: the probe fits,
  // the checkpoint at 4.2 ms does not.
  const Result b = run({"run", "--resume", dir.string(), "--quiet", "--threads", "1", "--checkpoint-every", "0.0002"},
                       "ckpt-b", 8 * 1024);
  EXPECT_EQ(b.signal, 0) << "killed by signal " << b.signal;
  EXPECT_EQ(b.status, 1) << b.err;
  EXPECT_HAS(b.err, "checkpoint not written");
  EXPECT_HAS(b.err, (dir / "checkpoint.tmp").string());
  EXPECT_HAS(b.err, "File too large");
  EXPECT_HAS(b.err, "stopped at step 4200");
  EXPECT_HAS(b.err, "resume with: dempack run --resume " + dir.string());
  EXPECT_FALSE(fs::exists(dir / "checkpoint.tmp")) << "the partial checkpoint must be removed";
  EXPECT_FALSE(fs::exists(dir / "summary.json")) << "the resumed run did not complete";
  EXPECT_EQ(slurp(dir / "checkpoint.bin"), cur) << "the last good checkpoint must be untouched";
  EXPECT_EQ(slurp(dir / "checkpoint.prev.bin"), prev);
  const LoadedCheckpoint lc = load_checkpoint(dir);
  EXPECT_EQ(lc.path, (dir / "checkpoint.bin").string());
  EXPECT_TRUE(lc.refused.empty());

  // Space again: the run resumes from that checkpoint and ends as the first one did.
  const Result c = run({"run", "--resume", dir.string(), "--quiet", "--threads", "2"}, "ckpt-c");
  ASSERT_EQ(c.status, 0) << c.err;
  EXPECT_EQ(nlohmann::json::parse(slurp(dir / "summary.json"))["state_hash"], hash);
}

TEST_F(DiskErrors, FirstCheckpointFailing) {
  const fs::path dir = base_ / "ckpt-first";
  const Result r = run({"run", "ckpt.toml", "--out", dir.string(), "--quiet", "--no-trajectory", "--threads", "1",
                        "--checkpoint-every", "0.001"},
                       "ckpt-first", 8 * 1024);
  EXPECT_EQ(r.status, 1) << r.err;
  EXPECT_HAS(r.err, "checkpoint not written");
  EXPECT_HAS(r.err, (dir / "checkpoint.tmp").string());
  EXPECT_HAS(r.err, "stopped at step 1000");
  EXPECT_EQ(r.err.find("resume with"), std::string::npos) << "there is no checkpoint to resume from:\n" << r.err;
  EXPECT_TRUE(fs::is_empty(dir)) << "no checkpoint, no summary, no leftovers";
}

// ---- the atomic text writer (summary.json) --------------------------------------

TEST_F(DiskErrors, AtomicTextWriterReportsAndCleansUp) {
  // Below a regular file: the message names the path, and nothing is left.
  spit(base_ / "plain", "x");
  try {
    write_text_atomically(base_ / "plain" / "summary.json", "{}\n");
    ADD_FAILURE() << "no exception";
  } catch (const std::runtime_error& e) {
    EXPECT_HAS(std::string(e.what()), (base_ / "plain" / "summary.json").string());
    EXPECT_HAS(std::string(e.what()), "Not a directory");
  }
  // Under a file size limit (in a child): the summary is not written and no partial
  // temporary file stays behind.
  const fs::path dir = base_ / "atomic";
  fs::create_directories(dir);
  const pid_t pid = ::fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    ::signal(SIGXFSZ, SIG_IGN);
    const rlimit rl{1000, 1000};
    ::setrlimit(RLIMIT_FSIZE, &rl);
    try {
      write_text_atomically(dir / "summary.json", std::string(5000, 'x'));
    } catch (const std::runtime_error& e) {
      const std::string m = e.what();
      const bool ok = m.find("File too large") != std::string::npos &&
                      m.find((dir / "summary.json").string()) != std::string::npos;
      ::_exit(ok ? 0 : 3);
    }
    ::_exit(4);
  }
  int status = 0;
  ::waitpid(pid, &status, 0);
  ASSERT_TRUE(WIFEXITED(status));
  EXPECT_EQ(WEXITSTATUS(status), 0) << "3: message lacks the reason or the path, 4: no exception";
  EXPECT_TRUE(fs::is_empty(dir));
}

}  // namespace
}  // namespace dempack
