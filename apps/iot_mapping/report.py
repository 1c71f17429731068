"""HTML report of a device map: a PNG (matplotlib Agg, embedded) and the device table."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from iot_mapping.mapper import Device
from wiros.htmlpage import heading, img, png_bytes, png_data_uri, pyplot, table, write_page

# the look of the former <table border=1>
CSS = "table{border:1px outset grey}td,th{border:1px inset grey;padding:1px}"


def render_png(poses: np.ndarray, devices: list[Device], truth: dict[str, tuple[float, float]] | None = None,
               walls: list[tuple[tuple[float, float], tuple[float, float]]] | None = None) -> bytes:
    """The device map as PNG bytes: walls, the robot's path, each resolved device with its 2-sigma ellipse, and
    the true positions (``truth``: MAC -> (x, y)) as crosses."""
    plt = pyplot()
    from matplotlib.patches import Ellipse

    fig, ax = plt.subplots(figsize=(8, 5), dpi=100)
    for (a, b) in walls or []:
        ax.plot([a[0], b[0]], [a[1], b[1]], "k-", lw=2)
    ax.plot(poses[:, 1], poses[:, 2], "-", color="0.6", lw=1, label="robot path")
    for d in devices:
        if d.status != "ok":
            continue
        ax.plot(d.x, d.y, "o", color="tab:blue")
        ax.annotate(d.mac[-5:], (d.x, d.y), textcoords="offset points", xytext=(4, 4), fontsize=8)
        if d.cov is not None:
            w, v = np.linalg.eigh(d.cov)
            ang = math.degrees(math.atan2(v[1, 1], v[0, 1]))
            ax.add_patch(Ellipse((d.x, d.y), 2 * 2.0 * math.sqrt(w[1]), 2 * 2.0 * math.sqrt(w[0]), angle=ang,
                                 fill=False, color="tab:blue"))
    for mac, xy in (truth or {}).items():
        ax.plot(xy[0], xy[1], "x", color="tab:red")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("devices (2-sigma ellipses); truth x")
    return png_bytes(fig, bbox_inches="tight")


def write_report(path: str | Path, poses: np.ndarray, devices: list[Device],
                 truth: dict[str, tuple[float, float]] | None = None,
                 walls: list[tuple[tuple[float, float], tuple[float, float]]] | None = None) -> None:
    """Write the HTML report: the map of :func:`render_png` embedded, then one table row per device."""
    rows = [(d.mac, f"{d.x:.2f}", f"{d.y:.2f}", f"{d.sigma_x:.2f}", f"{d.sigma_y:.2f}", d.n_bearings, d.status)
            for d in devices]
    write_page(path, "wiros iot map", [
        heading("IoT device map", 1), img(png_data_uri(render_png(poses, devices, truth, walls)), alt="map"),
        table(rows, header=("mac", "x", "y", "sigma_x", "sigma_y", "n_bearings", "status"))], CSS)
