// `dempack study paper --quick` end to end through the real binary: exit code, the
// report's tables against the ensembles' own files, the analysis files, every figure the
// report embeds, resume (a second run re-runs no seed), and bad input (exit 2).
//
// The quick study is 24 runs of 300 disks for at most 20 ms; it takes about 10 s on two
// cores, plus a few seconds for the figures.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <regex>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "runtime/h5md.hpp"
#include "runtime/study.hpp"
#include "tests/test_io.hpp"

namespace dempack {
namespace {

namespace fs = std::filesystem;
using testio::slurp;
using json = nlohmann::json;

const std::vector<std::string> kQuickScenes = {
    "paper-mono-soft", "paper-mono-soft-eps10", "paper-mono-hard", "paper-mono-hard-eps10",
    "paper-poly-soft", "paper-poly-soft-eps10", "paper-poly-hard", "paper-poly-hard-eps10"};
const std::vector<std::string> kQuickSensitivity = {"sens-mass-c25-eps0", "sens-mass-c25-eps10",
                                                    "sens-restitution-e0.5-eps0", "sens-restitution-e0.5-eps10"};

// Runs a shell command with stdin from /dev/null and both outputs to `log`; returns the
// exit status (or -1 when the shell itself failed).
int run(const std::string& args, const fs::path& log) {
  const std::string cmd = std::string("'") + DEMPACK_BINARY + "' " + args + " </dev/null >'" + log.string() + "' 2>&1";
  const int raw = std::system(cmd.c_str());
  if (raw == -1 || !WIFEXITED(raw)) return -1;
  return WEXITSTATUS(raw);
}

bool python_has_matplotlib() {
  const char* py = std::getenv("DEMPACK_PYTHON");
  const std::string python = py && *py ? py : (fs::exists("/usr/bin/python3") ? "/usr/bin/python3" : "python3");
  const std::string cmd = "'" + python + "' -c 'import matplotlib, h5py, numpy' >/dev/null 2>&1";
  return std::system(cmd.c_str()) == 0;
}

// The cells of the report's table row "| scene | rule | ...", or empty.
std::vector<std::string> table_row(const std::string& report, const std::string& scene, const std::string& rule) {
  std::istringstream in(report);
  std::string line;
  const std::string prefix = "| " + scene + " | " + rule + " |";
  while (std::getline(in, line)) {
    if (line.rfind(prefix, 0) != 0) continue;
    std::vector<std::string> cells;
    std::size_t pos = 1;
    while (pos < line.size()) {
      const std::size_t bar = line.find('|', pos);
      if (bar == std::string::npos) break;
      std::string c = line.substr(pos, bar - pos);
      const auto b = c.find_first_not_of(' '), e = c.find_last_not_of(' ');
      cells.push_back(b == std::string::npos ? "" : c.substr(b, e - b + 1));
      pos = bar + 1;
    }
    return cells;
  }
  return {};
}

// "0.5484 ± 0.0180" -> 0.5484
double leading_number(const std::string& cell) {
  try {
    return std::stod(cell);
  } catch (const std::exception&) {
    return std::nan("");
  }
}

std::map<std::string, fs::file_time_type> summary_mtimes(const fs::path& dir) {
  std::map<std::string, fs::file_time_type> m;
  for (const auto& e : fs::recursive_directory_iterator(dir))
    if (e.is_regular_file() && e.path().filename() == "summary.json") m[e.path().string()] = e.last_write_time();
  return m;
}

// One test, one quick study: ctest runs every test in its own process, so the checks share
// a single run (and its resume) instead of repeating the study per check.
struct QuickStudy {
  fs::path base, out;
  int status = -1;
  std::string log, report;
};

void check_report_sections(const QuickStudy& q) {
  ASSERT_TRUE(fs::is_regular_file(q.out / "report.md"));
  EXPECT_NE(q.report.find("## Final values"), std::string::npos);
  EXPECT_NE(q.report.find("## Settling"), std::string::npos);
  EXPECT_NE(q.report.find("## Sensitivity"), std::string::npos);
  EXPECT_NE(q.report.find("## The paper's claims"), std::string::npos);
  for (const char* claim : {"### (a)", "### (b)", "### (c)", "### (d)", "### (e)", "### (f)", "### (g)"})
    EXPECT_NE(q.report.find(claim), std::string::npos) << claim;
  EXPECT_NE(q.report.find("Quick mode"), std::string::npos);
  // The plan and the progress lines went to the log.
  EXPECT_NE(q.log.find("12 ensembles, 24 runs"), std::string::npos) << q.log;
  EXPECT_NE(q.log.find("ensemble 12/12"), std::string::npos) << q.log;
  EXPECT_NE(q.log.find("estimate:"), std::string::npos) << q.log;
}

void check_table(const QuickStudy& q) {
  for (const auto& scene : kQuickScenes) {
    SCOPED_TRACE(scene);
    const fs::path dir = q.out / scene;
    ASSERT_TRUE(fs::is_regular_file(dir / "ensemble.json"));
    const json ej = json::parse(slurp(dir / "ensemble.json"));
    EXPECT_EQ(ej["n_seeds"].get<int>(), 2);
    const auto settled = table_row(q.report, scene, "settled");
    const auto at15 = table_row(q.report, scene, "15 ms");
    ASSERT_EQ(settled.size(), 7u) << "no settled row for " << scene;
    ASSERT_EQ(at15.size(), 7u) << "no 15 ms row for " << scene;
    EXPECT_EQ(settled[2], "2");
    // Settled row = ensemble.json's finals (4 decimals for sigma, 3 for z).
    EXPECT_NEAR(leading_number(settled[3]), ej["finals"]["packing_density"]["mean"].get<double>(), 5.01e-5);
    EXPECT_NEAR(leading_number(settled[4]), ej["finals"]["packing_density_overlap_corrected"]["mean"].get<double>(),
                5.01e-5);
    EXPECT_NEAR(leading_number(settled[5]), ej["finals"]["coordination_number"]["mean"].get<double>(), 5.01e-4);
    // The 15 ms row against each seed's own observables at t = 15 ms (the same quantities,
    // computed during the run).
    double sum_sigma = 0, sum_z = 0;
    int n = 0;
    for (int seed = 0; seed < 2; ++seed) {
      const std::string traj = (dir / ("seed-" + std::to_string(seed)) / "trajectory.h5").string();
      std::vector<double> t, sig, tz, z;
      ASSERT_TRUE(read_observable(traj, "packing_density", t, sig));
      ASSERT_TRUE(read_observable(traj, "coordination_number", tz, z));
      for (std::size_t i = 0; i < t.size(); ++i)
        if (std::fabs(t[i] - 15e-3) < 1e-9) {
          sum_sigma += sig[i];
          sum_z += z[i];
          ++n;
        }
    }
    ASSERT_EQ(n, 2) << "a quick run stopped before 15 ms";
    EXPECT_NEAR(leading_number(at15[3]), sum_sigma / n, 5.01e-5);
    EXPECT_NEAR(leading_number(at15[5]), sum_z / n, 5.01e-4);
    EXPECT_EQ(at15[6], "15.0");
  }
}

void check_analyses(const QuickStudy& q) {
  std::vector<std::string> all = kQuickScenes;
  all.insert(all.end(), kQuickSensitivity.begin(), kQuickSensitivity.end());
  for (const auto& name : all) {
    SCOPED_TRACE(name);
    const fs::path dir = q.out / name;
    ASSERT_TRUE(fs::is_regular_file(dir / "study_analysis.h5"));
    ASSERT_TRUE(fs::is_regular_file(dir / "study_analysis.json"));
    const json a = json::parse(slurp(dir / "study_analysis.json"));
    EXPECT_EQ(a["n_seeds"].get<int>(), 2);
    EXPECT_TRUE(a["frames"]["t15"]["sigma"]["mean"].is_number());
    EXPECT_TRUE(a["frames"]["final"]["z"]["mean"].is_number());
    // The final frame is the state summary.json describes.
    const json ej = json::parse(slurp(dir / "ensemble.json"));
    EXPECT_NEAR(a["frames"]["final"]["sigma"]["mean"].get<double>(), ej["finals"]["packing_density"]["mean"].get<double>(),
                1e-12);
    EXPECT_EQ(a["fall_upper_half"].size(), 4u);
    if (a["family"] == "poly") {
      ASSERT_TRUE(a.contains("classes"));
      EXPECT_EQ(a["classes"]["final"].size(), 6u);
    } else {
      ASSERT_TRUE(a.contains("rdf_peaks"));
      EXPECT_EQ(a["rdf_peaks"]["final"].size(), 3u);
    }
  }
  ASSERT_TRUE(fs::is_regular_file(q.out / "study.json"));
  const json sj = json::parse(slurp(q.out / "study.json"));
  EXPECT_EQ(sj["ensembles"].size(), 12u);
  EXPECT_TRUE(sj["quick"].get<bool>());
}

void check_resume(QuickStudy& q) {
  const auto before = summary_mtimes(q.out);
  ASSERT_EQ(before.size(), 24u);
  const int again = run("study paper --quick --out '" + q.out.string() + "' --yes --jobs 2", q.base / "second.log");
  const std::string log = slurp(q.base / "second.log");
  EXPECT_EQ(again, 0) << log;
  EXPECT_NE(log.find("24 already complete, 0 to run"), std::string::npos) << log;
  EXPECT_EQ(summary_mtimes(q.out), before) << "a seed was re-run";
  ASSERT_TRUE(fs::is_regular_file(q.out / "report.md"));
  q.report = slurp(q.out / "report.md");
}

void check_figures(const QuickStudy& q) {
  const std::regex image(R"(!\[[^\]]*\]\(([^)]+)\))");
  std::vector<std::string> refs;
  for (auto it = std::sregex_iterator(q.report.begin(), q.report.end(), image); it != std::sregex_iterator(); ++it)
    refs.push_back((*it)[1].str());
  EXPECT_GE(refs.size(), 14u) << "the quick study should embed most figures";
  for (const char* must : {"figures/fig01_pair_law.png", "figures/fig02_snapshots_mono.png",
                           "figures/fig04_sigma_t_mono.png", "figures/fig08_rdf_mono_r2_soft.png",
                           "figures/fig12_spectral_rdf_poly_eps0.png", "figures/sens_mass_scale.png"})
    EXPECT_NE(std::find(refs.begin(), refs.end(), must), refs.end()) << must;
  for (const auto& r : refs) {
    SCOPED_TRACE(r);
    const fs::path p = q.out / r;
    ASSERT_TRUE(fs::is_regular_file(p));
    EXPECT_GT(fs::file_size(p), 1000u);
    const std::string head = slurp(p).substr(0, 8);
    EXPECT_EQ(head, std::string("\x89PNG\r\n\x1a\n", 8));
  }
  // Figures the quick study cannot draw (R = 1 um, epsilon -5 uJ) are listed, not embedded.
  EXPECT_NE(q.report.find("Figures not produced"), std::string::npos);
}

TEST(StudyQuick, EndToEndWithResume) {
  QuickStudy q;
  q.base = fs::temp_directory_path() / ("dempack-test-study-" + std::to_string(::getpid()));
  fs::remove_all(q.base);
  fs::create_directories(q.base);
  q.out = q.base / "study";
  q.status = run("study paper --quick --out '" + q.out.string() + "' --yes --jobs 2", q.base / "first.log");
  q.log = slurp(q.base / "first.log");
  q.report = slurp(q.out / "report.md");
  ASSERT_EQ(q.status, 0) << q.log;
  {
    SCOPED_TRACE("report sections");
    check_report_sections(q);
  }
  {
    SCOPED_TRACE("table");
    check_table(q);
  }
  {
    SCOPED_TRACE("analyses");
    check_analyses(q);
  }
  {
    SCOPED_TRACE("resume");
    check_resume(q);
  }
  const bool figures = python_has_matplotlib();
  if (figures) {
    SCOPED_TRACE("figures");
    check_figures(q);
  }
  if (!HasFailure()) fs::remove_all(q.base);
  if (!figures) GTEST_SKIP() << "python3 with matplotlib, h5py and numpy is not available: figure checks skipped";
}

// An ensemble none of whose seeds completed has no ensemble.json; its failures must still
// reach the report, read from the seeds' failed.json and run.log (a full study met this:
// both seeds of sens-mass-c25-eps10 were stopped by the overlap guard, and the report said
// "0 failed").
TEST(StudyFailures, ReadFromSeedFoldersWhenNoSeedCompleted) {
  const fs::path dir = fs::temp_directory_path() / ("dempack-test-study-failures-" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir / "seed-0");
  fs::create_directories(dir / "seed-1");
  fs::create_directories(dir / "seed-7");  // not planned: ignored
  testio::spit(dir / "seed-0" / "failed.json", R"({"seed": 0, "exit_code": 4, "reason": "exit code 4"})");
  testio::spit(dir / "seed-0" / "run.log",
               "warning: two-body impact overlaps reach 157 %\n"
               "dempack: simulation stopped: step 8312 (t = 0.008312 s): particles 670 and 2089 overlap\n"
               "  frames written so far stay readable\n");
  testio::spit(dir / "seed-7" / "failed.json", R"({"seed": 7, "exit_code": 4, "reason": "exit code 4"})");
  // seed-1 has no failed.json (still running, or interrupted): not a failure.
  auto f = read_seed_failures(dir, {0, 1, 2});
  ASSERT_EQ(f.size(), 1u);
  EXPECT_EQ(f[0].seed, 0u);
  EXPECT_EQ(f[0].note,
            "seed 0: exit code 4 (dempack: simulation stopped: step 8312 (t = 0.008312 s): particles 670 and 2089 "
            "overlap)");

  // Once some seed completed, ensemble.json is the record (it lists the same fields).
  testio::spit(dir / "ensemble.json",
               R"({"failed_seeds": [{"seed": 1, "exit_code": 1, "reason": "exit code 1",)"
               R"( "log_tail": "dempack: disk full\n"}]})");
  f = read_seed_failures(dir, {0, 1, 2});
  ASSERT_EQ(f.size(), 1u);
  EXPECT_EQ(f[0].seed, 1u);
  EXPECT_EQ(f[0].note, "seed 1: exit code 1 (dempack: disk full)");
  fs::remove_all(dir);
}

TEST(StudyCli, UnknownStudyExitsTwo) {
  const fs::path base = fs::temp_directory_path() / ("dempack-test-study-bad-" + std::to_string(::getpid()));
  fs::remove_all(base);
  fs::create_directories(base);
  const int rc = run("study nosuch --out '" + (base / "s").string() + "' --yes", base / "log");
  const std::string log = slurp(base / "log");
  EXPECT_EQ(rc, 2) << log;
  EXPECT_NE(log.find("paper"), std::string::npos) << "the message should list the available studies: " << log;
  EXPECT_FALSE(fs::exists(base / "s"));
  fs::remove_all(base);
}

TEST(StudyCli, NegativeJobsExitsTwo) {
  const fs::path base = fs::temp_directory_path() / ("dempack-test-study-jobs-" + std::to_string(::getpid()));
  fs::remove_all(base);
  fs::create_directories(base);
  const int rc = run("study paper --quick --jobs -1 --out '" + (base / "s").string() + "' --yes", base / "log");
  EXPECT_EQ(rc, 2) << slurp(base / "log");
  EXPECT_FALSE(fs::exists(base / "s"));
  fs::remove_all(base);
}

}  // namespace
}  // namespace dempack
