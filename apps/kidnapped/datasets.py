"""Adapter for the WiROS ``examples/forward_localization`` file layout (evaluation only; never vendored).

``DIR/gnd/gnd_<id>.npz`` holds ``t``, ``gnd`` (true AoA, rad), ``xy`` and ``yaw`` of AP ``<id>``;
``DIR/pred/<id>-synced_aoa.npz`` holds ``aoa`` (estimated AoA, sample-and-hold on ``t``). This module turns them into
the project's own inputs (APS YAML + bearings CSV) and rebuilds the robot path by intersecting the true bearings.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from wiros.bearing.io import write_bearings_csv
from wiros.bearing.types import Bearing
from wiros.errors import InputFileError
from kidnapped.aps import AccessPoint, write_aps

ROBOT_MAC = "02:00:00:00:00:01"


def _load(path: Path) -> dict:
    if not path.is_file():
        raise InputFileError(path, "file not found")
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def load_forward_localization(root: str | Path, ap_ids: list[str]) -> dict:
    """``{"t": (N,), "aps": [AccessPoint], "gnd": (A, N), "pred": (A, N)}`` from the WiROS layout under ``root``."""
    root = Path(root)
    aps, gnd, pred, t = [], [], [], None
    for ap_id in ap_ids:
        g = _load(root / "gnd" / f"gnd_{ap_id}.npz")
        p = _load(root / "pred" / f"{ap_id}-synced_aoa.npz")
        t = g["t"] if t is None else t
        aps.append(AccessPoint(ap_id, ap_id, f"02:00:00:00:01:{int(ap_id) % 256:02x}",
                               (float(g["xy"][0]), float(g["xy"][1])), float(g["yaw"]), True))
        gnd.append(g["gnd"])
        pred.append(p["aoa"])
    return {"t": np.asarray(t, float), "aps": aps, "gnd": np.asarray(gnd, float), "pred": np.asarray(pred, float)}


def intersect_bearings(aps: list[AccessPoint], local_rad: np.ndarray) -> np.ndarray:
    """Least-squares intersection of the world bearing lines ``yaw_i + local_i`` per time step -> (N, 2)."""
    xy = np.array([a.xy_m for a in aps])                                  # (A, 2)
    world = np.array([a.yaw_rad for a in aps])[:, None] + local_rad       # (A, N)
    n = np.stack([-np.sin(world), np.cos(world)], axis=-1)                # line normals (A, N, 2)
    M = np.einsum("anij->nij", n[..., :, None] * n[..., None, :])
    b = np.einsum("ani,anj,aj->ni", n, n, xy)
    return np.linalg.solve(M, b[..., None])[..., 0]


def export_forward_localization(root: str | Path, out_dir: str | Path, ap_ids: list[str],
                                sigma_deg: float = 7.0, source: str = "pred") -> dict:
    """Write ``aps.yaml`` and ``bearings.csv`` (one row per *change* of each AP's held AoA, i.e. per new estimate)
    into ``out_dir`` from the ``source`` AoAs (``"pred"`` estimates or ``"gnd"`` truth); return ``{"aps_yaml", "bearings_csv", "t", "truth_xy", "n_bearings"}``."""
    data = load_forward_localization(root, ap_ids)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_aps(out_dir / "aps.yaml", data["aps"])
    t, pred = data["t"], data[source]
    rows = []
    for ap, aoa in zip(data["aps"], pred):
        changed = np.r_[True, np.diff(aoa) != 0.0]
        for i in np.flatnonzero(changed):
            rows.append(Bearing(t=float(t[i]), rx_id=ap.rx_id, txmac=ROBOT_MAC, chan=155, bw_mhz=80, rssi_dbm=-60.0,
                                aoa_rad=float(aoa[i]), sigma_aoa_rad=float(np.deg2rad(sigma_deg)), algorithm="wiros"))
    rows.sort(key=lambda b: b.t)
    n = write_bearings_csv(out_dir / "bearings.csv", rows)
    return {"aps_yaml": out_dir / "aps.yaml", "bearings_csv": out_dir / "bearings.csv", "t": t,
            "truth_xy": intersect_bearings(data["aps"], data["gnd"]), "n_bearings": n}


__all__ = ["ROBOT_MAC", "export_forward_localization", "intersect_bearings", "load_forward_localization"]
