#!/usr/bin/env python3
"""Cost per particle-step and memory per particle against N (performance issue, "Scale").

The paper's monosized soft scene (scenes/paper-mono-soft.toml) with N disks in a box
widened at the paper's aspect (300 x 500 um for 5000 disks, both sides x sqrt(N/5000)),
so the fill stays the same. Each N runs twice, for a short and a longer duration, and
the cost is the *difference* of the two runs' stepping-loop time (summary.json's
loop_time_s; the sum of the phase timers pair, neighbour, sort and integrate where a
binary predates it) over the extra particle-steps.
Placement, set-up and output are outside the loop timers, and the difference also
removes the first steps' warm-up. (The child's CPU time was used before: at N = 5000
the window's 45 ms drowned in the run-to-run variation of placement.) Peak memory
is the child's maximum resident set size; the engine's own share (particle storage,
neighbour list, rebuild buffers: summary.json engine_memory_bytes) is given beside it.

The window is the first fraction of a millisecond after placement (the disks are
falling and meet few contacts), the same state for every N. The taller boxes carry a
heavier pile than `dempack check` accepts for a settled bed (the floor overlap of the
bottom disks), which does not matter for this window: the runs use --force.

Usage: bench/scale.py [--n 5000,50000,500000,1000000] [--short-ms 0.1] [--long-ms 0.4]
                      [--repeats 3] [--threads 1] [--binary build/dempack] [--out out/scale]
"""
import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run_once(binary, n, ms, threads, workdir):
    f = math.sqrt(n / 5000.0)
    out = os.path.join(workdir, f"n{n}-{ms}")
    args = [binary, "run", os.path.join(ROOT, "scenes", "paper-mono-soft.toml"), "--force", "--quiet",
            "--no-trajectory", "--threads", str(threads), "--out", out,
            "--set", f"particles.count={n}",
            "--set", f'box.width="{300.0 * f:.6f} um"',
            "--set", f'box.height="{500.0 * f:.6f} um"',
            "--set", f'run.duration="{ms} ms"']
    p = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, _, ru = os.wait4(p.pid, 0)
    err = p.stderr.read().decode(errors="replace")
    p.stderr.close()
    summary_path = os.path.join(out, "summary.json")
    if not os.path.exists(summary_path):
        sys.exit(f"scale: run N={n}, {ms} ms failed:\n{err}")
    with open(summary_path) as fh:
        s = json.load(fh)
    loop = s.get("loop_time_s") or sum(s["phase_times_s"][k] for k in ("pair", "neighbor", "sort", "integrate"))
    return {"cpu_s": ru.ru_utime + ru.ru_stime, "loop_s": loop, "maxrss_bytes": ru.ru_maxrss * 1024, "steps": s["steps"],
            "entries": s["neighbor"]["entries"], "wall_s": s["wall_time_s"],
            "engine_bytes": s.get("engine_memory_bytes")}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", default="5000,50000,500000,1000000")
    ap.add_argument("--short-ms", type=float, default=0.1)
    ap.add_argument("--long-ms", type=float, default=0.4)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--binary", default=os.path.join(ROOT, "build", "dempack"))
    ap.add_argument("--out", default=os.path.join(ROOT, "out", "scale"))
    a = ap.parse_args()
    if not os.access(a.binary, os.X_OK):
        sys.exit(f"scale: {a.binary} is not an executable (build first: bash scripts/build.sh)")
    if not (0 < a.short_ms < a.long_ms):
        sys.exit(f"scale: need 0 < --short-ms ({a.short_ms}) < --long-ms ({a.long_ms})")
    if a.repeats < 1:
        sys.exit(f"scale: --repeats must be at least 1, got {a.repeats}")
    ns = [int(x) for x in a.n.split(",") if x]
    os.makedirs(a.out, exist_ok=True)
    rows = []
    with tempfile.TemporaryDirectory(prefix="dempack-scale-") as work:
        for n in ns:
            costs, rss, eng = [], [], []
            for rep in range(a.repeats):
                short = run_once(a.binary, n, a.short_ms, a.threads, work)
                long_ = run_once(a.binary, n, a.long_ms, a.threads, work)
                extra = (long_["steps"] - short["steps"]) * n
                costs.append((long_["loop_s"] - short["loop_s"]) / extra)
                rss.append(long_["maxrss_bytes"])
                eng.append(long_["engine_bytes"] or 0)
                print(f"scale: N = {n}, repeat {rep + 1}/{a.repeats}: {costs[-1] * 1e9:.1f} ns per particle-step, "
                      f"peak RSS {rss[-1] / 2**20:.1f} MiB", file=sys.stderr)
            rows.append({"n": n, "loop_ns_per_particle_step": statistics.median(costs) * 1e9,
                         "all_ns": [c * 1e9 for c in costs], "peak_rss_bytes": max(rss),
                         "rss_bytes_per_particle": max(rss) / n, "engine_bytes_per_particle": max(eng) / n,
                         "threads": a.threads})
    base = rows[0]["loop_ns_per_particle_step"]
    # Memory per particle without the process's fixed part (code, libraries, HDF5): the
    # slope of peak RSS between the two largest N.
    slope = None
    if len(rows) >= 2 and rows[-1]["n"] != rows[-2]["n"]:
        slope = (rows[-1]["peak_rss_bytes"] - rows[-2]["peak_rss_bytes"]) / (rows[-1]["n"] - rows[-2]["n"])
    lines = ["| N | loop ns per particle-step (median) | relative to N = %d | peak RSS (MiB) | RSS / N (bytes) "
             "| engine / N (bytes) |" % rows[0]["n"],
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['n']} | {r['loop_ns_per_particle_step']:.1f} | {r['loop_ns_per_particle_step'] / base:.2f}x | "
                     f"{r['peak_rss_bytes'] / 2**20:.1f} | {r['rss_bytes_per_particle']:.0f} | "
                     f"{r['engine_bytes_per_particle']:.0f} |")
    if slope is not None:
        lines.append("")
        lines.append(f"Marginal memory (slope of peak RSS between the two largest N): {slope:.0f} bytes per particle.")
    text = "\n".join(lines) + "\n"
    print(text)
    with open(os.path.join(a.out, "scale.md"), "w") as fh:
        fh.write(text)
    with open(os.path.join(a.out, "scale.json"), "w") as fh:
        json.dump({"rows": rows, "marginal_bytes_per_particle": slope, "short_ms": a.short_ms,
                   "long_ms": a.long_ms}, fh, indent=2)


if __name__ == "__main__":
    main()
