"""The APS YAML: surveyed access points (``aps: [{id, rx_id, mac, position: [x, y], yaw_deg, array}]``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wiros.aps import read_aps_yaml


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
    """Read the APS YAML (:mod:`wiros.aps`); every AP needs a position and yaw_deg. An AP without an array is
    treated as a linear array (mirror-ambiguous), the conservative choice."""
    out = []
    for e in read_aps_yaml(path, require_pose=True):
        assert e.xy_m is not None and e.yaw_rad is not None      # require_pose guarantees them
        out.append(AccessPoint(e.id, e.rx_id, e.mac, e.xy_m, e.yaw_rad,
                               True if e.array is None else e.array.is_linear))
    return out


def write_aps(path: str | Path, aps: list[AccessPoint], array: str = "rtac86u_ula") -> None:
    import yaml

    rows = [{"id": a.id, "rx_id": a.rx_id, "mac": a.mac, "position": [float(a.xy_m[0]), float(a.xy_m[1])],
             "yaw_deg": float(np.degrees(a.yaw_rad)), "array": array} for a in aps]
    Path(path).write_text(yaml.safe_dump({"aps": rows}, sort_keys=False))


__all__ = ["AccessPoint", "load_aps", "write_aps"]
