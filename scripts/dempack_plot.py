#!/usr/bin/python3
"""Figures of a dempack run or ensemble (PNG, matplotlib Agg).

    dempack_plot.py DIR              DIR is a RUN_DIR (trajectory.h5) or an ENSEMBLE_DIR
                                     (ensemble.json); figures go to DIR/figures/
    dempack_plot.py --pair-law OUT   only the pair law of SPEC section 4 (paper Fig. 1)

RUN_DIR figures: sigma(t) (plain and overlap-corrected), top height h(t), z(t), E_k(t)
(log scale), dE_k/dt, z against sigma, an overview of all series, the RDF of the analysed
frame in both normalisations (d, sqrt(3) d and 2d marked for monosized packings), the
spectral RDFs with the class-frequency histogram as an inset and z per radius class
(polydisperse), snapshots at t = 0, 1, 3, 7 ms (paper Figs. 2 and 3) and the pair law.
The RDFs come from RUN_DIR/analysis.h5; when it is missing (or older than the
trajectory) and the script was started by `dempack plot`, it runs `dempack analyze` first.

ENSEMBLE_DIR figures: the same time series as the mean over seeds with a shaded band of
+-1 standard error (series.csv), dE_k/dt from each seed's own series, and the RDFs,
spectra and per-class z averaged over the seeds that have an analysis.h5 (seeds without
one are skipped and listed). Prints every file written.
"""
import argparse
import csv
import glob
import json
import math
import os
import subprocess
import sys

try:
    import numpy as np
    import h5py
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
except ImportError as exc:  # pragma: no cover - depends on the machine
    sys.stderr.write(
        "dempack: python3 lacks a package needed for figures (%s): run scripts/setup.sh "
        "(Debian packages python3-numpy python3-matplotlib python3-h5py)\n" % exc
    )
    sys.exit(1)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import dempack_snapshot as snapshot  # noqa: E402

UM = 1e6
MS = 1e3
DPI = 150
SNAPSHOT_TIMES = (0.0, 1e-3, 3e-3, 7e-3)  # paper Figs. 2 and 3

plt.rcParams.update({
    "figure.dpi": DPI,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "legend.frameon": False,
    "font.size": 9,
})

# Observable name -> (axis label, scale factor, log y)
SERIES = {
    "packing_density": (r"packing density $\sigma$", 1.0, False),
    "packing_density_overlap_corrected": (r"$\sigma$ (overlap-corrected)", 1.0, False),
    "top_height": (r"top height $h$ ($\mu$m)", UM, False),
    "coordination_number": (r"coordination number $z$ (inner box)", 1.0, False),
    "kinetic_energy": (r"kinetic energy $E_k$ (J)", 1.0, True),
    "kinetic_energy_rotational": (r"rotational $E_k$ (J)", 1.0, True),
}
TIME_LABEL = "time t (ms)"


def fail(message):
    sys.stderr.write("dempack plot: %s\n" % message)
    sys.exit(1)


def note(message):
    sys.stderr.write("dempack plot: %s\n" % message)


class Writer:
    """Saves figures into one folder and records what was written."""

    def __init__(self, folder):
        self.folder = folder
        os.makedirs(folder, exist_ok=True)
        self.written = []

    def save(self, fig, name):
        path = os.path.join(self.folder, name)
        fig.savefig(path, dpi=DPI, bbox_inches="tight", pad_inches=0.06)
        plt.close(fig)
        self.written.append(path)
        print(path, flush=True)
        return path


# ---- pair law (SPEC 4, paper Fig. 1) ------------------------------------------------------

def pair_law_figure(cutoff=3.0):
    """Phi/eps and F (R_i+R_j)/eps against d/(R_i+R_j); F = -dPhi/dd (> 0 repulsive)."""
    s = 2.0 ** (-1.0 / 6.0)  # sigma_ij / (R_i + R_j)

    def phi(x):
        q = (s / x) ** 6
        return 4.0 * (q * q - q)

    def force(x):
        return 24.0 / s * (2.0 * (s / x) ** 13 - (s / x) ** 7)

    x_in = np.linspace(0.93, 1.0, 200)
    x_on = np.linspace(1.0, cutoff, 800)
    x_out = np.array([cutoff, cutoff * 1.08])
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(5.2, 5.6), sharex=True)
    for ax, f, label in ((a1, phi, r"$\Phi/\varepsilon$"),
                         (a2, force, r"$F\,(R_i+R_j)/\varepsilon$")):
        ax.plot(x_in, f(x_in), color="0.6", linestyle=":", label="inside contact (not applied: contact law)")
        ax.plot(x_on, f(x_on), color="#1f77b4", linewidth=1.8, label="applied, $R_i+R_j < d < r_c$")
        ax.plot([cutoff, cutoff], [f(cutoff), 0.0], color="#1f77b4", linewidth=0.8, linestyle="--")
        ax.plot(x_out, [0.0, 0.0], color="#1f77b4", linewidth=1.8)
        ax.axhline(0.0, color="black", linewidth=0.6)
        ax.axvline(1.0, color="0.4", linewidth=0.7, linestyle="--")
        ax.axvline(cutoff, color="#d62728", linewidth=0.7, linestyle="--")
        ax.set_ylabel(label)
    a1.set_ylim(-1.15, 0.8)
    a2.set_ylim(-3.2, 4.0)
    a1.annotate("minimum $-\\varepsilon$ at contact", xy=(1.0, -1.0), xytext=(1.35, -0.85),
                arrowprops=dict(arrowstyle="->", lw=0.7), fontsize=8)
    a2.annotate("$r_c = %g\\,(R_i+R_j)$ (truncated, unshifted)" % cutoff, xy=(cutoff, 0.0),
                xytext=(1.7, 2.2), arrowprops=dict(arrowstyle="->", lw=0.7), fontsize=8)
    a1.text(1.01, 0.6, "contact", fontsize=8, color="0.3")
    a1.legend(loc="center right", fontsize=7)
    a2.text(2.95, -2.6, r"$F = -d\Phi/dd$ ($F > 0$: repulsive, $F < 0$: attractive)",
            fontsize=8, ha="right")
    a2.set_xlabel(r"$d/(R_i+R_j)$")
    a1.set_title(r"Pair law: $\Phi = 4\varepsilon[(\sigma_{ij}/d)^{12}-(\sigma_{ij}/d)^{6}]$, "
                 r"$\sigma_{ij}=2^{-1/6}(R_i+R_j)$", fontsize=9)
    a2.set_xlim(0.93, cutoff * 1.08)
    fig.tight_layout()
    return fig


# ---- reading --------------------------------------------------------------------------

def read_observables(traj_path):
    out = {}
    with h5py.File(traj_path, "r") as f:
        if "observables" not in f:
            return out
        for name, group in f["observables"].items():
            n = min(group["time"].shape[0], group["value"].shape[0])
            out[name] = (group["time"][:n], group["value"][:n])
    return out


def derivative(t, f):
    """Same scheme as analysis::time_derivative: 3-point central inside, 3-point one-sided
    at the ends (numpy.gradient, edge_order 2); repeated times collapse to the last."""
    t = np.asarray(t, dtype=float)
    f = np.asarray(f, dtype=float)
    if t.size:
        keep = np.append(np.diff(t) > 0, True)
        t, f = t[keep], f[keep]
    if t.size < 2:
        return t, np.zeros_like(t)
    if t.size == 2:
        d = (f[1] - f[0]) / (t[1] - t[0])
        return t, np.array([d, d])
    return t, np.gradient(f, t, edge_order=2)


def read_analysis(path):
    """analysis.h5 (+ analysis.json beside it) as plain dicts and arrays."""
    a = {}
    with h5py.File(path, "r") as f:
        a["rdf"] = {k: f["rdf"][k][()] for k in ("r", "g", "g_paper", "count")}
        a["frame"] = {k: float(v) for k, v in f["frame"].attrs.items()} if "frame" in f else {}
        if "classes" in f:
            a["classes"] = {k: f["classes"][k][()] for k in f["classes"].keys()}
            a["spectral"] = []
            for k in range(len(a["classes"]["lo"])):
                g = f["spectral/class_%d" % k]
                a["spectral"].append({n: g[n][()] for n in ("r", "g", "g_paper", "count")})
        if "series/dEk_dt" in f:
            a["dEk_dt"] = (f["series/dEk_dt/time"][()], f["series/dEk_dt/value"][()])
    jpath = os.path.join(os.path.dirname(path), "analysis.json")
    a["json"] = {}
    if os.path.isfile(jpath):
        with open(jpath) as fj:
            a["json"] = json.load(fj)
    a["monosized"] = bool(a["json"].get("monosized", a["frame"].get("monosized", 0.0) > 0.5))
    a["diameter"] = float(a["json"].get("mean_diameter_m", a["frame"].get("mean_diameter", 0.0)))
    return a


def ensure_analysis(run_dir):
    """analysis.h5 of run_dir, running `dempack analyze` when started by the CLI."""
    h5 = os.path.join(run_dir, "analysis.h5")
    traj = os.path.join(run_dir, "trajectory.h5")
    stale = os.path.isfile(h5) and os.path.getmtime(h5) < os.path.getmtime(traj)
    if os.path.isfile(h5) and not stale:
        return h5
    exe = os.environ.get("DEMPACK_EXE")
    if not exe:
        note("%s analysis.h5 in %s: run `dempack analyze %s` for the RDF figures"
             % ("stale" if stale else "no", run_dir, run_dir))
        return h5 if stale else None
    note("running `dempack analyze %s`" % run_dir)
    r = subprocess.run([exe, "analyze", run_dir], stdout=subprocess.DEVNULL)
    if r.returncode != 0 or not os.path.isfile(h5):
        note("`dempack analyze` failed (exit %d): RDF figures skipped" % r.returncode)
        return None
    return h5


# ---- figure pieces ----------------------------------------------------------------------

def series_axes(ax, name, t, y, sem=None, label=None, color=None, linestyle="-"):
    ylabel, scale, logy = SERIES.get(name, (name, 1.0, False))
    t = np.asarray(t) * MS
    y = np.asarray(y, dtype=float) * scale
    if logy:  # zeros (a bed at rest at t = 0) have no place on a log axis
        y = np.where(y > 0, y, np.nan)
    line, = ax.plot(t, y, color=color, linestyle=linestyle, linewidth=1.3, label=label)
    if sem is not None:
        s = np.nan_to_num(np.asarray(sem) * scale)
        ax.fill_between(t, y - s, y + s, color=line.get_color(), alpha=0.25, linewidth=0,
                        label=None if label is None else r"$\pm 1$ s.e.m.")
    if logy:
        positive = y[np.isfinite(y) & (y > 0)]
        if positive.size:
            ax.set_yscale("log")
    ax.set_xlabel(TIME_LABEL)
    ax.set_ylabel(ylabel)
    return line


def single(figsize=(5.2, 3.5)):
    fig, ax = plt.subplots(figsize=figsize)
    return fig, ax


def rdf_figure(r, g_paper, g, diameter, monosized, title, band_paper=None, band_g=None):
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.6))
    r_um = np.asarray(r) * UM
    step = dict(where="mid", linewidth=1.2, color="#1f77b4")
    for ax, y, band, ylabel in ((a1, g_paper, band_paper, r"$g(r)$, paper normalisation ($\sum g = 1$, P14)"),
                                (a2, g, band_g, r"$g(r)$, ideal-gas normalisation ($\to 1$)")):
        ax.step(r_um, y, **step, label="mean over seeds" if band is not None else None)
        if band is not None:
            ax.fill_between(r_um, y - band, y + band, step="mid", color="#1f77b4", alpha=0.25,
                            linewidth=0, label=r"$\pm 1$ s.e.m.")
        ax.set_xlabel(r"$r$ ($\mu$m)")
        ax.set_ylabel(ylabel)
        ax.set_xlim(0, r_um[-1] + 0.5 * (r_um[1] - r_um[0]) if r_um.size > 1 else 1)
        ax.set_ylim(bottom=0)
        if monosized and diameter > 0:
            d = diameter * UM
            for x, lab, c in ((d, "$d$", "#d62728"), (math.sqrt(3) * d, r"$\sqrt{3}\,d$", "#2ca02c"),
                              (2 * d, "$2d$", "#9467bd")):
                ax.axvline(x, color=c, linestyle="--", linewidth=0.8, label="%s = %.2f $\\mu$m" % (lab, x))
        elif diameter > 0:
            ax.axvline(diameter * UM, color="#d62728", linestyle="--", linewidth=0.8,
                       label=r"mean diameter $\bar d$ = %.2f $\mu$m" % (diameter * UM))
        ax.legend(fontsize=7, loc="upper right")
    a2.axhline(1.0, color="black", linewidth=0.6)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig


def class_labels(lo, hi):
    return ["[%g,%g%s" % (a * UM, b * UM, "]" if k == len(lo) - 1 else ")")
            for k, (a, b) in enumerate(zip(lo, hi))]


def spectral_figure(spectra, lo, hi, counts, title, bands=None, count_err=None):
    """Spectral RDFs (one curve per class) in both normalisations; the class-frequency
    histogram as an inset of the first panel."""
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10.5, 4.0))
    n = len(spectra)
    colours = matplotlib.colormaps["viridis"](np.linspace(0.0, 0.9, max(n, 1)))
    labels = class_labels(lo, hi)
    for k, s in enumerate(spectra):
        if s is None:
            continue
        r = np.asarray(s["r"]) * UM
        for ax, key in ((a1, "g_paper"), (a2, "g")):
            y = np.asarray(s[key])
            ax.plot(r, y, marker="o", markersize=2.5, linewidth=1.1, color=colours[k],
                    label=r"$R\in$ %s $\mu$m" % labels[k])
            if bands is not None and bands[k] is not None:
                b = np.asarray(bands[k][key])
                ax.fill_between(r, y - b, y + b, color=colours[k], alpha=0.18, linewidth=0)
    a1.set_ylabel(r"spectral $g(r)$, paper normalisation")
    a2.set_ylabel(r"spectral $g(r)$, ideal-gas normalisation")
    a2.axhline(1.0, color="black", linewidth=0.6)
    for ax, room in ((a1, 1.75), (a2, 1.5)):  # head room for the inset and the legend
        ax.set_xlabel(r"$r$ ($\mu$m)")
        top = max([np.nanmax(s[key]) for s in spectra if s is not None
                   for key in (("g_paper",) if ax is a1 else ("g",)) if np.size(s[key])] + [1e-12])
        ax.set_ylim(0, top * room)
        ax.set_xlim(left=0)
    a2.legend(fontsize=7, loc="upper right", ncol=2, title="reference class", title_fontsize=7)
    inset = a1.inset_axes([0.56, 0.63, 0.41, 0.3])
    x = np.arange(len(counts))
    total = float(np.sum(counts)) if np.sum(counts) > 0 else 1.0
    inset.bar(x, np.asarray(counts) / total, color=colours[: len(counts)], edgecolor="black",
              linewidth=0.4, yerr=None if count_err is None else np.asarray(count_err) / total,
              error_kw=dict(lw=0.6, capsize=1.5))
    inset.set_xticks(x)
    inset.set_xticklabels([("%g" % (a * UM)) + "-" + ("%g" % (b * UM)) for a, b in zip(lo, hi)],
                          fontsize=6, rotation=0)
    inset.set_xlabel(r"$R$ ($\mu$m)", fontsize=6, labelpad=1)
    inset.set_ylabel("frequency", fontsize=6, labelpad=1)
    inset.tick_params(labelsize=6)
    inset.set_title("class histogram (all particles)", fontsize=6)
    inset.grid(False)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig


def add_class_z_inset(ax, lo, hi, z, z_err=None):
    inset = ax.inset_axes([0.09, 0.56, 0.34, 0.36])  # upper left: z(sigma) rises to the right
    x = np.arange(len(z))
    colours = matplotlib.colormaps["viridis"](np.linspace(0.0, 0.9, max(len(z), 1)))
    inset.bar(x, z, color=colours[: len(z)], edgecolor="black", linewidth=0.4,
              yerr=z_err, error_kw=dict(lw=0.6, capsize=1.5))
    inset.set_xticks(x)
    inset.set_xticklabels(["%g" % ((a + b) / 2 * UM) for a, b in zip(lo, hi)], fontsize=6)
    inset.set_xlabel(r"class centre $R$ ($\mu$m)", fontsize=6, labelpad=1)
    inset.set_ylabel("$z$ per class", fontsize=6, labelpad=1)
    inset.tick_params(labelsize=6)
    inset.grid(False)


def dek_figure(t, d, title, sem=None):
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(5.4, 5.0), sharex=True)
    t_ms = np.asarray(t) * MS
    for ax in (a1, a2):
        ax.plot(t_ms, d, linewidth=1.2, color="#1f77b4", label="mean over seeds" if sem is not None else None)
        if sem is not None:
            ax.fill_between(t_ms, d - sem, d + sem, color="#1f77b4", alpha=0.25, linewidth=0,
                            label=r"$\pm 1$ s.e.m.")
        ax.axhline(0.0, color="black", linewidth=0.6)
        ax.set_ylabel(r"$dE_k/dt$ (W)")
    big = np.nanmax(np.abs(d)) if np.size(d) else 1.0
    if big > 0:
        a2.set_yscale("symlog", linthresh=10.0 ** math.ceil(math.log10(big * 1e-4)), linscale=0.6)
    a1.set_title(title, fontsize=9)
    a2.set_title("same, symmetric log scale", fontsize=8)
    a2.set_xlabel(TIME_LABEL)
    if sem is not None:
        a1.legend(fontsize=7)
    fig.tight_layout()
    return fig


# ---- a single run -----------------------------------------------------------------------

def plot_run(run_dir, w):
    traj_path = os.path.join(run_dir, "trajectory.h5")
    obs = read_observables(traj_path)
    summary = {}
    if os.path.isfile(os.path.join(run_dir, "summary.json")):
        with open(os.path.join(run_dir, "summary.json")) as f:
            summary = json.load(f)
    scene = summary.get("scene")
    if not scene:
        with h5py.File(traj_path, "r") as f:
            scene = f["parameters"].attrs.get("scene", "") if "parameters" in f else ""
    if isinstance(scene, bytes):
        scene = scene.decode()
    scene = str(scene) or os.path.basename(os.path.normpath(run_dir))
    tag = "%s (seed %s)" % (scene, summary.get("seed", "?"))

    if not obs:
        note("no observables in %s: time-series figures skipped" % traj_path)
    # sigma(t), both variants
    if "packing_density" in obs:
        fig, ax = single()
        series_axes(ax, "packing_density", *obs["packing_density"], label="plain disk areas")
        if "packing_density_overlap_corrected" in obs:
            series_axes(ax, "packing_density_overlap_corrected", *obs["packing_density_overlap_corrected"],
                        label="overlap (lens) areas subtracted", linestyle="--")
        ax.set_ylabel(r"packing density $\sigma = A/(W h)$")
        ax.legend(fontsize=8)
        ax.set_title("Packing density, " + tag, fontsize=9)
        w.save(fig, "packing_density.png")
    for name, fname, title in (("top_height", "top_height.png", "Top height h(t) = max(y + R)"),
                               ("coordination_number", "coordination.png", "Mean coordination number (inner box)")):
        if name in obs:
            fig, ax = single()
            series_axes(ax, name, *obs[name])
            ax.set_title(title + ", " + tag, fontsize=9)
            w.save(fig, fname)
    if "kinetic_energy" in obs:
        fig, ax = single()
        series_axes(ax, "kinetic_energy", *obs["kinetic_energy"], label="total (translational + rotational)")
        if "kinetic_energy_rotational" in obs:
            series_axes(ax, "kinetic_energy_rotational", *obs["kinetic_energy_rotational"],
                        label="rotational", linestyle="--")
        ax.set_ylabel(r"kinetic energy $E_k$ (J)")
        ax.legend(fontsize=8)
        ax.set_title("Kinetic energy, " + tag, fontsize=9)
        w.save(fig, "kinetic_energy.png")

    analysis_h5 = ensure_analysis(run_dir)
    ana = read_analysis(analysis_h5) if analysis_h5 else None

    if "kinetic_energy" in obs:
        if ana is not None and "dEk_dt" in ana:
            t, d = ana["dEk_dt"]
        else:
            t, d = derivative(*obs["kinetic_energy"])
        w.save(dek_figure(t, d, "Rate of change of the kinetic energy, " + tag), "dEk_dt.png")

    # z against sigma
    if "coordination_number" in obs and "packing_density" in obs:
        tz, z = obs["coordination_number"]
        ts, s = obs["packing_density"]
        n = min(len(z), len(s))
        fig, ax = single((5.4, 3.9))
        ax.plot(s[:n], z[:n], color="0.6", linewidth=0.8, zorder=1)
        sc = ax.scatter(s[:n], z[:n], c=tz[:n] * MS, s=9, cmap="viridis", zorder=2)
        fig.colorbar(sc, ax=ax, label=TIME_LABEL)
        ax.set_xlabel(r"packing density $\sigma$ (plain)")
        ax.set_ylabel(r"coordination number $z$")
        ax.set_title(r"$z$ against $\sigma$, " + tag, fontsize=9)
        if ana is not None and "classes" in ana:
            add_class_z_inset(ax, ana["classes"]["lo"], ana["classes"]["hi"], ana["classes"]["z"])
        w.save(fig, "z_vs_sigma.png")

    # overview
    names = [n for n in ("packing_density", "top_height", "coordination_number", "kinetic_energy") if n in obs]
    if names:
        fig, axes = plt.subplots(2, 3, figsize=(13, 6.4))
        axes = axes.ravel()
        for ax, name in zip(axes, names):
            series_axes(ax, name, *obs[name])
            if name == "packing_density" and "packing_density_overlap_corrected" in obs:
                series_axes(ax, "packing_density_overlap_corrected", *obs["packing_density_overlap_corrected"],
                            linestyle="--")
                ax.set_ylabel(r"$\sigma$ (solid: plain, dashed: corrected)")
        k = len(names)
        if "kinetic_energy" in obs:
            t, d = ana["dEk_dt"] if ana is not None and "dEk_dt" in ana else derivative(*obs["kinetic_energy"])
            axes[k].plot(np.asarray(t) * MS, d, linewidth=1.2)
            axes[k].axhline(0, color="black", linewidth=0.6)
            axes[k].set_xlabel(TIME_LABEL)
            axes[k].set_ylabel(r"$dE_k/dt$ (W)")
            k += 1
        if "coordination_number" in obs and "packing_density" in obs:
            n = min(len(obs["coordination_number"][1]), len(obs["packing_density"][1]))
            axes[k].plot(obs["packing_density"][1][:n], obs["coordination_number"][1][:n], ".-",
                         markersize=3, linewidth=0.8)
            axes[k].set_xlabel(r"$\sigma$")
            axes[k].set_ylabel("$z$")
            k += 1
        for ax in axes[k:]:
            ax.set_visible(False)
        fig.suptitle("Overview, " + tag, fontsize=10)
        fig.tight_layout()
        w.save(fig, "overview.png")

    if ana is not None:
        frame_t = ana["json"].get("frame", {}).get("time_s", ana["frame"].get("time", float("nan")))
        title = "RDF at t = %.3f ms, %s, %d reference particles, dr = %g $\\mu$m" % (
            frame_t * MS, tag, ana["json"].get("rdf", {}).get("references", 0),
            ana["json"].get("rdf", {}).get("dr_m", float("nan")) * UM)
        w.save(rdf_figure(ana["rdf"]["r"], ana["rdf"]["g_paper"], ana["rdf"]["g"], ana["diameter"],
                          ana["monosized"], title), "rdf.png")
        if "classes" in ana:
            c = ana["classes"]
            w.save(spectral_figure(ana["spectral"], c["lo"], c["hi"], c["count"],
                                   "Spectral RDFs at t = %.3f ms, %s" % (frame_t * MS, tag)),
                   "spectral_rdf.png")

    plot_snapshots(run_dir, w)
    w.save(pair_law_figure(), "pair_law.png")


def plot_snapshots(run_dir, w):
    traj = snapshot.Trajectory(run_dir)
    picks = []
    for t in SNAPSHOT_TIMES:
        k = traj.nearest(t)
        if k not in picks:
            picks.append(k)
    aspect = traj.height / traj.width if traj.width > 0 else 1.0
    panel_w = 3.6
    fig, axes = plt.subplots(1, len(picks), figsize=(panel_w * len(picks), panel_w * aspect * 0.95 + 1.2),
                             squeeze=False)
    handles = None
    for ax, k in zip(axes[0], picks):
        handles = snapshot.draw_frame(ax, traj, traj.frame(k), legend=False, line_width=0.25)
    for ax in axes[0][1:]:
        ax.set_ylabel("")
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 5), fontsize=8,
               bbox_to_anchor=(0.5, -0.01))
    fig.suptitle("%s: snapshots at the frames nearest t = 0, 1, 3, 7 ms" % (traj.scene or run_dir), fontsize=10)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    path = os.path.join(w.folder, "snapshots.png")
    fig.savefig(path, dpi=170)
    plt.close(fig)
    w.written.append(path)
    print(path, flush=True)


# ---- an ensemble ------------------------------------------------------------------------

def read_series_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return {}
    header = [h.strip() for h in rows[0]]
    cols = {h: [] for h in header}
    for row in rows[1:]:
        if not row:
            continue
        for h, v in zip(header, row):
            v = v.strip()
            try:
                cols[h].append(float(v) if v else float("nan"))
            except ValueError:
                cols[h].append(float("nan"))
    return {h: np.asarray(v) for h, v in cols.items()}


def seed_dirs(ens_dir):
    def key(p):
        tail = p.rsplit("seed-", 1)[-1]
        return (0, int(tail)) if tail.isdigit() else (1, tail)
    return sorted((d for d in glob.glob(os.path.join(ens_dir, "seed-*")) if os.path.isdir(d)), key=key)


def mean_sem(stack):
    stack = np.asarray(stack, dtype=float)
    n = stack.shape[0]
    m = np.nanmean(stack, axis=0)
    sem = np.nanstd(stack, axis=0, ddof=1) / math.sqrt(n) if n > 1 else np.zeros_like(m)
    return m, sem


def ensemble_dek(seeds):
    """dE_k/dt per seed from its own series, then mean and s.e.m. over the seeds that
    have a sample at each time (times matched to 1e-9 s)."""
    per = []
    for d in seeds:
        path = os.path.join(d, "trajectory.h5")
        if not os.path.isfile(path):
            continue
        obs = read_observables(path)
        if "kinetic_energy" in obs:
            per.append(derivative(*obs["kinetic_energy"]))
    if not per:
        return None
    keys = sorted({int(round(t * 1e9)) for t, _ in per for t in t})
    index = {k: i for i, k in enumerate(keys)}
    table = np.full((len(per), len(keys)), np.nan)
    for s, (t, d) in enumerate(per):
        for tt, dd in zip(t, d):
            table[s, index[int(round(tt * 1e9))]] = dd
    count = np.sum(np.isfinite(table), axis=0)
    mean = np.nanmean(table, axis=0)
    std = np.array([np.nanstd(table[:, j], ddof=1) if count[j] > 1 else 0.0 for j in range(len(keys))])
    sem = std / np.sqrt(np.maximum(count, 1))
    return np.asarray(keys) * 1e-9, mean, sem, len(per)


def plot_ensemble(ens_dir, w):
    info = {}
    with open(os.path.join(ens_dir, "ensemble.json")) as f:
        try:
            info = json.load(f)
        except ValueError:
            note("cannot parse ensemble.json; continuing without it")
    seeds = seed_dirs(ens_dir)
    scene = info.get("scene", os.path.basename(os.path.normpath(ens_dir)))
    series_path = os.path.join(ens_dir, "series.csv")
    cols = read_series_csv(series_path) if os.path.isfile(series_path) else {}
    if not cols:
        note("no series.csv in %s: time-series figures skipped" % ens_dir)
    t = cols.get("time")

    def have(name):
        return t is not None and (name + "_mean") in cols

    def n_of(name):
        v = cols.get(name + "_n")
        return int(np.nanmax(v)) if v is not None and v.size and np.isfinite(np.nanmax(v)) else len(seeds)

    def tag(name=None):
        return "%s, ensemble of %d seeds" % (scene, n_of(name) if name else len(seeds))

    if have("packing_density"):
        fig, ax = single()
        series_axes(ax, "packing_density", t, cols["packing_density_mean"], cols.get("packing_density_sem"),
                    label="plain disk areas (mean)")
        if have("packing_density_overlap_corrected"):
            series_axes(ax, "packing_density_overlap_corrected", t, cols["packing_density_overlap_corrected_mean"],
                        cols.get("packing_density_overlap_corrected_sem"), label="overlap-corrected (mean)",
                        linestyle="--")
        ax.set_ylabel(r"packing density $\sigma = A/(W h)$")
        ax.legend(fontsize=7)
        ax.set_title("Packing density, " + tag("packing_density"), fontsize=9)
        w.save(fig, "packing_density.png")
    for name, fname, title in (("top_height", "top_height.png", "Top height h(t)"),
                               ("coordination_number", "coordination.png", "Mean coordination number (inner box)")):
        if have(name):
            fig, ax = single()
            series_axes(ax, name, t, cols[name + "_mean"], cols.get(name + "_sem"), label="mean")
            ax.legend(fontsize=7)
            ax.set_title(title + ", " + tag(name), fontsize=9)
            w.save(fig, fname)
    if have("kinetic_energy"):
        fig, ax = single()
        series_axes(ax, "kinetic_energy", t, cols["kinetic_energy_mean"], cols.get("kinetic_energy_sem"),
                    label="total (mean)")
        if have("kinetic_energy_rotational"):
            series_axes(ax, "kinetic_energy_rotational", t, cols["kinetic_energy_rotational_mean"],
                        cols.get("kinetic_energy_rotational_sem"), label="rotational (mean)", linestyle="--")
        ax.set_ylabel(r"kinetic energy $E_k$ (J)")
        ax.legend(fontsize=7)
        ax.set_title("Kinetic energy, " + tag("kinetic_energy"), fontsize=9)
        w.save(fig, "kinetic_energy.png")

    dek = ensemble_dek(seeds)
    if dek is not None:
        td, m, s, n = dek
        w.save(dek_figure(td, m, "$dE_k/dt$ (per seed, then averaged), %s, %d seeds" % (scene, n), sem=s),
               "dEk_dt.png")
    elif have("kinetic_energy"):
        td, m = derivative(t, cols["kinetic_energy_mean"])
        w.save(dek_figure(td, m, "$dE_k/dt$ of the mean $E_k$, " + tag("kinetic_energy")), "dEk_dt.png")

    # per-seed analyses
    analyses, missing = [], []
    for d in seeds:
        p = os.path.join(d, "analysis.h5")
        if os.path.isfile(p):
            try:
                analyses.append((d, read_analysis(p)))
            except (OSError, KeyError) as exc:
                note("cannot read %s (%s): skipped" % (p, exc))
                missing.append(os.path.basename(d))
        else:
            missing.append(os.path.basename(d))
    if missing:
        note("no analysis.h5 in %s: left out of the RDF averages (run `dempack analyze %s/<seed>`)"
             % (", ".join(missing), ens_dir))

    class_z = None
    if analyses:
        ref = analyses[0][1]
        same = [a for _, a in analyses
                if a["rdf"]["r"].shape == ref["rdf"]["r"].shape and np.allclose(a["rdf"]["r"], ref["rdf"]["r"])]
        if len(same) < len(analyses):
            note("%d analyses use a different RDF grid: left out" % (len(analyses) - len(same)))
        gp, gp_s = mean_sem([a["rdf"]["g_paper"] for a in same])
        g, g_s = mean_sem([a["rdf"]["g"] for a in same])
        diameter = float(np.mean([a["diameter"] for a in same]))
        title = "RDF of the analysed frames, mean of %d seeds, %s" % (len(same), scene)
        w.save(rdf_figure(ref["rdf"]["r"], gp, g, diameter, ref["monosized"], title, gp_s, g_s), "rdf.png")

        with_classes = [a for a in same if "classes" in a]
        if with_classes:
            # classes matched by their edges (rounded to 1 nm)
            keyset = []
            for a in with_classes:
                for lo, hi in zip(a["classes"]["lo"], a["classes"]["hi"]):
                    k = (round(lo * 1e9), round(hi * 1e9))
                    if k not in keyset:
                        keyset.append(k)
            keyset.sort()
            lo = np.array([k[0] for k in keyset]) * 1e-9
            hi = np.array([k[1] for k in keyset]) * 1e-9
            spectra, bands, counts, count_err, zc, zc_err = [], [], [], [], [], []
            for key in keyset:
                per, cnt, zz = [], [], []
                for a in with_classes:
                    edges = [(round(x * 1e9), round(y * 1e9)) for x, y in zip(a["classes"]["lo"], a["classes"]["hi"])]
                    if key in edges:
                        j = edges.index(key)
                        per.append(a["spectral"][j])
                        cnt.append(a["classes"]["count"][j])
                        if a["classes"].get("counted") is None or a["classes"]["counted"][j] > 0:
                            zz.append(a["classes"]["z"][j])
                    else:
                        cnt.append(0)
                if per:
                    mp, sp = mean_sem([p["g_paper"] for p in per])
                    mg, sg = mean_sem([p["g"] for p in per])
                    spectra.append({"r": per[0]["r"], "g_paper": mp, "g": mg})
                    bands.append({"g_paper": sp, "g": sg})
                else:
                    spectra.append(None)
                    bands.append(None)
                mc = float(np.mean(cnt))
                sc = float(np.std(cnt, ddof=1) / math.sqrt(len(cnt))) if len(cnt) > 1 else 0.0
                counts.append(mc)
                count_err.append(sc)
                zc.append(np.mean(zz) if zz else 0.0)
                zc_err.append(np.std(zz, ddof=1) / math.sqrt(len(zz)) if len(zz) > 1 else 0.0)
            w.save(spectral_figure(spectra, lo, hi, counts,
                                   "Spectral RDFs, mean of %d seeds, %s" % (len(with_classes), scene),
                                   bands=bands, count_err=count_err), "spectral_rdf.png")
            class_z = (lo, hi, np.array(zc), np.array(zc_err))

    if have("coordination_number") and have("packing_density"):
        fig, ax = single((5.4, 3.9))
        s, z = cols["packing_density_mean"], cols["coordination_number_mean"]
        ss, zs = cols.get("packing_density_sem"), cols.get("coordination_number_sem")
        ok = np.isfinite(s) & np.isfinite(z)
        ax.plot(s[ok], z[ok], color="0.5", linewidth=0.8, zorder=1)
        sc = ax.scatter(s[ok], z[ok], c=t[ok] * MS, s=9, cmap="viridis", zorder=3)
        if ss is not None and zs is not None:
            stride = max(1, int(ok.sum() // 40))
            idx = np.flatnonzero(ok)[::stride]
            ax.errorbar(s[idx], z[idx], xerr=np.nan_to_num(ss[idx]), yerr=np.nan_to_num(zs[idx]), fmt="none",
                        ecolor="0.55", elinewidth=0.6, capsize=1.2, zorder=2, label=r"$\pm 1$ s.e.m.")
            ax.legend(fontsize=7, loc="lower right")
        fig.colorbar(sc, ax=ax, label=TIME_LABEL)
        ax.set_xlabel(r"packing density $\sigma$ (plain, mean)")
        ax.set_ylabel(r"coordination number $z$ (mean)")
        ax.set_title(r"$z$ against $\sigma$, " + tag("coordination_number"), fontsize=9)
        if class_z is not None:
            add_class_z_inset(ax, class_z[0], class_z[1], class_z[2], class_z[3])
        w.save(fig, "z_vs_sigma.png")

    names = [n for n in ("packing_density", "top_height", "coordination_number", "kinetic_energy") if have(n)]
    if names:
        fig, axes = plt.subplots(2, 2, figsize=(10, 6.4))
        for ax, name in zip(axes.ravel(), names):
            series_axes(ax, name, t, cols[name + "_mean"], cols.get(name + "_sem"))
        for ax in axes.ravel()[len(names):]:
            ax.set_visible(False)
        fig.suptitle("Overview (mean, band: +-1 s.e.m.), " + tag(), fontsize=10)
        fig.tight_layout()
        w.save(fig, "overview.png")

    w.save(pair_law_figure(), "pair_law.png")


def main(argv=None):
    p = argparse.ArgumentParser(description="Figures of a dempack run or ensemble folder.")
    p.add_argument("dir", nargs="?", help="RUN_DIR (trajectory.h5) or ENSEMBLE_DIR (ensemble.json)")
    p.add_argument("--pair-law", metavar="OUT.png", help="write only the pair-law figure (SPEC 4, paper Fig. 1)")
    a = p.parse_args(argv)
    if a.pair_law:
        folder = os.path.dirname(os.path.abspath(a.pair_law))
        os.makedirs(folder, exist_ok=True)
        fig = pair_law_figure()
        fig.savefig(a.pair_law, dpi=DPI, bbox_inches="tight", pad_inches=0.06)
        plt.close(fig)
        print(a.pair_law)
        if not a.dir:
            return 0
    if not a.dir:
        p.error("DIR is required (or --pair-law OUT.png)")
    d = a.dir
    if not os.path.isdir(d):
        fail("'%s' is not a folder" % d)
    w = Writer(os.path.join(d, "figures"))
    if os.path.isfile(os.path.join(d, "ensemble.json")):
        plot_ensemble(d, w)
    elif os.path.isfile(os.path.join(d, "trajectory.h5")):
        plot_run(d, w)
    else:
        fail("'%s' holds neither trajectory.h5 (a run) nor ensemble.json (an ensemble)" % d)
    note("%d figures in %s" % (len(w.written), w.folder))
    return 0


if __name__ == "__main__":
    sys.exit(main())
