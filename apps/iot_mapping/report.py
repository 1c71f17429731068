"""HTML report of a device map: a PNG (matplotlib Agg, embedded) and the device table."""

from __future__ import annotations

import base64
import html
import io
import math

import numpy as np

from iot_mapping.mapper import Device


def render_png(poses: np.ndarray, devices: list[Device], truth: dict[str, tuple[float, float]] | None = None,
               walls: list[tuple[tuple[float, float], tuple[float, float]]] | None = None) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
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
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def write_report(path, poses: np.ndarray, devices: list[Device], truth=None, walls=None) -> None:
    png = base64.b64encode(render_png(poses, devices, truth, walls)).decode()
    rows = "".join(
        f"<tr><td>{html.escape(d.mac)}</td><td>{d.x:.2f}</td><td>{d.y:.2f}</td><td>{d.sigma_x:.2f}</td>"
        f"<td>{d.sigma_y:.2f}</td><td>{d.n_bearings}</td><td>{d.status}</td></tr>" for d in devices)
    doc = (f"<!doctype html><html><head><meta charset='utf-8'><title>wiros iot map</title></head><body>"
           f"<h1>IoT device map</h1><img alt='map' src='data:image/png;base64,{png}'>"
           f"<table border='1'><tr><th>mac</th><th>x</th><th>y</th><th>sigma_x</th><th>sigma_y</th>"
           f"<th>n_bearings</th><th>status</th></tr>{rows}</table></body></html>")
    with open(path, "w") as fh:
        fh.write(doc)
