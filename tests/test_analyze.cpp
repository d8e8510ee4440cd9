// `dempack analyze`, `plot` and `snapshot` end to end through the real binary:
//  * a short polydisperse demo run, analysed; every number in analysis.json and every
//    array in analysis.h5 equals what the observables library gives on read_frame() of
//    the same frame (the analysis adds no physics of its own);
//  * a hand-made hexagonal patch (explicit particles, gravity off, one step): RDF peaks
//    at d, sqrt(3) d and 2d, six neighbours per inner-box particle;
//  * frame selection by index and by time, errors for a missing folder or trajectory;
//  * the plotting scripts write non-empty PNG files (skipped without matplotlib).
#include <gtest/gtest.h>
#include <hdf5.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <numeric>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "analysis/analyze.hpp"
#include "analysis/observables.hpp"
#include "runtime/h5md.hpp"
#include "tests/test_io.hpp"

namespace dempack {
namespace {

namespace fs = std::filesystem;
using testio::quote;
using testio::slurp;
using nlohmann::json;

struct Result {
  int status = -1;
  std::string out, err;
};

// Runs a shell command line from the source directory, capturing stdout and stderr.
Result shell(const std::string& command, const fs::path& scratch) {
  const fs::path o = scratch / "cmd.stdout", e = scratch / "cmd.stderr";
  const std::string line = "cd " + quote(DEMPACK_SOURCE_DIR) + " && " + command + " >" +
                           quote(o.string()) + " 2>" + quote(e.string());
  const int raw = std::system(line.c_str());
  Result r;
  r.status = WIFEXITED(raw) ? WEXITSTATUS(raw) : -1;
  r.out = slurp(o);
  r.err = slurp(e);
  return r;
}

std::string dempack(const std::string& args) { return quote(DEMPACK_BINARY) + " " + args; }

bool have_matplotlib() {
  return std::system("/usr/bin/python3 -c 'import matplotlib, h5py, numpy' >/dev/null 2>&1") == 0;
}

// One 1D dataset of analysis.h5 as doubles (integer datasets are converted by HDF5).
std::vector<double> read_h5(const fs::path& file, const std::string& name) {
  std::vector<double> out;
  const hid_t f = H5Fopen(file.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  if (f < 0) {
    ADD_FAILURE() << "cannot open " << file;
    return out;
  }
  const hid_t d = H5Dopen2(f, name.c_str(), H5P_DEFAULT);
  if (d < 0) {
    ADD_FAILURE() << "no dataset " << name << " in " << file;
    H5Fclose(f);
    return out;
  }
  const hid_t s = H5Dget_space(d);
  hsize_t n = 0;
  H5Sget_simple_extent_dims(s, &n, nullptr);
  out.resize(n);
  if (n) {
    EXPECT_GE(H5Dread(d, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, out.data()), 0);
  }
  H5Sclose(s);
  H5Dclose(d);
  H5Fclose(f);
  return out;
}

bool h5_has(const fs::path& file, const std::string& name) {
  const hid_t f = H5Fopen(file.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  if (f < 0) return false;
  const htri_t e = H5Lexists(f, name.c_str(), H5P_DEFAULT);
  H5Fclose(f);
  return e > 0;
}

template <class T>
std::vector<double> as_doubles(const std::vector<T>& v) {
  return std::vector<double>(v.begin(), v.end());
}

void expect_same(const std::vector<double>& got, const std::vector<double>& want, const std::string& what) {
  ASSERT_EQ(got.size(), want.size()) << what;
  for (std::size_t k = 0; k < got.size(); ++k) EXPECT_DOUBLE_EQ(got[k], want[k]) << what << "[" << k << "]";
}

bool png_ok(const fs::path& p) {
  if (!fs::is_regular_file(p) || fs::file_size(p) < 1000) return false;
  std::ifstream f(p, std::ios::binary);
  char sig[8] = {};
  f.read(sig, 8);
  return std::string(sig + 1, 3) == "PNG";
}

// ---- the polydisperse demo run -------------------------------------------------------

class AnalyzeRun : public testing::Test {
 protected:
  static void SetUpTestSuite() {
    base_ = fs::temp_directory_path() / ("dempack-analyze-" + std::to_string(::getpid()));
    fs::remove_all(base_);
    fs::create_directories(base_);
    run_ = base_ / "demo run";  // a space: nothing may split the path
    const Result r = shell(dempack("run scenes/demo.toml --set particles.count=150 --set run.stop=duration"
                                   " --set 'run.duration=3 ms' --set 'output.trajectory_interval=1 ms'"
                                   " --threads 2 --quiet --out " + quote(run_.string())),
                           base_);
    run_status_ = r.status;
    run_err_ = r.err;
    if (r.status == 0) analyze_ = shell(dempack("analyze " + quote(run_.string())), base_);
  }
  static void TearDownTestSuite() { fs::remove_all(base_); }

  void SetUp() override {
    ASSERT_EQ(run_status_, 0) << run_err_;
    ASSERT_EQ(analyze_.status, 0) << analyze_.err;
  }

  static json analysis() { return json::parse(slurp(run_ / "analysis.json")); }
  static json summary() { return json::parse(slurp(run_ / "summary.json")); }

  static inline fs::path base_, run_;
  static inline int run_status_ = -1;
  static inline std::string run_err_;
  static inline Result analyze_;
};

TEST_F(AnalyzeRun, WritesJsonAndH5AndPrintsThem) {
  EXPECT_TRUE(fs::is_regular_file(run_ / "analysis.json"));
  EXPECT_TRUE(fs::is_regular_file(run_ / "analysis.h5"));
  EXPECT_FALSE(fs::exists(run_ / "analysis.h5.tmp"));
  EXPECT_EQ(analyze_.out, (run_ / "analysis.json").string() + "\n" + (run_ / "analysis.h5").string() + "\n");
  const json a = analysis();
  EXPECT_EQ(a["scene"], "demo");
  EXPECT_EQ(a["n_particles"], 150);
  EXPECT_FALSE(a["monosized"].get<bool>());
  EXPECT_EQ(a["inner_margin_source"], "summary.json");
  for (const char* key : {"coordination_number", "packing_density", "packing_density_overlap_corrected",
                          "top_height_m", "rdf", "classes", "frame", "kinetic_energy", "mean_diameter_m"})
    EXPECT_TRUE(a.contains(key)) << key;
}

TEST_F(AnalyzeRun, NumbersEqualTheObservablesLibraryOnTheSameFrame) {
  const json a = analysis();
  const json s = summary();
  const std::string traj = (run_ / "trajectory.h5").string();
  const TrajectoryInfo info = read_trajectory_info(traj);
  const Frame f = read_frame(traj, -1);
  EXPECT_EQ(a["frame"]["index"].get<long long>(), static_cast<long long>(info.n_frames) - 1);
  EXPECT_DOUBLE_EQ(a["frame"]["time_s"].get<double>(), f.time);
  EXPECT_EQ(a["frame"]["step"].get<long long>(), f.step);

  const double margin = s["inner_margin_m"].get<double>();
  EXPECT_DOUBLE_EQ(a["inner_margin_m"].get<double>(), margin);
  const analysis::Config c{f.x.size(), f.x.data(), f.y.data(), f.radius.data(), info.width, info.height};

  const auto pd = analysis::packing_density(c);
  EXPECT_DOUBLE_EQ(a["packing_density"].get<double>(), pd.plain);
  EXPECT_DOUBLE_EQ(a["packing_density_overlap_corrected"].get<double>(), pd.overlap_corrected);
  EXPECT_DOUBLE_EQ(a["top_height_m"].get<double>(), pd.height);
  EXPECT_DOUBLE_EQ(a["top_height_m"].get<double>(), analysis::top_height(c));
  const auto z = analysis::coordination(c, margin);
  EXPECT_DOUBLE_EQ(a["coordination_number"].get<double>(), z.mean);
  EXPECT_EQ(a["inner_box_particles"].get<std::size_t>(), z.counted);
  EXPECT_EQ(a["contacts"].get<std::size_t>(), z.contacts);
  // The final frame is the state summary.json describes.
  EXPECT_DOUBLE_EQ(a["coordination_number"].get<double>(), s["coordination_number"].get<double>());
  EXPECT_DOUBLE_EQ(a["packing_density"].get<double>(), s["packing_density"].get<double>());

  // RDF: polydisperse defaults dr = 1 um, 21 rings.
  analysis::RdfParams p;
  p.dr = 1e-6;
  p.rings = 21;
  EXPECT_DOUBLE_EQ(a["rdf"]["dr_m"].get<double>(), 1e-6);
  EXPECT_EQ(a["rdf"]["rings"].get<std::size_t>(), 21u);
  const auto rdf = analysis::radial_distribution(c, margin, p);
  const fs::path h5 = run_ / "analysis.h5";
  EXPECT_EQ(a["rdf"]["references"].get<std::size_t>(), rdf.references);
  expect_same(read_h5(h5, "/rdf/r"), rdf.r, "rdf r");
  expect_same(read_h5(h5, "/rdf/g"), rdf.g, "rdf g");
  expect_same(read_h5(h5, "/rdf/g_paper"), rdf.g_paper, "rdf g_paper");
  expect_same(read_h5(h5, "/rdf/count"), as_doubles(rdf.count), "rdf count");

  // Classes [1,2), [2,3] um for radii in [1, 3] um.
  analysis::RadiusClasses cls;
  cls.r0 = 1e-6;
  cls.width = 1e-6;
  cls.count = 2;
  ASSERT_EQ(a["classes"].size(), 2u);
  const auto hist = analysis::class_histogram(c, cls);
  const auto zc = analysis::coordination_by_class(c, margin, cls);
  const auto spectra = analysis::spectral_rdf(c, margin, p, cls);
  expect_same(read_h5(h5, "/classes/lo"), {1e-6, 2e-6}, "classes lo");
  expect_same(read_h5(h5, "/classes/hi"), {2e-6, 3e-6}, "classes hi");
  expect_same(read_h5(h5, "/classes/count"), as_doubles(hist), "classes count");
  expect_same(read_h5(h5, "/classes/z"), zc.mean, "classes z");
  EXPECT_EQ(std::accumulate(hist.begin(), hist.end(), std::size_t{0}), f.x.size());
  for (std::size_t k = 0; k < 2; ++k) {
    const json& ck = a["classes"][k];
    EXPECT_EQ(ck["count"].get<std::size_t>(), hist[k]);
    EXPECT_DOUBLE_EQ(ck["z"].get<double>(), zc.mean[k]);
    EXPECT_EQ(ck["inner_box_particles"].get<std::size_t>(), zc.counted[k]);
    const std::string base = "/spectral/class_" + std::to_string(k);
    expect_same(read_h5(h5, base + "/g"), spectra[k].g, base + "/g");
    expect_same(read_h5(h5, base + "/g_paper"), spectra[k].g_paper, base + "/g_paper");
    expect_same(read_h5(h5, base + "/r"), spectra[k].r, base + "/r");
  }

  // dE_k/dt of the stored kinetic-energy series.
  std::vector<double> t, ek;
  ASSERT_TRUE(read_observable(traj, "kinetic_energy", t, ek));
  expect_same(read_h5(h5, "/series/dEk_dt/time"), t, "dEk_dt time");
  expect_same(read_h5(h5, "/series/dEk_dt/value"), analysis::time_derivative(t, ek), "dEk_dt value");
  EXPECT_EQ(a["kinetic_energy"]["samples"].get<std::size_t>(), t.size());
}

TEST_F(AnalyzeRun, PicksAFrameByIndexOrByTime) {
  const fs::path copy = base_ / "copy";
  fs::remove_all(copy);
  fs::copy(run_, copy, fs::copy_options::recursive);

  const Result r0 = shell(dempack("analyze --frame 0 " + quote(copy.string())), base_);
  ASSERT_EQ(r0.status, 0) << r0.err;
  json a = json::parse(slurp(copy / "analysis.json"));
  EXPECT_EQ(a["frame"]["index"], 0);
  EXPECT_DOUBLE_EQ(a["frame"]["time_s"].get<double>(), 0.0);

  AnalyzeOptions opt;
  opt.run_dir = copy.string();
  opt.time_s = 1.9e-3;  // frames every 1 ms: nearest is 2 ms
  opt.quiet = true;
  testing::internal::CaptureStdout();
  EXPECT_EQ(analyze_run(opt), 0);
  testing::internal::GetCapturedStdout();
  a = json::parse(slurp(copy / "analysis.json"));
  EXPECT_NEAR(a["frame"]["time_s"].get<double>(), 2e-3, 1e-12);
  const Frame f = read_frame((copy / "trajectory.h5").string(), a["frame"]["index"].get<long long>());
  EXPECT_DOUBLE_EQ(f.time, a["frame"]["time_s"].get<double>());

  // An explicit margin replaces the run's.
  opt.time_s = -1;
  opt.margin_m = 5e-6;
  testing::internal::CaptureStdout();
  EXPECT_EQ(analyze_run(opt), 0);
  testing::internal::GetCapturedStdout();
  a = json::parse(slurp(copy / "analysis.json"));
  EXPECT_DOUBLE_EQ(a["inner_margin_m"].get<double>(), 5e-6);
  EXPECT_EQ(a["inner_margin_source"], "option");

  const Result bad = shell(dempack("analyze --frame 99 " + quote(copy.string())), base_);
  EXPECT_EQ(bad.status, 1);
  EXPECT_NE(bad.err.find("out of range"), std::string::npos) << bad.err;
}

TEST(AnalyzeErrors, MissingFolderOrTrajectoryExitsOne) {
  const fs::path scratch = fs::temp_directory_path() / ("dempack-analyze-err-" + std::to_string(::getpid()));
  fs::remove_all(scratch);
  fs::create_directories(scratch / "empty");
  const Result a = shell(dempack("analyze " + quote((scratch / "nowhere").string())), scratch);
  EXPECT_EQ(a.status, 1);
  EXPECT_NE(a.err.find("not a folder"), std::string::npos) << a.err;
  const Result b = shell(dempack("analyze " + quote((scratch / "empty").string())), scratch);
  EXPECT_EQ(b.status, 1);
  EXPECT_NE(b.err.find("no trajectory.h5"), std::string::npos) << b.err;
  fs::remove_all(scratch);
}

// ---- a hexagonal patch ------------------------------------------------------------------

TEST(AnalyzeHex, PeaksAtDSqrt3D2DAndSixNeighbours) {
  const fs::path dir = fs::temp_directory_path() / ("dempack-analyze-hex-" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  const double R = 2e-6;
  const double d = 2 * R * (1 - 1e-3);  // slightly overlapping neighbours: contacts (xi > 0)
  const int nx = 30, ny = 30;
  const double width = 2 * R + (nx - 1) * d + d / 2;
  {
    std::ofstream csv(dir / "hex.csv");
    csv << "x,y,r\n";
    csv.precision(17);
    for (int j = 0; j < ny; ++j)
      for (int i = 0; i < nx; ++i)
        csv << R + i * d + (j % 2 ? d / 2 : 0.0) << ',' << R + j * d * std::sqrt(3.0) / 2 << ',' << R << '\n';
    std::ofstream toml(dir / "hex.toml");
    toml.precision(17);
    toml << "[box]\nwidth = \"" << width * 1e6 << " um\"\nheight = \"150 um\"\n"
         << "[particles]\ncsv = \"hex.csv\"\nmass_scale = \"4 kg\"\n"
         << "[contact]\nkn = \"1e11 N/m\"\nkt = \"5e8 N/m\"\ngamma_n = \"15 kg/s\"\ngamma_t = \"2 kg/s\"\n"
         << "mu_s = 0.5\nmu_d = 0.3\n"
         << "[attraction]\nepsilon_min = \"0 uJ\"\n"
         << "[effects]\ngravity = false\n"
         << "[run]\ndt = \"1 us\"\nstop = \"duration\"\nduration = \"1 us\"\n";
  }
  const fs::path run = dir / "run";
  const Result r = shell(dempack("run " + quote((dir / "hex.toml").string()) + " --quiet --force --threads 1 --out " +
                                 quote(run.string())),
                         dir);
  ASSERT_EQ(r.status, 0) << r.err;
  const Result an = shell(dempack("analyze " + quote(run.string())), dir);
  ASSERT_EQ(an.status, 0) << an.err;

  const json a = json::parse(slurp(run / "analysis.json"));
  EXPECT_TRUE(a["monosized"].get<bool>());
  EXPECT_EQ(a["n_particles"], nx * ny);
  EXPECT_FALSE(a.contains("classes"));
  EXPECT_DOUBLE_EQ(a["rdf"]["dr_m"].get<double>(), 0.1e-6);
  EXPECT_EQ(a["rdf"]["rings"].get<std::size_t>(), 210u);
  EXPECT_GT(a["inner_box_particles"].get<std::size_t>(), 100u);
  EXPECT_DOUBLE_EQ(a["coordination_number"].get<double>(), 6.0);
  EXPECT_DOUBLE_EQ(a["mean_diameter_m"].get<double>(), 2 * R);

  const json& peaks = a["rdf"]["peaks"];
  ASSERT_EQ(peaks.size(), 3u) << a["rdf"].dump(1);
  const double want[3] = {d / (2 * R), std::sqrt(3.0) * d / (2 * R), 2 * d / (2 * R)};
  for (int k = 0; k < 3; ++k)  // within half a ring (0.05 um of 4 um)
    EXPECT_NEAR(peaks[k]["r_over_d"].get<double>(), want[k], 0.0125 + 1e-9) << "peak " << k;

  // Six neighbours of every reference fall in the ring of d, and g_paper sums to 1.
  const fs::path h5 = run / "analysis.h5";
  const std::vector<double> count = read_h5(h5, "/rdf/count"), gp = read_h5(h5, "/rdf/g_paper");
  const auto refs = a["rdf"]["references"].get<double>();
  const auto ring = static_cast<std::size_t>(d / 0.1e-6);
  ASSERT_LT(ring, count.size());
  EXPECT_EQ(count[ring], 6 * refs);
  for (std::size_t k = 0; k < ring; ++k) EXPECT_EQ(count[k], 0.0) << k;
  EXPECT_NEAR(std::accumulate(gp.begin(), gp.end(), 0.0), 1.0, 1e-12);
  EXPECT_FALSE(h5_has(h5, "/classes"));
  fs::remove_all(dir);
}

// ---- scripts ------------------------------------------------------------------------------

TEST(AnalyzeScripts, ScriptsAreFoundFromTheBuildTree) {
  const std::string plot = find_script("dempack_plot.py");
  ASSERT_FALSE(plot.empty());
  EXPECT_TRUE(fs::equivalent(plot, fs::path(DEMPACK_SOURCE_DIR) / "scripts" / "dempack_plot.py"));
  EXPECT_FALSE(find_script("dempack_snapshot.py").empty());
  EXPECT_TRUE(find_script("no_such_script.py").empty());
  testing::internal::CaptureStderr();
  EXPECT_EQ(run_plot_script("no_such_script.py", {}), 1);
  const std::string err = testing::internal::GetCapturedStderr();
  EXPECT_NE(err.find("cannot find"), std::string::npos) << err;
}

TEST_F(AnalyzeRun, PlotAndSnapshotWritePngs) {
  if (!have_matplotlib()) GTEST_SKIP() << "/usr/bin/python3 lacks matplotlib/h5py/numpy (run scripts/setup.sh)";
  const Result p = shell(dempack("plot " + quote(run_.string())), base_);
  ASSERT_EQ(p.status, 0) << p.err;
  for (const char* name : {"packing_density.png", "top_height.png", "coordination.png", "kinetic_energy.png",
                           "dEk_dt.png", "z_vs_sigma.png", "overview.png", "rdf.png", "spectral_rdf.png",
                           "snapshots.png", "pair_law.png"}) {
    const fs::path png = run_ / "figures" / name;
    EXPECT_TRUE(png_ok(png)) << png;
    EXPECT_NE(p.out.find(png.string()), std::string::npos) << "not listed: " << png << "\n" << p.out;
  }

  const fs::path snap = base_ / "snap shot.png";
  const Result s = shell(dempack("snapshot " + quote(run_.string()) + " --time 0.001 --out " + quote(snap.string())),
                         base_);
  ASSERT_EQ(s.status, 0) << s.err;
  EXPECT_TRUE(png_ok(snap));
  EXPECT_EQ(s.out, snap.string() + "\n");

  const Result d = shell(dempack("snapshot " + quote(run_.string())), base_);  // default name, last frame
  ASSERT_EQ(d.status, 0) << d.err;
  EXPECT_TRUE(png_ok(run_ / "figures" / "snapshot_3.000ms.png")) << d.out;

  const fs::path law = base_ / "law.png";
  const Result l = shell("/usr/bin/python3 scripts/dempack_plot.py --pair-law " + quote(law.string()), base_);
  ASSERT_EQ(l.status, 0) << l.err;
  EXPECT_TRUE(png_ok(law));

  const Result bad = shell(dempack("plot " + quote((base_ / "nowhere").string())), base_);
  EXPECT_EQ(bad.status, 1);
  EXPECT_NE(bad.err.find("not a folder"), std::string::npos) << bad.err;
}

}  // namespace
}  // namespace dempack
