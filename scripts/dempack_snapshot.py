#!/usr/bin/python3
"""Render one trajectory frame of a dempack run as in the paper's Figs. 2 and 3.

    dempack_snapshot.py RUN_DIR [--time T] [--out PNG] [--dpi N]

Draws the frame nearest to time T (seconds; default: the last frame): every disk
coloured by its radius class (one colour when all radii are equal), a line from each
centre to its rim at the particle's angle theta, the top line h = max(y + R), the inner
box used for the coordination number (margin from summary.json inner_margin_m, else
4 maximum diameters) and the box outline. Axes in micrometres, equal aspect.
Default output: RUN_DIR/figures/snapshot_<t>ms.png. Prints the file written.

Disks are one EllipseCollection (units='xy') and the angle lines one LineCollection, so
5000 disks render in about a second. `dempack_plot.py` imports this module for its
multi-panel snapshot figure.
"""
import argparse
import json
import math
import os
import sys

try:
    import numpy as np
    import h5py
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import EllipseCollection, LineCollection
    from matplotlib.lines import Line2D
    from matplotlib.patches import Rectangle
except ImportError as exc:  # pragma: no cover - depends on the machine
    sys.stderr.write(
        "dempack: python3 lacks a package needed for figures (%s): run scripts/setup.sh "
        "(Debian packages python3-numpy python3-matplotlib python3-h5py)\n" % exc
    )
    sys.exit(1)

UM = 1e6  # metres -> micrometres
ELEMENTS = ("position", "velocity", "angle", "angular_velocity", "radius", "id")


def fail(message):
    sys.stderr.write("dempack snapshot: %s\n" % message)
    sys.exit(1)


class Trajectory:
    """The particle frames of RUN_DIR/trajectory.h5 (only frames every element holds)."""

    def __init__(self, run_dir):
        self.run_dir = run_dir
        self.path = os.path.join(run_dir, "trajectory.h5")
        if not os.path.isdir(run_dir):
            fail("'%s' is not a folder (expected a RUN_DIR written by `dempack run`)" % run_dir)
        if not os.path.isfile(self.path):
            fail("no trajectory.h5 in '%s' (was the run made with --no-trajectory?)" % run_dir)
        self.file = h5py.File(self.path, "r")
        base = self.file["particles/all"]
        self.n_frames = min(
            min(base[e]["value"].shape[0], base[e]["time"].shape[0]) for e in ELEMENTS
        )
        if self.n_frames == 0:
            fail("'%s' holds no complete frame" % self.path)
        self.times = base["position/time"][: self.n_frames]
        self.steps = base["position/step"][: self.n_frames]
        self.width, self.height = (float(v) for v in base["box/edges"][()])
        self.summary = {}
        summary_path = os.path.join(run_dir, "summary.json")
        if os.path.isfile(summary_path):
            try:
                with open(summary_path) as f:
                    self.summary = json.load(f)
            except (OSError, ValueError):
                self.summary = {}
        params = self.file["parameters"].attrs if "parameters" in self.file else {}
        scene = self.summary.get("scene") or params.get("scene", "")
        self.scene = scene.decode() if isinstance(scene, bytes) else str(scene)
        self.radius = base["radius/value"][0]
        self.n = self.radius.shape[0]
        self.margin = self.summary.get("inner_margin_m")
        if not self.margin or self.margin <= 0:
            self.margin = 8.0 * float(self.radius.max()) if self.n else 0.0
        self.classes = RadiusClasses(self.radius)

    def nearest(self, t):
        """Index of the frame nearest to time t (s); the last frame for t = None."""
        if t is None:
            return self.n_frames - 1
        return int(np.argmin(np.abs(self.times - t)))

    def frame(self, k):
        base = self.file["particles/all"]
        pos = base["position/value"][k]
        return {
            "index": k,
            "time": float(self.times[k]),
            "step": int(self.steps[k]),
            "x": pos[:, 0],
            "y": pos[:, 1],
            "r": base["radius/value"][k],
            "theta": base["angle/value"][k],
        }


class RadiusClasses:
    """Radius classes of width w (default 1 um) as in `dempack analyze`: from
    floor(R_min / w) w to the first edge at or above R_max, top edge inclusive."""

    def __init__(self, radius, width=1e-6):
        radius = np.asarray(radius, dtype=float)
        self.width = width
        if radius.size == 0:
            self.monosized, self.r0, self.count = True, 0.0, 1
            return
        r_min, r_max = float(radius.min()), float(radius.max())
        self.monosized = r_max - r_min <= 1e-12 * r_max
        self.r0 = math.floor(r_min / width + 1e-9) * width
        self.count = max(1, int(math.ceil((r_max - self.r0) / width - 1e-9)))

    def index(self, r):
        t = (np.asarray(r, dtype=float) - self.r0) / self.width
        near = np.round(t)
        t = np.where(np.abs(t - near) <= 1e-9, near, t)
        k = np.floor(t).astype(int)
        return np.clip(k, 0, self.count - 1)

    def label(self, k):
        lo = (self.r0 + k * self.width) * UM
        hi = (self.r0 + (k + 1) * self.width) * UM
        close = "]" if k == self.count - 1 else ")"
        return "R in [%g, %g%s um" % (lo, hi, close)

    def colours(self):
        if self.monosized:
            return np.array([matplotlib.colors.to_rgba("#8fb3d9")])
        if self.count <= 8:  # light qualitative colours: the black angle lines stay visible
            return np.array(matplotlib.colormaps["Set2"].colors[: self.count])
        cmap = matplotlib.colormaps["Spectral"]
        return cmap(np.linspace(0.1, 0.9, self.count))


def draw_frame(ax, traj, frame, legend=True, title=True, angle_lines=True, line_width=None):
    """Draws one frame on `ax`; returns the legend handles it used."""
    x, y, r, theta = (np.asarray(frame[k]) for k in ("x", "y", "r", "theta"))
    cls = traj.classes
    palette = cls.colours()
    face = palette[0:1].repeat(len(r), axis=0) if cls.monosized else palette[cls.index(r)]
    xy = np.column_stack([x * UM, y * UM])
    disks = EllipseCollection(
        widths=2 * r * UM,
        heights=2 * r * UM,
        angles=np.zeros_like(r),
        units="xy",
        offsets=xy,
        offset_transform=ax.transData,
        facecolors=face,
        edgecolors="#202020",
        linewidths=0.15,
        zorder=2,
    )
    ax.add_collection(disks)
    if angle_lines and len(r):
        rim = np.column_stack([(x + r * np.cos(theta)) * UM, (y + r * np.sin(theta)) * UM])
        segments = np.stack([xy, rim], axis=1)
        lw = line_width if line_width is not None else 0.35
        ax.add_collection(LineCollection(segments, colors="#111111", linewidths=lw, zorder=3))

    W, H = traj.width * UM, traj.height * UM
    h = float(np.max(y + r)) * UM if len(r) else 0.0
    m = traj.margin * UM
    ax.add_patch(Rectangle((0, 0), W, H, fill=False, edgecolor="black", linewidth=1.2, zorder=4))
    ax.plot([0, W], [h, h], color="#d62728", linewidth=1.1, linestyle="--", zorder=6)
    handles = [Line2D([], [], color="#d62728", linestyle="--",
                      label=("top h = %.1f um" % h) if legend else "top line h(t) = max(y + R)")]
    if W - 2 * m > 0 and h - 2 * m > 0:
        ax.add_patch(
            Rectangle((m, m), W - 2 * m, h - 2 * m, fill=False, edgecolor="#1f3fbf",
                      linewidth=1.3, linestyle="-.", zorder=5)
        )
        handles.append(
            Line2D([], [], color="#1f3fbf", linestyle="-.", label="inner box (margin %.0f um)" % m)
        )
    if cls.monosized:
        handles.insert(0, Line2D([], [], marker="o", linestyle="", markerfacecolor=palette[0],
                                 markeredgecolor="#202020",
                                 label="R = %g um" % (float(r[0]) * UM if len(r) else 0)))
    else:
        for k in range(cls.count):
            handles.insert(k, Line2D([], [], marker="o", linestyle="", markerfacecolor=palette[k],
                                     markeredgecolor="#202020", label=cls.label(k)))
    ax.set_xlim(-0.02 * W, 1.02 * W)
    ax.set_ylim(-0.02 * H, 1.02 * H)
    ax.set_aspect("equal")
    ax.set_xlabel("x (um)")
    ax.set_ylabel("y (um)")
    ax.grid(False)
    for side in ("top", "right"):  # the box outline is the frame
        ax.spines[side].set_visible(False)
    if title:
        ax.set_title("t = %.3f ms, h = %.1f um" % (frame["time"] * 1e3, h), fontsize=9)
    if legend:
        ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.09),
                  ncol=3, fontsize=7, frameon=False)
    return handles


def render(run_dir, t=None, out=None, dpi=200):
    traj = Trajectory(run_dir)
    k = traj.nearest(t)
    frame = traj.frame(k)
    if out is None:
        out = os.path.join(run_dir, "figures", "snapshot_%.3fms.png" % (frame["time"] * 1e3))
    folder = os.path.dirname(os.path.abspath(out))
    os.makedirs(folder, exist_ok=True)
    aspect = traj.height / traj.width if traj.width > 0 else 1.0
    fig_w = 6.0
    fig_h = min(14.0, max(4.0, fig_w * aspect * 0.9 + 1.2))
    fig, ax = plt.subplots(figsize=(fig_w, fig_h))
    draw_frame(ax, traj, frame, title=False)
    label = traj.scene or os.path.basename(os.path.normpath(run_dir))
    ax.set_title("%s: t = %.3f ms (frame %d of %d), N = %d"
                 % (label, frame["time"] * 1e3, k, traj.n_frames, traj.n), fontsize=9)
    fig.savefig(out, dpi=dpi, bbox_inches="tight", pad_inches=0.08)
    plt.close(fig)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir", help="folder written by `dempack run`")
    p.add_argument("--time", type=float, default=None,
                   help="time in s; the nearest stored frame is drawn (default: last)")
    p.add_argument("--out", default=None, help="PNG path (default: RUN_DIR/figures/snapshot_<t>ms.png)")
    p.add_argument("--dpi", type=int, default=200)
    a = p.parse_args(argv)
    if a.time is not None and a.time < 0:
        a.time = None
    try:
        out = render(a.run_dir, a.time, a.out, a.dpi)
    except OSError as exc:
        fail(str(exc))
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
