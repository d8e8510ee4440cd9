// `dempack analyze` (post-run analyses of SPEC 9) and the launcher of the plotting
// scripts. All physics comes from analysis/observables.hpp; this file only picks the
// frame, chooses the SPEC defaults, and writes analysis.json / analysis.h5.
#include "runtime/files.hpp"
#include "analysis/analyze.hpp"

#include "runtime/h5util.hpp"

#include <hdf5.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <limits>
#include <sstream>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "analysis/observables.hpp"
#include "runtime/h5md.hpp"

namespace dempack {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

// A string attribute of /parameters (variable or fixed length), or "" when absent.
std::string read_parameter_string(const std::string& path, const char* name) {
  h5::H5Quiet quiet;
  h5::H5Id file(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose);
  if (file.get() < 0) return {};
  if (H5Lexists(file.get(), "parameters", H5P_DEFAULT) <= 0) return {};
  h5::H5Id group(H5Gopen2(file.get(), "parameters", H5P_DEFAULT), H5Gclose);
  if (group.get() < 0 || H5Aexists(group.get(), name) <= 0) return {};
  h5::H5Id attr(H5Aopen(group.get(), name, H5P_DEFAULT), H5Aclose);
  h5::H5Id type(H5Aget_type(attr.get()), H5Tclose);
  if (attr.get() < 0 || type.get() < 0 || H5Tget_class(type.get()) != H5T_STRING) return {};
  if (H5Tis_variable_str(type.get()) > 0) {
    h5::H5Id memory(H5Tcopy(H5T_C_S1), H5Tclose);
    H5Tset_size(memory.get(), H5T_VARIABLE);
    char* text = nullptr;
    if (H5Aread(attr.get(), memory.get(), &text) < 0 || !text) return {};
    std::string out(text);
    H5free_memory(text);
    return out;
  }
  const std::size_t size = H5Tget_size(type.get());
  std::string out(size, '\0');
  if (H5Aread(attr.get(), type.get(), out.data()) < 0) return {};
  out.resize(std::strlen(out.c_str()));
  return out;
}

// ---- analysis helpers -----------------------------------------------------------------

struct Peak {
  std::size_t ring = 0;
  double r = 0, g = 0;
};

// RDF peaks: the first `want` rings (in increasing r) whose g (ideal-gas normalisation)
// is above 1, rises from the ring before, and is the largest value within +-window of it
// (strictly larger than the rings before it in the window). For a hexagonal lattice this
// gives d, sqrt(3) d, 2d; for a random packing the contact peak and the split second peak.
std::vector<Peak> rdf_peaks(const analysis::Rdf& rdf, double window, std::size_t want) {
  std::vector<Peak> out;
  const std::size_t n = rdf.g.size();
  for (std::size_t k = 0; k < n && out.size() < want; ++k) {
    const double gk = rdf.g[k];
    if (!(gk > 1.0)) continue;
    if (k > 0 && !(gk > rdf.g[k - 1])) continue;
    bool top = true;
    for (std::size_t j = 0; j < n && top; ++j) {
      if (j == k || std::abs(rdf.r[j] - rdf.r[k]) > window) continue;
      top = j < k ? gk > rdf.g[j] : gk >= rdf.g[j];
    }
    if (top) out.push_back({k, rdf.r[k], gk});
  }
  return out;
}

// Radius classes of width w covering the radii present: from floor(R_min / w) w up to the
// first edge at or above R_max (the default w = 1 um gives the paper's [1,2) ... [6,7]).
analysis::RadiusClasses classes_for(double r_min, double r_max, double w) {
  analysis::RadiusClasses cls;
  cls.width = w;
  cls.r0 = std::floor(r_min / w + 1e-9) * w;
  const double span = (r_max - cls.r0) / w;
  cls.count = static_cast<std::size_t>(std::max(1.0, std::ceil(span - 1e-9)));
  return cls;
}

json rdf_json(const analysis::Rdf& rdf, double diameter, double window) {
  json peaks = json::array();
  for (const Peak& p : rdf_peaks(rdf, window, 3))
    peaks.push_back({{"r_m", p.r}, {"r_over_d", p.r / diameter}, {"g", p.g}});
  return json{{"references", rdf.references}, {"peaks", peaks}};
}

void write_rdf(h5::H5Out& h5, const std::string& base, const analysis::Rdf& rdf) {
  h5.doubles(base + "/r", rdf.r, "m");
  h5.counts(base + "/count", rdf.count);
  h5.doubles(base + "/g", rdf.g, "1");
  h5.doubles(base + "/g_paper", rdf.g_paper, "1");
  h5.attribute(base, "references", static_cast<double>(rdf.references));
  h5.attribute(base, "density", rdf.density);
}

std::string format_time(double t) {
  std::ostringstream s;
  s.precision(6);
  s << t * 1e3 << " ms";
  return s.str();
}

int analyze(const AnalyzeOptions& opt) {
  const fs::path dir(opt.run_dir);
  if (opt.run_dir.empty() || !fs::is_directory(dir)) {
    std::cerr << "dempack analyze: '" << opt.run_dir << "' is not a folder (expected a RUN_DIR written by `dempack run`)\n";
    return 1;
  }
  const fs::path traj = dir / "trajectory.h5";
  if (!fs::is_regular_file(traj)) {
    std::cerr << "dempack analyze: no trajectory.h5 in '" << opt.run_dir
              << "' (was the run made with --no-trajectory?)\n";
    return 1;
  }
  const std::string traj_path = traj.string();
  const TrajectoryInfo info = read_trajectory_info(traj_path);
  if (info.n_frames == 0) {
    std::cerr << "dempack analyze: '" << traj_path << "' holds no complete frame\n";
    return 1;
  }

  // Frame: nearest to --time, else --frame (negative from the end).
  long long index = 0;
  const auto frames = static_cast<long long>(info.n_frames);
  if (opt.time_s >= 0) {
    double best = std::numeric_limits<double>::infinity();
    for (long long k = 0; k < frames; ++k) {
      const double d = std::abs(info.times[static_cast<std::size_t>(k)] - opt.time_s);
      if (d < best) best = d, index = k;  // first of equals: the earlier frame
    }
  } else {
    index = opt.frame < 0 ? frames + opt.frame : opt.frame;
    if (index < 0 || index >= frames) {
      std::cerr << "dempack analyze: frame " << opt.frame << " out of range (the trajectory holds "
                << frames << " frames, 0.." << frames - 1 << ", or -1..-" << frames << ")\n";
      return 1;
    }
  }
  const Frame frame = read_frame(traj_path, index);
  const std::size_t n = frame.x.size();

  // summary.json (optional: a run that died still has its flushed frames).
  json summary;
  const fs::path summary_path = dir / "summary.json";
  if (fs::is_regular_file(summary_path)) {
    std::ifstream in(summary_path);
    try {
      summary = json::parse(in);
    } catch (const json::exception& e) {
      std::cerr << "dempack analyze: warning: cannot parse '" << summary_path.string()
                << "' (" << e.what() << "); using defaults\n";
      summary = json();
    }
  }

  double r_min = std::numeric_limits<double>::infinity(), r_max = 0, d_sum = 0;
  for (double r : frame.radius) {
    r_min = std::min(r_min, r);
    r_max = std::max(r_max, r);
    d_sum += 2.0 * r;
  }
  if (n == 0) r_min = 0;
  const bool monosized = n > 0 && r_max - r_min <= 1e-12 * r_max;
  const double mean_diameter = monosized ? 2.0 * r_max : n ? d_sum / static_cast<double>(n) : 0.0;

  double margin = 0;
  std::string margin_source;
  if (opt.margin_m > 0) {
    margin = opt.margin_m, margin_source = "option";
  } else if (summary.is_object() && summary.contains("inner_margin_m") &&
             summary["inner_margin_m"].is_number()) {
    margin = summary["inner_margin_m"].get<double>(), margin_source = "summary.json";
  } else {
    margin = 4.0 * 2.0 * r_max, margin_source = "default (4 maximum diameters)";
  }

  std::string scene = summary.is_object() ? summary.value("scene", std::string()) : std::string();
  if (scene.empty()) scene = read_parameter_string(traj_path, "scene");

  const analysis::Config c{n, frame.x.data(), frame.y.data(), frame.radius.data(), info.width,
                           info.height};
  analysis::RdfParams rp;
  rp.dr = opt.rdf_dr_m > 0 ? opt.rdf_dr_m : (monosized ? 0.1e-6 : 1.0e-6);
  rp.rings = opt.rdf_rings > 0 ? opt.rdf_rings : (monosized ? 210 : 21);
  const double peak_window = 0.2 * mean_diameter;

  const analysis::PackingDensity pd = analysis::packing_density(c);
  const analysis::Coordination z = analysis::coordination(c, margin);
  const analysis::InnerBox box = analysis::inner_box(c, margin);
  const analysis::Rdf rdf = analysis::radial_distribution(c, margin, rp);

  // dE_k/dt of the stored series (repeated sample times are collapsed to the last one).
  std::vector<double> ek_t, ek;
  std::vector<double> dek;
  if (read_observable(traj_path, "kinetic_energy", ek_t, ek)) {
    std::vector<double> t2, e2;
    for (std::size_t k = 0; k < ek_t.size(); ++k) {
      if (!t2.empty() && !(ek_t[k] > t2.back())) {
        if (ek_t[k] == t2.back()) e2.back() = ek[k];
        continue;
      }
      t2.push_back(ek_t[k]);
      e2.push_back(ek[k]);
    }
    ek_t = std::move(t2);
    ek = std::move(e2);
    dek = analysis::time_derivative(ek_t, ek);
  }

  json out;
  out["run_dir"] = opt.run_dir;
  out["scene"] = scene;
  if (summary.is_object() && summary.contains("seed")) out["seed"] = summary["seed"];
  out["frame"] = {{"index", index}, {"frames", frames}, {"step", frame.step}, {"time_s", frame.time}};
  out["n_particles"] = n;
  out["monosized"] = monosized;
  out["radius_min_m"] = r_min;
  out["radius_max_m"] = r_max;
  out["mean_diameter_m"] = mean_diameter;
  out["box_m"] = {info.width, info.height};
  out["inner_margin_m"] = margin;
  out["inner_margin_source"] = margin_source;
  out["inner_box_m"] = {{"x0", box.x0}, {"x1", box.x1}, {"y0", box.y0}, {"y1", box.y1}};
  out["coordination_number"] = z.mean;
  out["inner_box_particles"] = z.counted;
  out["contacts"] = z.contacts;
  out["packing_density"] = pd.plain;
  out["packing_density_overlap_corrected"] = pd.overlap_corrected;
  out["top_height_m"] = pd.height;
  json rj = rdf_json(rdf, mean_diameter, peak_window);
  rj["dr_m"] = rp.dr;
  rj["rings"] = rp.rings;
  rj["density_per_m2"] = rdf.density;
  rj["peak_rule"] =
      "first 3 rings in increasing r with g > 1 that rise from the ring before and are the "
      "largest g within +-0.2 mean diameters; r_over_d in units of the mean diameter";
  out["rdf"] = rj;

  const fs::path h5_path = dir / "analysis.h5";
  const fs::path h5_tmp = dir / "analysis.h5.tmp";
  try {
    h5::H5Quiet quiet;
    h5::H5Out h5(h5_tmp.string());
    h5.group("/frame");
    h5.attribute("/frame", "index", static_cast<double>(index));
    h5.attribute("/frame", "step", static_cast<double>(frame.step));
    h5.attribute("/frame", "time", frame.time);
    h5.attribute("/frame", "inner_margin", margin);
    h5.attribute("/frame", "mean_diameter", mean_diameter);
    h5.attribute("/frame", "monosized", monosized ? 1.0 : 0.0);
    write_rdf(h5, "/rdf", rdf);
    h5.attribute("/rdf", "dr", rp.dr);

    if (!monosized && n > 0) {
      const double w = opt.class_width_m > 0 ? opt.class_width_m : 1e-6;
      const analysis::RadiusClasses cls = classes_for(r_min, r_max, w);
      const std::vector<std::size_t> hist = analysis::class_histogram(c, cls);
      const analysis::ClassCoordination zc = analysis::coordination_by_class(c, margin, cls);
      const std::vector<analysis::Rdf> spectra = analysis::spectral_rdf(c, margin, rp, cls);
      std::vector<double> lo(cls.count), hi(cls.count);
      json classes = json::array();
      for (std::size_t k = 0; k < cls.count; ++k) {
        lo[k] = cls.r0 + static_cast<double>(k) * cls.width;
        hi[k] = cls.r0 + static_cast<double>(k + 1) * cls.width;
        json ck{{"lo_m", lo[k]}, {"hi_m", hi[k]}, {"count", hist[k]}, {"z", zc.mean[k]},
                {"inner_box_particles", zc.counted[k]}};
        ck["rdf_peaks"] = rdf_json(spectra[k], mean_diameter, peak_window)["peaks"];
        classes.push_back(ck);
        write_rdf(h5, "/spectral/class_" + std::to_string(k), spectra[k]);
        h5.attribute("/spectral/class_" + std::to_string(k), "lo", lo[k]);
        h5.attribute("/spectral/class_" + std::to_string(k), "hi", hi[k]);
      }
      h5.doubles("/classes/lo", lo, "m");
      h5.doubles("/classes/hi", hi, "m");
      h5.counts("/classes/count", hist);
      h5.doubles("/classes/z", zc.mean, "1");
      h5.counts("/classes/counted", zc.counted);
      out["class_width_m"] = cls.width;
      out["classes"] = classes;
    }

    h5.doubles("/series/dEk_dt/time", ek_t, "s");
    h5.doubles("/series/dEk_dt/value", dek, "J s-1");
    h5.doubles("/series/kinetic_energy/time", ek_t, "s");
    h5.doubles("/series/kinetic_energy/value", ek, "J");
    h5.close();
  } catch (...) {
    std::error_code ec;
    fs::remove(h5_tmp, ec);
    throw;
  }
  fs::rename(h5_tmp, h5_path);

  if (!ek.empty()) {
    const auto peak = std::max_element(ek.begin(), ek.end());
    const auto at = static_cast<std::size_t>(peak - ek.begin());
    const auto steepest = std::min_element(dek.begin(), dek.end());
    out["kinetic_energy"] = {
        {"samples", ek.size()},
        {"final_J", ek.back()},
        {"peak_J", *peak},
        {"peak_time_s", ek_t[at]},
        {"steepest_loss_J_per_s", *steepest},
        {"steepest_loss_time_s", ek_t[static_cast<std::size_t>(steepest - dek.begin())]}};
  }
  out["arrays"] = "analysis.h5";
  const fs::path json_path = dir / "analysis.json";
  write_text_atomically(json_path, out.dump(2) + "\n");

  if (!opt.quiet) {
    std::cerr << "analyze: frame " << index << " of " << frames << " (t = " << format_time(frame.time)
              << "), N = " << n << (monosized ? ", monosized" : ", polydisperse")
              << ": z = " << z.mean << " (" << z.counted << " in the inner box), sigma = " << pd.plain
              << " (overlap-corrected " << pd.overlap_corrected << ")\n";
  }
  std::cout << json_path.string() << '\n' << h5_path.string() << '\n';
  return 0;
}

// ---- plotting scripts -------------------------------------------------------------------

fs::path self_executable() {
  std::error_code ec;
  fs::path p = fs::read_symlink("/proc/self/exe", ec);
  return ec ? fs::path() : p;
}

bool is_file(const fs::path& p) {
  std::error_code ec;
  return !p.empty() && fs::is_regular_file(p, ec);
}

// CMAKE_HOME_DIRECTORY from a CMakeCache.txt in `dir`, or "".
fs::path source_dir_from_cache(const fs::path& dir) {
  std::ifstream in(dir / "CMakeCache.txt");
  std::string line;
  const std::string key = "CMAKE_HOME_DIRECTORY:INTERNAL=";
  while (std::getline(in, line))
    if (line.rfind(key, 0) == 0) return fs::path(line.substr(key.size()));
  return {};
}

std::string find_python() {
  if (const char* env = std::getenv("DEMPACK_PYTHON"); env && *env) return env;
  if (::access("/usr/bin/python3", X_OK) == 0) return "/usr/bin/python3";
  if (const char* path = std::getenv("PATH")) {
    std::stringstream ss(path);
    std::string part;
    while (std::getline(ss, part, ':')) {
      const fs::path p = fs::path(part.empty() ? "." : part) / "python3";
      if (::access(p.c_str(), X_OK) == 0) return p.string();
    }
  }
  return {};
}

}  // namespace

std::string find_script(const std::string& script) {
  if (const char* env = std::getenv("DEMPACK_SCRIPTS"); env && *env) {
    const fs::path p = fs::path(env) / script;
    if (is_file(p)) return p.string();
  }
  const fs::path exe = self_executable();
  if (!exe.empty()) {
    for (fs::path d = exe.parent_path(); !d.empty(); d = d.parent_path()) {
      if (is_file(d / "scripts" / script)) return (d / "scripts" / script).string();
      const fs::path src = source_dir_from_cache(d);
      if (!src.empty() && is_file(src / "scripts" / script)) return (src / "scripts" / script).string();
      if (d == d.parent_path()) break;
    }
  }
#ifdef DEMPACK_SOURCE_DIR
  if (const fs::path p = fs::path(DEMPACK_SOURCE_DIR) / "scripts" / script; is_file(p)) return p.string();
#endif
  if (const fs::path p = fs::current_path() / "scripts" / script; is_file(p)) return p.string();
  return {};
}

int analyze_run(const AnalyzeOptions& opt) {
  try {
    return analyze(opt);
  } catch (const std::exception& e) {
    std::cerr << "dempack analyze: " << e.what() << '\n';
    return 1;
  }
}

int run_plot_script(const std::string& script, const std::vector<std::string>& args) {
  const std::string path = find_script(script);
  if (path.empty()) {
    std::cerr << "dempack: cannot find the plotting script '" << script
              << "' (looked in $DEMPACK_SCRIPTS, scripts/ above the executable and in its source "
                 "tree, and ./scripts); set DEMPACK_SCRIPTS to the folder that holds it\n";
    return 1;
  }
  const std::string python = find_python();
  if (python.empty()) {
    std::cerr << "dempack: python3 not found (figures need python3 with matplotlib, h5py and "
                 "numpy): run scripts/setup.sh\n";
    return 1;
  }
  if (::access(python.c_str(), X_OK) != 0) {
    std::cerr << "dempack: cannot run '" << python << "': " << std::strerror(errno)
              << " (figures need python3 with matplotlib, h5py and numpy: run scripts/setup.sh)\n";
    return 1;
  }
  const std::string exe = self_executable().string();

  std::vector<std::string> argv_s = {python, path};
  argv_s.insert(argv_s.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (auto& s : argv_s) argv.push_back(s.data());
  argv.push_back(nullptr);

  std::cout.flush();
  std::cerr.flush();
  const pid_t pid = ::fork();
  if (pid < 0) {
    std::cerr << "dempack: cannot start python3: " << std::strerror(errno) << '\n';
    return 1;
  }
  if (pid == 0) {
    if (!exe.empty()) ::setenv("DEMPACK_EXE", exe.c_str(), 1);
    ::execv(python.c_str(), argv.data());
    const std::string msg = "dempack: cannot run '" + python + "': " + std::strerror(errno) +
                            " (run scripts/setup.sh)\n";
    [[maybe_unused]] const auto w = ::write(2, msg.data(), msg.size());
    ::_exit(1);
  }
  int status = 0;
  while (::waitpid(pid, &status, 0) < 0) {
    if (errno != EINTR) {
      std::cerr << "dempack: waiting for python3 failed: " << std::strerror(errno) << '\n';
      return 1;
    }
  }
  if (WIFEXITED(status)) return WEXITSTATUS(status);
  if (WIFSIGNALED(status)) {
    std::cerr << "dempack: " << script << " was killed by signal " << WTERMSIG(status) << '\n';
    return 1;
  }
  return 1;
}

}  // namespace dempack
