// `dempack ensemble`: independent seeds of one scene as child processes, then aggregation.
//
// Design
//  * The scene is loaded and checked once in-process, so bad input is reported (exit 2,
//    or 3 for a refused scene) before anything is written or any child starts.
//  * Every seed is one `dempack run` child (fork + execv, no shell), its stdout and
//    stderr in DIR/seed-<k>/run.log. The parent polls its own children with
//    waitpid(pid, WNOHANG), never waitpid(-1), so it can run inside a process that has
//    other children (the test binary).
//  * Completion is marked by the run's own summary.json (written last, atomically). A
//    seed folder without it is removed and re-run from scratch; a failed seed also gets
//    DIR/seed-<k>/failed.json (exit code) so the aggregation can report it later.
//  * SIGINT/SIGTERM: the handler only sets a flag; the loop forwards the signal to the
//    running children, starts no new seed, waits for them, aggregates what completed and
//    returns 130. A second signal sends SIGKILL.
//  * Aggregation reads only summary.json and trajectory.h5 of completed seeds, so it can
//    be re-run at any time (and is what `ensemble merge` ends with). Every output file is
//    written to a temporary name and renamed.
#include "runtime/files.hpp"
#include "analysis/statistics.hpp"
#include "runtime/ensemble.hpp"
#include "runtime/timefmt.hpp"

#include "runtime/h5util.hpp"

#include <fcntl.h>
#include <hdf5.h>
#include <sched.h>
#include <signal.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <deque>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <limits>
#include <map>
#include <optional>
#include <set>
#include <sstream>
#include <stdexcept>
#include <thread>
#include <utility>

#include <nlohmann/json.hpp>

#include "dempack_build_info.hpp"
#include "runtime/check.hpp"
#include "runtime/driver.hpp"
#include "runtime/h5md.hpp"
#include "runtime/scene.hpp"

namespace dempack {
namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;
using ojson = nlohmann::ordered_json;
using Clock = std::chrono::steady_clock;

constexpr std::uint64_t kMaxSeed = static_cast<std::uint64_t>(std::numeric_limits<std::int64_t>::max());
constexpr std::size_t kMaxSeeds = 1000000;  // a sanity bound on one seed list
constexpr int kExitInterrupted = 130;

// Final values aggregated from summary.json, in output order. A key enters the
// aggregation when at least one seed has a number for it (settle_time_s only exists
// for the settled rule, and is null when the run hit the time cap).
const char* const kFinalKeys[] = {
    "packing_density",       "packing_density_overlap_corrected", "coordination_number",
    "kinetic_energy_J",      "kinetic_energy_rotational_J",       "top_height_m",
    "simulated_time_s",      "settle_time_s",                     "peak_kinetic_energy_J",
    "peak_time_s",           "steps",                             "max_relative_overlap",
    "peak_relative_overlap", "particles_outside_box",             "wall_time_s",
    "particle_steps_per_s",
};

// ---- small utilities ------------------------------------------------------------

std::string trim(const std::string& s) {
  const auto b = s.find_first_not_of(" \t");
  if (b == std::string::npos) return "";
  const auto e = s.find_last_not_of(" \t");
  return s.substr(b, e - b + 1);
}

// Plain decimal digits only (no sign, no spaces), value <= max.
bool parse_uint(const std::string& s, std::uint64_t max, std::uint64_t& out) {
  if (s.empty() || s.size() > 20) return false;
  std::uint64_t v = 0;
  for (char c : s) {
    if (c < '0' || c > '9') return false;
    const std::uint64_t d = static_cast<std::uint64_t>(c - '0');
    if (v > (max - d) / 10) return false;
    v = v * 10 + d;
  }
  out = v;
  return true;
}

int available_cores() {
  cpu_set_t set;
  CPU_ZERO(&set);
  if (sched_getaffinity(0, sizeof(set), &set) == 0) {
    const int n = CPU_COUNT(&set);
    if (n > 0) return n;
  }
  return std::max(1u, std::thread::hardware_concurrency());
}

std::string num(double v) {
  if (!std::isfinite(v)) return std::isnan(v) ? "" : (v > 0 ? "inf" : "-inf");
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}

std::string fnv1a_hex(const std::string& text) {
  std::uint64_t h = 1469598103934665603ull;
  for (unsigned char c : text) {
    h ^= c;
    h *= 1099511628211ull;
  }
  char buf[17];
  std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(h));
  return buf;
}

std::vector<std::string> last_lines(const fs::path& p, std::size_t n) {
  std::vector<std::string> lines;
  std::error_code ec;
  if (!fs::is_regular_file(p, ec)) return lines;
  std::ifstream f(p);
  std::string line;
  std::deque<std::string> tail;
  while (std::getline(f, line)) {
    tail.push_back(line);
    if (tail.size() > n) tail.pop_front();
  }
  lines.assign(tail.begin(), tail.end());
  return lines;
}

std::string format_seconds(double s) { return format_wall_time(s, 1); }

std::string seed_folder_name(std::uint64_t seed) { return "seed-" + std::to_string(seed); }

struct SeedDir {
  std::uint64_t seed;
  fs::path path;
};

// Folders DIR/seed-<k> (k plain decimal), by ascending seed.
std::vector<SeedDir> list_seed_dirs(const fs::path& dir) {
  std::vector<SeedDir> out;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    if (!e.is_directory(ec)) continue;
    const std::string name = e.path().filename().string();
    std::uint64_t k = 0;
    if (name.rfind("seed-", 0) == 0 && parse_uint(name.substr(5), kMaxSeed, k)) out.push_back({k, e.path()});
  }
  std::sort(out.begin(), out.end(), [](const SeedDir& a, const SeedDir& b) { return a.seed < b.seed; });
  return out;
}

bool is_complete(const fs::path& seed_dir) {
  std::error_code ec;
  return fs::is_regular_file(seed_dir / "summary.json", ec);
}

// ---- ensemble identity (what must agree to resume into or merge folders) ------------

// Returns "" when a and b describe the same ensemble, else the reason.
std::string identity_mismatch(const json& a, const json& b) {
  auto str = [](const json& j, const char* k) { return j.contains(k) && j[k].is_string() ? j[k].get<std::string>() : std::string(); };
  if (str(a, "scene_name") != str(b, "scene_name"))
    return "scene '" + str(a, "scene_name") + "' vs '" + str(b, "scene_name") + "'";
  const json sa = a.value("sets", json::array()), sb = b.value("sets", json::array());
  if (sa != sb) return "--set overrides " + sa.dump() + " vs " + sb.dump();
  if (a.value("deterministic", false) != b.value("deterministic", false)) return "--deterministic differs";
  const std::string ha = str(a, "scene_hash"), hb = str(b, "scene_hash");
  if (!ha.empty() && !hb.empty() && ha != hb)
    return "the scene file's text differs ('" + str(a, "scene") + "' vs '" + str(b, "scene") + "')";
  return "";
}

// ---- HDF5 (ensemble.h5 and the observable names of a trajectory) ----------------

std::vector<std::string> observable_names(const fs::path& traj) {
  std::vector<std::string> names;
  h5::H5Quiet quiet;
  const std::string p = traj.string();
  h5::H5Id file(H5Fopen(p.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose);
  if (file.get() < 0) throw std::runtime_error("cannot open " + p);
  if (H5Lexists(file.get(), "observables", H5P_DEFAULT) <= 0) return names;
  h5::H5Id group(H5Gopen2(file.get(), "observables", H5P_DEFAULT), H5Gclose);
  H5G_info_t info;
  if (group.get() < 0 || H5Gget_info(group.get(), &info) < 0) throw std::runtime_error("cannot list /observables in " + p);
  for (hsize_t i = 0; i < info.nlinks; ++i) {
    const ssize_t len = H5Lget_name_by_idx(group.get(), ".", H5_INDEX_NAME, H5_ITER_INC, i, nullptr, 0, H5P_DEFAULT);
    if (len <= 0) continue;
    std::string name(static_cast<std::size_t>(len) + 1, '\0');
    H5Lget_name_by_idx(group.get(), ".", H5_INDEX_NAME, H5_ITER_INC, i, name.data(), name.size(), H5P_DEFAULT);
    name.resize(static_cast<std::size_t>(len));
    names.push_back(name);
  }
  return names;
}

// ---- statistics -----------------------------------------------------------------

using analysis::Stat;
using analysis::stat_of;

// ---- aggregation ----------------------------------------------------------------

int aggregate(const fs::path& dir, bool quiet) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) throw SceneError("ensemble folder '" + dir.string() + "' does not exist");
  const std::optional<json> config = read_json_file(dir / "ensemble_config.json");

  struct Done {
    std::uint64_t seed;
    fs::path path;
    json summary;
  };
  std::vector<Done> done;
  ojson failed = ojson::array();
  for (const auto& sd : list_seed_dirs(dir)) {
    if (is_complete(sd.path)) {
      if (auto s = read_json_file(sd.path / "summary.json"); s && s->is_object()) {
        done.push_back({sd.seed, sd.path, std::move(*s)});
        continue;
      }
      std::cerr << "dempack ensemble: warning: " << (sd.path / "summary.json").string() << " is unreadable; seed "
                << sd.seed << " left out\n";
    }
    ojson f;
    f["seed"] = sd.seed;
    const auto status = read_json_file(sd.path / "failed.json");
    f["exit_code"] = status && status->contains("exit_code") ? ojson((*status)["exit_code"]) : ojson(nullptr);
    f["reason"] = status && status->contains("reason") && (*status)["reason"].is_string()
                      ? (*status)["reason"].get<std::string>()
                      : std::string("no summary.json (failed, interrupted, or still running)");
    std::string tail;
    for (const auto& l : last_lines(sd.path / "run.log", 5)) tail += l + "\n";
    f["log_tail"] = tail;
    failed.push_back(std::move(f));
  }

  std::string scene_name = config ? config->value("scene_name", std::string()) : std::string();
  for (const auto& d : done) {
    const std::string s = d.summary.value("scene", std::string());
    if (scene_name.empty()) scene_name = s;
    else if (!s.empty() && s != scene_name)
      throw SceneError("ensemble folder '" + dir.string() + "' mixes scenes: seed " + std::to_string(d.seed) + " is '" + s +
                       "', expected '" + scene_name + "'");
  }

  // Final values: one column per key that some seed has as a number.
  std::vector<std::string> keys;
  std::map<std::string, std::vector<double>> finals;
  for (const char* k : kFinalKeys) {
    std::vector<double> v(done.size(), std::numeric_limits<double>::quiet_NaN());
    bool any = false;
    for (std::size_t i = 0; i < done.size(); ++i) {
      const auto it = done[i].summary.find(k);
      if (it != done[i].summary.end() && it->is_number()) {
        v[i] = it->get<double>();
        any = true;
      }
    }
    if (any) {
      keys.push_back(k);
      finals[k] = std::move(v);
    }
  }

  // Time series on the union of sample steps. step -> (time of the first seed sampled
  // there, values of the seeds that have it, in seed order).
  struct Point {
    double time = 0;
    std::vector<double> values;
  };
  std::map<std::string, std::map<std::int64_t, Point>> series;
  for (const auto& d : done) {
    const fs::path traj = d.path / "trajectory.h5";
    if (!fs::is_regular_file(traj, ec)) continue;
    const double dt = d.summary.contains("dt_s") && d.summary["dt_s"].is_number() ? d.summary["dt_s"].get<double>() : 0.0;
    try {
      for (const auto& name : observable_names(traj)) {
        std::vector<double> t, v;
        if (!read_observable(traj.string(), name, t, v)) continue;
        auto& s = series[name];
        for (std::size_t i = 0; i < t.size() && i < v.size(); ++i) {
          const std::int64_t key = dt > 0 ? std::llround(t[i] / dt) : std::llround(t[i] * 1e12);
          auto [it, fresh] = s.try_emplace(key);
          if (fresh) it->second.time = t[i];
          it->second.values.push_back(v[i]);
        }
      }
    } catch (const std::exception& e) {
      std::cerr << "dempack ensemble: warning: seed " << d.seed << ": cannot read observables: " << e.what() << '\n';
    }
  }
  std::set<std::int64_t> grid;
  for (const auto& [name, s] : series)
    for (const auto& [k, p] : s) grid.insert(k);
  std::map<std::int64_t, double> grid_time;
  for (const auto& [name, s] : series)
    for (const auto& [k, p] : s) grid_time.try_emplace(k, p.time);

  // ---- ensemble.json
  ojson ej;
  ej["scene"] = scene_name;
  if (config) {
    ej["scene_file"] = config->value("scene", std::string());
    ej["sets"] = config->value("sets", json::array());
    ej["deterministic"] = config->value("deterministic", false);
  }
  ojson seeds_used = ojson::array();
  for (const auto& d : done) seeds_used.push_back(d.seed);
  ej["n_seeds"] = done.size();
  ej["seeds"] = seeds_used;
  ej["failed_seeds"] = failed;
  ojson fj = ojson::object();
  for (const auto& k : keys) {
    const Stat s = stat_of(finals[k]);
    fj[k] = {{"mean", s.mean}, {"sem", s.sem}, {"n", s.n}};
  }
  ej["finals"] = fj;
  ojson names = ojson::array();
  for (const auto& [name, s] : series) names.push_back(name);
  ej["series"] = names;
  ej["series_points"] = grid.size();
  ej["version"] = DEMPACK_VERSION;
  write_text_atomically(dir / "ensemble.json", ej.dump(2) + "\n");

  // ---- finals.csv
  {
    std::string csv = "seed";
    for (const auto& k : keys) {
      csv += ',';
      csv += k;
    }
    csv += "\n";
    for (std::size_t i = 0; i < done.size(); ++i) {
      csv += std::to_string(done[i].seed);
      for (const auto& k : keys) {
        csv += ',';
        csv += num(finals[k][i]);
      }
      csv += "\n";
    }
    write_text_atomically(dir / "finals.csv", csv);
  }

  // ---- series.csv and the per-name arrays for ensemble.h5
  struct Columns {
    std::vector<double> time, mean, sem;
    std::vector<std::int64_t> n;
  };
  std::map<std::string, Columns> columns;
  {
    std::string csv = "time";
    for (const auto& [name, s] : series) {
      for (const char* suffix : {"_mean", "_sem", "_n"}) {
        csv += ',';
        csv += name;
        csv += suffix;
      }
    }
    csv += "\n";
    for (const std::int64_t k : grid) {
      csv += num(grid_time[k]);
      for (const auto& [name, s] : series) {
        const auto it = s.find(k);
        if (it == s.end()) {
          csv += ",,,0";
          continue;
        }
        const Stat st = stat_of(it->second.values);
        csv += ',';
        csv += num(st.mean);
        csv += ',';
        csv += num(st.sem);
        csv += ',';
        csv += std::to_string(st.n);
        auto& c = columns[name];
        c.time.push_back(it->second.time);
        c.mean.push_back(st.mean);
        c.sem.push_back(st.sem);
        c.n.push_back(st.n);
      }
      csv += "\n";
    }
    write_text_atomically(dir / "series.csv", csv);
  }

  // ---- ensemble.h5
  {
    const fs::path final_path = dir / "ensemble.h5";
    const fs::path tmp = final_path.string() + ".tmp-" + std::to_string(::getpid());
    try {
      h5::H5Quiet quiet_h5;
      h5::H5Out h5(tmp.string());
      h5.string_attribute("/", "scene", scene_name);
      h5.string_attribute("/", "version", DEMPACK_VERSION);
      for (const auto& [name, c] : columns) {
        const std::string g = "/series/" + name;
        h5.doubles(g + "/time", c.time, "s");
        h5.doubles(g + "/mean", c.mean, nullptr);
        h5.doubles(g + "/sem", c.sem, nullptr);
        h5.int64s(g + "/n", c.n);
      }
      std::vector<std::int64_t> seed_col;
      for (const auto& d : done) seed_col.push_back(static_cast<std::int64_t>(d.seed));
      h5.int64s("/finals/seed", seed_col);
      for (const auto& k : keys) h5.doubles("/finals/" + k, finals[k], nullptr);
      h5.close();
    } catch (...) {
      fs::remove(tmp, ec);
      throw;
    }
    fs::rename(tmp, final_path, ec);
    if (ec) throw std::runtime_error("cannot rename " + tmp.string() + ": " + ec.message());
  }

  if (done.empty()) {
    std::cerr << "dempack ensemble: no completed seed in " << dir.string() << '\n';
    return 1;
  }
  if (!quiet) {
    std::cerr << "dempack ensemble: aggregated " << done.size() << " seed(s) of " << scene_name << " into "
              << dir.string() << " (ensemble.json, finals.csv, series.csv, ensemble.h5)";
    if (const auto it = fj.find("packing_density"); it != fj.end())
      std::cerr << "; packing density " << (*it)["mean"].get<double>() << " +- " << (*it)["sem"].get<double>();
    std::cerr << '\n';
  }
  return 0;
}

// ---- child processes ------------------------------------------------------------

volatile sig_atomic_t g_signal = 0;
volatile sig_atomic_t g_signal_count = 0;

extern "C" void on_signal(int signo) {
  g_signal = signo;
  g_signal_count = g_signal_count + 1;
}

// Installs the SIGINT/SIGTERM handler for the lifetime of the object. A signal that was
// ignored when the ensemble started (a background job of a non-interactive shell) stays
// ignored.
class SignalGuard {
 public:
  SignalGuard() {
    g_signal = 0;
    g_signal_count = 0;
    for (int i = 0; i < 2; ++i) {
      struct sigaction sa {};
      sa.sa_handler = on_signal;
      sigemptyset(&sa.sa_mask);
      sa.sa_flags = 0;  // no SA_RESTART: sleeps return early
      sigaction(kSignals[i], nullptr, &old_[i]);
      if (old_[i].sa_handler != SIG_IGN) sigaction(kSignals[i], &sa, nullptr);
    }
  }
  ~SignalGuard() {
    for (int i = 0; i < 2; ++i) sigaction(kSignals[i], &old_[i], nullptr);
  }
  SignalGuard(const SignalGuard&) = delete;
  SignalGuard& operator=(const SignalGuard&) = delete;

 private:
  static constexpr int kSignals[2] = {SIGINT, SIGTERM};
  struct sigaction old_[2];
};

struct Child {
  pid_t pid = -1;
  std::uint64_t seed = 0;
  fs::path dir;
};

// Starts `argv` with stdout and stderr to `log`, stdin from /dev/null. Returns the pid,
// or -1 (errno set) when fork fails. Only async-signal-safe calls run in the child.
pid_t spawn(const std::vector<std::string>& args, const std::string& log) {
  std::vector<char*> argv;
  for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
  argv.push_back(nullptr);
  const char* log_path = log.c_str();
  const pid_t pid = ::fork();
  if (pid != 0) return pid;
  // child
  sigset_t none;
  sigemptyset(&none);
  sigprocmask(SIG_SETMASK, &none, nullptr);
  const int fd = ::open(log_path, O_WRONLY | O_CREAT | O_TRUNC, 0644);
  if (fd >= 0) {
    ::dup2(fd, STDOUT_FILENO);
    ::dup2(fd, STDERR_FILENO);
    if (fd > STDERR_FILENO) ::close(fd);
  }
  const int in = ::open("/dev/null", O_RDONLY);
  if (in >= 0) {
    ::dup2(in, STDIN_FILENO);
    if (in > STDERR_FILENO) ::close(in);
  }
  ::execv(argv[0], argv.data());
  const char msg[] = "dempack ensemble: cannot execute the dempack binary: ";
  (void)!::write(STDERR_FILENO, msg, sizeof msg - 1);
  const char* err = std::strerror(errno);
  (void)!::write(STDERR_FILENO, err, std::strlen(err));
  (void)!::write(STDERR_FILENO, "\n", 1);
  ::_exit(127);
}

std::string resolve_binary(const std::string& given) {
  if (given.find('/') != std::string::npos) return given;
  std::error_code ec;
  const fs::path self = fs::read_symlink("/proc/self/exe", ec);
  if (!ec && !self.empty()) return self.string();
  if (!given.empty()) return given;  // last resort; execv will report the failure per seed
  throw std::runtime_error("ensemble: cannot locate the dempack binary");
}

}  // namespace

// ---- public API -----------------------------------------------------------------

std::vector<std::uint64_t> parse_seed_list(const std::string& text) {
  const std::string hint = "; expected a list like 0-9 or 0,3,5-7 of non-negative seeds";
  auto bad = [&](const std::string& why) { return SceneError("--seeds '" + text + "': " + why + hint); };
  if (trim(text).empty()) throw bad("empty seed list");
  std::vector<std::uint64_t> seeds;
  std::set<std::uint64_t> seen;
  std::size_t pos = 0;
  while (true) {
    const std::size_t comma = text.find(',', pos);
    const std::string item = trim(text.substr(pos, comma == std::string::npos ? std::string::npos : comma - pos));
    if (item.empty()) throw bad("empty item");
    std::uint64_t a = 0, b = 0;
    const std::size_t dash = item.find('-');
    if (dash == 0) throw bad("'" + item + "' is negative or malformed");
    if (dash == std::string::npos) {
      if (!parse_uint(item, kMaxSeed, a)) throw bad("'" + item + "' is not a seed");
      b = a;
    } else {
      const std::string lo = trim(item.substr(0, dash)), hi = trim(item.substr(dash + 1));
      if (!parse_uint(lo, kMaxSeed, a) || !parse_uint(hi, kMaxSeed, b))
        throw bad("'" + item + "' is not a range A-B of non-negative seeds");
      if (b < a) throw bad("range '" + item + "' is reversed");
    }
    if (b - a >= kMaxSeeds || seeds.size() + (b - a + 1) > kMaxSeeds)
      throw bad("more than " + std::to_string(kMaxSeeds) + " seeds");
    for (std::uint64_t s = a;; ++s) {
      if (!seen.insert(s).second) throw bad("seed " + std::to_string(s) + " appears twice");
      seeds.push_back(s);
      if (s == b) break;
    }
    if (comma == std::string::npos) break;
    pos = comma + 1;
  }
  return seeds;
}

void parse_shard(const std::string& text, int& k, int& n) {
  auto bad = [&](const std::string& why) {
    return SceneError("--shard '" + text + "': " + why + "; expected K/N with 0 <= K < N, e.g. 0/4");
  };
  const std::string t = trim(text);
  const std::size_t slash = t.find('/');
  if (slash == std::string::npos) throw bad("no '/'");
  std::uint64_t a = 0, b = 0;
  constexpr std::uint64_t max = static_cast<std::uint64_t>(std::numeric_limits<int>::max());
  if (!parse_uint(trim(t.substr(0, slash)), max, a) || !parse_uint(trim(t.substr(slash + 1)), max, b))
    throw bad("K and N must be non-negative integers");
  if (b == 0) throw bad("N must be at least 1");
  if (a >= b) throw bad("K must be less than N");
  k = static_cast<int>(a);
  n = static_cast<int>(b);
}

int aggregate_ensemble(const std::string& dir) { return aggregate(fs::path(dir), false); }

int run_ensemble(const EnsembleOptions& opt) {
  if (opt.seeds.empty()) throw SceneError("ensemble: no seeds given");
  if (opt.shard_n < 1 || opt.shard_k < 0 || opt.shard_k >= opt.shard_n)
    throw SceneError("ensemble: shard " + std::to_string(opt.shard_k) + "/" + std::to_string(opt.shard_n) +
                     " is out of range (0 <= K < N)");
  if (opt.jobs < 0) throw SceneError("ensemble: --jobs must be at least 1 (or 0 for the number of cores)");
  {
    std::set<std::uint64_t> seen;
    for (auto s : opt.seeds)
      if (!seen.insert(s).second) throw SceneError("ensemble: seed " + std::to_string(s) + " appears twice");
  }

  // Validate once in-process: bad input and refused scenes stop here, before any output.
  const SceneConfig sc = load_scene(opt.scene_path, opt.sets);
  const CheckReport check = check_scene(sc);
  if (!check.ok()) {
    for (const auto& e : check.errors) std::cerr << "dempack: refused: " << e << '\n';
    std::cerr << "dempack: `dempack check " << opt.scene_path << "` explains the numbers\n";
    return kExitCheckRefused;
  }
  if (!opt.quiet)
    for (const auto& w : check.warnings) std::cerr << "warning: " << w << '\n';

  const fs::path dir = opt.out_dir.empty() ? fs::path("out") / ("ensemble-" + sc.name) : fs::path(opt.out_dir);
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (!fs::is_directory(dir, ec))
    throw std::runtime_error("cannot create ensemble folder " + dir.string() + (ec ? ": " + ec.message() : ""));

  const std::string binary = resolve_binary(opt.dempack_binary);
  const int cores = available_cores();

  // Which seeds this invocation owns, and which of them still need a run.
  std::vector<std::uint64_t> selected, to_run;
  for (std::size_t i = 0; i < opt.seeds.size(); ++i)
    if (static_cast<int>(i % static_cast<std::size_t>(opt.shard_n)) == opt.shard_k) selected.push_back(opt.seeds[i]);
  for (auto s : selected)
    if (!is_complete(dir / seed_folder_name(s))) to_run.push_back(s);
  const std::size_t skipped = selected.size() - to_run.size();
  const int jobs_wanted = opt.jobs > 0 ? opt.jobs : cores;
  const int jobs = static_cast<int>(std::max<std::size_t>(1, std::min<std::size_t>(static_cast<std::size_t>(jobs_wanted), to_run.size())));
  const int threads = std::max(1, cores / jobs);

  // The folder's identity: a folder holding another scene's (or other overrides') seeds
  // must not be resumed into, since its seeds would be skipped as "complete".
  ojson config;
  config["scene"] = opt.scene_path;
  config["scene_abs"] = fs::weakly_canonical(fs::absolute(opt.scene_path), ec).string();
  config["scene_name"] = sc.name;
  config["scene_hash"] = fnv1a_hex(read_text_file(opt.scene_path));
  config["sets"] = opt.sets;
  config["deterministic"] = opt.deterministic;
  config["seeds"] = opt.seeds;
  config["shard"] = {{"k", opt.shard_k}, {"n", opt.shard_n}};
  config["selected_seeds"] = selected;
  config["jobs"] = jobs;
  config["threads_per_run"] = threads;
  config["dempack_binary"] = binary;
  config["version"] = DEMPACK_VERSION;
  if (const auto old = read_json_file(dir / "ensemble_config.json")) {
    const std::string why = identity_mismatch(*old, json::parse(config.dump()));
    if (!why.empty())
      throw SceneError("ensemble folder '" + dir.string() + "' holds a different ensemble (" + why +
                       "); choose another --out or remove the folder");
  }
  write_text_atomically(dir / "ensemble_config.json", config.dump(2) + "\n");

  const bool tty = isatty(STDERR_FILENO) != 0;
  if (!opt.quiet) {
    std::cerr << "dempack ensemble: " << sc.name << ", " << selected.size() << " seed(s)";
    if (opt.shard_n > 1) std::cerr << " in shard " << opt.shard_k << "/" << opt.shard_n;
    std::cerr << ", " << skipped << " already complete, " << to_run.size() << " to run, " << jobs << " at a time x "
              << threads << " thread(s)\n  folder: " << dir.string() << '\n';
  }

  // ---- run the seeds
  SignalGuard signals;
  const auto t0 = Clock::now();
  std::deque<std::uint64_t> queue(to_run.begin(), to_run.end());
  std::vector<Child> running;
  std::vector<std::uint64_t> failed;
  std::size_t finished_ok = 0, finished = 0;
  int forwarded = 0;  // signals forwarded so far (1: the signal itself, 2: SIGKILL)
  auto last_progress = Clock::now() - std::chrono::hours(1);
  bool progress_line_open = false;

  auto elapsed = [&] { return std::chrono::duration<double>(Clock::now() - t0).count(); };
  // On a terminal: one line rewritten in place; otherwise one line per finished seed.
  auto progress = [&](const std::string& event) {
    if (opt.quiet) return;
    const auto now = Clock::now();
    if (event.empty() && (!tty || now - last_progress < std::chrono::milliseconds(500))) return;
    last_progress = now;
    const double el = elapsed();
    const std::size_t remaining = to_run.size() - finished;
    const double eta = finished > 0 ? el / static_cast<double>(finished) * static_cast<double>(remaining) : -1.0;
    std::ostringstream line;
    line << "ensemble: ";
    if (!tty && !event.empty()) line << event << " -- ";
    line << skipped + finished_ok << "/" << selected.size() << " done, " << failed.size() << " failed, "
         << running.size() << " running, elapsed " << format_seconds(el) << ", ETA "
         << (remaining == 0 ? "0 s" : format_seconds(eta));
    if (tty) {
      std::cerr << '\r' << line.str() << "\033[K" << std::flush;
      progress_line_open = true;
    } else {
      std::cerr << line.str() << '\n';
    }
  };
  auto end_progress_line = [&] {
    if (progress_line_open) {
      std::cerr << '\n';
      progress_line_open = false;
    }
  };
  auto report_failure = [&](std::uint64_t seed, const fs::path& sdir, int code, const std::string& what) {
    end_progress_line();
    std::cerr << "dempack ensemble: seed " << seed << " failed (" << what << ")";
    const auto tail = last_lines(sdir / "run.log", 8);
    if (!tail.empty()) {
      std::cerr << "; last lines of " << (sdir / "run.log").string() << ":\n";
      for (const auto& l : tail) std::cerr << "    " << l << '\n';
    } else {
      std::cerr << '\n';
    }
    try {
      write_text_atomically(sdir / "failed.json", ojson{{"seed", seed}, {"exit_code", code}, {"reason", what}}.dump(2) + "\n");
    } catch (const std::exception&) {
    }
  };

  while (true) {
    if (g_signal != 0) {
      const int count = g_signal_count;
      const int want = count >= 2 ? 2 : 1;
      if (forwarded < want) {
        if (forwarded == 0) {
          end_progress_line();
          std::cerr << "dempack ensemble: interrupted; stopping " << running.size()
                    << " running seed(s), completed seeds are kept\n";
        }
        for (const auto& c : running) ::kill(c.pid, want == 2 ? SIGKILL : static_cast<int>(g_signal));
        forwarded = want;
      }
      queue.clear();
    }
    while (!queue.empty() && static_cast<int>(running.size()) < jobs) {
      const std::uint64_t seed = queue.front();
      queue.pop_front();
      const fs::path sdir = dir / seed_folder_name(seed);
      fs::remove_all(sdir, ec);  // an incomplete folder is re-run from scratch
      fs::create_directories(sdir, ec);
      if (!fs::is_directory(sdir, ec)) {
        failed.push_back(seed);
        ++finished;
        end_progress_line();
        std::cerr << "dempack ensemble: seed " << seed << " failed (cannot create " << sdir.string() << ")\n";
        continue;
      }
      std::vector<std::string> args = {binary,       "run",     opt.scene_path,
                                       "--seed",     std::to_string(seed),
                                       "--out",      sdir.string(),
                                       "--threads",  std::to_string(threads),
                                       "--quiet"};
      for (const auto& s : opt.sets) {
        args.push_back("--set");
        args.push_back(s);
      }
      if (opt.deterministic) args.push_back("--deterministic");
      const pid_t pid = spawn(args, (sdir / "run.log").string());
      if (pid < 0) {
        failed.push_back(seed);
        ++finished;
        report_failure(seed, sdir, -1, std::string("fork failed: ") + std::strerror(errno));
        continue;
      }
      running.push_back({pid, seed, sdir});
    }
    if (running.empty() && queue.empty()) break;

    bool reaped = false;
    for (std::size_t i = 0; i < running.size();) {
      int status = 0;
      const pid_t r = ::waitpid(running[i].pid, &status, WNOHANG);
      if (r == 0 || (r < 0 && errno == EINTR)) {
        ++i;
        continue;
      }
      const Child c = running[i];
      running.erase(running.begin() + static_cast<std::ptrdiff_t>(i));
      reaped = true;
      ++finished;
      int code = -1;
      std::string what;
      if (r < 0) {
        what = std::string("lost track of the process: ") + std::strerror(errno);
      } else if (WIFEXITED(status)) {
        code = WEXITSTATUS(status);
        what = "exit code " + std::to_string(code);
      } else if (WIFSIGNALED(status)) {
        code = 128 + WTERMSIG(status);
        what = std::string("killed by signal ") + std::to_string(WTERMSIG(status)) + " (" + strsignal(WTERMSIG(status)) + ")";
      }
      if (code == 0 && is_complete(c.dir)) {
        ++finished_ok;
        progress("seed " + std::to_string(c.seed) + " done");
        continue;
      }
      if (code == 0) what = "exit code 0 but no summary.json";
      if (forwarded > 0 && !is_complete(c.dir)) {
        end_progress_line();
        try {
          write_text_atomically(c.dir / "failed.json",
                           ojson{{"seed", c.seed}, {"exit_code", code}, {"reason", "interrupted (" + what + ")"}}.dump(2) + "\n");
        } catch (const std::exception&) {
        }
        if (!opt.quiet) std::cerr << "dempack ensemble: seed " << c.seed << " stopped (" << what << "); it will re-run on resume\n";
        continue;
      }
      failed.push_back(c.seed);
      report_failure(c.seed, c.dir, code == 0 ? 1 : code, what);
      progress("seed " + std::to_string(c.seed) + " failed");
    }
    if (!reaped) {
      progress("");
      struct timespec ts {0, 50 * 1000 * 1000};
      ::nanosleep(&ts, nullptr);  // returns early on a signal
    }
  }
  end_progress_line();
  const bool interrupted = forwarded > 0;

  if (!opt.quiet || !failed.empty()) {
    std::cerr << "dempack ensemble: " << skipped + finished_ok << "/" << selected.size() << " seed(s) complete";
    if (skipped) std::cerr << " (" << skipped << " skipped as already complete)";
    if (!failed.empty()) {
      std::cerr << ", " << failed.size() << " failed:";
      for (auto s : failed) std::cerr << ' ' << s;
    }
    std::cerr << ", " << format_seconds(elapsed()) << '\n';
  }

  bool any_complete = false;
  for (const auto& sd : list_seed_dirs(dir)) any_complete = any_complete || is_complete(sd.path);
  if (any_complete) aggregate(dir, opt.quiet);
  else if (!opt.quiet) std::cerr << "dempack ensemble: no completed seed to aggregate yet\n";
  std::cout << dir.string() << '\n';
  if (interrupted) return kExitInterrupted;
  return failed.empty() ? kExitOk : kExitError;
}

int merge_ensembles(const std::vector<std::string>& dirs, const std::string& out_dir) {
  if (dirs.empty()) throw SceneError("ensemble merge: no folders given");
  std::error_code ec;
  const fs::path out = out_dir.empty() ? fs::path(dirs.front()) : fs::path(out_dir);
  auto same_folder = [&](const fs::path& a, const fs::path& b) {
    std::error_code e;
    return fs::exists(a, e) && fs::exists(b, e) && fs::equivalent(a, b, e);
  };

  // Sources in order: the output folder first when it already exists (its seeds are
  // kept), then every given folder once.
  std::vector<fs::path> sources;
  if (fs::is_directory(out, ec)) sources.push_back(out);
  for (const auto& d : dirs) {
    const fs::path p(d);
    if (!fs::is_directory(p, ec)) throw SceneError("ensemble merge: '" + d + "' is not a folder");
    bool dup = false;
    for (const auto& s : sources) dup = dup || same_folder(s, p);
    if (!dup) sources.push_back(p);
  }

  // Identity: every folder with an ensemble_config.json must describe the same ensemble.
  std::optional<json> ref;
  fs::path ref_dir;
  for (const auto& s : sources) {
    const auto c = read_json_file(s / "ensemble_config.json");
    if (!c) continue;
    if (!ref) {
      ref = c;
      ref_dir = s;
      continue;
    }
    const std::string why = identity_mismatch(*ref, *c);
    if (!why.empty())
      throw SceneError("ensemble merge: '" + s.string() + "' and '" + ref_dir.string() +
                       "' are different ensembles (" + why + "); refusing to mix them");
  }

  // Plan: seed -> folder it comes from (first source wins); scene names must agree.
  struct Pick {
    fs::path from;
    std::string hash;
  };
  std::map<std::uint64_t, Pick> complete;
  std::map<std::uint64_t, fs::path> incomplete;
  std::string scene_name = ref ? ref->value("scene_name", std::string()) : std::string();
  std::string scene_from = ref_dir.string();
  for (const auto& s : sources) {
    for (const auto& sd : list_seed_dirs(s)) {
      if (!is_complete(sd.path)) {
        incomplete.try_emplace(sd.seed, sd.path);
        continue;
      }
      const auto sum = read_json_file(sd.path / "summary.json");
      if (!sum) {
        std::cerr << "dempack ensemble merge: warning: unreadable " << (sd.path / "summary.json").string() << "; skipped\n";
        incomplete.try_emplace(sd.seed, sd.path);
        continue;
      }
      const std::string name = sum->value("scene", std::string());
      if (scene_name.empty()) {
        scene_name = name;
        scene_from = sd.path.string();
      } else if (!name.empty() && name != scene_name) {
        throw SceneError("ensemble merge: " + sd.path.string() + " is a run of scene '" + name + "' but " + scene_from +
                         " holds scene '" + scene_name + "'; refusing to mix scenes");
      }
      const std::string hash = sum->value("state_hash", std::string());
      const auto it = complete.find(sd.seed);
      if (it == complete.end()) {
        complete.emplace(sd.seed, Pick{sd.path, hash});
        continue;
      }
      if (same_folder(it->second.from, sd.path)) continue;
      std::cerr << "dempack ensemble merge: warning: seed " << sd.seed << " is in both " << it->second.from.string()
                << " and " << sd.path.string() << "; keeping the first"
                << (hash == it->second.hash ? " (same final state)" : " (their final states differ!)") << '\n';
    }
  }

  fs::create_directories(out, ec);
  if (!fs::is_directory(out, ec)) throw std::runtime_error("cannot create " + out.string());

  auto copy_files = [&](const fs::path& from, const fs::path& to, bool complete_run) {
    const fs::path tmp = to.string() + ".merge-tmp-" + std::to_string(::getpid());
    fs::remove_all(tmp);
    fs::create_directories(tmp);
    for (const auto& e : fs::directory_iterator(from)) {
      if (!e.is_regular_file()) continue;
      const std::string name = e.path().filename().string();
      if (name == "summary.json") continue;
      if (!complete_run && name != "run.log" && name != "failed.json") continue;
      fs::copy_file(e.path(), tmp / name, fs::copy_options::overwrite_existing);
    }
    if (complete_run) fs::copy_file(from / "summary.json", tmp / "summary.json", fs::copy_options::overwrite_existing);
    fs::remove_all(to);
    fs::rename(tmp, to);
  };

  std::size_t copied = 0;
  for (const auto& [seed, pick] : complete) {
    const fs::path dst = out / seed_folder_name(seed);
    if (same_folder(pick.from, dst)) continue;
    copy_files(pick.from, dst, true);
    ++copied;
  }
  // Seeds that failed everywhere: carry their log (and exit code) so they are reported,
  // and a later `dempack ensemble ... --out OUT` re-runs them.
  for (const auto& [seed, from] : incomplete) {
    if (complete.count(seed)) continue;
    const fs::path dst = out / seed_folder_name(seed);
    if (fs::exists(dst, ec)) continue;
    copy_files(from, dst, false);
  }

  ojson config = ref ? ojson::parse(ref->dump()) : ojson::object();
  if (!ref) config["scene_name"] = scene_name;
  config.erase("shard");
  config.erase("selected_seeds");
  ojson seeds = ojson::array();
  for (const auto& [seed, pick] : complete) seeds.push_back(seed);
  config["seeds"] = seeds;
  ojson from = ojson::array();
  for (const auto& d : dirs) from.push_back(fs::absolute(d, ec).string());
  config["merged_from"] = from;
  write_text_atomically(out / "ensemble_config.json", config.dump(2) + "\n");

  std::cerr << "dempack ensemble merge: " << complete.size() << " completed seed(s) from " << sources.size()
            << " folder(s), " << copied << " copied into " << out.string() << '\n';
  const int rc = aggregate(out, false);
  std::cout << out.string() << '\n';
  return rc;
}

}  // namespace dempack
