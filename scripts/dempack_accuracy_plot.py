#!/usr/bin/python3
"""Cost against error of a `dempack accuracy` sweep (PNG, matplotlib Agg).

    dempack_accuracy_plot.py DIR [--quiet]   reads DIR/accuracy.csv and DIR/accuracy.json,
                                             writes DIR/accuracy.png (and says so on stderr)

One panel per error measure (packing density, coordination number, RDF, kinetic-energy
history, trajectory divergence at H/10, and the largest energy error of the undamped copy,
which follows dt more steadily than its end value, the drift). The cost is
wall seconds of stepping per simulated millisecond (median of the repeats). Each point is
a setting, coloured by knob; the reference is a star, the scene's own settings a square.
Errors that are exactly zero (the reference against itself) are drawn at the left edge
and labelled 0. The Pareto front (no other setting is both cheaper and more accurate) is
the dashed line through the circled points. The precision and mode rows repeat the scene
row and are not drawn; settings stopped by the guard are listed in the title.
"""
import csv
import json
import math
import os
import sys

try:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
except ImportError as exc:  # pragma: no cover - depends on the machine
    sys.stderr.write(
        "dempack: python3 lacks a package needed for figures (%s): run scripts/setup.sh "
        "(Debian packages python3-matplotlib)\n" % exc
    )
    sys.exit(1)

MEASURES = [
    ("err_packing_density", "|sigma - sigma_ref| at H"),
    ("err_coordination", "|z - z_ref| at H"),
    ("rdf_rms", "RMS of g(r) - g_ref(r) at H"),
    ("ke_rel_l2", "E_k history, relative L2"),
    ("divergence_short", "RMS |r - r_ref| / R_min at H/10"),
    ("energy_dev_max", "undamped energy error, max |E(t)-E(0)|/E(0)"),
]
COLOURS = {"dt": "tab:blue", "cutoff": "tab:orange", "skin": "tab:green", "sort": "tab:purple"}


def number(text):
    try:
        v = float(text)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def pareto(points):
    """Indices of the points no other point beats in both error and cost."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], math.inf
    for i in order:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


def main(argv):
    args = [a for a in argv[1:] if a != "--quiet"]
    quiet = len(args) != len(argv) - 1
    if len(args) != 1:
        sys.stderr.write(__doc__)
        return 2
    folder = args[0]
    with open(os.path.join(folder, "accuracy.csv"), newline="") as f:
        rows = list(csv.DictReader(f))
    meta = {}
    try:
        with open(os.path.join(folder, "accuracy.json")) as f:
            meta = json.load(f)
    except (OSError, ValueError):
        pass
    failed = [r["setting"] for r in rows if r["status"] != "ok"]
    rows = [r for r in rows if r["status"] == "ok" and r["knob"] in COLOURS]

    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5), constrained_layout=True)
    for ax, (key, label) in zip(axes.flat, MEASURES):
        pts = []
        for r in rows:
            e, c = number(r.get(key)), number(r.get("wall_s_per_sim_ms"))
            if e is None or c is None or c <= 0:
                continue
            pts.append((e, c, r))
        positive = [p[0] for p in pts if p[0] > 0]
        if not pts or not positive:
            ax.set_title(label)
            ax.text(0.5, 0.5, "no non-zero values", ha="center", va="center", transform=ax.transAxes)
            continue
        floor = min(positive) / 10.0
        shown = [(p[0] if p[0] > 0 else floor, p[1], p[2]) for p in pts]
        for x, c, r in shown:
            kn = r["knob"]
            marker = "*" if r["reference"] == "1" else ("s" if r["scene_row"] == "1" else "o")
            ax.scatter(x, c, color=COLOURS[kn], marker=marker, s=90 if marker == "*" else 36, zorder=3,
                       edgecolors="black" if marker != "o" else "none", linewidths=0.6)
            if kn == "dt":
                ax.annotate("%.2g" % float(r["omega0_dt"]), (x, c), textcoords="offset points", xytext=(4, 3), fontsize=6)
        front = pareto([(x, c) for x, c, _ in shown])
        fx = [shown[i][0] for i in front]
        fc = [shown[i][1] for i in front]
        ax.step(fx, fc, where="post", color="black", linestyle="--", linewidth=0.8, zorder=2)
        ax.scatter(fx, fc, s=140, facecolors="none", edgecolors="black", linewidths=0.8, zorder=4)
        ax.set_xscale("log")
        ax.set_yscale("log")
        if any(p[0] == 0 for p in pts):
            ax.axvline(floor, color="grey", linewidth=0.5)
            ax.text(floor, 0.98, " 0", fontsize=7, va="top", color="grey", transform=ax.get_xaxis_transform())
        ax.set_xlabel(label)
        ax.set_ylabel("wall s per simulated ms")
        ax.grid(True, which="both", alpha=0.25)
    present = {r["knob"] for r in rows}
    handles = [plt.Line2D([], [], color=c, marker="o", linestyle="", label=k) for k, c in COLOURS.items() if k in present]
    handles += [plt.Line2D([], [], color="grey", marker="*", linestyle="", markersize=10, label="reference"),
                plt.Line2D([], [], color="grey", marker="s", linestyle="", label="scene settings"),
                plt.Line2D([], [], color="black", linestyle="--", label="Pareto front")]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), bbox_to_anchor=(0.5, -0.04), frameon=False)
    title = "dempack accuracy: %s, N = %s, horizon %.3g ms, %s thread(s); dt points labelled omega_0 dt" % (
        meta.get("scene", "?"), meta.get("n_particles", "?"), 1e3 * float(meta.get("horizon_s", 0.0)),
        meta.get("threads", "?"))
    if failed:
        title += "\nstopped by the guard (not drawn): " + "; ".join(failed)
    fig.suptitle(title, fontsize=10)
    out = os.path.join(folder, "accuracy.png")
    fig.savefig(out, dpi=120, bbox_inches="tight")
    if not quiet:
        sys.stderr.write("wrote %s\n" % out)  # stdout carries only the output folder (dempack accuracy)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
