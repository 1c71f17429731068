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

from wiros.arrays import load_array
from wiros.errors import InputFileError, WirosError
from wiros.io import read_yaml
from wiros.poses import read_pose_csv

from .backend import ApSpec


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


def _array_is_linear(spec: object, path: Path) -> bool:
    if spec is None:
        return False
    try:
        return load_array(str(spec)).is_y_axis_linear
    except WirosError as exc:
        raise InputFileError(path, f"array {spec!r}: {exc}") from None


def read_aps_yaml(path: str | Path) -> list[ApSpec]:
    """APs from an APS YAML (``aps: [{id, rx_id, mac, position?, yaw_deg?, array?}]``)."""
    path = Path(path)
    doc = read_yaml(path)
    if not isinstance(doc, dict) or not isinstance(doc.get("aps"), list):
        raise InputFileError(path, "expected a mapping with a list under 'aps'")
    out = []
    for i, e in enumerate(doc["aps"]):
        if not isinstance(e, dict) or "mac" not in e:
            raise InputFileError(path, f"aps[{i}]: needs at least 'mac'")
        ap_id = str(e.get("id", e.get("rx_id", f"ap{i}")))
        pos = e.get("position")
        xy = None
        if pos is not None:
            try:
                xy = np.asarray([float(pos[0]), float(pos[1])])
            except (TypeError, ValueError, IndexError):
                raise InputFileError(path, f"aps[{i}]: position must be [x, y]") from None
        yaw = e.get("yaw_deg")
        try:
            yaw = None if yaw is None else float(yaw)
        except (TypeError, ValueError):
            raise InputFileError(path, f"aps[{i}]: yaw_deg must be a number, got {yaw!r}") from None
        out.append(ApSpec(id=ap_id, rx_id=str(e.get("rx_id", ap_id)), mac=str(e["mac"]).lower(), xy_m=xy,
                          yaw_rad=None if yaw is None else math.radians(yaw),
                          array_linear=_array_is_linear(e.get("array"), path)))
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
