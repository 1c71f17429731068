"""The kidnapped-robot localizer used by the CLI, the ROS node and the tests (ROS-free).

:func:`localize` turns APs + bearings into :class:`Fix` rows in ``snapshot`` mode (:mod:`kidnapped.snapshot`) or
``track`` mode (:mod:`kidnapped.track`). AP-side bearings are those received at an AP (``rx_id`` of an AP in the APS
file) from the robot (``txmac == robot_id`` when given). Robot-side bearings (``rx_id == robot_id``, ``txmac`` = an
AP's MAC) make the robot yaw observable: ``yaw = circular mean(world bearing robot->AP − AoA)`` at the fix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wiros.bearing.types import Bearing
from wiros.errors import ParameterError
from kidnapped.aps import AccessPoint
from kidnapped.config import LocalizerConfig
from kidnapped.snapshot import BearingArrays, snapshot_batch
from kidnapped.track import track_batch

MODES = ("snapshot", "track")


@dataclass
class Fix:
    t: float
    x: float
    y: float
    yaw: float | None
    sigma_xy: float


def split_bearings(aps: list[AccessPoint], bearings: list[Bearing], robot_id: str | None):
    """AP-side bearings as :class:`BearingArrays` (dropping other links), robot-side bearings as a list."""
    by_rx = {a.rx_id: i for i, a in enumerate(aps)}
    macs = {a.mac: i for i, a in enumerate(aps) if a.mac}
    rid = robot_id.lower() if robot_id else None
    ap_side = [(b.t, by_rx[b.rx_id], b.aoa_rad, b.sigma_aoa_rad) for b in bearings
               if b.rx_id in by_rx and (rid is None or b.txmac.lower() == rid)]
    robot_side = [(b, macs[b.txmac.lower()]) for b in bearings
                  if rid is not None and b.rx_id.lower() == rid and b.txmac.lower() in macs]
    ap_side.sort(key=lambda r: r[0])
    arr = np.array(ap_side, dtype=float).reshape(-1, 4)
    return BearingArrays(arr[:, 0], arr[:, 1].astype(int), arr[:, 2], arr[:, 3]), robot_side


def _yaws(aps, robot_side, t: np.ndarray, xy: np.ndarray, window_s: float) -> list[float | None]:
    if not robot_side:
        return [None] * len(t)
    rt = np.array([b.t for b, _ in robot_side])
    order = np.argsort(rt)
    rt = rt[order]
    rows = [robot_side[i] for i in order]
    out: list[float | None] = []
    for ti, p in zip(t, xy):
        lo, hi = np.searchsorted(rt, ti - window_s), np.searchsorted(rt, ti, side="right")
        if hi <= lo:
            out.append(None)
            continue
        c = s = 0.0
        for b, a in rows[lo:hi]:
            ax, ay = aps[a].xy_m
            yaw = math.atan2(ay - p[1], ax - p[0]) - b.aoa_rad
            c, s = c + math.cos(yaw), s + math.sin(yaw)
        out.append(math.atan2(s, c))
    return out


def localize(aps: list[AccessPoint], bearings: list[Bearing], mode: str = "snapshot", robot_id: str | None = None,
             config: LocalizerConfig | None = None) -> list[Fix]:
    """Fixes from bearings. Snapshot: one per AP-side bearing epoch with >= ``min_aps`` APs in the window.
    Track: one per keyframe once initialised."""
    if mode not in MODES:
        raise ParameterError(f"mode must be one of {MODES}, got {mode!r}")
    cfg = config or LocalizerConfig()
    b, robot_side = split_bearings(aps, bearings, robot_id)
    if len(b.t) == 0:
        return []
    if mode == "snapshot":
        epochs = np.unique(b.t)
        r = snapshot_batch(aps, b, epochs, cfg)
        ok = np.isfinite(r.xy[:, 0])
        t, xy, sig = r.t[ok], r.xy[ok], r.sigma_xy[ok]
    else:
        r = track_batch(aps, b, cfg)
        t, xy, sig = r.t, r.xy, r.sigma_xy
    yaws = _yaws(aps, robot_side, t, xy, cfg.window_s)
    return [Fix(float(ti), float(p[0]), float(p[1]), yw, float(s)) for ti, p, s, yw in zip(t, xy, sig, yaws)]


def write_fixes_csv(path, fixes: list[Fix]) -> int:
    """FIXES CSV ``t,x,y,yaw,sigma_xy`` (yaw empty when unobservable)."""
    import csv

    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "x", "y", "yaw", "sigma_xy"])
        for f in fixes:
            w.writerow([f"{f.t:.6f}", f"{f.x:.4f}", f"{f.y:.4f}", "" if f.yaw is None else f"{f.yaw:.5f}",
                        f"{f.sigma_xy:.4f}"])
    return len(fixes)


def read_fixes_csv(path) -> np.ndarray:
    """(N, 5) array t, x, y, yaw (NaN if empty), sigma_xy."""
    import csv

    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return np.array([[float(r["t"]), float(r["x"]), float(r["y"]), float(r["yaw"]) if r["yaw"] else np.nan,
                      float(r["sigma_xy"])] for r in rows]).reshape(-1, 5)


__all__ = ["Fix", "MODES", "localize", "read_fixes_csv", "split_bearings", "write_fixes_csv"]
