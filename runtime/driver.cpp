#include "runtime/files.hpp"
#include "runtime/driver.hpp"

#include <signal.h>
#include <unistd.h>

#include <algorithm>
#include <bit>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <sstream>

#include "analysis/observables.hpp"
#include "dempack_build_info.hpp"
#include "runtime/check.hpp"
#include "runtime/checkpoint.hpp"
#include "runtime/h5md.hpp"

namespace dempack {

namespace fs = std::filesystem;

std::string hash_hex(std::uint64_t h) {
  char buf[17];
  std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(h));
  return buf;
}

namespace {

using Clock = std::chrono::steady_clock;

struct Progress {
  bool tty = false, quiet = false;
  Clock::time_point start = Clock::now(), last = Clock::now();
  double last_frac = -1;
  std::size_t n = 0;

  void update(double frac, double t_sim, std::int64_t steps, bool final = false) {
    if (quiet) return;
    const auto now = Clock::now();
    const double wall = std::chrono::duration<double>(now - start).count();
    const double since = std::chrono::duration<double>(now - last).count();
    if (!final && tty && since < 0.2) return;
    if (!final && !tty && since < 10.0 && frac - last_frac < 0.1) return;
    last = now;
    last_frac = frac;
    const double rate = wall > 0 ? static_cast<double>(steps) * static_cast<double>(n) / wall : 0.0;
    const double eta = frac > 0 ? wall * (1.0 - frac) / frac : 0.0;
    char line[200];
    if (tty) {
      const int width = 30, fill = static_cast<int>(std::lround(frac * width));
      std::string bar(static_cast<std::size_t>(fill), '#');
      bar.resize(width, ' ');
      std::snprintf(line, sizeof line, "\r[%s] %5.1f%%  t = %7.3f ms  %.3g particle-steps/s  ETA %5.0f s ", bar.c_str(),
                    100 * frac, t_sim * 1e3, rate, eta);
      std::cerr << line << (final ? "\n" : "") << std::flush;
    } else {
      std::snprintf(line, sizeof line, "progress %5.1f%%  t = %.3f ms  %.3g particle-steps/s  ETA %.0f s", 100 * frac,
                    t_sim * 1e3, rate, eta);
      std::cerr << line << '\n';
    }
  }
};

double inner_margin(const SceneConfig& sc, double rmax) {
  return sc.inner_margin > 0.0 ? sc.inner_margin : 4.0 * 2.0 * rmax;
}

// SIGINT/SIGTERM: the handler only records the signal; the run loop looks at it between
// chunks of at most kSignalChunk steps.
std::atomic<int> g_signal{0};
constexpr std::int64_t kSignalChunk = 200;
extern "C" void on_stop_signal(int sig) { g_signal.store(sig, std::memory_order_relaxed); }

class SignalGuard {
 public:
  explicit SignalGuard(bool on) : on_(on) {
    if (!on_) return;
    g_signal.store(0);
    struct sigaction sa {};
    sa.sa_handler = on_stop_signal;
    sigemptyset(&sa.sa_mask);
    sa.sa_flags = 0;
    sigaction(SIGINT, &sa, &old_int_);
    sigaction(SIGTERM, &sa, &old_term_);
  }
  ~SignalGuard() {
    if (!on_) return;
    sigaction(SIGINT, &old_int_, nullptr);
    sigaction(SIGTERM, &old_term_, nullptr);
  }
  SignalGuard(const SignalGuard&) = delete;
  SignalGuard& operator=(const SignalGuard&) = delete;

 private:
  bool on_;
  struct sigaction old_int_ {}, old_term_ {};
};

// The first step at or after the next multiple of `every` seconds, strictly after `s`.
std::int64_t next_checkpoint_step(std::int64_t s, double every, double dt) {
  const double k = std::floor(static_cast<double>(s) * dt / every * (1.0 + 1e-12) + 1e-9) + 1.0;
  const auto at = static_cast<std::int64_t>(std::ceil(k * every / dt - 1e-6));
  return std::max(at, s + 1);
}

RunOutcome run_core(const SceneConfig& sc, const RunOptions& opt, const Checkpoint* resume);

}  // namespace

RunOutcome run_scene(const SceneConfig& sc, const RunOptions& opt) { return run_core(sc, opt, nullptr); }

RunOutcome resume_run(const RunOptions& opt) {
  RunOutcome out;
  const fs::path dir(opt.out_dir);
  LoadedCheckpoint loaded;
  try {
    loaded = load_checkpoint(dir);
  } catch (const CheckpointError& e) {
    std::cerr << "dempack: cannot resume: " << e.what() << '\n';
    out.exit_code = kExitBadInput;
    return out;
  }
  for (const auto& r : loaded.refused) std::cerr << "dempack: warning: refused " << r << "; using " << loaded.path << '\n';
  Checkpoint& ck = loaded.checkpoint;
  if (const std::string why = build_mismatch(ck.meta); !why.empty()) {
    std::cerr << "dempack: cannot resume from " << loaded.path << ": " << why << '\n';
    out.exit_code = kExitBadInput;
    return out;
  }
  if (ck.meta.scene_abs.empty()) {
    std::cerr << "dempack: cannot resume from " << loaded.path << ": the run was not started from a scene file\n";
    out.exit_code = kExitBadInput;
    return out;
  }
  SceneConfig sc;
  try {
    sc = parse_scene(ck.meta.scene_text, ck.meta.scene_abs, ck.meta.overrides);
  } catch (const SceneError& e) {
    std::cerr << "dempack: cannot resume: the recorded scene no longer loads: " << e.what() << '\n';
    out.exit_code = kExitBadInput;
    return out;
  }
  sc.source_path = ck.meta.scene_file;
  if (scene_fingerprint(sc) != ck.meta.scene_fingerprint) {
    std::cerr << "dempack: cannot resume from " << loaded.path << ": the scene " << ck.meta.scene_abs
              << " (or a file it includes) changed since the run started; results would differ\n";
    out.exit_code = kExitBadInput;
    return out;
  }
  if (!opt.quiet) std::cerr << "dempack: resuming " << dir.string() << " at step " << ck.engine.steps << " from " << loaded.path << '\n';
  RunOptions o = opt;
  o.force = ck.driver.force;
  o.write_trajectory = ck.driver.write_trajectory;
  o.engine.deterministic = ck.driver.deterministic;
  o.scene_overrides = ck.meta.overrides;
  if (o.checkpoint_every < 0) o.checkpoint_every = ck.driver.checkpoint_every;
  return run_core(sc, o, &ck);
}

namespace {

RunOutcome run_core(const SceneConfig& sc, const RunOptions& opt, const Checkpoint* resume) {
  RunOutcome out;
  const CheckReport check = check_scene(sc);
  if (!check.ok() && !resume) {
    for (const auto& e : check.errors) std::cerr << (opt.force ? "warning (forced): " : "dempack: refused: ") << e << '\n';
    if (!opt.force) {
      std::cerr << "dempack: `dempack check " << sc.source_path << "` explains the numbers; --force runs anyway\n";
      out.exit_code = kExitCheckRefused;
      return out;
    }
  }
  for (const auto& w : check.warnings) std::cerr << "warning: " << w << '\n';

  const fs::path dir(opt.out_dir);
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec || !fs::is_directory(dir)) {
    std::cerr << "dempack: cannot create output folder " << dir << ": " << ec.message() << '\n';
    out.exit_code = kExitError;
    return out;
  }
  if (const std::string why = write_probe(dir); !why.empty()) {  // unwritable or full: say so now
    std::cerr << "dempack: output folder " << dir.string() << " is not writable: " << why << '\n';
    out.exit_code = kExitError;
    return out;
  }
  fs::remove(dir / "summary.json", ec);  // a stale summary must not mark this run complete
  for (const char* f : {"failure.json", "last_good.bin"}) fs::remove(dir / f, ec);  // of an earlier guard stop
  if (!resume)  // checkpoints of an earlier run in this folder must not be resumed into this one
    for (const char* f : {"checkpoint.bin", "checkpoint.prev.bin", "checkpoint.tmp"}) fs::remove(dir / f, ec);
  SignalGuard signals(opt.handle_signals);

  const auto wall0 = Clock::now();
  std::unique_ptr<Simulation> sim_ptr;
  try {
    sim_ptr = resume ? std::make_unique<Simulation>(sc, resume->engine, opt.engine) : std::make_unique<Simulation>(sc, opt.engine);
  } catch (const SimulationError& e) {
    std::cerr << "dempack: " << (resume ? "cannot restore the checkpoint: " : "invalid initial state: ") << e.what() << '\n';
    out.exit_code = kExitSimulationError;
    return out;
  }
  Simulation& sim = *sim_ptr;
  const std::size_t n = sim.store().n;
  std::unique_ptr<H5mdWriter> traj;
  if (opt.write_trajectory && resume) {
    try {
      traj = H5mdWriter::reopen((dir / "trajectory.h5").string(), n, resume->driver.frames, resume->driver.samples);
    } catch (const std::exception& e) {
      std::cerr << "dempack: cannot resume: " << e.what() << '\n';
      out.exit_code = kExitBadInput;
      return out;
    }
  } else if (opt.write_trajectory) {
    traj = std::make_unique<H5mdWriter>((dir / "trajectory.h5").string(), n, sc.width, sc.height, DEMPACK_VERSION);
    traj->set_parameter("scene", sc.name);
    traj->set_parameter("scene_file", sc.source_path);
    traj->set_parameter("seed", static_cast<double>(sc.seed));
    traj->set_parameter("dt", sc.dt);
    traj->set_parameter("effects", sim.effects().describe());
  }
  const double margin = inner_margin(sc, sim.store().n ? *std::max_element(sim.store().r.begin(), sim.store().r.begin() + static_cast<std::ptrdiff_t>(n)) : 0.0);

  // Seconds spent writing output: trajectory frames, observables samples (with their
  // analysis) and checkpoints; summary.json reports them as the output phase.
  double output_s = 0.0;
  struct OutputTimer {
    double& acc;
    Clock::time_point t0 = Clock::now();
    ~OutputTimer() { acc += std::chrono::duration<double>(Clock::now() - t0).count(); }
  };
  auto write_frame = [&] {
    if (!traj) return;
    const OutputTimer timer{output_s};
    const auto o = sim.id_ordered();
    FrameView f;
    f.step = sim.steps();
    f.time = sim.time();
    f.x = o.x.data();
    f.y = o.y.data();
    f.vx = o.vx.data();
    f.vy = o.vy.data();
    f.theta = o.theta.data();
    f.omega = o.omega.data();
    f.radius = o.r.data();
    f.id = o.id.data();
    traj->append_frame(f);
  };
  struct Sample { double packing = 0, packing_corr = 0, height = 0, z = 0, ek = 0, ek_rot = 0; };
  auto measure = [&] {
    Sample s;
    const auto o = sim.id_ordered(true);
    analysis::Config c{n, o.x.data(), o.y.data(), o.r.data(), sc.width, sc.height};
    const auto pd = analysis::packing_density(c);
    s.packing = pd.plain;
    s.packing_corr = pd.overlap_corrected;
    s.height = pd.height;
    s.z = analysis::coordination(c, margin).mean;
    const auto [et, er] = sim.kinetic_energy();
    s.ek = et + er;
    s.ek_rot = er;
    return s;
  };
  auto sample_observables = [&] {
    if (!traj) return;
    const OutputTimer timer{output_s};
    const Sample s = measure();
    const auto st = sim.steps();
    const double t = sim.time();
    traj->append_observable("kinetic_energy", "J", st, t, s.ek);
    traj->append_observable("kinetic_energy_rotational", "J", st, t, s.ek_rot);
    traj->append_observable("packing_density", "1", st, t, s.packing);
    traj->append_observable("packing_density_overlap_corrected", "1", st, t, s.packing_corr);
    traj->append_observable("top_height", "m", st, t, s.height);
    traj->append_observable("coordination_number", "1", st, t, s.z);
  };

  const double dt = sc.dt;
  auto steps_of = [&](double t) { return static_cast<std::int64_t>(std::llround(t / dt)); };
  const std::int64_t total = sc.stop == StopRule::Duration ? steps_of(sc.duration) : steps_of(sc.settle_max_time);
  const std::int64_t frame_every = sc.trajectory_interval > 0 ? std::max<std::int64_t>(1, steps_of(sc.trajectory_interval)) : 0;
  const std::int64_t obs_every = sc.observables_interval > 0 ? std::max<std::int64_t>(1, steps_of(sc.observables_interval)) : 0;
  const std::int64_t settle_every = std::max<std::int64_t>(1, steps_of(sc.settle_check_interval));
  const std::int64_t progress_every = std::max<std::int64_t>(1, std::min<std::int64_t>(total / 200 + 1, 2000));

  Progress prog;
  prog.tty = isatty(STDERR_FILENO) != 0;
  prog.quiet = opt.quiet;
  prog.n = n;
  if (!opt.quiet)
    std::cerr << "dempack: " << sc.name << ", N = " << n << ", " << total << " steps max ("
              << (sc.stop == StopRule::Duration ? "fixed duration" : "until settled") << "), " << sim.threads()
              << " thread(s)" << (opt.engine.deterministic ? ", deterministic" : "") << "\n  effects: " << sim.effects().describe()
              << "\n  output: " << dir.string() << '\n';

  double peak = 0.0, t_peak = 0.0, settle_time = -1.0;
  std::uint64_t samples = 0;
  if (resume) {
    peak = resume->driver.peak_kinetic;
    t_peak = resume->driver.peak_time;
    samples = resume->driver.samples;
  } else {
    write_frame();
    if (obs_every) {
      sample_observables();
      ++samples;
    }
  }
  std::int64_t last_checkpoint = resume ? sim.steps() : -1;
  // The scene as it is now (resume reloads exactly this, see resume_run).
  std::string scene_abs, scene_text;
  if (resume) {
    scene_abs = resume->meta.scene_abs;
    scene_text = resume->meta.scene_text;
  } else if (!sc.source_path.empty()) {
    scene_abs = fs::absolute(sc.source_path).lexically_normal().string();
    scene_text = read_text_file(sc.source_path);
  }
  // A checkpoint of `engine` with the driver state it was taken with.
  auto make_checkpoint = [&](EngineState engine, double peak_k, double peak_t, std::uint64_t frames, std::uint64_t nsamples) {
    Checkpoint c;
    c.meta.version = DEMPACK_VERSION;
    c.meta.build = DEMPACK_BUILD_FLAGS;
    c.meta.scene_file = sc.source_path;
    c.meta.scene_abs = scene_abs;
    c.meta.scene_text = scene_text;
    c.meta.overrides = opt.scene_overrides;
    c.meta.scene_fingerprint = scene_fingerprint(sc);
    c.meta.seed = sc.seed;
    c.driver.peak_kinetic = peak_k;
    c.driver.peak_time = peak_t;
    c.driver.frames = frames;
    c.driver.samples = nsamples;
    c.driver.write_trajectory = opt.write_trajectory;
    c.driver.force = opt.force;
    c.driver.deterministic = opt.engine.deterministic;
    c.driver.checkpoint_every = opt.checkpoint_every > 0 ? opt.checkpoint_every : 0.0;
    c.engine = std::move(engine);
    return c;
  };
  auto save_checkpoint = [&] {
    const OutputTimer timer{output_s};
    write_checkpoint(dir, make_checkpoint(sim.save_state(), peak, t_peak, traj ? traj->frames_written() : 0, traj ? samples : 0));
    last_checkpoint = sim.steps();
  };
  // The last good state (guard stop): an in-memory copy of the full state at the start
  // of a stepping chunk, taken when at least kGoodEvery steps have passed since the last
  // one (a copy costs about one step; chunks are at most a few hundred steps). Only a
  // state that passes the guard's checks already (Simulation::passes_guard) replaces the
  // copy, so no later guard stop can reject it and one copy suffices (two were kept
  // before, 64 B per particle). Where passes_guard cannot decide (a pair beyond a list
  // due for a rebuild may have come within the bound), the old copy stays until the next
  // chunk. A copy leaves out what it can restore at the stop:
  // the radii (constant, taken from the simulation) and the wall elongations other than
  // the few non-zero ones.
  // The copy is a Simulation::Snapshot, which each thread takes of its own particles;
  // it becomes an EngineState only after a stop.
  struct GoodState {
    bool valid = false;
    Simulation::Snapshot snap;
    std::int64_t steps() const { return snap.meta.steps; }
    double peak = 0, t_peak = 0;
    std::uint64_t frames = 0, samples = 0;
    EngineState full(const Simulation& s) const {
      Simulation::SparseWalls walls;
      EngineState e = s.state_of(snap, walls);  // r and wall_delta empty: filled below
      e.r = s.id_ordered(true).r;
      for (std::size_t w = 0; w < 4; ++w) {
        e.wall_delta[w].assign(e.x.size(), 0.0);
        for (const auto& [k, d] : walls[w]) e.wall_delta[w][k] = d;
      }
      return e;
    }
  };
  constexpr std::int64_t kGoodEvery = 50;
  GoodState good_copy;
  auto keep_good_state = [&] {
    if (good_copy.valid && sim.steps() - good_copy.steps() < kGoodEvery) return;
    if (!sim.passes_guard()) return;
    good_copy = GoodState{};  // freed before the new copy is made: one copy at a time
    good_copy.valid = true;
    good_copy.snap = sim.snapshot();  // compact: no radii, sparse walls
    good_copy.peak = peak;
    good_copy.t_peak = t_peak;
    good_copy.frames = traj ? traj->frames_written() : 0;
    good_copy.samples = traj ? samples : 0;
  };
  SimulationError::Details failure_details;
  const bool periodic = opt.checkpoint_every > 0;
  std::string stop_reason = sc.stop == StopRule::Duration ? "duration" : "time_cap";
  std::string failure, checkpoint_failure;
  int stopped_by = 0;
  // The stepping loop's wall time less its output (loop_time_s): the phases with the
  // guard's last good copies, the settle checks and the progress line, what a user pays
  // per run beyond set-up and output, and what the comparison with LAMMPS's loop counts.
  const auto loop0 = Clock::now();
  const double output_before_loop = output_s;
  // setup_time_s: from the start to the loop less the output there (the first frame);
  // it holds the engine's construction with its first list build, which the phase
  // timers count as neighbor (and sort) time.
  const double setup_s = std::max(0.0, std::chrono::duration<double>(loop0 - wall0).count() - output_before_loop);
  double loop_s = 0.0;
  try {
    while (sim.steps() < total) {
      std::int64_t next = total;
      const std::int64_t s = sim.steps();
      auto upto = [&](std::int64_t every) { if (every) next = std::min(next, (s / every + 1) * every); };
      upto(frame_every);
      upto(obs_every);
      if (sc.stop == StopRule::Settled) upto(settle_every);
      upto(progress_every);
      const std::int64_t ckpt_at = periodic ? next_checkpoint_step(s, opt.checkpoint_every, dt) : -1;
      if (periodic) next = std::min(next, ckpt_at);
      if (opt.handle_signals) next = std::min(next, s + kSignalChunk);
      keep_good_state();
      sim.run_steps(next - s);
      const std::int64_t now = sim.steps();
      if (frame_every && now % frame_every == 0) write_frame();
      if (obs_every && now % obs_every == 0) {
        sample_observables();
        ++samples;
      }
      if (sc.stop == StopRule::Settled && now % settle_every == 0) {
        const auto [et, er] = sim.kinetic_energy();
        const double ek = et + er;
        if (ek > peak) {
          peak = ek;
          t_peak = sim.time();
        } else if (peak > 0.0 && ek < sc.settle_fraction * peak) {
          settle_time = sim.time();
          stop_reason = "settled";
          break;
        }
      }
      prog.update(static_cast<double>(now) / static_cast<double>(total), sim.time(), now);
      if (periodic && now == ckpt_at) {
        try {
          save_checkpoint();
        } catch (const CheckpointError& e) {  // full disk: stop, the last checkpoint stays valid
          checkpoint_failure = e.what();
          break;
        }
      }
      if (opt.handle_signals && g_signal.load(std::memory_order_relaxed) != 0) {
        stopped_by = g_signal.load();
        break;
      }
    }
  } catch (const SimulationError& e) {
    failure = e.what();
    failure_details = e.details();
  }
  loop_s = std::max(0.0, std::chrono::duration<double>(Clock::now() - loop0).count() - (output_s - output_before_loop));
  if (!checkpoint_failure.empty()) {
    if (traj) traj->close();
    std::cerr << "dempack: error: checkpoint not written: " << checkpoint_failure << "\n  stopped at step "
              << sim.steps()
              << (traj ? "; frames written so far stay readable in " + (dir / "trajectory.h5").string() : "")
              << (last_checkpoint >= 0 ? "; once there is space, resume with: dempack run --resume " + dir.string() : "")
              << '\n';
    out.exit_code = kExitError;
    return out;
  }
  if (stopped_by != 0 && failure.empty()) {
    if (!opt.quiet) std::cerr << '\n';
    int code = stopped_by == SIGTERM ? kExitRunTerminated : kExitRunInterrupted;
    try {
      if (last_checkpoint != sim.steps()) save_checkpoint();
    } catch (const CheckpointError& e) {
      std::cerr << "dempack: error: checkpoint not written: " << e.what() << '\n';
      code = kExitError;
    }
    if (traj) traj->close();
    if (code != kExitError)
      std::cerr << "dempack: interrupted at step " << sim.steps() << "; resume with: dempack run --resume " << dir.string()
                << '\n';
    out.exit_code = code;
    return out;
  }
  prog.update(static_cast<double>(sim.steps()) / static_cast<double>(std::max<std::int64_t>(total, 1)), sim.time(), sim.steps(), true);
  if (!failure.empty()) {
    if (traj) traj->close();
    // Save the last good state as DIR/last_good.bin (the checkpoint format; `--resume`
    // reads only checkpoint.bin, which this leaves alone: resuming from the good state
    // unchanged would replay the failure bit for bit) and describe the stop in
    // DIR/failure.json.
    const std::int64_t fail_step = failure_details.step >= 0 ? failure_details.step : sim.steps();
    const GoodState* good = good_copy.valid && good_copy.steps() < fail_step ? &good_copy : nullptr;
    std::string saved;
    if (good) {
      try {
        write_text_atomically(dir / "last_good.bin",
                              encode_checkpoint(make_checkpoint(good->full(sim), good->peak, good->t_peak, good->frames, good->samples)));
        saved = (dir / "last_good.bin").string();
      } catch (const std::exception& e) {
        std::cerr << "dempack: warning: last good state not saved: " << e.what() << '\n';
      }
    }
    nlohmann::json f;
    f["message"] = failure;
    f["kind"] = failure_details.kind;
    f["step"] = fail_step;
    f["time_s"] = static_cast<double>(fail_step) * dt;
    f["particle_ids"] = failure_details.ids;
    f["likely_cause"] = failure_details.cause;
    f["last_good_state"] = saved.empty() ? nlohmann::json(nullptr)
                                         : nlohmann::json{{"file", "last_good.bin"},
                                                          {"step", good->steps()},
                                                          {"time_s", static_cast<double>(good->steps()) * dt}};
    f["trajectory"] = traj ? nlohmann::json("trajectory.h5") : nlohmann::json(nullptr);
    f["scene"] = sc.name;
    f["scene_file"] = sc.source_path;
    f["seed"] = sc.seed;
    f["dt_s"] = dt;
    f["max_overlap_fraction"] = sc.max_overlap_fraction;
    f["version"] = DEMPACK_VERSION;
    bool wrote_failure = true;
    try {
      write_text_atomically(dir / "failure.json", f.dump(2) + "\n");
    } catch (const std::exception& e) {
      wrote_failure = false;
      std::cerr << "dempack: warning: failure.json not written: " << e.what() << '\n';
    }
    std::cerr << "dempack: simulation stopped: " << failure << '\n';
    if (!saved.empty())
      std::cerr << "  last good state (step " << good->steps() << ", t = " << static_cast<double>(good->steps()) * dt
                << " s) saved in " << saved << '\n';
    if (wrote_failure) std::cerr << "  details in " << (dir / "failure.json").string() << '\n';
    if (traj) std::cerr << "  frames written so far stay readable in " << (dir / "trajectory.h5").string() << '\n';
    out.exit_code = kExitSimulationError;
    return out;
  }
  if (traj && (frame_every == 0 || sim.steps() % frame_every != 0)) write_frame();
  if (traj && obs_every && sim.steps() % obs_every != 0) sample_observables();
  if (traj) traj->close();
  const double wall = std::chrono::duration<double>(Clock::now() - wall0).count();

  const Sample fin = measure();
  const auto& pt = sim.phase_times();
  std::size_t outside = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const auto& s = sim.store();
    if (s.x[i] < 0 || s.x[i] > sc.width || s.y[i] < 0 || s.y[i] > sc.height) ++outside;
  }
  nlohmann::json j;
  j["scene"] = sc.name;
  j["scene_file"] = sc.source_path;
  j["seed"] = sc.seed;
  j["threads"] = sim.threads();
  j["deterministic"] = opt.engine.deterministic;
  j["n_particles"] = n;
  j["steps"] = sim.steps();
  j["dt_s"] = dt;
  j["simulated_time_s"] = sim.time();
  j["wall_time_s"] = wall;
  j["setup_time_s"] = setup_s;
  j["loop_time_s"] = loop_s;
  j["particle_steps_per_s"] = loop_s > 0 ? static_cast<double>(sim.steps()) * static_cast<double>(n) / loop_s : 0.0;
  j["packing_density"] = fin.packing;
  j["packing_density_overlap_corrected"] = fin.packing_corr;
  j["top_height_m"] = fin.height;
  j["coordination_number"] = fin.z;
  j["inner_margin_m"] = margin;
  j["kinetic_energy_J"] = fin.ek;
  j["kinetic_energy_rotational_J"] = fin.ek_rot;
  j["state_hash"] = hash_hex(sim.state_hash());
  j["stop_rule"] = sc.stop == StopRule::Duration ? "duration" : "settled";
  j["stop_reason"] = stop_reason;
  if (sc.stop == StopRule::Settled) {
    j["peak_kinetic_energy_J"] = peak;
    j["peak_time_s"] = t_peak;
    j["settle_time_s"] = settle_time >= 0 ? nlohmann::json(settle_time) : nlohmann::json(nullptr);
    j["settle_fraction"] = sc.settle_fraction;
  }
  j["particles_outside_box"] = outside;
  j["max_relative_overlap"] = sim.max_relative_overlap();
  j["peak_relative_overlap"] = std::max(sim.peak_relative_overlap(), sim.max_relative_overlap());
  j["effects"] = sim.effects().describe();
  j["neighbor"] = {{"skin_m", sim.skin()}, {"list_builds", sim.list_builds()}, {"entries", sim.neighbors().entries()},
                   {"pair_owner", sim.pairs_owned_by_slot() ? "slot" : "id"}};
  j["engine_memory_bytes"] = sim.memory_bytes();
  // other: set-up, the guard's snapshots, the settle checks, progress and the final
  // measurement: the wall time that no phase holds.
  j["phase_times_s"] = {{"pair", pt.pair},           {"neighbor", pt.neighbor},
                        {"sort", pt.sort},           {"integrate", pt.integrate},
                        {"output", output_s},        {"other", std::max(0.0, wall - (pt.pair + pt.neighbor + pt.sort + pt.integrate) - output_s)}};
  j["placement_attempts"] = sim.placement_attempts();
  j["check"] = {{"omega_dt_pair", check.omega_dt_pair}, {"omega_dt_wall", check.omega_dt_wall}, {"passed", check.ok()}};
  j["version"] = DEMPACK_VERSION;
  j["build"] = DEMPACK_BUILD_FLAGS;
  write_text_atomically(dir / "summary.json", j.dump(2) + "\n");
  if (!opt.quiet) {
    std::cerr << "dempack: " << stop_reason << " after " << sim.steps() << " steps (" << sim.time() * 1e3 << " ms) in "
              << wall << " s; packing density " << fin.packing << ", z = " << fin.z << '\n';
    // Where the wall time went, as LAMMPS ends a run (summary.json: phase_times_s).
    std::ostringstream t;
    t << "  phase          time (s)  % of wall\n";
    for (const char* k : {"pair", "neighbor", "sort", "integrate", "output", "other"}) {
      const double v = j["phase_times_s"][k].get<double>();
      char line[96];
      std::snprintf(line, sizeof line, "  %-10s %12.6f %10.1f\n", k, v, wall > 0 ? 100.0 * v / wall : 0.0);
      t << line;
    }
    std::cerr << t.str();
  }
  std::cout << dir.string() << '\n';
  out.summary = std::move(j);
  return out;
}

}  // namespace

}  // namespace dempack
