// `dempack study paper`: SPEC 10 end to end.
//
// Stages (each re-runnable; a second invocation resumes):
//  1. Plan. The study is a list of ensembles (one scene + --set overrides + seeds each):
//     the paper's scenes, then two sensitivity series (mass scale c, target restitution e)
//     on the monosized soft scene at epsilon_min 0 and -10 uJ. Every scene file and
//     override is loaded and checked before anything runs (bad input: exit 2). A folder
//     that already holds another ensemble (other overrides) is refused, exit 2.
//  2. Estimate. Particle-steps of the runs still to do (N x steps: hard beds to the time
//     cap, soft ones to 60 ms), divided by a throughput measured in-process (200 steps of
//     one scene per cost class, 1 thread) times a dynamic-phase factor and the parallelism.
//     On a terminal, an estimate above 10 minutes asks before starting (unless --yes).
//  3. Run. Each ensemble through run_ensemble (child processes, resume by summary.json).
//     One run per seed serves both stopping rules: it runs "until settled" (E_k below 1%
//     of its peak, time cap 200 ms), and the paper's 15 ms values are read from the
//     trajectory frame and the observables at t = 15 ms.
//  4. Analyse. Per seed, at the 15 ms frame and the final frame: sigma (plain, overlap-
//     corrected), z (inner box), RDFs (both normalisations), and for polydisperse scenes
//     the class histogram, per-class z and spectral RDFs; E_k at 15 ms and 8 ms against
//     its peak, dE_k/dt, and near-contact bonds in the upper half of the box during the
//     fall (t = 0-3 ms). Seed means and standard errors go to DIR/<ensemble>/
//     study_analysis.{h5,json}, and everything the figures need to DIR/study.json.
//  5. Figures: scripts/dempack_study_plots.py DIR (writes DIR/figures/*.png and
//     DIR/figures/figures.json, the list of figures with captions and skip notes).
//  6. DIR/report.md: what ran, tables, figures, sensitivity, and the paper's claims tested
//     against the numbers (2 standard errors as the significance threshold).
// Exit: 0 ok; 1 some seed (or analysis, or figure) failed, the report lists it; 2 bad
// input; 130 interrupted (re-run to resume).
#include "runtime/files.hpp"
#include "analysis/statistics.hpp"
#include "runtime/study.hpp"
#include "runtime/timefmt.hpp"

#include <sched.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iostream>
#include <limits>
#include <map>
#include <optional>
#include <set>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "analysis/analyze.hpp"
#include "analysis/observables.hpp"
#include "dempack_build_info.hpp"
#include "runtime/check.hpp"
#include "runtime/driver.hpp"
#include "runtime/engine.hpp"
#include "runtime/ensemble.hpp"
#include "runtime/h5md.hpp"
#include "runtime/h5util.hpp"
#include "runtime/scene.hpp"

namespace dempack {
namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;
using ojson = nlohmann::ordered_json;
using Clock = std::chrono::steady_clock;

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kPaperTime = 15e-3;       // the paper's simulated time
constexpr double kClaimTime = 8e-3;        // "the bed settles within 6-8 ms"
constexpr double kSoftEstimate = 60e-3;    // soft beds settle after roughly 50-60 ms (SPEC 7)
// Throughput of a whole run relative to the 200-step calibration at t = 0 (measured with
// 1 thread on the 5000-disk paper scenes: the impacts and the granular gas that follows
// force a neighbour-list rebuild every 10-15 steps; the attraction's longer lists make the
// pair work dominate, so those scenes lose less).
constexpr double kDynamicFactor = 0.25;            // no attraction: 0.19-0.38 measured
constexpr double kDynamicFactorAttraction = 0.4;   // with attraction: 0.39-0.40 measured
constexpr int kCalibrationSteps = 200;
constexpr double kAskAbove = 600.0;        // seconds: ask on a terminal above this estimate
constexpr double kBondFactor = 1.05;       // near-contact bond: d < 1.05 (R_i + R_j)
constexpr double kSignificance = 2.0;      // differences beyond 2 standard errors count
const double kFallTimes[] = {0.0, 1e-3, 2e-3, 3e-3};
constexpr int kStudyInterrupted = 130;

// ---- small utilities ------------------------------------------------------------

std::string fmt(double v, int decimals) {
  if (!std::isfinite(v)) return "n/a";
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
  return buf;
}

std::string fmt_g(double v, int digits = 4) {
  if (!std::isfinite(v)) return "n/a";
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*g", digits, v);
  return buf;
}

std::string fmt_signed(double v, int decimals) {
  if (!std::isfinite(v)) return "n/a";
  char buf[64];
  std::snprintf(buf, sizeof buf, "%+.*f", decimals, v);
  return buf;
}

std::string format_duration(double s) { return format_wall_time(s, 0); }

int available_cores() {
  cpu_set_t set;
  CPU_ZERO(&set);
  if (sched_getaffinity(0, sizeof(set), &set) == 0) {
    const int n = CPU_COUNT(&set);
    if (n > 0) return n;
  }
  return static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
}


// A JSON number, or null for NaN/inf (JSON has no NaN).
ojson jnum(double v) { return std::isfinite(v) ? ojson(v) : ojson(nullptr); }

double num_or_nan(const json& j, const char* key) {
  const auto it = j.find(key);
  return it != j.end() && it->is_number() ? it->get<double>() : kNaN;
}

// ---- statistics -----------------------------------------------------------------

using analysis::Stat;
using analysis::stat_of;

ojson jstat(const Stat& s) { return ojson{{"mean", jnum(s.mean)}, {"sem", jnum(s.sem)}, {"n", s.n}}; }

Stat stat_from_json(const json& j) {
  Stat s;
  if (!j.is_object()) return s;
  s.mean = num_or_nan(j, "mean");
  s.sem = num_or_nan(j, "sem");
  s.n = j.contains("n") && j["n"].is_number() ? j["n"].get<long>() : 0;
  return s;
}

// Element-wise mean and standard error of equally long rows (NaN entries skipped).
struct VecStat {
  std::vector<double> mean, sem, n;
};
VecStat vec_stat(const std::vector<std::vector<double>>& rows) {
  VecStat out;
  std::size_t len = 0;
  for (const auto& r : rows) len = std::max(len, r.size());
  out.mean.assign(len, kNaN);
  out.sem.assign(len, kNaN);
  out.n.assign(len, 0);
  std::vector<double> col;
  for (std::size_t k = 0; k < len; ++k) {
    col.clear();
    for (const auto& r : rows) col.push_back(k < r.size() ? r[k] : kNaN);
    const Stat s = stat_of(col);
    out.mean[k] = s.mean;
    out.sem[k] = s.sem;
    out.n[k] = static_cast<double>(s.n);
  }
  return out;
}

std::vector<double> to_double(const std::vector<std::size_t>& v) {
  return std::vector<double>(v.begin(), v.end());
}

// ---- the plan -------------------------------------------------------------------

struct Spec {
  std::string name;        // folder under the study folder
  std::string group;       // "main", "mass", "restitution"
  std::string family;      // "mono", "mono-r1", "poly"
  std::string stiffness;   // "soft", "hard"
  std::string scene_stem;  // scene file stem
  fs::path scene_file;
  double eps_uJ = 0;       // epsilon_min (uJ, <= 0)
  double mass_scale = 4;   // c (kg): m = c (R / 1 um)^2
  double restitution = kNaN;  // target e; NaN = Table 1's gamma_n
  std::vector<std::string> sets;
  std::vector<std::uint64_t> seeds;
  SceneConfig sc;
  bool check_ok = true;
  std::string check_error;
  std::size_t complete_before = 0;
  double steps_per_run = 0;  // estimate
  double est_core_s = kNaN;  // estimate for the runs still to do
  double est_wall_s = kNaN;
  std::string cost_class;
  bool poly() const { return family == "poly"; }
  std::size_t remaining() const { return seeds.size() - complete_before; }
};

std::string eps_tag(double eps_uJ) { return "eps" + fmt_g(std::fabs(eps_uJ), 3); }
std::string eps_suffix(double eps_uJ) { return eps_uJ == 0 ? "" : "-" + eps_tag(eps_uJ); }

std::vector<std::uint64_t> seed_range(int n) {
  std::vector<std::uint64_t> s;
  for (int i = 0; i < n; ++i) s.push_back(static_cast<std::uint64_t>(i));
  return s;
}

std::vector<Spec> make_plan(bool quick, const fs::path& scenes) {
  std::vector<Spec> plan;
  std::vector<std::string> common = {"run.stop=settled", "run.settle_fraction=0.01",
                                     std::string("run.settle_max_time=") + (quick ? "20 ms" : "200 ms")};
  if (quick) {
    // 300 disks; the box scaled by sqrt(300/5000) keeps the paper's fill.
    const double f = std::sqrt(300.0 / 5000.0);
    common.push_back("particles.count=300");
    common.push_back("box.width=" + fmt(300.0 * f, 4) + " um");
    common.push_back("box.height=" + fmt(500.0 * f, 4) + " um");
  }
  const std::vector<double> eps = quick ? std::vector<double>{0, -10} : std::vector<double>{0, -5, -10};
  struct Fam {
    const char* family;
    const char* stiffness;
    int seeds;
  };
  const std::vector<Fam> fams =
      quick ? std::vector<Fam>{{"mono", "soft", 2}, {"mono", "hard", 2}, {"poly", "soft", 2}, {"poly", "hard", 2}}
            : std::vector<Fam>{{"mono", "soft", 6}, {"mono", "hard", 6}, {"mono-r1", "soft", 6},
                               {"poly", "soft", 10}, {"poly", "hard", 10}};
  for (const auto& f : fams) {
    for (double e : eps) {
      Spec s;
      s.group = "main";
      s.family = f.family;
      s.stiffness = f.stiffness;
      s.eps_uJ = e;
      s.scene_stem = std::string("paper-") + f.family + "-" + f.stiffness + eps_suffix(e);
      s.name = s.scene_stem;
      s.scene_file = scenes / (s.scene_stem + ".toml");
      s.sets = common;
      // The default inner margin (4 maximum diameters, 56 um) leaves no inner box in the
      // small quick box; 2 maximum diameters do.
      if (quick && s.family == "poly") s.sets.push_back("analysis.inner_margin=14 um");
      s.seeds = seed_range(f.seeds);
      plan.push_back(std::move(s));
    }
  }
  const std::vector<double> masses = quick ? std::vector<double>{25} : std::vector<double>{2, 10, 25};
  const std::vector<double> rests = quick ? std::vector<double>{0.5} : std::vector<double>{0.9, 0.7, 0.5};
  for (double c : masses)
    for (double e : {0.0, -10.0}) {
      Spec s;
      s.group = "mass";
      s.family = "mono";
      s.stiffness = "soft";
      s.eps_uJ = e;
      s.mass_scale = c;
      s.scene_stem = "paper-mono-soft" + eps_suffix(e);
      s.name = "sens-mass-c" + fmt_g(c, 4) + "-" + eps_tag(e);
      s.scene_file = scenes / (s.scene_stem + ".toml");
      s.sets = common;
      s.sets.push_back("particles.mass_scale=" + fmt_g(c, 6) + " kg");
      s.seeds = seed_range(2);
      plan.push_back(std::move(s));
    }
  for (double r : rests)
    for (double e : {0.0, -10.0}) {
      Spec s;
      s.group = "restitution";
      s.family = "mono";
      s.stiffness = "soft";
      s.eps_uJ = e;
      s.restitution = r;
      s.scene_stem = "paper-mono-soft" + eps_suffix(e);
      s.name = "sens-restitution-e" + fmt_g(r, 4) + "-" + eps_tag(e);
      s.scene_file = scenes / (s.scene_stem + ".toml");
      s.sets = common;
      s.sets.push_back("contact.restitution=" + fmt_g(r, 6));
      s.seeds = seed_range(2);
      plan.push_back(std::move(s));
    }
  return plan;
}

// The shipped scenes: $DEMPACK_SCENES, else scenes/ next to the scripts folder that
// `dempack plot` finds (the source tree), else ./scenes.
fs::path find_scenes_dir() {
  if (const char* env = std::getenv("DEMPACK_SCENES"); env && *env) return fs::path(env);
  std::error_code ec;
  for (const char* name : {"dempack_study_plots.py", "dempack_plot.py", "dempack_snapshot.py"}) {
    const std::string script = find_script(name);
    if (script.empty()) continue;
    const fs::path d = fs::path(script).parent_path().parent_path() / "scenes";
    if (fs::is_regular_file(d / "paper-base.toml", ec)) return d;
  }
#ifdef DEMPACK_SOURCE_DIR
  if (fs::is_regular_file(fs::path(DEMPACK_SOURCE_DIR) / "scenes" / "paper-base.toml", ec))
    return fs::path(DEMPACK_SOURCE_DIR) / "scenes";
#endif
  return fs::current_path() / "scenes";
}

bool seed_complete(const fs::path& ens_dir, std::uint64_t seed) {
  std::error_code ec;
  return fs::is_regular_file(ens_dir / ("seed-" + std::to_string(seed)) / "summary.json", ec);
}

// ---- calibration and the estimate -----------------------------------------------

// Particle-steps per second of one thread on this scene (seed 0), after a few warm-up steps.
double calibrate(const SceneConfig& base) {
  SceneConfig sc = base;
  sc.seed = 0;
  EngineOptions eo;
  eo.threads = 1;
  Simulation sim(sc, eo);
  sim.run_steps(5);
  const auto t0 = Clock::now();
  sim.run_steps(kCalibrationSteps);
  const double el = std::chrono::duration<double>(Clock::now() - t0).count();
  return el > 0 ? static_cast<double>(sim.store().n) * kCalibrationSteps / el : kNaN;
}

// ---- per-seed analysis ----------------------------------------------------------

struct FrameResult {
  double time = kNaN;
  double sigma = kNaN, sigma_corr = kNaN, z = kNaN, height = kNaN;
  double counted = kNaN;  // inner-box particles
  analysis::Rdf rdf;
  std::vector<double> class_count, class_z, class_counted;  // polydisperse only
  std::vector<analysis::Rdf> spectral;                      // polydisperse only
};

struct SeedResult {
  std::uint64_t seed = 0;
  json summary;
  bool reached_15 = false;  // the run got to 15 ms (else it settled before, and the 15 ms
                            // values are its final, settled state)
  FrameResult f15, fin;
  double ek15 = kNaN, ek8 = kNaN, ek_peak = kNaN, t_peak = kNaN;
  double settle_time = kNaN;
  bool settled = false;
  double cap_s = kNaN, sim_time = kNaN;
  std::vector<double> fall_time, fall_bonds, fall_contacts;  // upper half of the box
  std::vector<double> obs_time, dek_dt;
};

analysis::RdfParams rdf_params(bool poly) {
  analysis::RdfParams p;
  if (poly) {
    p.dr = 1e-6;
    p.rings = 21;
  } else {
    p.dr = 0.1e-6;
    p.rings = 210;
  }
  return p;
}

FrameResult analyze_frame(const Frame& f, const TrajectoryInfo& info, double margin, bool poly) {
  FrameResult r;
  r.time = f.time;
  const analysis::Config c{f.x.size(), f.x.data(), f.y.data(), f.radius.data(), info.width, info.height};
  const auto pd = analysis::packing_density(c);
  r.sigma = pd.plain;
  r.sigma_corr = pd.overlap_corrected;
  r.height = pd.height;
  const auto co = analysis::coordination(c, margin);
  r.z = co.mean;
  r.counted = static_cast<double>(co.counted);
  const auto p = rdf_params(poly);
  r.rdf = analysis::radial_distribution(c, margin, p);
  if (poly) {
    r.class_count = to_double(analysis::class_histogram(c));
    const auto cz = analysis::coordination_by_class(c, margin);
    r.class_z = cz.mean;
    r.class_counted = to_double(cz.counted);
    for (std::size_t k = 0; k < r.class_z.size(); ++k)
      if (cz.counted[k] == 0) r.class_z[k] = kNaN;  // no inner-box particle of that class
    r.spectral = analysis::spectral_rdf(c, margin, p);
  }
  return r;
}

// Index of the sample at time t (within half a step), or -1.
long index_at(const std::vector<double>& times, double t, double dt) {
  for (std::size_t i = 0; i < times.size(); ++i)
    if (std::fabs(times[i] - t) <= 0.5 * dt + 1e-12) return static_cast<long>(i);
  return -1;
}

SeedResult analyze_seed(const fs::path& seed_dir, std::uint64_t seed, bool poly) {
  SeedResult s;
  s.seed = seed;
  const auto summary = read_json_file(seed_dir / "summary.json");
  if (!summary) throw std::runtime_error("unreadable summary.json");
  s.summary = *summary;
  const double dt = num_or_nan(s.summary, "dt_s");
  const double margin = num_or_nan(s.summary, "inner_margin_m");
  if (!(dt > 0) || !(margin >= 0)) throw std::runtime_error("summary.json lacks dt_s or inner_margin_m");
  s.sim_time = num_or_nan(s.summary, "simulated_time_s");
  s.settle_time = num_or_nan(s.summary, "settle_time_s");
  s.settled = s.summary.value("stop_reason", std::string()) == "settled";
  const std::string traj = (seed_dir / "trajectory.h5").string();
  const TrajectoryInfo info = read_trajectory_info(traj);
  if (info.n_frames == 0) throw std::runtime_error("trajectory.h5 holds no frame");

  // Frames: t = 15 ms (or the final one if the run ended earlier), and the final one.
  const long last = static_cast<long>(info.n_frames) - 1;
  long i15 = index_at(info.times, kPaperTime, dt);
  s.reached_15 = i15 >= 0;
  if (i15 < 0) i15 = last;
  const Frame ffin = read_frame(traj, last);
  s.fin = analyze_frame(ffin, info, margin, poly);
  s.f15 = i15 == last ? s.fin : analyze_frame(read_frame(traj, i15), info, margin, poly);

  // The fall: near-contact bonds (d < 1.05 (R_i + R_j)) and contacts per particle among
  // particles in the upper half of the box, which are still falling freely at t <= 3 ms.
  for (double t : kFallTimes) {
    const long k = index_at(info.times, t, dt);
    if (k < 0) continue;
    const Frame f = read_frame(traj, k);
    std::vector<double> inflated(f.radius);
    for (double& r : inflated) r *= kBondFactor;
    const std::size_t n = f.x.size();
    const analysis::Config c{n, f.x.data(), f.y.data(), f.radius.data(), info.width, info.height};
    const analysis::Config cb{n, f.x.data(), f.y.data(), inflated.data(), info.width, info.height};
    const auto contacts = analysis::contact_counts(c);
    const auto bonds = analysis::contact_counts(cb);
    double sum_c = 0, sum_b = 0;
    std::size_t m = 0;
    for (std::size_t i = 0; i < n; ++i)
      if (f.y[i] > 0.5 * info.height) {
        sum_c += contacts[i];
        sum_b += bonds[i];
        ++m;
      }
    s.fall_time.push_back(f.time);
    s.fall_contacts.push_back(m ? sum_c / static_cast<double>(m) : kNaN);
    s.fall_bonds.push_back(m ? sum_b / static_cast<double>(m) : kNaN);
  }

  // Kinetic energy: peak, value at 15 ms and 8 ms (the last sample if the run ended
  // earlier: it had settled), and dE_k/dt.
  std::vector<double> t, ek;
  if (read_observable(traj, "kinetic_energy", t, ek) && !t.empty() && t.size() == ek.size()) {
    std::size_t ip = 0;
    for (std::size_t i = 1; i < ek.size(); ++i)
      if (ek[i] > ek[ip]) ip = i;
    s.ek_peak = ek[ip];
    s.t_peak = t[ip];
    const long a = index_at(t, kPaperTime, dt);
    s.ek15 = a >= 0 ? ek[static_cast<std::size_t>(a)] : (t.back() < kPaperTime ? ek.back() : kNaN);
    const long b = index_at(t, kClaimTime, dt);
    s.ek8 = b >= 0 ? ek[static_cast<std::size_t>(b)] : (t.back() < kClaimTime ? ek.back() : kNaN);
    s.obs_time = t;
    s.dek_dt = analysis::time_derivative(t, ek);
  }
  return s;
}

// ---- per-ensemble results -------------------------------------------------------

struct RdfPeak {
  double expected = 0, found = kNaN, g = kNaN;
  bool present = false;
};

struct EnsembleResult {
  const Spec* spec = nullptr;
  fs::path dir;
  int run_exit = 0;                 // run_ensemble's exit code (-1: not run)
  std::string run_error;
  std::vector<SeedResult> seeds;
  std::vector<std::string> problems;  // seeds that could not be analysed
  json ensemble_json;               // DIR/<name>/ensemble.json (empty if none)
  std::vector<std::uint64_t> failed_seeds;
  std::vector<std::string> failure_notes;  // one line per failed seed, for the report
  ojson out;                        // study_analysis.json
  std::vector<RdfPeak> peaks15, peaks_fin;  // monosized
  double cap_s = kNaN;

  Stat over(const std::function<double(const SeedResult&)>& f) const {
    std::vector<double> v;
    for (const auto& s : seeds) v.push_back(f(s));
    return stat_of(v);
  }
  Stat finals(const char* key) const {
    if (ensemble_json.is_object() && ensemble_json.contains("finals") && ensemble_json["finals"].contains(key))
      return stat_from_json(ensemble_json["finals"][key]);
    return {};
  }
  std::size_t n() const { return seeds.size(); }
  std::size_t settled_count() const {
    std::size_t k = 0;
    for (const auto& s : seeds) k += s.settled ? 1 : 0;
    return k;
  }
};


// The line of a run's log that says why it stopped ("dempack: simulation stopped: ..."),
// else its last non-empty line.
std::string stop_line(const std::string& log_tail) {
  std::istringstream in(log_tail);
  std::string line, last, stop;
  while (std::getline(in, line)) {
    if (line.find_first_not_of(" \t") == std::string::npos) continue;
    last = line;
    if (stop.empty() && line.find("dempack:") != std::string::npos) stop = line;
  }
  const std::string& pick = stop.empty() ? last : stop;
  const auto b = pick.find_first_not_of(" \t");
  return b == std::string::npos ? std::string() : pick.substr(b);
}

void collect_failures(EnsembleResult& E) {
  E.failed_seeds.clear();
  E.failure_notes.clear();
  for (const auto& f : read_seed_failures(E.dir, E.spec ? E.spec->seeds : std::vector<std::uint64_t>{})) {
    E.failed_seeds.push_back(f.seed);
    E.failure_notes.push_back(f.note);
  }
}

// Local maxima of g near 2R, 2 sqrt(3) R and 4R: the largest g within +-0.1 (2R) of the
// expected distance, at an interior ring of that window, above 1 and above both window ends.
std::vector<RdfPeak> find_peaks(const std::vector<double>& r, const std::vector<double>& g, double R) {
  std::vector<RdfPeak> out;
  for (double e : {2 * R, 2 * std::sqrt(3.0) * R, 4 * R}) {
    RdfPeak p;
    p.expected = e;
    const double w = 0.1 * 2 * R;
    long lo = -1, hi = -1, best = -1;
    for (std::size_t k = 0; k < r.size() && k < g.size(); ++k) {
      if (r[k] < e - w || r[k] > e + w) continue;
      if (lo < 0) lo = static_cast<long>(k);
      hi = static_cast<long>(k);
      if (std::isfinite(g[k]) && (best < 0 || g[k] > g[static_cast<std::size_t>(best)])) best = static_cast<long>(k);
    }
    if (best >= 0) {
      p.found = r[static_cast<std::size_t>(best)];
      p.g = g[static_cast<std::size_t>(best)];
      p.present = best > lo && best < hi && p.g > 1.0 && p.g > g[static_cast<std::size_t>(lo)] &&
                  p.g > g[static_cast<std::size_t>(hi)];
    }
    out.push_back(p);
  }
  return out;
}

ojson jpeaks(const std::vector<RdfPeak>& ps) {
  ojson a = ojson::array();
  for (const auto& p : ps)
    a.push_back({{"expected_m", p.expected}, {"found_m", jnum(p.found)}, {"g", jnum(p.g)}, {"present", p.present}});
  return a;
}

struct RdfAgg {
  std::vector<double> r;
  VecStat g, gp, count;
};
RdfAgg aggregate_rdfs(const std::vector<const analysis::Rdf*>& rdfs) {
  RdfAgg a;
  std::vector<std::vector<double>> g, gp, cnt;
  for (const auto* x : rdfs) {
    if (a.r.empty()) a.r = x->r;
    if (x->references == 0) continue;  // no reference particle: no information
    g.push_back(x->g);
    gp.push_back(x->g_paper);
    cnt.push_back(to_double(x->count));
  }
  a.g = vec_stat(g);
  a.gp = vec_stat(gp);
  a.count = vec_stat(cnt);
  if (a.g.mean.empty()) {
    a.g.mean.assign(a.r.size(), kNaN);
    a.g.sem.assign(a.r.size(), kNaN);
    a.gp = a.g;
  }
  return a;
}

void write_rdf(h5::H5Out& h5, const std::string& base, const RdfAgg& a) {
  h5.doubles(base + "/r", a.r, "m");
  h5.doubles(base + "/g_mean", a.g.mean, nullptr);
  h5.doubles(base + "/g_sem", a.g.sem, nullptr);
  h5.doubles(base + "/g_paper_mean", a.gp.mean, nullptr);
  h5.doubles(base + "/g_paper_sem", a.gp.sem, nullptr);
  h5.doubles(base + "/count_mean", a.count.mean, nullptr);
}

// Aggregates the seeds of one ensemble; writes DIR/<name>/study_analysis.{h5,json}.
void aggregate_results(EnsembleResult& E) {
  const Spec& sp = *E.spec;
  const bool poly = sp.poly();
  ojson j;
  j["name"] = sp.name;
  j["group"] = sp.group;
  j["family"] = sp.family;
  j["stiffness"] = sp.stiffness;
  j["epsilon_min_uJ"] = sp.eps_uJ;
  j["mass_scale_kg"] = sp.mass_scale;
  j["restitution"] = jnum(sp.restitution);
  j["scene"] = sp.scene_stem;
  j["sets"] = sp.sets;
  j["n_particles"] = sp.sc.count;
  j["radius_min_m"] = sp.sc.radius_min;
  j["radius_max_m"] = sp.sc.radius_max;
  j["box_m"] = {sp.sc.width, sp.sc.height};
  j["time_cap_s"] = E.cap_s;
  ojson seeds = ojson::array();
  for (const auto& s : E.seeds) seeds.push_back(s.seed);
  j["seeds"] = seeds;
  j["n_seeds"] = E.seeds.size();
  j["failed_seeds"] = E.failed_seeds;
  j["analysis_problems"] = E.problems;
  std::size_t reached = 0;
  for (const auto& s : E.seeds) reached += s.reached_15 ? 1 : 0;
  j["seeds_reaching_15ms"] = reached;

  auto frame_json = [&](bool at15) {
    auto F = [at15](const SeedResult& s) -> const FrameResult& { return at15 ? s.f15 : s.fin; };
    ojson f;
    f["time_s"] = jstat(E.over([&](const SeedResult& s) { return F(s).time; }));
    f["sigma"] = jstat(E.over([&](const SeedResult& s) { return F(s).sigma; }));
    f["sigma_overlap_corrected"] = jstat(E.over([&](const SeedResult& s) { return F(s).sigma_corr; }));
    f["z"] = jstat(E.over([&](const SeedResult& s) { return F(s).z; }));
    f["top_height_m"] = jstat(E.over([&](const SeedResult& s) { return F(s).height; }));
    f["inner_box_particles"] = jstat(E.over([&](const SeedResult& s) { return F(s).counted; }));
    return f;
  };
  ojson frames;
  frames["t15"] = frame_json(true);
  frames["final"] = frame_json(false);
  j["frames"] = frames;
  // The finals of ensemble.json (from each summary.json), which the report's settled row uses.
  ojson fin;
  for (const char* k : {"packing_density", "packing_density_overlap_corrected", "coordination_number",
                        "simulated_time_s", "settle_time_s", "wall_time_s", "peak_relative_overlap"})
    fin[k] = jstat(E.finals(k));
  j["ensemble_finals"] = fin;

  ojson settle;
  settle["settled_seeds"] = E.settled_count();
  settle["capped_seeds"] = E.seeds.size() - E.settled_count();
  settle["time_s"] = jstat(E.over([](const SeedResult& s) { return s.settled ? s.settle_time : kNaN; }));
  settle["settled_by_8ms"] = static_cast<long>(std::count_if(E.seeds.begin(), E.seeds.end(), [](const SeedResult& s) {
    return s.settled && s.settle_time <= kClaimTime + 1e-12;
  }));
  j["settle"] = settle;
  ojson ek;
  ek["peak_J"] = jstat(E.over([](const SeedResult& s) { return s.ek_peak; }));
  ek["peak_time_s"] = jstat(E.over([](const SeedResult& s) { return s.t_peak; }));
  ek["at_15ms_over_peak"] = jstat(E.over([](const SeedResult& s) { return s.ek15 / s.ek_peak; }));
  ek["at_8ms_over_peak"] = jstat(E.over([](const SeedResult& s) { return s.ek8 / s.ek_peak; }));
  j["kinetic_energy"] = ek;

  // The fall (per frame time 0, 1, 2, 3 ms).
  ojson fall = ojson::array();
  for (std::size_t k = 0; k < std::size(kFallTimes); ++k) {
    const double t = kFallTimes[k];
    auto at = [&](const SeedResult& s, const std::vector<double>& v) {
      for (std::size_t i = 0; i < s.fall_time.size(); ++i)
        if (std::fabs(s.fall_time[i] - t) < 1e-7) return v[i];
      return kNaN;
    };
    fall.push_back({{"time_s", t},
                    {"bonds_per_particle", jstat(E.over([&](const SeedResult& s) { return at(s, s.fall_bonds); }))},
                    {"contacts_per_particle",
                     jstat(E.over([&](const SeedResult& s) { return at(s, s.fall_contacts); }))}});
  }
  j["fall_upper_half"] = fall;

  // RDFs, spectra.
  std::map<std::string, RdfAgg> rdf;
  for (bool at15 : {true, false}) {
    std::vector<const analysis::Rdf*> v;
    for (const auto& s : E.seeds) v.push_back(at15 ? &s.f15.rdf : &s.fin.rdf);
    rdf[at15 ? "t15" : "final"] = aggregate_rdfs(v);
  }
  if (!poly && !E.seeds.empty()) {
    const double R = sp.sc.radius_min;
    E.peaks15 = find_peaks(rdf["t15"].r, rdf["t15"].g.mean, R);
    E.peaks_fin = find_peaks(rdf["final"].r, rdf["final"].g.mean, R);
    j["rdf_peaks"] = {{"t15", jpeaks(E.peaks15)}, {"final", jpeaks(E.peaks_fin)}};
  }
  const analysis::RadiusClasses classes;
  std::map<std::string, std::pair<VecStat, VecStat>> class_stats;  // count, z
  std::map<std::string, VecStat> class_frac;
  std::map<std::string, std::vector<RdfAgg>> spectral;
  if (poly) {
    for (bool at15 : {true, false}) {
      const std::string key = at15 ? "t15" : "final";
      std::vector<std::vector<double>> cnt, z, frac;
      for (const auto& s : E.seeds) {
        const FrameResult& f = at15 ? s.f15 : s.fin;
        cnt.push_back(f.class_count);
        z.push_back(f.class_z);
        double tot = 0;
        for (double x : f.class_count) tot += x;
        std::vector<double> fr;
        for (double x : f.class_count) fr.push_back(tot > 0 ? x / tot : kNaN);
        frac.push_back(fr);
      }
      class_stats[key] = {vec_stat(cnt), vec_stat(z)};
      class_frac[key] = vec_stat(frac);
      std::vector<RdfAgg> sp_aggs;
      for (std::size_t k = 0; k < classes.count; ++k) {
        std::vector<const analysis::Rdf*> v;
        for (const auto& s : E.seeds) {
          const FrameResult& f = at15 ? s.f15 : s.fin;
          if (k < f.spectral.size()) v.push_back(&f.spectral[k]);
        }
        sp_aggs.push_back(aggregate_rdfs(v));
      }
      spectral[key] = std::move(sp_aggs);
    }
    ojson cj;
    for (const auto& [key, st] : class_stats) {
      ojson arr = ojson::array();
      for (std::size_t k = 0; k < classes.count; ++k) {
        const double lo = classes.r0 + static_cast<double>(k) * classes.width;
        auto at = [k](const VecStat&, const std::vector<double>& w) { return k < w.size() ? w[k] : kNaN; };
        arr.push_back({{"lo_m", lo},
                       {"hi_m", lo + classes.width},
                       {"count", {{"mean", jnum(at(st.first, st.first.mean))}, {"sem", jnum(at(st.first, st.first.sem))}}},
                       {"fraction",
                        {{"mean", jnum(at(class_frac[key], class_frac[key].mean))},
                         {"sem", jnum(at(class_frac[key], class_frac[key].sem))}}},
                       {"z", {{"mean", jnum(at(st.second, st.second.mean))}, {"sem", jnum(at(st.second, st.second.sem))}}}});
      }
      cj[key] = arr;
    }
    j["classes"] = cj;
  }

  // dE_k/dt on the union of sample times (late rows average the seeds still running).
  std::map<long long, std::pair<double, std::vector<double>>> grid;
  const double dt = E.seeds.empty() ? 1e-6 : std::max(1e-15, num_or_nan(E.seeds.front().summary, "dt_s"));
  for (const auto& s : E.seeds)
    for (std::size_t i = 0; i < s.obs_time.size() && i < s.dek_dt.size(); ++i) {
      auto& slot = grid[std::llround(s.obs_time[i] / dt)];
      if (slot.second.empty()) slot.first = s.obs_time[i];
      slot.second.push_back(s.dek_dt[i]);
    }
  std::vector<double> gt, gm, gs, gn;
  for (const auto& [k, v] : grid) {
    const Stat st = stat_of(v.second);
    gt.push_back(v.first);
    gm.push_back(st.mean);
    gs.push_back(st.sem);
    gn.push_back(static_cast<double>(st.n));
  }

  // ---- study_analysis.h5
  const fs::path h5path = E.dir / "study_analysis.h5";
  const fs::path tmp = h5path.string() + ".tmp-" + std::to_string(::getpid());
  {
    h5::H5Quiet quiet;
    h5::H5Out h5(tmp.string());
    h5.string_attribute("/", "ensemble", sp.name);
    h5.string_attribute("/", "scene", sp.scene_stem);
    h5.string_attribute("/", "version", DEMPACK_VERSION);
    std::vector<std::int64_t> sd;
    for (const auto& s : E.seeds) sd.push_back(static_cast<std::int64_t>(s.seed));
    h5.int64s("seeds", sd);
    for (bool at15 : {true, false}) {
      const std::string key = at15 ? "t15" : "final";
      const std::string b = "frames/" + key;
      std::vector<double> tt, sg, sc, zz;
      for (const auto& s : E.seeds) {
        const FrameResult& f = at15 ? s.f15 : s.fin;
        tt.push_back(f.time);
        sg.push_back(f.sigma);
        sc.push_back(f.sigma_corr);
        zz.push_back(f.z);
      }
      h5.doubles(b + "/time", tt, "s");
      h5.doubles(b + "/sigma", sg, nullptr);
      h5.doubles(b + "/sigma_overlap_corrected", sc, nullptr);
      h5.doubles(b + "/z", zz, nullptr);
      write_rdf(h5, b + "/rdf", rdf[key]);
      if (poly) {
        std::vector<double> lo, hi;
        for (std::size_t k = 0; k < classes.count; ++k) {
          lo.push_back(classes.r0 + static_cast<double>(k) * classes.width);
          hi.push_back(lo.back() + classes.width);
        }
        h5.doubles(b + "/classes/lo", lo, "m");
        h5.doubles(b + "/classes/hi", hi, "m");
        h5.doubles(b + "/classes/count_mean", class_stats[key].first.mean, nullptr);
        h5.doubles(b + "/classes/count_sem", class_stats[key].first.sem, nullptr);
        h5.doubles(b + "/classes/fraction_mean", class_frac[key].mean, nullptr);
        h5.doubles(b + "/classes/fraction_sem", class_frac[key].sem, nullptr);
        h5.doubles(b + "/classes/z_mean", class_stats[key].second.mean, nullptr);
        h5.doubles(b + "/classes/z_sem", class_stats[key].second.sem, nullptr);
        for (std::size_t k = 0; k < spectral[key].size(); ++k)
          write_rdf(h5, b + "/spectral/class_" + std::to_string(k), spectral[key][k]);
      }
    }
    h5.doubles("series/dEk_dt/time", gt, "s");
    h5.doubles("series/dEk_dt/mean", gm, "W");
    h5.doubles("series/dEk_dt/sem", gs, "W");
    h5.doubles("series/dEk_dt/n", gn, nullptr);
    std::vector<double> ft(std::begin(kFallTimes), std::end(kFallTimes)), bm, bs, cm, cs;
    for (const auto& f : fall) {
      bm.push_back(f["bonds_per_particle"]["mean"].is_number() ? f["bonds_per_particle"]["mean"].get<double>() : kNaN);
      bs.push_back(f["bonds_per_particle"]["sem"].is_number() ? f["bonds_per_particle"]["sem"].get<double>() : kNaN);
      cm.push_back(f["contacts_per_particle"]["mean"].is_number() ? f["contacts_per_particle"]["mean"].get<double>() : kNaN);
      cs.push_back(f["contacts_per_particle"]["sem"].is_number() ? f["contacts_per_particle"]["sem"].get<double>() : kNaN);
    }
    h5.doubles("fall/time", ft, "s");
    h5.doubles("fall/bonds_mean", bm, nullptr);
    h5.doubles("fall/bonds_sem", bs, nullptr);
    h5.doubles("fall/contacts_mean", cm, nullptr);
    h5.doubles("fall/contacts_sem", cs, nullptr);
    h5.close();
  }
  std::error_code ec;
  fs::rename(tmp, h5path, ec);
  if (ec) throw std::runtime_error("cannot rename " + tmp.string());
  write_text_atomically(E.dir / "study_analysis.json", j.dump(2) + "\n");
  E.out = std::move(j);
}

// ---- comparisons for the report -------------------------------------------------

struct Cmp {
  std::string label;
  double diff = kNaN, se = kNaN, rel = kNaN;  // rel: diff / |reference mean|
  int sign = 0;                               // +1/-1 significant, 0 not
  bool has_error = false;
};

Cmp compare(const std::string& label, const Stat& a, const Stat& b) {
  Cmp c;
  c.label = label;
  c.diff = a.mean - b.mean;
  c.se = std::sqrt(a.sem * a.sem + b.sem * b.sem);
  c.rel = b.mean != 0 ? c.diff / std::fabs(b.mean) : kNaN;
  c.has_error = std::isfinite(c.se) && c.se > 0 && a.n > 1 && b.n > 1;
  if (std::isfinite(c.diff) && c.has_error && std::fabs(c.diff) > kSignificance * c.se) c.sign = c.diff > 0 ? 1 : -1;
  return c;
}

std::string cmp_text(const Cmp& c, int decimals, bool percent = true) {
  if (!std::isfinite(c.diff)) return c.label + ": no data";
  std::string s = c.label + ": " + fmt_signed(c.diff, decimals) + " ± " + fmt(c.se, decimals);
  if (percent && std::isfinite(c.rel)) s += " (" + fmt_signed(100 * c.rel, 1) + " %)";
  if (!c.has_error) s += ", no error estimate (fewer than 2 seeds)";
  else s += ", " + fmt(std::fabs(c.diff) / c.se, 1) + " s.e.";
  return s;
}

// One verdict for a set of comparisons whose expected sign is `expected`.
std::string verdict(const std::vector<Cmp>& cs, int expected) {
  int good = 0, bad = 0, none = 0, nodata = 0;
  for (const auto& c : cs) {
    if (!std::isfinite(c.diff)) ++nodata;
    else if (c.sign == expected) ++good;
    else if (c.sign == -expected) ++bad;
    else ++none;
  }
  const int n = good + bad + none;
  std::ostringstream o;
  if (n == 0) return "**not tested** (no data)";
  if (good == n) o << "**holds** (all " << n << " comparisons in the claimed direction beyond 2 s.e.)";
  else if (bad == n) o << "**does not hold: the opposite is seen** in all " << n << " comparisons (beyond 2 s.e.)";
  else if (none == n) o << "**not resolved**: none of the " << n << " differences exceeds 2 s.e.";
  else if (good > 0 && bad == 0)
    o << "**partly holds**: " << good << " of " << n << " comparisons in the claimed direction beyond 2 s.e., "
      << none << " within 2 s.e.";
  else if (bad > 0 && good == 0)
    o << "**does not hold**: " << bad << " of " << n << " comparisons go the opposite way beyond 2 s.e., " << none
      << " within 2 s.e.";
  else
    o << "**mixed**: " << good << " in the claimed direction, " << bad << " opposite, " << none << " within 2 s.e. (of "
      << n << ")";
  return o.str();
}

// Short verdict word for tables.
std::string verdict_word(const std::vector<Cmp>& cs, int expected) {
  int good = 0, bad = 0, none = 0;
  for (const auto& c : cs) {
    if (!std::isfinite(c.diff)) continue;
    if (c.sign == expected) ++good;
    else if (c.sign == -expected) ++bad;
    else ++none;
  }
  const int n = good + bad + none;
  if (n == 0) return "n/a";
  if (good == n) return "holds";
  if (bad == n) return "opposite";
  if (none == n) return "not resolved";
  if (bad == 0) return "partly";
  if (good == 0) return "no";
  return "mixed";
}

std::string pm(const Stat& s, int decimals) {
  if (!std::isfinite(s.mean)) return "n/a";
  return fmt(s.mean, decimals) + " ± " + fmt(s.sem, decimals);
}

std::string pm_ms(const Stat& s) {
  if (!std::isfinite(s.mean)) return "n/a";
  return fmt(s.mean * 1e3, 2) + " ± " + fmt(s.sem * 1e3, 2) + " ms";
}

// ---- the study ------------------------------------------------------------------

struct Study {
  StudyOptions opt;
  fs::path dir;
  fs::path scenes;
  std::vector<Spec> plan;
  std::vector<EnsembleResult> results;
  int cores = 1;
  int jobs = 1;
  std::map<std::string, double> rates;  // cost class -> particle-steps/s (1 thread)
  double est_wall_s = 0, est_core_s = 0;
  double wall_s = 0;  // this invocation
  bool figures_ok = true;
  std::string figures_note;
  std::vector<std::string> analysis_errors;

  const EnsembleResult* find(const std::string& group, const std::string& family, const std::string& stiffness,
                             double eps, double c = kNaN, double e = kNaN) const {
    for (const auto& r : results) {
      const Spec& s = *r.spec;
      if (s.group != group || s.family != family || s.stiffness != stiffness || s.eps_uJ != eps) continue;
      if (std::isfinite(c) && s.mass_scale != c) continue;
      if (std::isfinite(e) && s.restitution != e) continue;
      return &r;
    }
    return nullptr;
  }
};

void print_plan(const Study& st) {
  std::size_t runs = 0, done = 0;
  for (const auto& s : st.plan) {
    runs += s.seeds.size();
    done += s.complete_before;
  }
  std::cerr << "dempack study " << st.opt.name << (st.opt.quick ? " --quick" : "") << ": " << st.plan.size()
            << " ensembles, " << runs << " runs (" << done << " already complete, " << runs - done << " to run)\n"
            << "  folder: " << st.dir.string() << "\n  scenes: " << st.scenes.string() << "\n"
            << "  jobs: " << st.jobs << " concurrent runs on " << st.cores << " core(s)\n\n";
  char line[256];
  std::snprintf(line, sizeof line, "  %-34s %6s %6s %5s %8s %10s %12s\n", "ensemble", "N", "seeds", "done", "cap",
                "steps/run", "est. wall");
  std::cerr << line;
  for (const auto& s : st.plan) {
    std::snprintf(line, sizeof line, "  %-34s %6d %6zu %5zu %5.0f ms %10.0f %12s\n", s.name.c_str(), s.sc.count,
                  s.seeds.size(), s.complete_before, s.sc.settle_max_time * 1e3, s.steps_per_run,
                  s.remaining() == 0 ? "done" : format_duration(s.est_wall_s).c_str());
    std::cerr << line;
    std::string extra;
    for (std::size_t i = 0; i < s.sets.size(); ++i)
      if (s.sets[i].rfind("run.", 0) != 0) extra += (extra.empty() ? "" : ", ") + s.sets[i];
    if (!extra.empty() && s.group != "main") std::cerr << "      (" << extra << ")\n";
  }
  std::cerr << "\n  every run: " << "run.stop=settled, run.settle_fraction=0.01, run.settle_max_time="
            << (st.opt.quick ? "20 ms" : "200 ms") << "; the paper's 15 ms values are read at t = 15 ms\n";
  if (!st.rates.empty()) {
    std::cerr << "  calibration (" << kCalibrationSteps << " steps, 1 thread, in-process):";
    for (const auto& [k, v] : st.rates) std::cerr << "  " << k << " " << fmt_g(v / 1e6, 3) << " M particle-steps/s;";
    std::cerr << '\n';
  }
  std::cerr << "  estimate: " << fmt_g(st.est_core_s / 3600.0, 3) << " core-hours, wall time about "
            << format_duration(st.est_wall_s) << " (particle-steps of the runs left: hard beds to the cap, soft to "
            << kSoftEstimate * 1e3 << " ms; calibration rate x " << kDynamicFactor << " (x " << kDynamicFactorAttraction
            << " with attraction) for the impact phase; x the parallelism)\n\n";
}

bool ask_to_proceed() {
  std::cerr << "The study is estimated to take more than " << kAskAbove / 60 << " minutes. Start it? [y/N] " << std::flush;
  std::string answer;
  if (!std::getline(std::cin, answer)) return false;
  return !answer.empty() && (answer[0] == 'y' || answer[0] == 'Y');
}

// ---- report ---------------------------------------------------------------------

std::string settle_cell(const EnsembleResult& E) {
  if (E.n() == 0) return "n/a";
  const std::size_t k = E.settled_count();
  const std::string cap = fmt(E.cap_s * 1e3, 0) + " ms";
  if (k == 0) return "> " + cap + " (cap; " + std::to_string(E.n()) + "/" + std::to_string(E.n()) + " seeds)";
  const Stat st = E.over([](const SeedResult& s) { return s.settled ? s.settle_time : kNaN; });
  std::string out = pm_ms(st);
  if (k < E.n()) out += "; " + std::to_string(E.n() - k) + " of " + std::to_string(E.n()) + " seeds > " + cap + " (cap)";
  return out;
}

std::string figure_section(const Study& st, std::vector<std::string>& embedded) {
  std::ostringstream o;
  const fs::path fj = st.dir / "figures" / "figures.json";
  const auto list = read_json_file(fj);
  if (!list || !list->is_array()) {
    o << "No figures were produced: " << (st.figures_note.empty() ? "figures/figures.json is missing" : st.figures_note)
      << ".\n\n";
    return o.str();
  }
  std::vector<std::string> skipped;
  for (const auto& f : *list) {
    const std::string file = f.value("file", std::string());
    const std::string title = f.value("title", file);
    const std::string caption = f.value("caption", std::string());
    std::error_code ec;
    const fs::path p = st.dir / "figures" / file;
    if (!file.empty() && f.value("status", std::string()) == "written" && fs::is_regular_file(p, ec) &&
        fs::file_size(p, ec) > 0) {
      o << "### " << title << "\n\n![" << title << "](figures/" << file << ")\n\n";
      if (!caption.empty()) o << caption << "\n\n";
      embedded.push_back("figures/" + file);
    } else {
      skipped.push_back(title + ": " + f.value("note", std::string("not written")));
    }
  }
  if (!skipped.empty()) {
    o << "Figures not produced:\n\n";
    for (const auto& s : skipped) o << "- " << s << "\n";
    o << "\n";
  }
  return o.str();
}

std::string peaks_text(const std::vector<RdfPeak>& ps) {
  std::ostringstream o;
  const char* names[] = {"2R", "2√3R", "4R"};
  for (std::size_t i = 0; i < ps.size(); ++i) {
    if (i) o << "; ";
    o << names[i] << " = " << fmt(ps[i].expected * 1e6, 2) << " um: ";
    if (ps[i].present) o << "peak at " << fmt(ps[i].found * 1e6, 2) << " um (g = " << fmt(ps[i].g, 2) << ")";
    else if (std::isfinite(ps[i].found)) o << "no peak (max g = " << fmt(ps[i].g, 2) << " at " << fmt(ps[i].found * 1e6, 2) << " um)";
    else o << "outside the RDF's reach";
  }
  return o.str();
}

bool all_peaks(const std::vector<RdfPeak>& ps) {
  if (ps.empty()) return false;
  for (const auto& p : ps)
    if (!p.present) return false;
  return true;
}

Stat frame_stat(const EnsembleResult& E, bool at15, int what) {  // what: 0 sigma, 1 sigma_corr, 2 z
  if (!at15) {  // the settled row: ensemble.json's finals (from each summary.json)
    const char* keys[] = {"packing_density", "packing_density_overlap_corrected", "coordination_number"};
    const Stat s = E.finals(keys[what]);
    if (std::isfinite(s.mean)) return s;
  }
  return E.over([&](const SeedResult& s) {
    const FrameResult& f = at15 ? s.f15 : s.fin;
    return what == 0 ? f.sigma : what == 1 ? f.sigma_corr : f.z;
  });
}

Stat bonds_at(const EnsembleResult& E, double t, bool contacts = false) {
  return E.over([&](const SeedResult& s) {
    for (std::size_t i = 0; i < s.fall_time.size(); ++i)
      if (std::fabs(s.fall_time[i] - t) < 1e-7) return contacts ? s.fall_contacts[i] : s.fall_bonds[i];
    return kNaN;
  });
}

std::string sens_label(const Spec& s) {
  if (s.group == "mass") return "c = " + fmt_g(s.mass_scale, 4) + " kg";
  if (s.group == "restitution") return "e = " + fmt_g(s.restitution, 3);
  return "Table 1 (c = " + fmt_g(s.mass_scale, 4) + " kg, gamma_n = " + fmt_g(s.sc.gamma_n, 3) + " kg/s)";
}

void write_report(const Study& st, std::vector<std::string>& embedded) {
  std::ostringstream o;
  const bool quick = st.opt.quick;
  const Spec* base = nullptr;
  for (const auto& s : st.plan)
    if (s.group == "main") {
      base = &s;
      break;
    }
  o << "# dempack study: " << st.opt.name << (quick ? " (quick)" : "") << "\n\n";
  o << "Reproduction of the study of Ferraz & Marques, \"Dynamic Simulation of Random Packing of Polydispersive "
       "Fine Particles\", as specified in SPEC section 10. Generated by `dempack study "
    << st.opt.name << (quick ? " --quick" : "") << "` (dempack " << DEMPACK_VERSION << ").\n\n";
  if (quick)
    o << "> **Quick mode.** Small scenes (N = 300, box scaled by sqrt(300/5000) to keep the paper's fill), 2 seeds, "
         "a 20 ms time cap and a reduced sensitivity series. This checks the pipeline end to end; its numbers are "
         "not the study's results and say little about the paper's claims (a 122 um tall bed falls, rebounds and "
         "compacts differently from the paper's 500 um box, and two seeds give poor error estimates).\n\n";

  // ---- what was run
  o << "## What was run\n\n";
  if (base) {
    const SceneConfig& sc = base->sc;
    const double c = sc.areal_density * 3.14159265358979323846 * 1e-12;
    o << "Parameters (Table 1 of the paper, read as in SPEC 7):\n\n"
      << "- N = " << sc.count << " disks in a " << fmt_g(sc.width * 1e6, 5) << " um x " << fmt_g(sc.height * 1e6, 5)
      << " um box closed on all sides; monosized R = 2 um (and 1 um for the RDF figure) or polydisperse R uniform in "
         "[1, 7] um before the placement bias;\n"
      << "- mass scale **c = " << fmt_g(c, 4) << " kg**: m = c (R / 1 um)^2, i.e. rho_A = " << fmt_g(sc.areal_density, 4)
      << " kg/m^2 (SPEC 7: the printed density 100/pi kg/m^2 cannot run at dt = 1 us, and c = 100 tunnels through "
         "the floor);\n"
      << "- k_n = 1e11 N/m (soft) or 1e12 N/m (hard), k_t = " << fmt_g(sc.kt, 3) << " N/m, gamma_n = "
      << fmt_g(sc.gamma_n, 3) << " kg/s (restitution about 0.99997), gamma_t = " << fmt_g(sc.gamma_t, 3)
      << " kg/s, gamma_b = " << fmt_g(sc.gamma_b, 3) << " kg/s, mu_s = " << fmt_g(sc.mu_s, 3) << ", mu_d = "
      << fmt_g(sc.mu_d, 3) << ", g = " << fmt_g(sc.gravity, 3) << " m/s^2, dt = " << fmt_g(sc.dt * 1e6, 3) << " us;\n"
      << "- epsilon_min in {" << (quick ? "0, -10" : "0, -5, -10") << "} uJ, attraction cut at 3 (R_i + R_j);\n"
      << "- one run per seed serves both stopping rules: it runs until E_k < " << fmt_g(sc.settle_fraction, 3)
      << " of its peak (time cap " << fmt_g(sc.settle_max_time * 1e3, 4)
      << " ms). The **15 ms** values are the trajectory frame and observables at t = 15 ms (the paper's duration); "
         "the **settled** values are the final state. Frames every "
      << fmt_g(sc.trajectory_interval * 1e3, 3) << " ms, observables every " << fmt_g(sc.observables_interval * 1e3, 3)
      << " ms.\n\n";
  }
  o << "Ensembles (folders under this study folder; `--set` overrides on top of the scene file):\n\n";
  o << "| ensemble | scene file | extra overrides | seeds | complete | failed |\n|---|---|---|---|---|---|\n";
  double run_wall = 0;
  for (const auto& E : st.results) {
    const Spec& s = *E.spec;
    std::string extra;
    for (const auto& x : s.sets)
      if (x.rfind("run.", 0) != 0) extra += (extra.empty() ? "" : ", ") + std::string("`") + x + "`";
    o << "| " << s.name << " | scenes/" << s.scene_stem << ".toml | " << (extra.empty() ? "-" : extra) << " | "
      << s.seeds.size() << " | " << E.n() << " | " << E.failed_seeds.size() << " |\n";
    for (const auto& sd : E.seeds) run_wall += num_or_nan(sd.summary, "wall_time_s");
  }
  o << "\nAll runs: `run.stop=settled`, `run.settle_fraction=0.01`, `run.settle_max_time="
    << (quick ? "20 ms" : "200 ms") << "`.\n\n";
  o << "Wall time: this invocation " << format_duration(st.wall_s) << " on " << st.cores << " core(s) with " << st.jobs
    << " concurrent run(s); the runs themselves (sum of every seed's wall time, including runs made by earlier, "
       "resumed invocations) "
    << format_duration(run_wall) << ". The estimate before starting was " << format_duration(st.est_wall_s)
    << " for the runs still to do.\n\n";

  // ---- final values
  o << "## Final values\n\n"
    << "Mean ± standard error over the seeds. sigma = particle area / (W h) with h the highest occupied point; "
       "\"corrected\" subtracts the contact lens areas; z = contacts per particle in the inner box (margin from each "
       "run's summary). Rule **15 ms**: the state at t = 15 ms; **settled**: the final state (the values of "
       "ensemble.json). t: time of the state used.\n\n";
  o << "| scene | rule | seeds | sigma | sigma (overlap-corrected) | z | t (ms) |\n|---|---|---|---|---|---|---|\n";
  for (const auto& E : st.results) {
    if (E.spec->group != "main") continue;
    for (bool at15 : {true, false}) {
      const Stat tt = E.over([&](const SeedResult& s) { return at15 ? s.f15.time : s.fin.time; });
      o << "| " << E.spec->name << " | " << (at15 ? "15 ms" : "settled") << " | " << E.n() << " | "
        << pm(frame_stat(E, at15, 0), 4) << " | " << pm(frame_stat(E, at15, 1), 4) << " | " << pm(frame_stat(E, at15, 2), 3)
        << " | " << fmt(tt.mean * 1e3, 1) << (at15 ? "" : (E.settled_count() < E.n() ? " (cap)" : "")) << " |\n";
    }
  }
  std::vector<std::string> early;
  for (const auto& E : st.results) {
    std::size_t k = 0;
    for (const auto& s : E.seeds) k += s.reached_15 ? 0 : 1;
    if (k) early.push_back(E.spec->name + " (" + std::to_string(k) + "/" + std::to_string(E.n()) + ")");
  }
  if (!early.empty()) {
    o << "\nSome runs settled before 15 ms; their \"15 ms\" values (here and in the sensitivity tables) are the settled "
         "final state:";
    for (const auto& x : early) o << " " << x << (&x == &early.back() ? "." : ",");
    o << "\n";
  }
  o << "\n";

  // ---- settling
  o << "## Settling\n\n"
    << "Settling time: the first time E_k falls below 1% of its peak (checked every 0.1 ms), \"> cap\" when the run "
       "reached the time cap first. E_k(15 ms)/peak and E_k(8 ms)/peak: per seed, then averaged.\n\n";
  o << "| scene | settled seeds | settling time | E_k peak at | E_k(8 ms)/peak | E_k(15 ms)/peak |\n"
       "|---|---|---|---|---|---|\n";
  for (const auto& E : st.results) {
    if (E.spec->group != "main") continue;
    o << "| " << E.spec->name << " | " << E.settled_count() << "/" << E.n() << " | " << settle_cell(E) << " | "
      << pm_ms(E.over([](const SeedResult& s) { return s.t_peak; })) << " | "
      << pm(E.over([](const SeedResult& s) { return s.ek8 / s.ek_peak; }), 3) << " | "
      << pm(E.over([](const SeedResult& s) { return s.ek15 / s.ek_peak; }), 3) << " |\n";
  }
  o << "\n";

  // ---- figures
  o << "## Figures\n\n" << figure_section(st, embedded);

  // ---- sensitivity
  auto sens_table = [&](const std::string& group, const std::string& what) {
    std::vector<const EnsembleResult*> rows;
    for (double eps : {0.0, -10.0}) {
      if (const auto* b = st.find("main", "mono", "soft", eps)) rows.push_back(b);
      for (const auto& E : st.results)
        if (E.spec->group == group && E.spec->eps_uJ == eps) rows.push_back(&E);
    }
    std::ostringstream t;
    t << "| " << what << " | eps (uJ) | seeds | sigma settled | sigma corr. settled | z settled | sigma 15 ms | z 15 ms | "
         "settling time | E_k(15 ms)/peak |\n|---|---|---|---|---|---|---|---|---|---|\n";
    for (const auto* E : rows)
      t << "| " << sens_label(*E->spec) << " | " << fmt_g(E->spec->eps_uJ, 3) << " | " << E->n() << " | "
        << pm(frame_stat(*E, false, 0), 4) << " | " << pm(frame_stat(*E, false, 1), 4) << " | "
        << pm(frame_stat(*E, false, 2), 3) << " | " << pm(frame_stat(*E, true, 0), 4) << " | "
        << pm(frame_stat(*E, true, 2), 3) << " | " << settle_cell(*E) << " | "
        << pm(E->over([](const SeedResult& s) { return s.ek15 / s.ek_peak; }), 3) << " |\n";
    return t.str();
  };
  o << "## Sensitivity\n\n"
    << "Monosized soft scene, epsilon_min 0 and -10 uJ, " << (quick ? "2" : "2") << " seeds per setting (the baseline "
       "rows are the main ensembles, with their own seed count).\n\n"
    << "### Mass scale c (m = c (R / 1 um)^2 kg)\n\n" << sens_table("mass", "setting") << "\n"
    << "### Normal damping from a target restitution e (gamma_n per pair from the damping ratio)\n\n"
    << sens_table("restitution", "setting") << "\n";

  // ---- the claims (written after a summary of the verdicts, which needs them all)
  const std::string before_claims = o.str();
  o.str("");
  o.clear();
  std::map<std::string, std::string> base_verdict;               // claim -> verdict, main ensembles
  std::map<std::string, std::vector<std::string>> sens_verdict;  // claim -> "setting: verdict"
  o << "## The paper's claims against these numbers\n\n"
    << "A difference counts when it exceeds " << fmt_g(kSignificance, 2)
    << " standard errors (the two errors added in quadrature). With " << (quick ? "2" : "6-10")
    << " seeds per scene the standard errors are themselves uncertain"
    << (quick ? " (2 seeds: very much so)" : "") << ", so verdicts near the threshold are weak.\n\n";

  std::vector<const EnsembleResult*> mains;
  for (const auto& E : st.results)
    if (E.spec->group == "main" && E.n() > 0) mains.push_back(&E);
  std::vector<double> eps_list;
  for (const auto* E : mains)
    if (std::find(eps_list.begin(), eps_list.end(), E->spec->eps_uJ) == eps_list.end()) eps_list.push_back(E->spec->eps_uJ);

  // (a)
  o << "### (a) The bed settles within 6-8 ms\n\n"
    << "SPEC 7 predicts it cannot with Table 1's damping (restitution 0.99997, negligible background friction).\n\n";
  {
    long total = 0, by8 = 0, capped = 0;
    double shortest = kNaN;
    std::string shortest_at;
    for (const auto* E : mains) {
      long k8 = 0;
      for (const auto& s : E->seeds) {
        ++total;
        if (s.settled && s.settle_time <= kClaimTime + 1e-12) ++k8;
        if (!s.settled) ++capped;
        if (s.settled && !(s.settle_time >= shortest)) {
          shortest = s.settle_time;
          shortest_at = E->spec->name;
        }
      }
      by8 += k8;
      o << "- " << E->spec->name << ": settling time " << settle_cell(*E) << "; E_k(8 ms)/peak = "
        << pm(E->over([](const SeedResult& s) { return s.ek8 / s.ek_peak; }), 3) << ", E_k(15 ms)/peak = "
        << pm(E->over([](const SeedResult& s) { return s.ek15 / s.ek_peak; }), 3) << " (peak at "
        << pm_ms(E->over([](const SeedResult& s) { return s.t_peak; })) << "); settled by 8 ms: " << k8 << "/" << E->n()
        << "\n";
    }
    base_verdict["a"] = total == 0 ? "not tested" : by8 == total ? "holds" : by8 == 0 ? "does not hold" : "partly";
    if (total > 0) base_verdict["a"] += " (" + std::to_string(by8) + "/" + std::to_string(total) + " seeds settled by 8 ms)";
    o << "\n**Verdict:** ";
    if (total == 0) o << "**not tested** (no data).";
    else if (by8 == total) o << "**holds**: every seed of every scene fell below 1% of its peak E_k by 8 ms.";
    else if (by8 == 0)
      o << "**does not hold**: no seed of any scene settled (E_k < 1% of peak) by 8 ms; " << capped << " of " << total
        << " seeds did not settle within the time cap"
        << (std::isfinite(shortest) ? ", and the shortest settling time measured is " + fmt(shortest * 1e3, 1) + " ms (" +
                                          shortest_at + ")"
                                    : std::string())
        << ".";
    else
      o << "**partly holds**: " << by8 << " of " << total << " seeds settled by 8 ms.";
    o << "\n\n";
  }

  // (b)
  o << "### (b) Soft packings are a few percent denser than hard ones\n\n";
  for (bool at15 : {true, false})
    for (int what : {0, 1}) {
      std::vector<Cmp> cs;
      for (const auto* E : mains) {
        if (E->spec->stiffness != "soft") continue;
        const auto* H = st.find("main", E->spec->family, "hard", E->spec->eps_uJ);
        if (!H || H->n() == 0) continue;
        cs.push_back(compare(E->spec->family + ", eps " + fmt_g(E->spec->eps_uJ, 3) + " uJ: soft - hard",
                             frame_stat(*E, at15, what), frame_stat(*H, at15, what)));
      }
      if (cs.empty()) continue;
      o << "- " << (what == 0 ? "sigma" : "sigma (overlap-corrected)") << ", " << (at15 ? "15 ms" : "settled") << ":\n";
      for (const auto& c : cs) o << "  - " << cmp_text(c, 4) << "\n";
      o << "  - verdict: " << verdict(cs, +1);
      base_verdict["b"] += std::string(base_verdict["b"].empty() ? "" : "; ") + (what == 0 ? "sigma" : "corrected") + " " +
                           (at15 ? "15 ms" : "settled") + ": " + verdict_word(cs, +1);
      bool few = true;
      for (const auto& c : cs) few = few && c.sign == 1 && c.rel >= 0.005 && c.rel <= 0.10;
      if (verdict_word(cs, +1) == "holds") o << (few ? "; the size (0.5-10 %) fits \"a few percent\"" : "; but not all of the size \"a few percent\" (0.5-10 %)");
      o << "\n";
    }
  o << "\n";

  // (c)
  o << "### (c) Stronger attraction (epsilon_min -10 vs 0 uJ) gives looser packings and lower z\n\n";
  for (bool at15 : {true, false})
    for (int what : {0, 1, 2}) {
      std::vector<Cmp> cs;
      for (const auto* E : mains) {
        if (E->spec->eps_uJ != 0) continue;
        const auto* E10 = st.find("main", E->spec->family, E->spec->stiffness, -10);
        if (!E10 || E10->n() == 0) continue;
        cs.push_back(compare(E->spec->family + " " + E->spec->stiffness + ": (-10 uJ) - (0 uJ)", frame_stat(*E10, at15, what),
                             frame_stat(*E, at15, what)));
      }
      if (cs.empty()) continue;
      o << "- " << (what == 0 ? "sigma" : what == 1 ? "sigma (overlap-corrected)" : "z") << ", "
        << (at15 ? "15 ms" : "settled") << ":\n";
      for (const auto& c : cs) o << "  - " << cmp_text(c, what == 2 ? 3 : 4) << "\n";
      o << "  - verdict: " << verdict(cs, -1) << "\n";
      if (what != 1)
        base_verdict["c"] += std::string(base_verdict["c"].empty() ? "" : "; ") + (what == 0 ? "sigma" : "z") + " " +
                             (at15 ? "15 ms" : "settled") + ": " + verdict_word(cs, -1);
    }
  o << "\n";

  // (d)
  o << "### (d) Clusters form during the fall\n\n"
    << "Near-contact bonds (centre distance < " << fmt_g(kBondFactor, 3)
    << " (R_i + R_j)) and contacts per particle, among particles in the upper half of the box (still in free fall "
       "at t <= 3 ms); the same seed gives the same initial placement for every epsilon, so the t = 0 values agree.\n\n";
  {
    std::vector<Cmp> cs3;
    for (const auto* E : mains) {
      if (E->spec->eps_uJ != 0) continue;
      const auto* E10 = st.find("main", E->spec->family, E->spec->stiffness, -10);
      if (!E10 || E10->n() == 0) continue;
      o << "- " << E->spec->family << " " << E->spec->stiffness << ": bonds per particle (0 uJ -> -10 uJ):";
      for (double t : kFallTimes)
        o << " t = " << fmt_g(t * 1e3, 2) << " ms: " << pm(bonds_at(*E, t), 3) << " -> " << pm(bonds_at(*E10, t), 3) << ";";
      o << " contacts at 3 ms: " << pm(bonds_at(*E, 3e-3, true), 3) << " -> " << pm(bonds_at(*E10, 3e-3, true), 3) << "\n";
      cs3.push_back(compare(E->spec->family + " " + E->spec->stiffness + ", bonds at 3 ms: (-10) - (0)", bonds_at(*E10, 3e-3),
                            bonds_at(*E, 3e-3)));
    }
    for (const auto& c : cs3) o << "  - " << cmp_text(c, 3, false) << "\n";
    o << "\n**Verdict** (bonds at 3 ms, -10 uJ more than 0 uJ): " << verdict(cs3, +1) << "\n\n";
    base_verdict["d"] = verdict_word(cs3, +1);
  }

  // (e)
  o << "### (e) Polydisperse packings are denser than monosized ones\n\n";
  for (bool at15 : {true, false})
    for (int what : {0, 1}) {
      std::vector<Cmp> cs;
      for (const auto* E : mains) {
        if (E->spec->family != "poly") continue;
        const auto* M = st.find("main", "mono", E->spec->stiffness, E->spec->eps_uJ);
        if (!M || M->n() == 0) continue;
        cs.push_back(compare(E->spec->stiffness + ", eps " + fmt_g(E->spec->eps_uJ, 3) + " uJ: poly - mono (R = 2 um)",
                             frame_stat(*E, at15, what), frame_stat(*M, at15, what)));
      }
      if (cs.empty()) continue;
      o << "- " << (what == 0 ? "sigma" : "sigma (overlap-corrected)") << ", " << (at15 ? "15 ms" : "settled") << ":\n";
      for (const auto& c : cs) o << "  - " << cmp_text(c, 4) << "\n";
      o << "  - verdict: " << verdict(cs, +1) << "\n";
      if (what == 0)
        base_verdict["e"] += std::string(base_verdict["e"].empty() ? "" : "; ") + (at15 ? "15 ms" : "settled") + ": " +
                             verdict_word(cs, +1);
    }
  o << "\n";

  // (f)
  o << "### (f) Monosized RDF peaks at 2R, 2 sqrt(3) R and 4R\n\n"
    << "Seed-averaged g (ideal-gas normalisation); a peak counts when the largest g within ±0.1 (2R) of the expected "
       "distance lies inside that window and above 1.\n\n";
  {
    int ok = 0, n = 0;
    for (const auto* E : mains) {
      if (E->spec->poly()) continue;
      for (bool at15 : {true, false}) {
        const auto& ps = at15 ? E->peaks15 : E->peaks_fin;
        if (ps.empty()) continue;
        ++n;
        ok += all_peaks(ps) ? 1 : 0;
        o << "- " << E->spec->name << ", " << (at15 ? "15 ms" : "settled") << ": " << peaks_text(ps) << "\n";
      }
    }
    base_verdict["f"] = n == 0 ? "not tested" : ok == n ? "holds" : ok == 0 ? "does not hold" : "partly";
    if (n > 0) base_verdict["f"] += " (" + std::to_string(ok) + "/" + std::to_string(n) + " RDFs with all three peaks)";
    o << "\n**Verdict:** ";
    if (n == 0) o << "**not tested** (no monosized data).";
    else if (ok == n) o << "**holds**: all three peaks in all " << n << " monosized RDFs.";
    else if (ok == 0) o << "**does not hold**: none of the " << n << " monosized RDFs shows all three peaks.";
    else o << "**partly holds**: all three peaks in " << ok << " of " << n << " monosized RDFs.";
    o << "\n\n";
  }

  // (g)
  o << "### (g) Small particles are accepted more easily at placement\n\n";
  {
    const EnsembleResult* P = nullptr;
    for (const auto* E : mains)
      if (E->spec->poly()) {
        P = E;
        break;
      }
    if (!P || !P->out.contains("classes")) {
      o << "**Not tested** (no polydisperse ensemble).\n\n";
    } else {
      o << "Accepted radii per class (" << P->spec->name
        << "; the placement depends only on N, the radius range, the box and the seed, so every polydisperse scene "
           "with the same seeds has the same histogram). Radii are drawn uniformly, so without the bias each class "
           "would hold 1/6 = 0.167:\n\n| class (um) | fraction of particles |\n|---|---|\n";
      const auto& arr = P->out["classes"]["final"];
      std::vector<Stat> fr;
      for (std::size_t ci = 0; ci < arr.size(); ++ci) {
        const auto& c = arr[ci];
        Stat s;
        s.mean = c["fraction"]["mean"].is_number() ? c["fraction"]["mean"].get<double>() : kNaN;
        s.sem = c["fraction"]["sem"].is_number() ? c["fraction"]["sem"].get<double>() : kNaN;
        s.n = static_cast<long>(P->n());
        fr.push_back(s);
        o << "| [" << fmt_g(c["lo_m"].get<double>() * 1e6, 3) << ", " << fmt_g(c["hi_m"].get<double>() * 1e6, 3)
          << (ci + 1 == arr.size() ? "]" : ")") << " | " << pm(s, 3) << " |\n";
      }
      std::vector<Cmp> cs;
      if (fr.size() >= 2) {
        cs.push_back(compare("smallest class - largest class", fr.front(), fr.back()));
        Stat uni;
        uni.mean = 1.0 / static_cast<double>(fr.size());
        uni.sem = 0;
        uni.n = 2;
        Cmp c = compare("smallest class - 1/6", fr.front(), uni);
        cs.push_back(c);
      }
      o << "\n";
      for (const auto& c : cs) o << "- " << cmp_text(c, 3, false) << "\n";
      o << "\n**Verdict:** " << verdict(cs, +1) << "\n\n";
      base_verdict["g"] = verdict_word(cs, +1);
    }
  }

  // ---- how the answers change with the mass scale and the damping
  o << "### How the answers change with the mass scale and with restitution damping\n\n"
    << "The sensitivity series are monosized and soft, so they speak to (a), (c), (d) and (f). (b) and (e) compare "
       "scenes that the series do not vary, and (g) is fixed by the placement, which depends on neither the mass "
       "nor the damping (the same seed gives the same initial state).\n\n";
  for (const std::string group : {"mass", "restitution"}) {
    std::vector<std::pair<const EnsembleResult*, const EnsembleResult*>> settings;  // (eps 0, eps -10)
    settings.push_back({st.find("main", "mono", "soft", 0), st.find("main", "mono", "soft", -10)});
    for (const auto& E : st.results) {
      if (E.spec->group != group || E.spec->eps_uJ != 0) continue;
      const EnsembleResult* e10 = nullptr;
      for (const auto& F : st.results)
        if (F.spec->group == group && F.spec->eps_uJ == -10 && F.spec->mass_scale == E.spec->mass_scale &&
            (F.spec->restitution == E.spec->restitution ||
             (std::isnan(F.spec->restitution) && std::isnan(E.spec->restitution))))
          e10 = &F;
      settings.push_back({&E, e10});
    }
    o << (group == "mass" ? "**Mass scale c**" : "**Restitution e**") << "\n\n"
      << "| setting | (a) settled by 8 ms | settling time (0 / -10 uJ) | (c) sigma (-10) - (0), settled | (c) z | (d) bonds at "
         "3 ms, (-10) - (0) | (f) all RDF peaks (settled, 0 / -10) |\n|---|---|---|---|---|---|---|\n";
    for (const auto& [a, b] : settings) {
      if (!a || a->n() == 0) continue;
      long k8 = 0, n = 0;
      for (const auto* E : {a, b}) {
        if (!E) continue;
        for (const auto& s : E->seeds) {
          ++n;
          k8 += s.settled && s.settle_time <= kClaimTime + 1e-12 ? 1 : 0;
        }
      }
      std::string c_sigma = "n/a", c_z = "n/a", d = "n/a";
      if (b && b->n() > 0) {
        const Cmp cs = compare("", frame_stat(*b, false, 0), frame_stat(*a, false, 0));
        const Cmp cz = compare("", frame_stat(*b, false, 2), frame_stat(*a, false, 2));
        const Cmp cd = compare("", bonds_at(*b, 3e-3), bonds_at(*a, 3e-3));
        c_sigma = fmt_signed(cs.diff, 4) + " ± " + fmt(cs.se, 4) + " (" + verdict_word({cs}, -1) + ")";
        c_z = fmt_signed(cz.diff, 3) + " ± " + fmt(cz.se, 3) + " (" + verdict_word({cz}, -1) + ")";
        d = fmt_signed(cd.diff, 3) + " ± " + fmt(cd.se, 3) + " (" + verdict_word({cd}, +1) + ")";
      }
      std::string f = std::string(all_peaks(a->peaks_fin) ? "yes" : "no") + " / " +
                      (b ? (all_peaks(b->peaks_fin) ? "yes" : "no") : "n/a");
      const std::string lab = sens_label(*a->spec);
      const std::string short_lab = a->spec->group == "main" ? (group == "mass" ? "c = " + fmt_g(a->spec->mass_scale, 4) + " kg"
                                                                                 : "Table 1 gamma_n")
                                                             : lab;
      sens_verdict["a" + group].push_back(short_lab + ": " + std::to_string(k8) + "/" + std::to_string(n));
      if (b && b->n() > 0) {
        sens_verdict["c" + group].push_back(short_lab + ": sigma " + verdict_word({compare("", frame_stat(*b, false, 0), frame_stat(*a, false, 0))}, -1) +
                                            ", z " + verdict_word({compare("", frame_stat(*b, false, 2), frame_stat(*a, false, 2))}, -1));
        sens_verdict["d" + group].push_back(short_lab + ": " + verdict_word({compare("", bonds_at(*b, 3e-3), bonds_at(*a, 3e-3))}, +1));
      }
      sens_verdict["f" + group].push_back(short_lab + ": " + f);
      o << "| " << sens_label(*a->spec) << " | " << k8 << "/" << n << " | " << settle_cell(*a) << " / "
        << (b ? settle_cell(*b) : "n/a") << " | " << c_sigma << " | " << c_z << " | " << d << " | " << f << " |\n";
    }
    o << "\n";
  }
  o << "In the table, \"holds\" means the difference has the claimed sign beyond 2 s.e., \"opposite\" the other sign "
       "beyond 2 s.e., \"not resolved\" within 2 s.e.\n\n";

  {
    const std::string claims = o.str();
    o.str("");
    o.clear();
    auto joined = [&](const std::string& key) {
      const auto it = sens_verdict.find(key);
      if (it == sens_verdict.end() || it->second.empty()) return std::string("not varied");
      std::string out;
      for (const auto& x : it->second) out += (out.empty() ? "" : "; ") + x;
      return out;
    };
    auto base = [&](const std::string& key) {
      const auto it = base_verdict.find(key);
      return it == base_verdict.end() || it->second.empty() ? std::string("not tested") : it->second;
    };
    o << before_claims << "## Summary: which claims hold under which reading\n\n"
      << "Verdicts from the sections below (\"holds\": every comparison in the claimed direction beyond 2 s.e.; "
         "\"partly\": some do, the rest are within 2 s.e.; \"not resolved\": all within 2 s.e.; \"opposite\"/\"no\": "
         "differences against the claim). The main ensembles use SPEC 7's reading (c = 4 kg, Table 1's gamma_n); the "
         "sensitivity columns vary one of them on the monosized soft scene.\n\n"
      << "| claim | Table 1 reading (main ensembles) | mass scale c | restitution damping e |\n|---|---|---|---|\n"
      << "| (a) settles within 6-8 ms (seeds settled by 8 ms) | " << base("a") << " | " << joined("amass") << " | "
      << joined("arestitution") << " |\n"
      << "| (b) soft a few percent denser than hard | " << base("b") << " | not varied | not varied |\n"
      << "| (c) stronger attraction: looser, lower z (sensitivity: settled) | " << base("c") << " | " << joined("cmass") << " | "
      << joined("crestitution") << " |\n"
      << "| (d) clusters form during the fall | " << base("d") << " | " << joined("dmass") << " | "
      << joined("drestitution") << " |\n"
      << "| (e) polydisperse denser than monosized | " << base("e") << " | not varied | not varied |\n"
      << "| (f) RDF peaks at 2R, 2 sqrt(3) R, 4R (sensitivity: settled, eps 0 / -10) | " << base("f") << " | " << joined("fmass")
      << " | " << joined("frestitution") << " |\n"
      << "| (g) small particles accepted more easily | " << base("g")
      << " | independent (placement) | independent (placement) |\n\n"
      << claims;
  }

  // ---- problems
  std::vector<std::string> problems;
  for (const auto& E : st.results) {
    if (!E.run_error.empty()) problems.push_back(E.spec->name + ": " + E.run_error);
    for (const auto& f : E.failure_notes) problems.push_back(E.spec->name + ", " + f);
    for (const auto& p : E.problems) problems.push_back(E.spec->name + ": " + p);
  }
  for (const auto& p : st.analysis_errors) problems.push_back(p);
  if (!st.figures_ok) problems.push_back("figures: " + st.figures_note);
  o << "## Failures and problems\n\n";
  if (problems.empty()) o << "None: every seed of every ensemble completed and was analysed.\n";
  for (const auto& p : problems) o << "- " << p << "\n";
  o << "\nRe-running the same command resumes: complete seeds are skipped, failed or missing ones re-run, and the "
       "analyses, figures and this report are recomputed.\n";
  write_text_atomically(st.dir / "report.md", o.str());
}

// study.json: the plan and every ensemble's results, for the figure script.
void write_study_json(const Study& st) {
  ojson j;
  j["study"] = st.opt.name;
  j["quick"] = st.opt.quick;
  j["version"] = DEMPACK_VERSION;
  j["paper_time_s"] = kPaperTime;
  j["claim_time_s"] = kClaimTime;
  ojson arr = ojson::array();
  for (const auto& E : st.results) {
    ojson e = E.out.is_object() ? E.out : ojson::object();
    if (!E.out.is_object()) {
      e["name"] = E.spec->name;
      e["group"] = E.spec->group;
      e["n_seeds"] = 0;
    }
    e["dir"] = E.spec->name;
    arr.push_back(e);
  }
  j["ensembles"] = arr;
  write_text_atomically(st.dir / "study.json", j.dump(2) + "\n");
}

int run_paper_study(const StudyOptions& opt) {
  const auto t_start = Clock::now();
  Study st;
  st.opt = opt;
  st.dir = opt.out_dir.empty() ? fs::path("out") / ("study-" + opt.name + (opt.quick ? "-quick" : "")) : fs::path(opt.out_dir);
  st.scenes = find_scenes_dir();
  st.cores = available_cores();
  if (opt.jobs < 0) throw SceneError("study: --jobs must be at least 1 (or 0 for the number of cores)");
  st.jobs = opt.jobs > 0 ? opt.jobs : st.cores;
  st.plan = make_plan(opt.quick, st.scenes);

  // Resolve and validate everything before anything runs.
  std::error_code ec;
  if (fs::is_regular_file(st.dir / "study_config.json", ec)) {
    const auto old = read_json_file(st.dir / "study_config.json");
    if (old && old->value("quick", opt.quick) != opt.quick)
      throw SceneError("study folder '" + st.dir.string() + "' holds a " + (opt.quick ? "full" : "--quick") +
                       " study; use another --out");
  }
  for (auto& s : st.plan) {
    if (!fs::is_regular_file(s.scene_file, ec))
      throw SceneError("study: scene file '" + s.scene_file.string() +
                       "' not found (set DEMPACK_SCENES to the folder that holds the shipped scenes)");
    s.sc = load_scene(s.scene_file.string(), s.sets);
    const CheckReport check = check_scene(s.sc);
    if (!check.ok()) {
      s.check_ok = false;
      s.check_error = check.errors.empty() ? "refused by the check" : check.errors.front();
    }
    const fs::path ed = st.dir / s.name;
    if (const auto cfg = read_json_file(ed / "ensemble_config.json")) {
      const json sets = cfg->value("sets", json::array());
      if (sets != json(s.sets) || cfg->value("scene_name", s.sc.name) != s.sc.name)
        throw SceneError("study folder '" + ed.string() + "' holds a different ensemble (scene '" +
                         cfg->value("scene_name", std::string()) + "', overrides " + sets.dump() +
                         "); use another --out or remove that folder");
    }
    for (auto seed : s.seeds) s.complete_before += seed_complete(ed, seed) ? 1 : 0;
    const double cap = s.sc.settle_max_time;
    s.steps_per_run = std::llround((s.stiffness == "hard" ? cap : std::min(kSoftEstimate, cap)) / s.sc.dt);
    const bool attraction = s.sc.epsilon_min != 0 && s.sc.effects.attraction;
    s.cost_class = std::string(s.poly() ? "poly" : "mono") + (attraction ? "+attraction" : "");
  }

  // Calibrate the classes that still have runs to do; then the estimate.
  for (const auto& s : st.plan) {
    if (s.remaining() == 0 || !s.check_ok || st.rates.count(s.cost_class)) continue;
    try {
      st.rates[s.cost_class] = calibrate(s.sc);
    } catch (const std::exception& e) {
      std::cerr << "dempack study: calibration of " << s.name << " failed: " << e.what() << '\n';
      st.rates[s.cost_class] = kNaN;
    }
  }
  const int parallel = std::max(1, std::min(st.jobs, st.cores));
  for (auto& s : st.plan) {
    if (s.remaining() == 0) {
      s.est_core_s = s.est_wall_s = 0;
      continue;
    }
    const auto it = st.rates.find(s.cost_class);
    const double rate = it == st.rates.end() ? kNaN : it->second;
    const double factor = s.cost_class.find("attraction") != std::string::npos ? kDynamicFactorAttraction : kDynamicFactor;
    s.est_core_s = static_cast<double>(s.remaining()) * s.sc.count * s.steps_per_run / (rate * factor);
    // Runs beyond the first `parallel` queue up; with fewer runs than cores, each run gets
    // more threads, counted at half efficiency.
    const double r = static_cast<double>(std::min<std::size_t>(s.remaining(), static_cast<std::size_t>(parallel)));
    s.est_wall_s = s.est_core_s / (r + 0.5 * (parallel - r));
    st.est_core_s += s.est_core_s;
    st.est_wall_s += s.est_wall_s;
  }
  print_plan(st);
  if (isatty(STDIN_FILENO) && !opt.yes && !(st.est_wall_s <= kAskAbove)) {
    if (!ask_to_proceed()) {
      std::cerr << "dempack study: not started (run again with --yes, or --quick for the small version)\n";
      return kExitOk;
    }
  }
  fs::create_directories(st.dir, ec);
  if (!fs::is_directory(st.dir, ec)) throw std::runtime_error("cannot create study folder " + st.dir.string());
  write_text_atomically(st.dir / "study_config.json",
                        ojson{{"study", opt.name}, {"quick", opt.quick}, {"version", DEMPACK_VERSION}}.dump(2) + "\n");

  // ---- run the ensembles
  st.results.resize(st.plan.size());
  std::size_t runs_total = 0, runs_done = 0;
  for (const auto& s : st.plan) {
    runs_total += s.seeds.size();
    runs_done += s.complete_before;
  }
  double est_done = 0, elapsed_done = 0;  // estimate and wall time of the ensembles run so far
  bool any_failure = false;
  for (std::size_t k = 0; k < st.plan.size(); ++k) {
    Spec& s = st.plan[k];
    EnsembleResult& E = st.results[k];
    E.spec = &s;
    E.dir = st.dir / s.name;
    E.cap_s = s.sc.settle_max_time;
    const double el = std::chrono::duration<double>(Clock::now() - t_start).count();
    double remaining_est = 0;
    for (std::size_t i = k; i < st.plan.size(); ++i) remaining_est += st.plan[i].est_wall_s;
    const double ratio = est_done > 0 && elapsed_done > 0 ? elapsed_done / est_done : 1.0;
    std::cerr << "\ndempack study: ensemble " << k + 1 << "/" << st.plan.size() << " " << s.name << ": "
              << s.seeds.size() << " seed(s), " << s.complete_before << " complete | study: " << runs_done << "/"
              << runs_total << " runs done, elapsed " << format_duration(el) << ", ETA "
              << format_duration(remaining_est * ratio) << "\n";
    if (!s.check_ok) {
      E.run_exit = kExitCheckRefused;
      E.run_error = "scene refused by the check: " + s.check_error;
      std::cerr << "dempack study: " << s.name << ": " << E.run_error << '\n';
      any_failure = true;
      continue;
    }
    EnsembleOptions eo;
    eo.scene_path = s.scene_file.string();
    eo.sets = s.sets;
    eo.seeds = s.seeds;
    eo.jobs = opt.jobs;
    eo.out_dir = E.dir.string();
    eo.quiet = false;
    eo.dempack_binary = opt.dempack_binary;
    const auto t0 = Clock::now();
    try {
      std::cout.flush();
      E.run_exit = run_ensemble(eo);
    } catch (const SceneError&) {
      throw;
    } catch (const std::exception& e) {
      E.run_exit = kExitError;
      E.run_error = e.what();
    }
    if (s.remaining() > 0) {
      est_done += s.est_wall_s;
      elapsed_done += std::chrono::duration<double>(Clock::now() - t0).count();
    }
    if (E.run_exit == kStudyInterrupted) {
      std::cerr << "dempack study: interrupted; completed seeds are kept, run the same command again to resume\n";
      return kStudyInterrupted;
    }
    if (E.run_exit != kExitOk) any_failure = true;
    runs_done = 0;
    for (std::size_t i = 0; i <= k; ++i)
      for (auto seed : st.plan[i].seeds) runs_done += seed_complete(st.dir / st.plan[i].name, seed) ? 1 : 0;
    for (std::size_t i = k + 1; i < st.plan.size(); ++i) runs_done += st.plan[i].complete_before;
  }

  // ---- analyses
  std::cerr << "\ndempack study: analysing the seeds\n";
  for (auto& E : st.results) {
    if (const auto ej = read_json_file(E.dir / "ensemble.json")) E.ensemble_json = *ej;
    collect_failures(E);
    if (!E.failed_seeds.empty()) any_failure = true;
    // The seeds ensemble.json aggregated (every complete seed folder), so the tables and
    // ensemble.json agree.
    std::vector<std::uint64_t> seeds;
    if (E.ensemble_json.contains("seeds"))
      for (const auto& x : E.ensemble_json["seeds"]) seeds.push_back(x.get<std::uint64_t>());
    for (auto seed : seeds) {
      try {
        E.seeds.push_back(analyze_seed(E.dir / ("seed-" + std::to_string(seed)), seed, E.spec->poly()));
      } catch (const std::exception& e) {
        E.problems.push_back("seed " + std::to_string(seed) + " could not be analysed: " + e.what());
        any_failure = true;
      }
    }
    try {
      fs::create_directories(E.dir, ec);
      aggregate_results(E);
    } catch (const std::exception& e) {
      st.analysis_errors.push_back(E.spec->name + ": aggregation failed: " + e.what());
      any_failure = true;
    }
  }
  write_study_json(st);

  // ---- figures
  std::cerr << "dempack study: figures (scripts/dempack_study_plots.py)\n";
  std::cout.flush();
  fs::remove(st.dir / "figures" / "figures.json", ec);  // a stale index must not outlive a failed script
  const int prc = run_plot_script("dempack_study_plots.py", {st.dir.string()});
  if (prc != 0) {
    st.figures_ok = false;
    st.figures_note = "scripts/dempack_study_plots.py exited with code " + std::to_string(prc) +
                      " (figures need /usr/bin/python3 with numpy, h5py and matplotlib: scripts/setup.sh)";
    std::cerr << "dempack study: " << st.figures_note << '\n';
  }

  // ---- report
  st.wall_s = std::chrono::duration<double>(Clock::now() - t_start).count();
  std::vector<std::string> embedded;
  write_report(st, embedded);
  std::cerr << "dempack study: report " << (st.dir / "report.md").string() << " (" << embedded.size()
            << " figures), wall time " << format_duration(st.wall_s) << (any_failure ? "; some seeds failed, see the report" : "")
            << '\n';
  std::cout << (st.dir / "report.md").string() << '\n';
  return any_failure ? kExitError : kExitOk;
}

}  // namespace

int run_study(const StudyOptions& opt) {
  if (opt.name != "paper") {
    std::cerr << "dempack study: unknown study '" << opt.name << "'; available studies: paper\n";
    return kExitBadInput;
  }
  return run_paper_study(opt);
}

std::vector<SeedFailure> read_seed_failures(const fs::path& dir, const std::vector<std::uint64_t>& planned) {
  std::vector<SeedFailure> out;
  auto add = [&](std::uint64_t seed, const std::string& reason, const std::string& log_tail) {
    const std::string why = stop_line(log_tail);
    out.push_back({seed, "seed " + std::to_string(seed) + ": " + reason + (why.empty() ? "" : " (" + why + ")")});
  };
  if (const auto ej = read_json_file(dir / "ensemble.json"); ej && ej->is_object() && ej->contains("failed_seeds")) {
    for (const auto& f : (*ej)["failed_seeds"])
      if (f.contains("seed") && f["seed"].is_number_unsigned())
        add(f["seed"].get<std::uint64_t>(), f.value("reason", std::string("failed")), f.value("log_tail", std::string()));
    return out;
  }
  for (const auto seed : planned) {
    const fs::path sd = dir / ("seed-" + std::to_string(seed));
    const auto status = read_json_file(sd / "failed.json");
    if (!status || !status->is_object()) continue;
    std::string tail;
    std::ifstream log(sd / "run.log");
    for (std::string l; std::getline(log, l);) tail += l + "\n";
    add(seed, status->value("reason", std::string("failed")), tail);
  }
  return out;
}

}  // namespace dempack
