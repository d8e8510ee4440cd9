// `dempack accuracy` (runtime/accuracy.hpp): the sweep's numbers behave as they must,
// and its files are complete. No timing assertions: speed belongs in the benchmarks.
//  - The reference row (smallest dt) has exactly zero error against itself.
//  - Errors shrink with dt along the halving chain 1/Omega, 1/(2 Omega), ...: the short-
//    horizon trajectory divergence and the undamped energy error fall monotonically, and
//    at leapfrog's second order (halving dt cuts them about 4x; fitted slopes stated below).
//  - Skin and sort-interval rows have the scene row's state hash (bit-identical).
//  - The CSV and Markdown files have every column; bad input exits 2 with a clear message
//    and writes nothing.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "runtime/accuracy.hpp"
#include "runtime/driver.hpp"
#include "runtime/scene.hpp"
#include "tests/test_io.hpp"

namespace dempack {
namespace {

namespace fs = std::filesystem;
using testio::quote;
using testio::slurp;
using testio::Cli;
using testio::run_cli;
const std::string kScenes = std::string(DEMPACK_SOURCE_DIR) + "/scenes/";

// Splits one CSV line (fields may be quoted, with "" for a quote).
std::vector<std::string> csv_split(const std::string& line) {
  std::vector<std::string> f;
  std::string cur;
  bool q = false;
  for (std::size_t i = 0; i < line.size(); ++i) {
    const char c = line[i];
    if (q) {
      if (c == '"' && i + 1 < line.size() && line[i + 1] == '"') cur += '"', ++i;
      else if (c == '"') q = false;
      else cur += c;
    } else if (c == '"') {
      q = true;
    } else if (c == ',') {
      f.push_back(cur);
      cur.clear();
    } else {
      cur += c;
    }
  }
  f.push_back(cur);
  return f;
}

// Least-squares slope of log(y) against log(x).
double log_slope(const std::vector<double>& x, const std::vector<double>& y) {
  double mx = 0, my = 0;
  for (std::size_t i = 0; i < x.size(); ++i) mx += std::log(x[i]), my += std::log(y[i]);
  mx /= static_cast<double>(x.size());
  my /= static_cast<double>(x.size());
  double sxy = 0, sxx = 0;
  for (std::size_t i = 0; i < x.size(); ++i) {
    sxy += (std::log(x[i]) - mx) * (std::log(y[i]) - my);
    sxx += (std::log(x[i]) - mx) * (std::log(x[i]) - mx);
  }
  return sxy / sxx;
}

// One quick sweep of the monosized soft paper scene (300 disks, 0.5 ms after a 2.5 ms
// warm-up), shared by the tests below; one repeat, since no timing is asserted.
class AccuracySweep : public testing::Test {
 protected:
  static void SetUpTestSuite() {
    const SceneConfig sc = accuracy_quick_scene(load_scene(kScenes + "paper-mono-soft.toml"));
    AccuracySettings s;
    s.horizon = 0.5e-3;
    s.repeats = 1;
    s.threads = 2;
    s.quiet = true;
    s.knobs = {"dt", "skin", "sort", "precision", "mode"};
    report_ = new AccuracyReport(accuracy_sweep(sc, s));
  }
  static void TearDownTestSuite() {
    delete report_;
    report_ = nullptr;
  }
  static const AccuracyRow* find(const std::string& setting) {
    for (const auto& r : report_->rows)
      if (r.setting == setting) return &r;
    return nullptr;
  }
  // The dt rows 1/Omega, 1/(2 Omega), ... in decreasing dt, the reference last.
  static std::vector<const AccuracyRow*> halving_chain() {
    std::vector<const AccuracyRow*> c;
    for (const auto& r : report_->rows)
      if (r.knob == "dt" && !r.scene_row && r.setting != "dt = 1.5/Omega") c.push_back(&r);
    return c;
  }
  static inline AccuracyReport* report_ = nullptr;
};

TEST_F(AccuracySweep, ReferenceRowHasExactlyZeroError) {
  int refs = 0;
  for (const auto& r : report_->rows) {
    if (!r.reference) continue;
    ++refs;
    EXPECT_EQ(r.status, "ok");
    EXPECT_EQ(r.err_packing, 0.0);
    EXPECT_EQ(r.err_coordination, 0.0);
    EXPECT_EQ(r.rdf_rms, 0.0);
    EXPECT_EQ(r.rdf_max, 0.0);
    EXPECT_EQ(r.ke_rel_l2, 0.0);
    EXPECT_EQ(r.divergence_short, 0.0);
    EXPECT_EQ(r.divergence_end, 0.0);
    // The smallest dt of the sweep, and at most half the scene's.
    for (const auto& o : report_->rows) EXPECT_LE(r.dt, o.dt) << o.setting;
    EXPECT_LE(r.dt, 0.5 * report_->dt_scene);
  }
  EXPECT_EQ(refs, 1);
  // Every other dt row differs from it.
  for (const auto& r : report_->rows)
    if (r.knob == "dt" && !r.reference && r.status == "ok") {
      EXPECT_GT(r.divergence_short, 0.0) << r.setting;
    }
}

TEST_F(AccuracySweep, DtRowsIncludeThePaperBoundAndReportOmegaDt) {
  const AccuracyRow* bound = find("dt = 1/Omega");
  ASSERT_NE(bound, nullptr);
  EXPECT_LE(bound->paper_dt, 1.0 + 1e-12);  // dt <= 1/Omega
  EXPECT_GT(bound->paper_dt, 0.85);         // and close to it (dt = H / n, n a multiple of 20)
  EXPECT_NEAR(bound->omega0_dt, report_->omega0 * bound->dt, 1e-12);
  const AccuracyRow* scene = nullptr;
  for (const auto& r : report_->rows)
    if (r.scene_row) scene = &r;
  ASSERT_NE(scene, nullptr);
  EXPECT_EQ(scene->dt, report_->dt_scene);
  // paper-mono-soft: omega_0 dt = sqrt(1e11 / 8) 1e-6 = 0.112 at the scene's 1 us.
  EXPECT_NEAR(scene->omega0_dt, 0.1118, 1e-3);
}

TEST_F(AccuracySweep, ErrorsShrinkWithDtAtSecondOrder) {
  const auto chain = halving_chain();
  ASSERT_GE(chain.size(), 5u);
  ASSERT_TRUE(chain.back()->reference);
  std::vector<double> dt, div, dev, dt_e;
  for (std::size_t i = 0; i < chain.size(); ++i) {
    const AccuracyRow& r = *chain[i];
    ASSERT_EQ(r.status, "ok") << r.setting << ": " << r.note;
    if (i + 1 < chain.size()) {
      const AccuracyRow& next = *chain[i + 1];
      // dt halves (up to the rounding of H / n), and both errors fall.
      EXPECT_NEAR(r.dt / next.dt, 2.0, 0.2) << r.setting;
      if (!next.reference) {
        EXPECT_GT(r.divergence_short, next.divergence_short) << r.setting << " -> " << next.setting;
      }
      EXPECT_GT(r.energy_dev_max, next.energy_dev_max) << r.setting << " -> " << next.setting;
      // Each halving cuts the divergence 3-6x (second order: 4x, and 5x for the row just
      // above the reference, whose own error is a quarter of it; measured 3.5-4.4).
      if (!next.reference) {
        const double ratio = r.divergence_short / next.divergence_short;
        EXPECT_GT(ratio, 2.5) << r.setting;
        EXPECT_LT(ratio, 7.0) << r.setting;
      }
    }
    if (!r.reference) {
      dt.push_back(r.dt);
      div.push_back(r.divergence_short);
    }
    dt_e.push_back(r.dt);
    dev.push_back(r.energy_dev_max);
  }
  // Second order overall. Divergence at H/10 (before the chaos of the bed amplifies it):
  // measured slope 2.0. Energy: every contact leaves an O((omega dt)^2) error whose sign
  // depends on where it falls between steps, so single halvings range from 2.8x to 7.7x
  // (measured), but the fitted slope is 2.2; 1.6..2.8 is asserted.
  const double s_div = log_slope(dt, div), s_e = log_slope(dt_e, dev);
  EXPECT_GT(s_div, 1.7) << s_div;
  EXPECT_LT(s_div, 2.4) << s_div;
  EXPECT_GT(s_e, 1.6) << s_e;
  EXPECT_LT(s_e, 2.8) << s_e;
  std::printf("[accuracy] slopes: divergence %.2f, undamped energy %.2f\n", s_div, s_e);
}

TEST_F(AccuracySweep, SkinAndSortRowsAreBitIdenticalToTheSceneRow) {
  std::string scene_hash;
  for (const auto& r : report_->rows)
    if (r.scene_row) scene_hash = r.hash;
  ASSERT_EQ(scene_hash.size(), 16u);
  int n = 0;
  for (const auto& r : report_->rows) {
    if (r.knob != "skin" && r.knob != "sort") continue;
    ++n;
    EXPECT_EQ(r.status, "ok") << r.setting;
    EXPECT_EQ(r.hash, scene_hash) << r.setting;
    EXPECT_EQ(r.same_as_scene, 1) << r.setting;
    EXPECT_EQ(r.divergence_vs_scene, 0.0) << r.setting << ": the knob's own effect is exactly zero";
  }
  EXPECT_EQ(n, 8) << "4 skins and 4 sort intervals (1, 4, 16, never: the scene's 8 is not among them)";
  // The dt rows are different trajectories.
  for (const auto& r : report_->rows)
    if (r.knob == "dt" && !r.scene_row) {
      EXPECT_EQ(r.same_as_scene, 0) << r.setting;
      EXPECT_GT(r.divergence_vs_scene, 0.0) << r.setting;
    }
}

TEST_F(AccuracySweep, PrecisionAndModeRowsSayWhatExists) {
  const AccuracyRow* p = find("double (the only one)");
  const AccuracyRow* m = find("deterministic (the only one)");
  ASSERT_NE(p, nullptr);
  ASSERT_NE(m, nullptr);
  EXPECT_NE(p->note.find("no float"), std::string::npos) << p->note;
  EXPECT_NE(m->note.find("no faster"), std::string::npos) << m->note;
  EXPECT_EQ(p->same_as_scene, 1);
  // No other precision or mode rows were invented.
  int others = 0;
  for (const auto& r : report_->rows) others += (r.knob == "precision" || r.knob == "mode") ? 1 : 0;
  EXPECT_EQ(others, 2);
}

// ------------------------------------------------------------------ command line

class AccuracyCli : public testing::Test {
 protected:
  void SetUp() override {
    tmp_ = fs::temp_directory_path() / ("dempack-accuracy-" + std::to_string(::getpid()));
    fs::remove_all(tmp_);
    fs::create_directories(tmp_);
  }
  void TearDown() override { fs::remove_all(tmp_); }
  fs::path tmp_;
};

TEST_F(AccuracyCli, QuickSweepWritesEveryColumnAndTheFigure) {
  // With the attraction on, so that the cutoff rows exist; a short horizon keeps it fast.
  const fs::path out = tmp_ / "acc out";
  const Cli r = run_cli({"accuracy", "scenes/paper-mono-soft-eps10.toml", "--quick", "--repeats", "1", "--horizon",
                         "0.2 ms", "--out", out.string()},
                        tmp_);
  ASSERT_EQ(r.status, 0) << r.err;
  EXPECT_EQ(r.out, out.string() + "\n");
  // Progress: the plan with its expected total, then one line per setting.
  EXPECT_NE(r.err.find("plan:"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("particle-steps"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("[1/"), std::string::npos) << r.err;

  // CSV: the header is exactly the documented column list; every row has every field.
  std::ifstream csv(out / "accuracy.csv");
  std::string line;
  ASSERT_TRUE(std::getline(csv, line));
  const auto header = csv_split(line);
  EXPECT_EQ(header, accuracy_csv_columns());
  std::vector<std::vector<std::string>> rows;
  while (std::getline(csv, line)) rows.push_back(csv_split(line));
  ASSERT_GE(rows.size(), 12u);
  std::vector<std::string> knobs;
  const auto col = [&](const char* name) {
    return static_cast<std::size_t>(std::find(header.begin(), header.end(), name) - header.begin());
  };
  int refs = 0;
  for (const auto& row : rows) {
    ASSERT_EQ(row.size(), header.size()) << line;
    knobs.push_back(row[col("knob")]);
    if (row[col("reference")] == "1") {
      ++refs;
      EXPECT_EQ(std::stod(row[col("divergence_short")]), 0.0);
      EXPECT_EQ(std::stod(row[col("err_packing_density")]), 0.0);
    }
    if (row[col("status")] == "ok") {
      EXPECT_FALSE(row[col("particle_steps_per_s")].empty());
      EXPECT_EQ(row[col("state_hash")].size(), 16u);
    }
  }
  EXPECT_EQ(refs, 1);
  for (const char* k : {"dt", "cutoff", "skin", "sort", "precision", "mode"})
    EXPECT_NE(std::find(knobs.begin(), knobs.end(), k), knobs.end()) << "no " << k << " row";
  EXPECT_EQ(std::count(knobs.begin(), knobs.end(), "cutoff"), 2) << "cutoff 2.5 and 2 (3 is the scene's)";

  // Markdown: a table with every measure, one line per CSV row, and the notes.
  const std::string md = slurp(out / "accuracy.md");
  for (const char* h : {"| knob |", "dt (us)", "omega_0 dt", "particle-steps/s", "s per simulated ms", "err sigma", "err z",
                        "RDF RMS", "E_k history", "RMS dr / R_min at H/10", "energy drift", "bits = scene row"})
    EXPECT_NE(md.find(h), std::string::npos) << h;
  std::size_t table_lines = 0;
  std::istringstream mds(md);
  while (std::getline(mds, line))
    if (line.rfind("| ", 0) == 0) ++table_lines;
  EXPECT_EQ(table_lines, rows.size() + 1) << "header + one line per row";
  EXPECT_NE(md.find("bit-identical"), std::string::npos);
  EXPECT_NE(md.find("reference"), std::string::npos);

  const auto j = nlohmann::json::parse(slurp(out / "accuracy.json"));
  EXPECT_EQ(j["rows"].size(), rows.size());
  EXPECT_EQ(j["n_particles"], 300);
  EXPECT_TRUE(j["attraction"].get<bool>());
  ASSERT_TRUE(fs::exists(out / "accuracy.png"));
  EXPECT_GT(fs::file_size(out / "accuracy.png"), 10000u);
}

TEST_F(AccuracyCli, BadInputExitsTwoAndWritesNothing) {
  const fs::path out = tmp_ / "bad";
  struct Case {
    std::vector<std::string> args;
    std::string says;
  };
  const Case cases[] = {
      {{"--knobs", "dt,timestep"}, "unknown knob 'timestep'"},
      {{"--horizon=-1 ms"}, "--horizon"},
      {{"--horizon", "0 ms"}, "positive"},
      {{"--horizon", "1 m"}, "--horizon"},
      {{"--repeats", "0"}, "--repeats"},
      {{"--warmup=-2 ms"}, "--warmup"},
      {{"--set", "contact.knn=1e11 N/m"}, "contact.knn"},
  };
  for (const auto& c : cases) {
    std::vector<std::string> args = {"accuracy", "scenes/paper-mono-soft.toml", "--quick", "--out", out.string()};
    args.insert(args.end(), c.args.begin(), c.args.end());
    const Cli r = run_cli(args, tmp_);
    EXPECT_EQ(r.status, kExitBadInput) << c.args.front() << "\n" << r.err;
    EXPECT_NE(r.err.find(c.says), std::string::npos) << "stderr should say '" << c.says << "':\n" << r.err;
    EXPECT_FALSE(fs::exists(out)) << c.args.front() << ": bad input must not create the output folder";
  }
  // The unknown-knob message lists the known ones.
  const Cli r = run_cli({"accuracy", "scenes/paper-mono-soft.toml", "--knobs", "fast", "--out", out.string()}, tmp_);
  EXPECT_NE(r.err.find("dt, cutoff, skin, sort, precision, mode"), std::string::npos) << r.err;
}

}  // namespace
}  // namespace dempack
