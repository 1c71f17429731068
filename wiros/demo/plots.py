"""The demo report's figures (matplotlib Agg, PNG files beside report.html), drawn from a
:class:`~wiros.demo.results.DemoAnalysis`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from wiros.demo.results import DemoAnalysis
from wiros.htmlpage import pyplot, save_png

PATH_BREAK_M = 2.0        # SLAM path points further apart than this are a re-anchor: not joined in the plots


def plot_floor(a: DemoAnalysis, path: Path) -> str:
    """The floor plan: walls, the robot's tracks, APs (truth and SLAM with 2-sigma circles), devices (truth and the
    IoT mapper's with ellipses). Returns the file name."""
    plt = pyplot()
    from matplotlib.patches import Circle

    sc = a.scene
    seg = sc.segments()
    fig, ax = plt.subplots(figsize=(11, 6.5))
    for p0, p1 in zip(seg.p0, seg.p1):
        ax.plot([p0[0], p1[0]], [p0[1], p1[1]], color="0.3", lw=1.5)
    for name, key, style in (("ground truth", "truth", dict(color="k", lw=1.2)),
                             ("odometry", "odom", dict(color="tab:orange", lw=1, ls="--")),
                             ("SLAM (online)", "slam", dict(color="tab:blue", lw=1.0, alpha=0.6)),
                             ("SLAM (optimised path)", "slam_path", dict(color="tab:cyan", lw=1.4)),
                             ("localizer", "loc", dict(color="tab:green", marker=".", ls="none", ms=3))):
        if key in a.tracks and len(a.tracks[key].pose):
            d = a.tracks[key].pose
            if key == "truth" and a.plan.kidnap:       # do not draw the teleport as a drive across the map
                jump = d[:, 0] >= a.plan.kidnap.at_s
                ax.plot(d[~jump, 1], d[~jump, 2], label=name, **style)
                ax.plot(d[jump, 1], d[jump, 2], **style)
                if jump.any() and (~jump).any():
                    ax.annotate("", xy=d[jump][0, 1:3], xytext=d[~jump][-1, 1:3],
                                arrowprops=dict(arrowstyle="->", color="red", ls=":"))
                    ax.plot([], [], color="red", ls=":", label="kidnap (teleport)")
            else:
                xy = d[:, 1:3].astype(float)
                if key.startswith("slam") and len(xy) > 1:   # a re-anchor is a jump, not a drive: break the line
                    gap = np.flatnonzero(np.hypot(*np.diff(xy, axis=0).T) > PATH_BREAK_M) + 1
                    xy = np.insert(xy, gap, np.nan, axis=0)
                ax.plot(xy[:, 0], xy[:, 1], label=name, **style)
    for ap in sc.aps:
        ax.plot(ap.pose[0], ap.pose[1], "^", color="tab:red", ms=9)
        ax.annotate(ap.id, ap.pose[:2], textcoords="offset points", xytext=(4, 4), fontsize=8)
    for est in a.ap_est.values():
        ax.add_patch(Circle((est.x_m, est.y_m), 2 * est.sigma_m, fill=False, color="tab:blue", lw=1))
        ax.plot(est.x_m, est.y_m, "x", color="tab:blue")
    for dev in a.devices:
        ax.plot(dev.x_m, dev.y_m, "s", color="tab:purple", ms=4)
        if dev.ellipse is not None and len(dev.ellipse) > 2:
            ax.plot(dev.ellipse[:, 0], dev.ellipse[:, 1], color="tab:purple", lw=0.8)
    for device in sc.devices:
        ax.plot(device.pose[0], device.pose[1], "s", mfc="none", color="tab:purple")
    ax.plot([], [], "^", color="tab:red", label="AP (truth)")
    if a.ap_est:
        ax.plot([], [], "x", color="tab:blue", label="AP (SLAM) with 2-sigma circle")
    if sc.devices:
        ax.plot([], [], "s", mfc="none", color="tab:purple", label="device (truth)")
    if a.devices:
        ax.plot([], [], "s", color="tab:purple", ms=4, label="transmitter (IoT mapper) with ellipse")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=8)   # beside the map
    ax.set_title("robot path and AP map")
    return save_png(fig, path, bbox_inches="tight")


def plot_errors(a: DemoAnalysis, path: Path) -> str | None:
    """Position error over time of every recorded track; None (no file) without a track."""
    series = [(name, a.tracks[key].t_s, a.tracks[key].error_m)
              for name, key in (("odometry", "odom"), ("SLAM (online)", "slam"),
                                ("SLAM (optimised path)", "slam_path"), ("localizer", "loc")) if key in a.tracks]
    if not series:
        return None
    fig, ax = pyplot().subplots(figsize=(9, 3.2))
    for name, t, e in series:
        ax.plot(t, e, label=name, lw=1)
    if a.plan.kidnap:
        ax.axvline(a.plan.kidnap.at_s, color="red", ls=":", label="kidnap")
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel("position error (m)")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.legend(fontsize=8)
    return save_png(fig, path)


def plot_cdf(errs_rad: dict[str, np.ndarray], path: Path) -> str:
    """CDF of |AoA error| per algorithm (live ones drawn thicker)."""
    fig, ax = pyplot().subplots(figsize=(8, 4.5))
    for name, e in sorted(errs_rad.items()):
        if len(e):
            d = np.sort(np.degrees(e))
            ax.plot(d, np.arange(1, len(d) + 1) / len(d), label=f"{name} (n={len(d)}, median {np.median(d):.1f} deg)",
                    lw=2 if "live" in name else 1)
    ax.set_xscale("symlog", linthresh=1.0)
    ax.set_xlim(0, 180)
    ax.set_xlabel("|AoA error| (deg)")
    ax.set_ylabel("CDF")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    return save_png(fig, path)


def save_image(rgb: np.ndarray, path: Path) -> str:
    """An RGB image (a profile Image message) as a PNG file, pixel for pixel; returns the file name."""
    pyplot().imsave(path, rgb)
    return path.name


__all__ = ["PATH_BREAK_M", "plot_cdf", "plot_errors", "plot_floor", "save_image"]
