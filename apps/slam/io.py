"""Files of the SLAM app: ODOM/TRAJ CSV (``t,x,y,yaw``, yaw in rad) and the APS YAML.

APS YAML (shared with the simulator)::

    aps:
      - {id: ap0, rx_id: ap0, mac: "02:00:00:00:00:01", position: [x, y], yaw_deg: 90, array: rtac86u_ula}

``position``/``yaw_deg`` are optional (priors only when asked). The estimated map is written in the same format plus
``sigma_xy_m`` and ``sigma_yaw_deg``.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import yaml

from wiros.aps import read_aps_yaml as read_aps
from wiros.errors import InputFileError
from wiros.poses import read_pose_csv

from .config import ApSpec


def read_odom_csv(path: str | Path) -> np.ndarray:
    """(N, 4) array of t, x, y, yaw from an ODOM CSV (``t,x,y,yaw``); rows sorted by time."""
    return read_pose_csv(path, min_rows=1)


def write_traj_csv(path: str | Path, t: np.ndarray, poses: np.ndarray) -> None:
    """Write ``t,x,y,yaw`` rows."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "x", "y", "yaw"])
        for ti, p in zip(t, poses):
            w.writerow([f"{ti:.6f}", f"{p[0]:.6f}", f"{p[1]:.6f}", f"{p[2]:.6f}"])


def read_aps_yaml(path: str | Path) -> list[ApSpec]:
    """APs from an APS YAML (:mod:`wiros.aps`); each needs a MAC, position and yaw are optional priors."""
    out = []
    for i, e in enumerate(read_aps(path)):
        if not e.mac:
            raise InputFileError(path, f"aps[{i}]: needs at least 'mac'")
        out.append(ApSpec(id=e.id, rx_id=e.rx_id, mac=e.mac, xy_m=None if e.xy_m is None else np.asarray(e.xy_m),
                          yaw_rad=e.yaw_rad, array_linear=e.array is not None and e.array.is_y_axis_linear))
    return out


def write_aps_yaml(path: str | Path, aps_in: list[dict] | None, specs: list[ApSpec],
                   estimates: dict[str, tuple[np.ndarray, float, np.ndarray]]) -> None:
    """Write the estimated map in the APS YAML format (APs not yet initialised are written without position)."""
    raw = {str(e.get("id", e.get("rx_id"))): e for e in (aps_in or []) if isinstance(e, dict)}
    entries = []
    for s in specs:
        e = {k: v for k, v in raw.get(s.id, {}).items() if k not in ("position", "yaw_deg")}
        e.update({"id": s.id, "rx_id": s.rx_id, "mac": s.mac})
        if s.id in estimates:
            xy, yaw, cov = estimates[s.id]
            e["position"] = [round(float(xy[0]), 4), round(float(xy[1]), 4)]
            e["yaw_deg"] = round(math.degrees(yaw), 3)
            e["sigma_xy_m"] = round(float(np.sqrt(max(cov[0, 0], cov[1, 1]))), 4)
            e["sigma_yaw_deg"] = round(math.degrees(math.sqrt(cov[2, 2])), 3)
        else:
            e["estimated"] = False
        entries.append(e)
    Path(path).write_text(yaml.safe_dump({"aps": entries}, sort_keys=False))
