#!/usr/bin/python3
"""Figures of a `dempack study` folder (PNG, matplotlib Agg).

    dempack_study_plots.py STUDY_DIR

Reads STUDY_DIR/study.json (written by `dempack study`), each ensemble's ensemble.h5
(seed-averaged time series) and study_analysis.h5 (seed-averaged RDFs, spectra, dE_k/dt,
fall statistics), and writes the figures of SPEC section 10 to STUDY_DIR/figures/:

  fig01 pair law; fig02/03 snapshots (mono, poly; epsilon_min -10 uJ, seed 0, via
  scripts/dempack_snapshot.py); fig04 sigma(t) mono; fig05 z vs sigma mono soft; fig06
  dE_k/dt mono soft; fig07/08 RDF R = 1 um and R = 2 um soft; fig09 sigma(t) poly; fig10
  z vs sigma poly with per-class z; fig11 dE_k/dt poly; fig12-14 spectral RDFs per
  epsilon; fig15 E_k/peak (settling); fig16 bonds during the fall; sensitivity figures
  against the mass scale c and the restitution e.

A figure whose data is missing is skipped with a note. STUDY_DIR/figures/figures.json
lists every figure in report order with its title, caption, status ("written" or
"skipped") and note; `dempack study` embeds the written ones in report.md.
"""
import json
import math
import os
import subprocess
import sys
import tempfile
import traceback

try:
    import numpy as np
    import h5py
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker
except ImportError as exc:  # pragma: no cover - depends on the machine
    sys.stderr.write(
        "dempack study plots: python3 lacks a package needed for figures (%s): run scripts/setup.sh "
        "(Debian packages python3-numpy python3-matplotlib python3-h5py)\n" % exc
    )
    sys.exit(1)

HERE = os.path.dirname(os.path.abspath(__file__))
UM = 1e6
MS = 1e3
DPI = 130
PAPER_T = 15e-3
EPS_COLOURS = {0.0: "#1f77b4", -5.0: "#2ca02c", -10.0: "#d62728"}
CLASS_CMAP = "viridis"

plt.rcParams.update({
    "figure.dpi": DPI,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "legend.frameon": False,
    "font.size": 9,
    "axes.titlesize": 9.5,
})


def note(msg):
    sys.stderr.write("dempack study plots: %s\n" % msg)


# ---- the study's data ------------------------------------------------------------------

class Study:
    def __init__(self, folder):
        self.dir = folder
        path = os.path.join(folder, "study.json")
        if not os.path.isfile(path):
            raise SystemExit("dempack study plots: no study.json in '%s' (run `dempack study` first)" % folder)
        with open(path) as f:
            self.meta = json.load(f)
        self.quick = bool(self.meta.get("quick"))
        self.ens = [e for e in self.meta.get("ensembles", [])]
        self.by_name = {e["name"]: e for e in self.ens}

    def find(self, group, family, stiffness, eps, **kw):
        for e in self.ens:
            if e.get("group") != group or e.get("family") != family or e.get("stiffness") != stiffness:
                continue
            if float(e.get("epsilon_min_uJ", 0)) != float(eps):
                continue
            if "mass" in kw and float(e.get("mass_scale_kg", 0)) != float(kw["mass"]):
                continue
            if "rest" in kw and (e.get("restitution") is None or float(e["restitution"]) != float(kw["rest"])):
                continue
            if int(e.get("n_seeds", 0)) == 0:
                return None
            return e
        return None

    def main(self, family, stiffness, eps):
        return self.find("main", family, stiffness, eps)

    def eps_values(self):
        vals = sorted({float(e.get("epsilon_min_uJ", 0)) for e in self.ens if e.get("group") == "main"}, reverse=True)
        return vals

    def folder(self, e):
        return os.path.join(self.dir, e.get("dir", e["name"]))

    def series(self, e, name):
        """(time, mean, sem, n) of an ensemble series, or None."""
        p = os.path.join(self.folder(e), "ensemble.h5")
        if not os.path.isfile(p):
            return None
        with h5py.File(p, "r") as f:
            key = "series/" + name
            if key not in f:
                return None
            g = f[key]
            return tuple(np.asarray(g[k][()], dtype=float) for k in ("time", "mean", "sem", "n"))

    def analysis(self, e):
        p = os.path.join(self.folder(e), "study_analysis.h5")
        if not os.path.isfile(p):
            return None
        return h5py.File(p, "r")


def eps_label(eps):
    return r"$\varepsilon_{min}$ = %g uJ" % eps


def mark_paper_time(ax, label=True):
    ax.axvline(PAPER_T * MS, color="0.35", linestyle="--", linewidth=0.9,
               label="paper: 15 ms" if label else None)


def plot_band(ax, x, mean, sem, n, colour, label, full=None, lw=1.4):
    """Mean line with a +-1 s.e. band; thin dotted where fewer than all seeds remain."""
    x = np.asarray(x)
    mean = np.asarray(mean)
    sem = np.nan_to_num(np.asarray(sem))
    full = np.nanmax(n) if full is None else full
    ok = n >= full
    ax.fill_between(x, mean - sem, mean + sem, color=colour, alpha=0.22, linewidth=0)
    m_full = np.where(ok, mean, np.nan)
    ax.plot(x, m_full, color=colour, linewidth=lw, label=label)
    if not ok.all():
        m_part = np.where(~ok | np.roll(~ok, -1), mean, np.nan)
        ax.plot(x, m_part, color=colour, linewidth=0.7, linestyle=":")


class Figures:
    def __init__(self, study):
        self.s = study
        self.out = os.path.join(study.dir, "figures")
        os.makedirs(self.out, exist_ok=True)
        self.entries = []

    def save(self, fig, file, title, caption):
        path = os.path.join(self.out, file)
        fig.savefig(path, dpi=DPI, bbox_inches="tight", pad_inches=0.08)
        plt.close(fig)
        self.entries.append({"file": file, "title": title, "caption": caption, "status": "written", "note": ""})
        print(path, flush=True)

    def skip(self, file, title, why):
        self.entries.append({"file": file, "title": title, "caption": "", "status": "skipped", "note": why})
        note("%s skipped: %s" % (file, why))

    def run(self, fn, file, title):
        try:
            fn(file, title)
        except Exception as exc:  # one broken figure must not cost the others
            plt.close("all")
            traceback.print_exc()
            self.skip(file, title, "failed: %s" % exc)

    def write_index(self):
        path = os.path.join(self.out, "figures.json")
        tmp = path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(self.entries, f, indent=2)
        os.replace(tmp, path)


# ---- Fig. 1: the pair law ----------------------------------------------------------------

def fig_pair_law(F, file, title):
    s = 2.0 ** (-1.0 / 6.0)  # sigma_ij / (R_i + R_j)

    def phi(x):
        q = (s / x) ** 6
        return 4.0 * (q * q - q)

    def force(x):  # F (R_i+R_j) / eps, positive = repulsive (along -n on i)
        return -24.0 / s * ((s / x) ** 7 - 2.0 * (s / x) ** 13)

    x_c = 3.0
    x_in = np.linspace(0.95, 1.0, 100)
    x_on = np.linspace(1.0, x_c, 600)
    fig, axes = plt.subplots(1, 2, figsize=(9.5, 3.6))
    for ax, f, lab in ((axes[0], phi, r"$\Phi/\varepsilon$"), (axes[1], force, r"$F\,(R_i+R_j)/\varepsilon$")):
        ax.plot(x_in, f(x_in), color="0.6", linestyle=":", label="inside contact: not applied (contact law)")
        ax.plot(x_on, f(x_on), color="#1f77b4", linewidth=1.8, label=r"applied, $R_i+R_j < d < r_c$")
        ax.plot([x_c, x_c], [f(x_c), 0], color="#1f77b4", linewidth=0.8, linestyle="--")
        ax.plot([x_c, 3.25], [0, 0], color="#1f77b4", linewidth=1.8)
        ax.axhline(0, color="black", linewidth=0.6)
        ax.axvline(1.0, color="0.4", linewidth=0.7, linestyle="--")
        ax.axvline(x_c, color="#d62728", linewidth=0.7, linestyle="--", label=r"cutoff $r_c = 3(R_i+R_j)$")
        ax.set_xlabel(r"$d/(R_i+R_j)$")
        ax.set_ylabel(lab)
        ax.set_xlim(0.95, 3.25)
    axes[0].set_ylim(-1.1, 0.6)
    axes[1].set_ylim(-3.0, 3.0)
    axes[0].set_title(r"$\Phi = 4\varepsilon[(\sigma/d)^{12}-(\sigma/d)^6]$, $\sigma = 2^{-1/6}(R_i+R_j)$")
    axes[1].set_title(r"$F = -d\Phi/dd$ (> 0 repulsive, < 0 attractive); 0 at contact")
    axes[0].legend(loc="lower right", fontsize=7.5)
    fig.suptitle("Fig. 1: the long-range pair law (SPEC 4)", fontsize=10)
    fig.tight_layout()
    F.save(fig, file, title,
           "Potential and force of the Lennard-Jones-like attraction against the centre distance in units of "
           "R_i + R_j, from the SPEC 4 formulas. The minimum -epsilon lies at contact, where the force is zero; "
           "the law is truncated without shift at 3 (R_i + R_j).")


# ---- Figs. 2/3: snapshots ------------------------------------------------------------------

SNAP_TIMES = (0.0, 1e-3, 3e-3, 7e-3)


def snapshot_panels(run_dir, times):
    """Draws the frames with dempack_snapshot's drawing code; falls back to running the
    script once per time and composing its PNGs."""
    try:
        sys.path.insert(0, HERE)
        import dempack_snapshot as snap  # noqa: E402

        traj = snap.Trajectory(run_dir)
        aspect = traj.height / traj.width if traj.width > 0 else 1.0
        fig, axes = plt.subplots(1, len(times), figsize=(3.6 * len(times), 3.6 * aspect * 0.8 + 1.6))
        handles = None
        for ax, t in zip(axes, times):
            k = traj.nearest(t)
            frame = traj.frame(k)
            handles = snap.draw_frame(ax, traj, frame, legend=False, title=True, line_width=0.25)
        fig.tight_layout(rect=(0, 0.09, 1, 0.93))
        if handles:
            fig.legend(handles=handles, loc="lower center", ncol=min(8, len(handles)), fontsize=7.5,
                       bbox_to_anchor=(0.5, 0.0))
        return fig, traj.scene
    except SystemExit:
        raise
    except Exception as exc:
        note("dempack_snapshot drawing failed (%s); running the script per frame" % exc)
    script = os.path.join(HERE, "dempack_snapshot.py")
    images = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, t in enumerate(times):
            out = os.path.join(tmp, "s%d.png" % i)
            subprocess.run([sys.executable, script, run_dir, "--time", repr(t), "--out", out, "--dpi", "110"],
                           check=True, stdout=subprocess.DEVNULL)
            images.append(plt.imread(out))
    fig, axes = plt.subplots(1, len(times), figsize=(3.6 * len(times), 6))
    for ax, im in zip(axes, images):
        ax.imshow(im)
        ax.axis("off")
    return fig, os.path.basename(os.path.dirname(run_dir))


def fig_snapshots(F, file, title, family):
    e = F.s.main(family, "soft", -10.0)
    if e is None:
        return F.skip(file, title, "no %s soft ensemble at epsilon_min = -10 uJ in this study" % family)
    run_dir = os.path.join(F.s.folder(e), "seed-0")
    if not os.path.isfile(os.path.join(run_dir, "trajectory.h5")):
        return F.skip(file, title, "seed 0's run folder %s has no trajectory.h5" % run_dir)
    fig, scene = snapshot_panels(run_dir, SNAP_TIMES)
    fig.suptitle("%s: %s, seed 0, t = 0, 1, 3, 7 ms" % (title.split(":")[0], e["name"]), fontsize=10)
    F.save(fig, file, title,
           "Seed 0 of %s at t = 0, 1, 3 and 7 ms: disks (coloured by radius class), a line from each centre to its "
           "rim at the particle's angle, the top line h(t) (dash-dot red) and the inner box used for z (dash-dot "
           "blue)." % e["name"])


# ---- time series: sigma(t), z vs sigma, dE_k/dt ----------------------------------------------

def time_columns(F, fams):
    """[(xmax_ms or None, label)]: a zoom on the first 20 ms plus the whole run when longer."""
    tmax = 0.0
    for e in fams:
        if e is None:
            continue
        s = F.s.series(e, "packing_density")
        if s is not None and len(s[0]):
            tmax = max(tmax, float(np.nanmax(s[0])))
    if tmax > 0.03:
        return [(20.0, "first 20 ms"), (None, "whole run (until settled or the cap)")]
    return [(None, "")]


def fig_sigma_t(F, file, title, family, fig_no):
    rows = [(st, [(eps, F.s.main(family, st, eps)) for eps in F.s.eps_values()]) for st in ("soft", "hard")]
    rows = [(st, [(eps, e) for eps, e in lst if e is not None]) for st, lst in rows]
    rows = [(st, lst) for st, lst in rows if lst]
    if not rows:
        return F.skip(file, title, "no %s ensembles" % family)
    cols = time_columns(F, [e for _, lst in rows for _, e in lst])
    fig, axes = plt.subplots(len(rows), len(cols), figsize=(5.0 * len(cols), 3.2 * len(rows)), squeeze=False)
    for i, (st, lst) in enumerate(rows):
        for j, (xmax, clabel) in enumerate(cols):
            ax = axes[i][j]
            for eps, e in lst:
                s = F.s.series(e, "packing_density")
                if s is None:
                    continue
                t, m, se, n = s
                plot_band(ax, t * MS, m, se, n, EPS_COLOURS.get(eps, "k"), eps_label(eps))
            mark_paper_time(ax)
            if xmax:
                ax.set_xlim(0, xmax)
            ax.set_xlabel("time t (ms)")
            ax.set_ylabel(r"packing density $\sigma$")
            ax.set_title("%s %s%s" % (family, st, (", " + clabel) if clabel else ""))
            ax.legend(fontsize=7.5, loc="best")
    fig.suptitle("Fig. %d: sigma(t), %s, mean of the seeds with a ±1 s.e. band" % (fig_no, family), fontsize=10)
    fig.tight_layout()
    F.save(fig, file, title,
           "Packing density sigma = particle area / (W h(t)) for each epsilon_min, soft and hard, mean over the "
           "seeds with a band of ±1 standard error. Solid while every seed is still running; dotted where some "
           "seeds have already settled and stopped (their later rows average fewer seeds). Dashed: the paper's "
           "15 ms.")


def add_class_z_inset(ax, F, lst):
    ins = ax.inset_axes([0.58, 0.08, 0.40, 0.36])
    width = 0.8 / max(1, len(lst))
    for k, (eps, e) in enumerate(lst):
        h = F.s.analysis(e)
        if h is None:
            continue
        with h:
            if "frames/final/classes/z_mean" not in h:
                continue
            lo = h["frames/final/classes/lo"][()] * UM
            z = h["frames/final/classes/z_mean"][()]
            zs = np.nan_to_num(h["frames/final/classes/z_sem"][()])
        x = np.arange(len(lo)) + (k - (len(lst) - 1) / 2) * width
        ins.bar(x, z, width=width, yerr=zs, color=EPS_COLOURS.get(eps, "k"), alpha=0.85, error_kw={"lw": 0.6})
        ins.set_xticks(np.arange(len(lo)))
        ins.set_xticklabels(["%g" % v for v in lo], fontsize=6)
    ins.set_xlabel("class lower radius (um)", fontsize=6)
    ins.set_ylabel("z per class (final)", fontsize=6)
    ins.tick_params(labelsize=6)
    ins.grid(alpha=0.2)


def fig_z_sigma(F, file, title, family, stiffnesses, fig_no, inset=False):
    panels = []
    for st in stiffnesses:
        lst = [(eps, F.s.main(family, st, eps)) for eps in F.s.eps_values()]
        lst = [(eps, e) for eps, e in lst if e is not None]
        if lst:
            panels.append((st, lst))
    if not panels:
        return F.skip(file, title, "no %s ensembles" % family)
    fig, axes = plt.subplots(1, len(panels), figsize=(5.4 * len(panels), 4.0), squeeze=False)
    for ax, (st, lst) in zip(axes[0], panels):
        for eps, e in lst:
            a = F.s.series(e, "packing_density")
            b = F.s.series(e, "coordination_number")
            if a is None or b is None:
                continue
            n = min(len(a[0]), len(b[0]))
            sig, z, t = a[1][:n], b[1][:n], a[0][:n]
            c = EPS_COLOURS.get(eps, "k")
            ax.plot(sig, z, color=c, linewidth=1.0, label=eps_label(eps), alpha=0.9)
            i15 = int(np.argmin(np.abs(t - PAPER_T)))
            if abs(t[i15] - PAPER_T) < 1e-6:
                ax.plot(sig[i15], z[i15], "o", color=c, markersize=6, markeredgecolor="k")
            ax.plot(sig[-1], z[-1], "*", color=c, markersize=10, markeredgecolor="k")
        ax.plot([], [], "o", color="0.6", markeredgecolor="k", label="t = 15 ms")
        ax.plot([], [], "*", color="0.6", markeredgecolor="k", markersize=10, label="final")
        ax.set_xlabel(r"packing density $\sigma$ (seed mean)")
        ax.set_ylabel("coordination number z (inner box, seed mean)")
        ax.set_title("%s %s" % (family, st))
        ax.legend(fontsize=7.5, loc="upper left")
        if inset:
            add_class_z_inset(ax, F, lst)
    fig.suptitle("Fig. %d: z against sigma along the run%s" % (fig_no, ", per-class z inset" if inset else ""),
                 fontsize=10)
    fig.tight_layout()
    cap = ("The seed-mean coordination number against the seed-mean packing density, sampled every 0.1 ms along "
           "the run (the curve runs from the dilute start to the final state, star; circle: t = 15 ms).")
    if inset:
        cap += " Inset: mean z per radius class of the final packing (inner box), ±1 s.e."
    F.save(fig, file, title, cap)


def fig_dek(F, file, title, family, stiffnesses, fig_no):
    panels = []
    for st in stiffnesses:
        lst = [(eps, F.s.main(family, st, eps)) for eps in F.s.eps_values()]
        lst = [(eps, e) for eps, e in lst if e is not None]
        if lst:
            panels.append((st, lst))
    if not panels:
        return F.skip(file, title, "no %s ensembles" % family)
    tcols = time_columns(F, [e for _, lst in panels for _, e in lst])
    # linear axis on the early part (the fall and the first impacts), symmetric-log over the
    # whole run (the slow decay, many decades below the impact swing)
    cols = [(tcols[0][0], tcols[0][1], "linear"), (None, "whole run" if len(tcols) > 1 else "", "symlog")]
    fig, axes = plt.subplots(len(panels), len(cols), figsize=(5.0 * len(cols), 3.2 * len(panels)), squeeze=False)
    for i, (st, lst) in enumerate(panels):
        for j, (xmax, clabel, yscale) in enumerate(cols):
            ax = axes[i][j]
            peak = 0.0
            for eps, e in lst:
                h = F.s.analysis(e)
                if h is None:
                    continue
                with h:
                    if "series/dEk_dt/time" not in h:
                        continue
                    t = h["series/dEk_dt/time"][()]
                    m = h["series/dEk_dt/mean"][()]
                    se = h["series/dEk_dt/sem"][()]
                    n = h["series/dEk_dt/n"][()]
                if len(m):
                    peak = max(peak, float(np.nanmax(np.abs(m))))
                plot_band(ax, t * MS, m, se, n, EPS_COLOURS.get(eps, "k"), eps_label(eps), lw=1.0)
            if peak > 0 and yscale == "symlog":
                lin = peak * 1e-2
                ax.set_yscale("symlog", linthresh=lin)
                ks = range(int(math.ceil(math.log10(lin))), int(math.floor(math.log10(peak))) + 1)
                ticks = sorted([0.0] + [10.0 ** k for k in ks] + [-(10.0 ** k) for k in ks])
                ax.set_yticks(ticks)
                ax.yaxis.set_minor_locator(matplotlib.ticker.NullLocator())
            mark_paper_time(ax)
            if xmax:
                ax.set_xlim(0, xmax)
            ax.axhline(0, color="k", linewidth=0.5)
            ax.set_xlabel("time t (ms)")
            ax.set_ylabel(r"$dE_k/dt$ (W)" + (", symlog" if yscale == "symlog" else ""))
            ax.set_title("%s %s%s" % (family, st, (", " + clabel) if clabel else ""))
            ax.legend(fontsize=7.5, loc="upper right")
    fig.suptitle("Fig. %d: dE_k/dt, %s %s" % (fig_no, family, " and ".join(stiffnesses)), fontsize=10)
    fig.tight_layout()
    F.save(fig, file, title,
           "Time derivative of the kinetic energy (three-point differences of each seed's E_k series, then the "
           "mean over the seeds, ±1 s.e.); left on a linear axis, right on a symmetric-log axis (linear within 1% "
           "of the largest value): positive while the bed falls, a large negative swing at impact, then "
           "fluctuations whose size shows how far the bed is from rest. Dashed: 15 ms.")


# ---- RDFs --------------------------------------------------------------------------------------

def rdf_arrays(h, frame, sub="rdf"):
    base = "frames/%s/%s" % (frame, sub)
    if base + "/r" not in h:
        return None
    return {k: h[base + "/" + k][()] for k in ("r", "g_mean", "g_sem", "g_paper_mean", "g_paper_sem")}


def fig_rdf(F, file, title, family, radius, fig_no):
    lst = [(eps, F.s.main(family, "soft", eps)) for eps in F.s.eps_values()]
    lst = [(eps, e) for eps, e in lst if e is not None]
    if not lst:
        return F.skip(file, title, "no %s soft ensembles in this study%s" % (
            family, " (the quick study has no R = 1 um scene)" if F.s.quick and family == "mono-r1" else ""))
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.4), sharex=True)
    for j, (frame, flabel) in enumerate((("t15", "t = 15 ms"), ("final", "settled (final state)"))):
        for i, (key, ylabel) in enumerate((("g", "g(r), ideal-gas normalisation"),
                                           ("g_paper", "g(r), paper normalisation (sums to 1)"))):
            ax = axes[i][j]
            for eps, e in lst:
                h = F.s.analysis(e)
                if h is None:
                    continue
                with h:
                    a = rdf_arrays(h, frame)
                if a is None:
                    continue
                r = a["r"] * UM
                m, se = a[key + "_mean"], np.nan_to_num(a[key + "_sem"])
                c = EPS_COLOURS.get(eps, "k")
                ax.fill_between(r, m - se, m + se, color=c, alpha=0.2, linewidth=0)
                ax.plot(r, m, color=c, linewidth=1.0, label=eps_label(eps))
            for x, lab, ha in ((2 * radius, "2R ", "right"), (2 * math.sqrt(3) * radius, r"2$\sqrt{3}$R ", "right"),
                               (4 * radius, " 4R", "left")):
                ax.axvline(x * UM, color="0.4", linestyle=":", linewidth=0.9)
                if i == 0:
                    ax.text(x * UM, 0.97, lab, transform=ax.get_xaxis_transform(), fontsize=7.5,
                            va="top", ha=ha, color="0.3")
            if key == "g":
                ax.axhline(1.0, color="k", linewidth=0.5)
            ax.set_ylabel(ylabel)
            ax.set_title("%s, %s" % (flabel, "R = %g um soft" % (radius * UM)))
            if i == 1:
                ax.set_xlabel(r"r ($\mu$m)")
            ax.legend(fontsize=7.5, loc="upper right")
    fig.suptitle("Fig. %d: radial distribution function, monosized R = %g um, soft (dr = 0.1 um, 210 rings)"
                 % (fig_no, radius * UM), fontsize=10)
    fig.tight_layout()
    F.save(fig, file, title,
           "RDF of the packing at 15 ms (left) and of the settled final state (right), reference particles in the "
           "inner box, mean over the seeds ±1 s.e.; top: conventional normalisation (g -> 1 at large r), bottom: "
           "the paper's P14 normalisation. Dotted: 2R, 2 sqrt(3) R and 4R, where the paper reports peaks.")


def fig_spectral(F, file, title, eps, fig_no):
    panels = [(st, F.s.main("poly", st, eps)) for st in ("soft", "hard")]
    panels = [(st, e) for st, e in panels if e is not None]
    if not panels:
        return F.skip(file, title, "no polydisperse ensembles at epsilon_min = %g uJ in this study" % eps)
    fig, axes = plt.subplots(2, len(panels), figsize=(5.6 * len(panels), 7.0), squeeze=False, sharex=True)
    cmap = matplotlib.colormaps[CLASS_CMAP]
    for j, (st, e) in enumerate(panels):
        h = F.s.analysis(e)
        if h is None:
            continue
        with h:
            for i, (frame, flabel) in enumerate((("t15", "t = 15 ms"), ("final", "settled"))):
                ax = axes[i][j]
                lo = h["frames/%s/classes/lo" % frame][()] * UM
                hi = h["frames/%s/classes/hi" % frame][()] * UM
                K = len(lo)
                for k in range(K):
                    a = rdf_arrays(h, frame, "spectral/class_%d" % k)
                    if a is None or not np.isfinite(a["g_mean"]).any():
                        continue
                    c = cmap(0.05 + 0.85 * k / max(1, K - 1))
                    close = "]" if k == K - 1 else ")"
                    ax.plot(a["r"] * UM, a["g_mean"], "-o", color=c, markersize=2.5, linewidth=1.0,
                            label="ref. R in [%g, %g%s um" % (lo[k], hi[k], close))
                ax.axhline(1.0, color="k", linewidth=0.5)
                ax.set_ylabel("spectral g(r), ideal-gas normalisation")
                ax.set_title("poly %s, %s, %s" % (st, flabel, eps_label(eps)))
                if i == 1:
                    ax.set_xlabel(r"r ($\mu$m)")
                ax.legend(fontsize=6.5, loc="upper left")
                ins = ax.inset_axes([0.62, 0.55, 0.35, 0.4])
                fr = h["frames/%s/classes/fraction_mean" % frame][()]
                fs = np.nan_to_num(h["frames/%s/classes/fraction_sem" % frame][()])
                ins.bar(np.arange(K), fr, yerr=fs, color=[cmap(0.05 + 0.85 * k / max(1, K - 1)) for k in range(K)],
                        error_kw={"lw": 0.6})
                ins.axhline(1.0 / K, color="k", linestyle="--", linewidth=0.6)
                ins.set_xticks(np.arange(K))
                ins.set_xticklabels(["%g" % v for v in lo], fontsize=6)
                ins.set_xlabel("class lower R (um)", fontsize=6)
                ins.set_ylabel("fraction", fontsize=6)
                ins.tick_params(labelsize=6)
                ins.grid(alpha=0.2)
    fig.suptitle("Fig. %d: spectral RDFs, polydisperse, %s (dr = 1 um, 21 rings)" % (fig_no, eps_label(eps)),
                 fontsize=10)
    fig.tight_layout()
    F.save(fig, file, title,
           "Spectral RDFs (reference particles of one radius class, in the inner box; neighbours of any class), "
           "mean over the seeds, at 15 ms (top) and settled (bottom), soft (left) and hard (right). Inset: class "
           "frequency histogram of the accepted particles (dashed: 1/6, what uniform radii would give without the "
           "placement bias).")


# ---- extra: settling and the fall --------------------------------------------------------------

def fig_kinetic(F, file, title):
    mains = [e for e in F.s.ens if e.get("group") == "main" and int(e.get("n_seeds", 0)) > 0]
    if not mains:
        return F.skip(file, title, "no ensembles")
    fams = []
    for e in mains:
        key = (e["family"], e["stiffness"])
        if key not in fams:
            fams.append(key)
    ncol = min(3, len(fams))
    nrow = int(math.ceil(len(fams) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 3.2 * nrow), squeeze=False)
    for idx, (fam, st) in enumerate(fams):
        ax = axes[idx // ncol][idx % ncol]
        for eps in F.s.eps_values():
            e = F.s.main(fam, st, eps)
            if e is None:
                continue
            s = F.s.series(e, "kinetic_energy")
            if s is None:
                continue
            t, m, se, n = s
            peak = np.nanmax(m) if len(m) else 1.0
            plot_band(ax, t * MS, m / peak, se / peak, n, EPS_COLOURS.get(eps, "k"), eps_label(eps), lw=1.0)
        ax.set_yscale("log")
        ax.axhline(0.01, color="k", linestyle="-.", linewidth=0.8, label="1% of peak (settled)")
        ax.axvspan(6, 8, color="orange", alpha=0.15, label="paper: settled by 6-8 ms")
        mark_paper_time(ax)
        ax.set_xlabel("time t (ms)")
        ax.set_ylabel(r"$E_k$ / peak of the seed mean")
        ax.set_title("%s %s" % (fam, st))
        ax.legend(fontsize=6.5, loc="upper right")
    for k in range(len(fams), nrow * ncol):
        axes[k // ncol][k % ncol].axis("off")
    fig.suptitle("Settling: kinetic energy relative to its peak (claim a)", fontsize=10)
    fig.tight_layout()
    F.save(fig, file, title,
           "Seed-mean kinetic energy divided by its peak, log scale. A run stops as settled once its own E_k falls "
           "below 1% of its peak (dash-dot); the shaded band is the paper's 6-8 ms, the dashed line its 15 ms.")


def fig_fall(F, file, title):
    pairs = []
    for e in F.s.ens:
        if e.get("group") != "main" or float(e.get("epsilon_min_uJ", 0)) != 0.0 or int(e.get("n_seeds", 0)) == 0:
            continue
        e10 = F.s.main(e["family"], e["stiffness"], -10.0)
        if e10 is not None:
            pairs.append((e, e10))
    if not pairs:
        return F.skip(file, title, "no pair of ensembles at epsilon_min 0 and -10 uJ")
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    markers = "osD^v<>"
    for k, (e0, e10) in enumerate(pairs):
        for e, eps in ((e0, 0.0), (e10, -10.0)):
            h = F.s.analysis(e)
            if h is None:
                continue
            with h:
                t = h["fall/time"][()] * MS
                for ax, key in zip(axes, ("bonds", "contacts")):
                    m = h["fall/%s_mean" % key][()]
                    se = np.nan_to_num(h["fall/%s_sem" % key][()])
                    ax.errorbar(t + (0.03 * k), m, yerr=se, color=EPS_COLOURS.get(eps, "k"),
                                marker=markers[k % len(markers)], markersize=4, linewidth=1.0, capsize=2,
                                linestyle="-" if eps == 0 else "--",
                                label="%s %s, %g uJ" % (e["family"], e["stiffness"], eps))
    axes[0].set_ylabel("near-contact bonds per particle\n(d < 1.05 (R_i + R_j))")
    axes[1].set_ylabel("contacts per particle (d < R_i + R_j)")
    for ax in axes:
        ax.set_xlabel("time t (ms)")
        ax.set_title("particles in the upper half of the box (free fall)")
    axes[0].legend(fontsize=6.5, ncol=2)
    fig.suptitle("Clusters during the fall (claim d): epsilon_min 0 (solid) vs -10 uJ (dashed)", fontsize=10)
    fig.tight_layout()
    F.save(fig, file, title,
           "Bonds (centre distance below 1.05 (R_i + R_j)) and contacts per particle among the particles in the "
           "upper half of the box at t = 0, 1, 2, 3 ms, mean over the seeds ±1 s.e. The same seed gives the same "
           "initial placement for both epsilon values, so the curves start together.")


# ---- sensitivity --------------------------------------------------------------------------------

def sens_points(F, group, eps):
    """[(x, ensemble)] for a sensitivity series including the baseline main ensemble."""
    pts = []
    base = F.s.main("mono", "soft", eps)
    if base is not None:
        x = float(base.get("mass_scale_kg", 4)) if group == "mass" else 1.0
        pts.append((x, base))
    for e in F.s.ens:
        if e.get("group") != group or float(e.get("epsilon_min_uJ", 0)) != eps or int(e.get("n_seeds", 0)) == 0:
            continue
        x = float(e["mass_scale_kg"]) if group == "mass" else float(e["restitution"])
        pts.append((x, e))
    pts.sort(key=lambda p: p[0])
    return pts


def stat(d, *keys):
    for k in keys:
        if d is None:
            return (np.nan, np.nan)
        d = d.get(k)
    if not isinstance(d, dict):
        return (np.nan, np.nan)
    m, s = d.get("mean"), d.get("sem")
    return (np.nan if m is None else float(m), 0.0 if s is None else float(s))


def fig_sensitivity(F, file, title, group):
    series = {eps: sens_points(F, group, eps) for eps in (0.0, -10.0)}
    if sum(len(v) for v in series.values()) < 2:
        return F.skip(file, title, "no %s sensitivity ensembles" % group)
    fig, axes = plt.subplots(1, 3, figsize=(13.5, 3.8))
    for eps, pts in series.items():
        if not pts:
            continue
        c = EPS_COLOURS.get(eps, "k")
        xs = np.array([p[0] for p in pts])
        off = 1.0 + (0.03 if eps < 0 else -0.03) if group == "mass" else 0.0
        xo = xs * off if group == "mass" else xs + (0.006 if eps < 0 else -0.006)
        for ax, key, lab in ((axes[0], "sigma", r"$\sigma$"), (axes[1], "z", "z")):
            fin = [stat(p[1], "ensemble_finals", "packing_density" if key == "sigma" else "coordination_number")
                   for p in pts]
            t15 = [stat(p[1], "frames", "t15", key) for p in pts]
            ax.errorbar(xo, [v[0] for v in fin], yerr=[v[1] for v in fin], color=c, marker="o", capsize=3,
                        linewidth=1.2, label="settled, %s" % eps_label(eps))
            ax.errorbar(xo, [v[0] for v in t15], yerr=[v[1] for v in t15], color=c, marker="s", capsize=3,
                        linewidth=0.9, linestyle="--", markerfacecolor="white", label="15 ms, %s" % eps_label(eps))
            ax.set_ylabel(lab + (" (packing density)" if key == "sigma" else " (coordination, inner box)"))
        ts, te, cx, cy = [], [], [], []
        for x, e in zip(xo, [p[1] for p in pts]):
            m, s = stat(e, "settle", "time_s")
            capped = int(e.get("settle", {}).get("capped_seeds", 0))
            if np.isfinite(m):
                ts.append((x, m * MS, s * MS))
            if capped > 0:
                cx.append(x)
                cy.append(float(e.get("time_cap_s", 0.2)) * MS)
        if ts:
            axes[2].errorbar([v[0] for v in ts], [v[1] for v in ts], yerr=[v[2] for v in ts], color=c, marker="o",
                             capsize=3, linewidth=1.2, label="settled seeds, %s" % eps_label(eps))
        if cx:
            axes[2].plot(cx, cy, "^", color=c, markersize=9, markeredgecolor="k", linestyle="none",
                         label="some seeds > cap, %s" % eps_label(eps))
    axes[2].axhspan(6, 8, color="orange", alpha=0.2, label="paper: 6-8 ms")
    axes[2].axhline(15, color="0.35", linestyle="--", linewidth=0.9, label="15 ms")
    axes[2].set_ylabel("settling time (ms), E_k < 1% of peak")
    caps = [float(p[1].get("time_cap_s", 0.2)) * MS for pts in series.values() for p in pts]
    axes[2].set_ylim(0, 1.08 * max(caps + [15.0]))
    for ax in axes:
        if group == "mass":
            ax.set_xscale("log")
            ax.set_xlabel("mass scale c (kg): m = c (R / 1 um)^2")
            ticks = sorted({p[0] for pts in series.values() for p in pts})
            ax.set_xticks(ticks)
            ax.set_xticklabels(["%g" % t for t in ticks])
            ax.minorticks_off()
        else:
            ax.set_xlabel("restitution e (1 = Table 1's gamma_n, e = 0.99997)")
        ax.legend(fontsize=6.5, loc="best")
    name = "mass scale c" if group == "mass" else "restitution e"
    fig.suptitle("Sensitivity to the %s: monosized soft, final sigma, z and settling time" % name, fontsize=10)
    fig.tight_layout()
    F.save(fig, file, title,
           "Final (settled: circles; 15 ms: squares) packing density and coordination number, and the settling "
           "time, against the %s, for epsilon_min 0 and -10 uJ, mean ±1 s.e. over the seeds. %s Triangles at the "
           "time cap mark settings where some seeds had not settled." % (
               name, "The c = 4 kg points are the main monosized soft ensembles." if group == "mass" else
               "The e = 1 points are the main monosized soft ensembles (Table 1's gamma_n = 15 kg/s)."))


# ---- main -------------------------------------------------------------------------------------------

def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1 or argv[0].startswith("-"):
        sys.stderr.write(__doc__)
        return 2
    study = Study(argv[0])
    F = Figures(study)
    eps = study.eps_values() or [0.0, -5.0, -10.0]
    F.run(lambda f, t: fig_pair_law(F, f, t), "fig01_pair_law.png", "Fig. 1: the pair law")
    F.run(lambda f, t: fig_snapshots(F, f, t, "mono"), "fig02_snapshots_mono.png",
          "Fig. 2: snapshots, monosized, epsilon_min = -10 uJ")
    F.run(lambda f, t: fig_snapshots(F, f, t, "poly"), "fig03_snapshots_poly.png",
          "Fig. 3: snapshots, polydisperse, epsilon_min = -10 uJ")
    F.run(lambda f, t: fig_sigma_t(F, f, t, "mono", 4), "fig04_sigma_t_mono.png", "Fig. 4: sigma(t), monosized")
    F.run(lambda f, t: fig_z_sigma(F, f, t, "mono", ("soft",), 5), "fig05_z_sigma_mono_soft.png",
          "Fig. 5: z against sigma, monosized soft")
    F.run(lambda f, t: fig_dek(F, f, t, "mono", ("soft",), 6), "fig06_dEk_dt_mono_soft.png",
          "Fig. 6: dE_k/dt, monosized soft")
    F.run(lambda f, t: fig_rdf(F, f, t, "mono-r1", 1e-6, 7), "fig07_rdf_mono_r1_soft.png",
          "Fig. 7: RDF, R = 1 um, soft")
    F.run(lambda f, t: fig_rdf(F, f, t, "mono", 2e-6, 8), "fig08_rdf_mono_r2_soft.png",
          "Fig. 8: RDF, R = 2 um, soft")
    F.run(lambda f, t: fig_sigma_t(F, f, t, "poly", 9), "fig09_sigma_t_poly.png", "Fig. 9: sigma(t), polydisperse")
    F.run(lambda f, t: fig_z_sigma(F, f, t, "poly", ("soft", "hard"), 10, inset=True), "fig10_z_sigma_poly.png",
          "Fig. 10: z against sigma, polydisperse, per-class z inset")
    F.run(lambda f, t: fig_dek(F, f, t, "poly", ("soft", "hard"), 11), "fig11_dEk_dt_poly.png",
          "Fig. 11: dE_k/dt, polydisperse")
    for k, e in enumerate((0.0, -5.0, -10.0)):
        file = "fig%02d_spectral_rdf_poly_eps%g.png" % (12 + k, abs(e))
        title = "Fig. %d: spectral RDFs, polydisperse, epsilon_min = %g uJ" % (12 + k, e)
        if e not in eps:
            F.skip(file, title, "epsilon_min = %g uJ is not part of this study%s" % (
                e, " (the quick study runs 0 and -10 uJ only)" if study.quick else ""))
            continue
        F.run(lambda f, t, e=e, k=k: fig_spectral(F, f, t, e, 12 + k), file, title)
    F.run(lambda f, t: fig_kinetic(F, f, t), "fig15_kinetic_energy.png", "Settling: E_k relative to its peak")
    F.run(lambda f, t: fig_fall(F, f, t), "fig16_fall_bonds.png", "Clusters during the fall")
    F.run(lambda f, t: fig_sensitivity(F, f, t, "mass"), "sens_mass_scale.png", "Sensitivity: mass scale c")
    F.run(lambda f, t: fig_sensitivity(F, f, t, "restitution"), "sens_restitution.png",
          "Sensitivity: restitution e")
    F.write_index()
    written = sum(1 for e in F.entries if e["status"] == "written")
    note("%d figures written, %d skipped, in %s" % (written, len(F.entries) - written, F.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
