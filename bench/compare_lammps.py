#!/usr/bin/env python3
"""Side-by-side benchmark: LAMMPS (Debian's `lammps`) against dempack on the paper scene.

Runs both engines on the same initial states (../shared/peers/lammps/{mono,poly}.csv),
alternating engine by engine inside each repeat so that machine noise hits both alike,
and prints the median loop time, particle-steps per second and the ratio per scene and
thread/rank count. Installs lammps with apt-get if it is missing.

Differences that remain (see README, Performance): LAMMPS has one friction coefficient
(dempack runs mu_s = mu_d = 0.5 here), its gran/hooke/history damping scales with the
pair's effective mass (exact for monosized pairs; damping is negligible in this scene),
and its LJ overlay also acts inside contact (dempack's attraction stops at contact).

Besides the loop table it prints where each engine's loop goes: LAMMPS's end-of-run
sections (Pair, Neigh, Modify, ...) against dempack's phase times, and the list builds.

Each repeat is another trajectory of the same scene: repeat r runs both engines with
k_n x (1 + 1e-12 r). The bed is chaotic, so a change in the last bits of any force (a
new rounding in a kernel, another compiler) changes the trajectory, and with it the
number of list builds by up to +-5% (docs/performance.md, "Session 19"): one trajectory's
time carries that lottery, and medians over several trajectories average it out.
--same-trajectory runs every repeat from the unperturbed scene instead.

Usage: bench/compare_lammps.py [--repeats 3] [--threads 1,2] [--scenes mono-soft,...]
                                [--steps 15000] [--out out/compare] [--same-trajectory]
       bench/compare_lammps.py --render out/compare/compare.json [--plot phases.png] | --self-test
"""
import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PEERS = os.path.join(os.path.dirname(ROOT), "shared", "peers", "lammps")

# scene: (LAMMPS -var settings, dempack scene file, dempack overrides, initial CSV)
SCENES = {
    "mono-soft": ([], "paper-mono-soft.toml", [], "mono"),
    "mono-hard": (["kn", "1e12"], "paper-mono-hard.toml", [], "mono"),
    "poly-soft": (["data", "poly.data"], "paper-poly-soft.toml", [], "poly"),
    "poly-hard": (["data", "poly.data", "kn", "1e12"], "paper-poly-hard.toml", [], "poly"),
    "mono-soft-lj": (["lj", "1"], "paper-mono-soft-eps10.toml", [], "mono"),
}


def ensure_lammps():
    if shutil.which("lmp"):
        return
    print("compare: installing lammps (apt-get)", file=sys.stderr)
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    subprocess.run(["apt-get", "install", "-y", "-q", "lammps"], check=True, env=env)


def scene_kn(scene):
    """The scene's k_n (N/m), as its LAMMPS settings give it (the deck's default 1e11)."""
    v = SCENES[scene][0]
    return float(next((v[k + 1] for k in range(0, len(v), 2) if v[k] == "kn"), "1e11"))


def repeat_kn(scene, r, same):
    """Repeat r's k_n: the scene's, times (1 + 1e-12 r) unless every repeat is the same trajectory."""
    return scene_kn(scene) if same else scene_kn(scene) * (1.0 + 1e-12 * r)


def lammps_vars(scene, steps, kn=None):
    """The deck's -var settings (name, value, ...) for a scene, with this repeat's k_n."""
    v = SCENES[scene][0]
    if kn is not None:  # in place of the scene's own
        v = [x for k in range(0, len(v), 2) if v[k] != "kn" for x in v[k:k + 2]] + ["kn", repr(kn)]
    return v + ["pstyle", "1", "steps", str(steps)]


def run_lammps(scene, ranks, steps, workdir, kn=None):
    vars_ = lammps_vars(scene, steps, kn)
    args = ["lmp", "-nocite", "-in", "in.paper-calibrated", "-log", "run.log", "-screen", "none"]
    for k in range(0, len(vars_), 2):
        args += ["-var", vars_[k], vars_[k + 1]]
    if ranks > 1:
        args += ["-var", "procs", f"{ranks} 1 1"]
        args = ["mpirun", "-np", str(ranks), "--bind-to", "core"] + args
    env = dict(os.environ, OMP_NUM_THREADS="1", OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    subprocess.run(args, cwd=workdir, check=True, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    log = open(os.path.join(workdir, "run.log")).read()
    m = re.search(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms", log)
    if not m:
        raise RuntimeError("no 'Loop time' line in the LAMMPS log")
    lost = re.search(r"CHECK: final N = (\d+)", log)
    return float(m.group(1)), int(m.group(4)), int(lost.group(1)) if lost else None, lammps_phases(log)


def lammps_phases(log):
    """The end-of-run table's average seconds per section (Pair, Neigh, Comm, Output,
    Modify, Other) and the neighbour list builds, from a LAMMPS log; None where absent."""
    ph = {}
    for sec in ("Pair", "Neigh", "Comm", "Output", "Modify"):
        m = re.search(rf"^{sec}\s*\|\s*[0-9.eE+-]+\s*\|\s*([0-9.eE+-]+)\s*\|", log, re.M)
        if m:
            ph[sec] = float(m.group(1))
    m = re.search(r"^Other\s*\|\s*\|\s*([0-9.eE+-]+)", log, re.M)
    if m:
        ph["Other"] = float(m.group(1))
    m = re.search(r"Neighbor list builds = (\d+)", log)
    if m:
        ph["builds"] = int(m.group(1))
    return ph if {"Pair", "Neigh", "Modify"} <= ph.keys() else None


def run_dempack(binary, scene, threads, steps, outdir, kn=None):
    _, scene_file, sets, csv = SCENES[scene]
    if kn is not None:
        sets = list(sets) + [f"contact.kn={repr(kn)} N/m"]
    args = [binary, "run", os.path.join(ROOT, "scenes", scene_file), "--threads", str(threads), "--quiet",
            "--no-trajectory", "--out", outdir,
            "--set", f"particles.csv={os.path.join(PEERS, csv + '.csv')}",
            "--set", "contact.mu_s=0.5", "--set", "contact.mu_d=0.5",
            "--set", "run.stop=duration", "--set", f"run.duration={steps} us"]
    for s in sets:
        args += ["--set", s]
    subprocess.run(args, check=True, stdout=subprocess.DEVNULL)
    j = json.load(open(os.path.join(outdir, "summary.json")))
    pt = j["phase_times_s"]
    # The stepping loop as LAMMPS's "Loop time" counts its own: everything between set-up
    # and the end but the output (which both runs turn off). Before loop_time_s existed the
    # four phases were used, which left out the guard's scans and copies (about 4% of a
    # one-thread mono-soft loop).
    loop = j.get("loop_time_s") or sum(pt[k] for k in ("pair", "neighbor", "sort", "integrate"))
    phases = {"pair": pt["pair"], "neighbor": pt["neighbor"] + pt["sort"], "integrate": pt["integrate"],
              "builds": j.get("neighbor", {}).get("list_builds")}
    return loop, j["n_particles"], j["particles_outside_box"], j["threads"], phases


def core_to_core_ns(bench):
    """Round trip of a cache line between CPUs 0 and 1 (BM_CoreToCore), or None.

    On a VM the host may place the two vCPUs on one core complex (about 85 ns) or on two
    (about 400 ns), and the two-thread rows depend on it (docs/performance.md)."""
    if not os.path.exists(bench) or (os.cpu_count() or 1) < 2:
        return None
    try:
        out = subprocess.run([bench, "--benchmark_filter=BM_CoreToCore", "--benchmark_format=json"],
                             capture_output=True, text=True, check=True, timeout=60).stdout
        return float(json.loads(out)["benchmarks"][0]["round_trip_ns"])
    except (subprocess.SubprocessError, OSError, ValueError, KeyError, IndexError):
        return None


def two_cpu_ceiling(bench):
    """The machine's own two-CPU gain for work that shares nothing (BM_TwoCpuCeiling):
    (multiply-add chains, gathers from L2), or None. 2.0 is a second CPU that is a whole
    free core; an engine's two-thread gain cannot beat it."""
    if not os.path.exists(bench) or (os.cpu_count() or 1) < 2:
        return None
    try:
        out = subprocess.run([bench, "--benchmark_filter=BM_TwoCpuCeiling", "--benchmark_format=json"],
                             capture_output=True, text=True, check=True, timeout=60).stdout
        b = json.loads(out)["benchmarks"][0]
        return [float(b["gain_fma"]), float(b["gain_gather"])]
    except (subprocess.SubprocessError, OSError, ValueError, KeyError, IndexError):
        return None


def render(header, scenes, threads, times, n_of, steps, phases=None):
    """The markdown table and its rows from the loop times of every repeat.

    The machine's speed drifts within minutes, by as much as the engines differ, and a
    drift hits whichever runs it meets. The ratio column therefore takes the ratio
    within each repeat (LAMMPS's run and dempack's, one right after the other) and
    reports the median of those, with their range; the loop columns are the medians of
    each engine's own runs. The same for dempack's own gain on more threads, from its
    runs in the same repeat."""
    rows = []
    for s in scenes:
        for t in threads:
            lt, dt = times[(s, t, "lammps")], times[(s, t, "dempack")]
            lm, dm = statistics.median(lt), statistics.median(dt)
            per = [x / y for x, y in zip(lt, dt)]
            n = n_of[(s, t)]
            rows.append({"scene": s, "threads_or_ranks": t, "lammps_loop_s": lm, "dempack_loop_s": dm,
                         "lammps_particle_steps_per_s": n * steps / lm, "dempack_particle_steps_per_s": n * steps / dm,
                         "ratio_of_medians": lm / dm, "ratio": statistics.median(per), "ratio_min": min(per),
                         "ratio_max": max(per), "repeats": len(per), "n": n})
    lines = [header, "", "| scene | threads/ranks | LAMMPS loop (s) | dempack loop (s) | LAMMPS p-steps/s | dempack p-steps/s "
             "| dempack / LAMMPS | range over repeats |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scene']} | {r['threads_or_ranks']} | {r['lammps_loop_s']:.2f} | {r['dempack_loop_s']:.2f} | "
                     f"{r['lammps_particle_steps_per_s']:.3g} | {r['dempack_particle_steps_per_s']:.3g} | {r['ratio']:.2f}x | "
                     f"{r['ratio_min']:.2f}-{r['ratio_max']:.2f} |")
    gains = []
    for sc in scenes:
        if 1 in threads:
            for t in threads:
                if t > 1:
                    g = [x / y for x, y in zip(times[(sc, 1, "dempack")], times[(sc, t, "dempack")])]
                    gains.append(f"{sc} {statistics.median(g):.2f}x on {t} ({min(g):.2f}-{max(g):.2f})")
    lines += ["", "Loop columns: medians of each engine's runs (LAMMPS: its Loop time; dempack: loop_time_s, "
              "its stepping loop less output). Ratio and gain: medians (and range) of the "
              "ratios within each repeat, whose runs are adjacent in time."]
    if gains:
        lines += ["", "dempack's own gain over its one-thread loop: " + ", ".join(gains) + "."]
    if phases:
        lines += ["", phase_table(scenes, threads, phases)]
    return "\n".join(lines) + "\n", rows


def phase_median(phases, key, name):
    """The median over the repeats of one phase (or the list builds) of one engine's runs
    of one scene and thread count; None where no repeat has it."""
    v = [p[name] for p in phases.get(key, []) if p and p.get(name) is not None]
    return statistics.median(v) if v else None


def phase_table(scenes, threads, phases):
    """Where each engine's loop goes: LAMMPS's end-of-run sections against dempack's
    phase times, medians over the repeats, with the ratio of the medians per phase.

    Pair is the pair forces (dempack: the pair kernel; its sums are in the finish pass);
    Neigh the neighbour lists (dempack: rebuilds with the Morton re-sort and the guard's
    scan of each new list); Modify the
    fixes (integration, gravity, damping, walls), which dempack's finish pass does with
    the pair sums. LAMMPS's Comm, Output and Other are listed apart."""
    def med(key, name):
        return phase_median(phases, key, name)

    def cell(lv, dv):
        if lv is None or dv is None:
            return "n/a | n/a"
        return f"{lv:.2f} / {dv:.2f} | {lv / dv:.1f}x" if dv > 0 else f"{lv:.2f} / {dv:.2f} | n/a"

    out = ["Where the loop goes (seconds, medians over the repeats; LAMMPS / dempack, and their ratio):", "",
           "| scene | threads/ranks | pair forces | ratio | neighbour lists | ratio | integration and walls | ratio "
           "| LAMMPS Comm + Output + Other | list builds (LAMMPS / dempack) |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for sc in scenes:
        for t in threads:
            lk, dk = (sc, t, "lammps"), (sc, t, "dempack")
            if not phases.get(lk) or not phases.get(dk):
                continue
            rest = [sum(p.get(k, 0.0) for k in ("Comm", "Output", "Other")) for p in phases[lk] if p]
            lb, db = med(lk, "builds"), med(dk, "builds")
            builds = f"{lb:.0f} / {db:.0f}" if lb is not None and db is not None else "n/a"
            rest_s = f"{statistics.median(rest):.2f}" if rest else "n/a"
            out.append(f"| {sc} | {t} | {cell(med(lk, 'Pair'), med(dk, 'pair'))} | {cell(med(lk, 'Neigh'), med(dk, 'neighbor'))} "
                       f"| {cell(med(lk, 'Modify'), med(dk, 'integrate'))} | {rest_s} | {builds} |")
    return "\n".join(out)


def rerender(path, plot=None):
    """Prints the table of an earlier run's compare.json again (with this script's
    statistics), without running anything."""
    try:
        d = json.load(open(path))
        d["raw"], d["rows"], d["header"]
    except (OSError, ValueError, KeyError) as e:
        sys.exit(f"compare: --render {path}: not a compare.json of this script ({e})")
    times, n_of, scenes, threads = {}, {}, [], []
    for k, v in d["raw"].items():
        sc, t, eng = k.rsplit("/", 2)
        times[(sc, int(t), eng)] = v
        if sc not in scenes:
            scenes.append(sc)
        if int(t) not in threads:
            threads.append(int(t))
    for r in d["rows"]:
        n_of[(r["scene"], r["threads_or_ranks"])] = r["n"]
    steps = d.get("steps") or int(re.search(r"; (\d+) steps", d["header"]).group(1))
    phases = {}
    for k, v in d.get("phases", {}).items():  # absent in the files of earlier versions
        sc, t, eng = k.rsplit("/", 2)
        phases[(sc, int(t), eng)] = v
    md, _ = render(d["header"], scenes, threads, times, n_of, steps, phases)
    print(md)
    if plot and phases:
        plot_phases(scenes, threads, phases, plot)


def plot_phases(scenes, threads, phases, path):
    """Stacked bars of each engine's loop by phase (medians over the repeats), one panel
    per thread/rank count: LAMMPS's Pair, Neigh, Modify and the rest beside dempack's
    pair, neighbour and finish-pass times. Needs matplotlib; says so and returns False
    where it is missing."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("compare: no figure: matplotlib is missing (Debian: apt-get install python3-matplotlib, "
              "and run this script with /usr/bin/python3)", file=sys.stderr)
        return False

    def med(key, name):
        v = phase_median(phases, key, name)
        return 0.0 if v is None else v

    parts = [("pair forces", "Pair", "pair", "#4c72b0"), ("neighbour lists", "Neigh", "neighbor", "#dd8452"),
             ("integration, walls (dempack: with the pair sums)", "Modify", "integrate", "#55a868")]
    fig, axes = plt.subplots(1, len(threads), figsize=(5.2 * len(threads), 4.2), squeeze=False)
    for ax, t in zip(axes[0], threads):
        xs = []
        for i, sc in enumerate(scenes):
            for j, eng in enumerate(("lammps", "dempack")):
                key = (sc, t, eng)
                if not phases.get(key):
                    continue
                x = 3 * i + j
                xs.append((x, sc, eng))
                bottom = 0.0
                for label, lk, dk, color in parts:
                    v = med(key, lk if eng == "lammps" else dk)
                    ax.bar(x, v, bottom=bottom, color=color, label=label if (i, j) == (0, 0) else None,
                           hatch="//" if eng == "lammps" else None, edgecolor="white")
                    bottom += v
                if eng == "lammps":
                    rest = statistics.median([sum(p.get(k, 0.0) for k in ("Comm", "Output", "Other"))
                                              for p in phases[key] if p] or [0.0])
                    ax.bar(x, rest, bottom=bottom, color="#8c8c8c", hatch="//", edgecolor="white",
                           label="LAMMPS Comm, Output, Other" if i == 0 else None)
        ax.set_xticks([x for x, _, _ in xs])
        ax.set_xticklabels([f"{sc}\n{'LAMMPS' if eng == 'lammps' else 'dempack'}" for _, sc, eng in xs],
                           rotation=90, fontsize=7)
        ax.set_ylabel("loop time (s)")
        ax.set_title(f"{t} thread{'s' if t > 1 else ''} / rank{'s' if t > 1 else ''} (hatched: LAMMPS)")
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"compare: wrote {path}", file=sys.stderr)
    return True


# The end of a LAMMPS (29 Sep 2021, Debian 12) log of this deck (paper mono-soft, 15000 steps, 1 rank), for
# --self-test.
SAMPLE_LOG = """Loop time of 5.32242 on 1 procs for 15000 steps with 5000 atoms

MPI task timing breakdown:
Section |  min time  |  avg time  |  max time  |%varavg| %total
---------------------------------------------------------------
Pair    | 2.0839     | 2.0839     | 2.0839     |   0.0 | 39.15
Neigh   | 0.71949    | 0.71949    | 0.71949    |   0.0 | 13.52
Comm    | 0.01883    | 0.01883    | 0.01883    |   0.0 |  0.35
Output  | 0.038215   | 0.038215   | 0.038215   |   0.0 |  0.72
Modify  | 2.3133     | 2.3133     | 2.3133     |   0.0 | 43.46
Other   |            | 0.1487     |            |       |  2.79

Total # of neighbors = 28391
Neighbor list builds = 1775
Dangerous builds = 0
"""


def self_test():
    """Checks the log parser and the tables on the sample (no engine is run)."""
    ph = lammps_phases(SAMPLE_LOG)
    want = {"Pair": 2.0839, "Neigh": 0.71949, "Comm": 0.01883, "Output": 0.038215, "Modify": 2.3133, "Other": 0.1487,
            "builds": 1775}
    assert ph == want, f"lammps_phases: {ph} != {want}"
    assert lammps_phases("Loop time of 1 on 1 procs for 1 steps with 1 atoms\n") is None
    key = ("mono-soft", 1)
    times = {key + ("lammps",): [5.32242, 5.5], key + ("dempack",): [1.6, 1.5]}
    phases = {key + ("lammps",): [ph, ph], key + ("dempack",): [{"pair": 0.5, "neighbor": 0.7, "integrate": 0.5, "builds": 831}] * 2}
    md, rows = render("header", ["mono-soft"], [1], times, {key: 5000}, 15000, phases)
    assert abs(rows[0]["ratio"] - statistics.median([5.32242 / 1.6, 5.5 / 1.5])) < 1e-12, rows[0]
    line = next(l for l in md.splitlines() if l.startswith("| mono-soft | 1 | 2.08 / 0.50"))
    cols = [c.strip() for c in line.strip("|").split("|")]
    assert cols[3] == "4.2x" and cols[4] == "0.72 / 0.70" and cols[5] == "1.0x" and cols[7] == "4.6x", cols
    assert cols[8] == "0.21" and cols[9] == "1775 / 831", cols
    # Each repeat's k_n: the scene's, then 1e-12 more per repeat, in both engines' settings.
    assert repeat_kn("mono-hard", 0, False) == 1e12 and repeat_kn("mono-hard", 3, True) == 1e12
    assert repeat_kn("poly-soft", 2, False) == 1e11 * (1 + 2e-12) != 1e11
    v = lammps_vars("poly-hard", 100, repeat_kn("poly-hard", 1, False))
    assert v.count("kn") == 1 and float(v[v.index("kn") + 1]) == 1e12 * (1 + 1e-12) and "poly.data" in v, v
    assert lammps_vars("mono-soft", 100) == ["pstyle", "1", "steps", "100"]
    md_old, _ = render("header", ["mono-soft"], [1], times, {key: 5000}, 15000)  # files without phases
    assert "Where the loop goes" not in md_old
    try:
        import matplotlib  # noqa: F401  (the figure is checked where it can be drawn)
        png = os.path.join(tempfile.mkdtemp(prefix="dempack-compare-test-"), "phases.png")
        assert plot_phases(["mono-soft"], [1], phases, png) and os.path.getsize(png) > 1000, "no figure"
        shutil.rmtree(os.path.dirname(png), ignore_errors=True)
    except ImportError:
        print("compare: self-test: matplotlib missing, figure not checked", file=sys.stderr)
    print("compare: self-test passed")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--steps", type=int, default=15000)
    ap.add_argument("--out", default=os.path.join(ROOT, "out", "compare"))
    ap.add_argument("--dempack", default=os.path.join(ROOT, "build", "dempack"))
    ap.add_argument("--bench", default=os.path.join(ROOT, "build", "dempack_bench"),
                    help="the benchmark binary, for the core-to-core latency recorded with each repeat")
    ap.add_argument("--render", metavar="COMPARE_JSON",
                    help="print the table of an earlier run's compare.json again, and run nothing")
    ap.add_argument("--self-test", action="store_true", help="check the parsers and tables on a sample, run nothing")
    ap.add_argument("--plot", metavar="PNG", help="also draw each engine's loop by phase (default after a run: "
                    "OUT/compare_phases.png, if matplotlib is there)")
    ap.add_argument("--same-trajectory", action="store_true",
                    help="run every repeat from the unperturbed scene (default: repeat r with k_n x (1 + 1e-12 r))")
    a = ap.parse_args()
    if a.self_test:
        self_test()
        return
    if a.render:
        rerender(a.render, a.plot)
        return
    scenes = a.scenes.split(",")
    for s in scenes:
        if s not in SCENES:
            sys.exit(f"compare: unknown scene '{s}' (known: {', '.join(SCENES)})")
    threads = [int(t) for t in a.threads.split(",")]
    if not os.path.exists(a.dempack):
        sys.exit(f"compare: {a.dempack} not found: build first (scripts/build.sh)")
    if not os.path.isdir(PEERS):
        sys.exit(f"compare: the LAMMPS reference folder {PEERS} is missing")
    ensure_lammps()
    os.makedirs(a.out, exist_ok=True)
    work = tempfile.mkdtemp(prefix="dempack-compare-")
    for f in os.listdir(PEERS):
        shutil.copy(os.path.join(PEERS, f), work)

    times = {}  # (scene, threads, engine) -> [loop seconds]
    phases = {}  # (scene, threads, engine) -> [per-phase seconds and list builds of each repeat]
    info = {}
    t0 = time.time()
    total = a.repeats * len(scenes) * len(threads)
    done = 0
    c2c = [core_to_core_ns(a.bench)]  # before the first repeat, then after each
    ceil = [two_cpu_ceiling(a.bench)] if 2 in threads else []
    for r in range(a.repeats):
        for s in scenes:
            for t in threads:
                kn = repeat_kn(s, r, a.same_trajectory)
                lt, n, kept, lph = run_lammps(s, t, a.steps, work, kn)
                times.setdefault((s, t, "lammps"), []).append(lt)
                phases.setdefault((s, t, "lammps"), []).append(lph)
                dt, dn, outside, dthreads, dph = run_dempack(a.dempack, s, t, a.steps, os.path.join(work, "dempack"), kn)
                times.setdefault((s, t, "dempack"), []).append(dt)
                phases.setdefault((s, t, "dempack"), []).append(dph)
                info[(s, t)] = {"n": n, "lammps_final_n": kept, "dempack_outside": outside, "dempack_threads": dthreads}
                done += 1
                print(f"compare: [{done}/{total}] repeat {r + 1} {s} x{t}: LAMMPS {lt:.2f} s, dempack {dt:.2f} s "
                      f"({time.time() - t0:.0f} s elapsed)", file=sys.stderr)
        c2c.append(core_to_core_ns(a.bench))
        if 2 in threads:
            ceil.append(two_cpu_ceiling(a.bench))

    machine = subprocess.run(["uname", "-srm"], capture_output=True, text=True).stdout.strip()
    cpu = ""
    try:
        cpu = next(l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name"))
    except (OSError, StopIteration):
        pass
    header = (f"Measured {time.strftime('%Y-%m-%d')} on {cpu or 'unknown CPU'} ({os.cpu_count()} cores, {machine}); "
              f"{a.steps} steps, median of {a.repeats} alternating repeats"
              + (", every repeat the same trajectory." if a.same_trajectory else
                 ", repeat r with k_n x (1 + 1e-12 r) in both engines (each repeat another trajectory)."))
    known = [round(v) for v in c2c if v is not None]
    if known:
        header += (f" Core-to-core round trip (BM_CoreToCore) before the first repeat and after each: "
                   f"{', '.join(str(v) for v in known)} ns.")
    got = [c for c in ceil if c is not None]
    if got:
        header += (" The two CPUs' own gain on work that shares nothing (BM_TwoCpuCeiling: multiply-adds, "
                   "gathers), at the same times: "
                   f"{', '.join(f'{c[0]:.2f}/{c[1]:.2f}' for c in got)}.")
    n_of = {(s, t): info[(s, t)]["n"] for s in scenes for t in threads}
    md, rows = render(header, scenes, threads, times, n_of, a.steps, phases)
    for r in rows:
        r.update(info[(r["scene"], r["threads_or_ranks"])])
    print(md)
    open(os.path.join(a.out, "compare.md"), "w").write(md)
    json.dump({"header": header, "steps": a.steps, "same_trajectory": a.same_trajectory,
               "kn_factor_per_repeat": [1.0 if a.same_trajectory else 1.0 + 1e-12 * r for r in range(a.repeats)], "rows": rows, "core_to_core_round_trip_ns": c2c, "two_cpu_ceiling": ceil,
               "raw": {f"{k[0]}/{k[1]}/{k[2]}": v for k, v in times.items()},
               "phases": {f"{k[0]}/{k[1]}/{k[2]}": v for k, v in phases.items()}},
              open(os.path.join(a.out, "compare.json"), "w"), indent=2)
    print(f"compare: wrote {a.out}/compare.md and compare.json", file=sys.stderr)
    plot_phases(scenes, threads, phases, a.plot or os.path.join(a.out, "compare_phases.png"))
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
