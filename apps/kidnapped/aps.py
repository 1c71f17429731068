"""The APS YAML: surveyed access points (``aps: [{id, rx_id, mac, position: [x, y], yaw_deg, array}]``)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wiros.arrays import PRESETS, load_array
from wiros.errors import InputFileError, WirosError
from wiros.io import read_yaml


@dataclass(frozen=True)
class AccessPoint:
    """One AP: ``xy_m`` position and ``yaw_rad`` of its array frame in the map; ``linear`` = mirror-ambiguous ULA."""

    id: str
    rx_id: str
    mac: str
    xy_m: tuple[float, float]
    yaw_rad: float
    linear: bool = True


def load_aps(path: str | Path) -> list[AccessPoint]:
    """Read the APS YAML; raises :class:`InputFileError` naming the file and the bad entry."""
    path = Path(path)
    data = read_yaml(path)
    if not isinstance(data, dict) or not isinstance(data.get("aps"), list) or not data["aps"]:
        raise InputFileError(path, "expected a mapping with a non-empty list 'aps'")
    out = []
    for i, entry in enumerate(data["aps"]):
        try:
            xy = [float(v) for v in entry["position"]][:2]
            yaw = math.radians(float(entry.get("yaw_deg", 0.0)))
            ap_id = str(entry.get("id", entry.get("rx_id")))
            array = entry.get("array", "rtac86u_ula")
            if isinstance(array, dict) or (isinstance(array, str) and (array in PRESETS or Path(array).exists())):
                geom = load_array(array) if isinstance(array, str) else __import__(
                    "wiros.arrays", fromlist=["ArrayGeometry"]).ArrayGeometry.from_dict(array, str(path))
                linear = geom.is_linear
            else:
                linear = True
            if len(xy) != 2 or not all(map(math.isfinite, xy + [yaw])):
                raise ValueError("position/yaw not finite")
            out.append(AccessPoint(ap_id, str(entry.get("rx_id", ap_id)), str(entry.get("mac", "")).lower(),
                                   (xy[0], xy[1]), yaw, linear))
        except (KeyError, TypeError, ValueError, WirosError) as exc:
            raise InputFileError(path, f"aps[{i}]: {exc}") from None
    return out


def write_aps(path: str | Path, aps: list[AccessPoint], array: str = "rtac86u_ula") -> None:
    import yaml

    rows = [{"id": a.id, "rx_id": a.rx_id, "mac": a.mac, "position": [float(a.xy_m[0]), float(a.xy_m[1])],
             "yaw_deg": float(np.degrees(a.yaw_rad)), "array": array} for a in aps]
    Path(path).write_text(yaml.safe_dump({"aps": rows}, sort_keys=False))


__all__ = ["AccessPoint", "load_aps", "write_aps"]
