"""The APS YAML: the access points of a site, as the simulator writes it and every app reads it::

    aps:
      - {id: ap1, rx_id: 127.0.1.1, mac: "02:00:00:00:01:01", position: [x, y], yaw_deg: 90, array: square_0019}

``position`` (m) and ``yaw_deg`` (the yaw of the AP's array frame in the map, degrees CCW) are optional here: a
SLAM map may not know them yet; apps that need them check :attr:`ApEntry.has_pose`. ``array`` is a preset name, an
array YAML path (relative to the APS file or absolute) or an inline ``{positions_m: ...}`` mapping; absent means
unknown. One reader with typed errors naming the file and the entry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from wiros.arrays import PRESETS, ArrayGeometry, load_array
from wiros.errors import InputFileError, WirosError
from wiros.io import read_yaml


@dataclass(frozen=True)
class ApEntry:
    """One access point of an APS YAML (``raw`` keeps the mapping as read, for round-trip writes)."""

    id: str
    rx_id: str
    mac: str
    xy_m: tuple[float, float] | None
    yaw_rad: float | None
    array: ArrayGeometry | None
    raw: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def has_pose(self) -> bool:
        return self.xy_m is not None and self.yaw_rad is not None


def _array(spec: object, base: Path, path: Path, i: int) -> ArrayGeometry | None:
    if spec is None:
        return None
    try:
        if isinstance(spec, dict):
            return ArrayGeometry.from_dict(spec, str(path))
        name = str(spec)
        if name in PRESETS:
            return load_array(name)
        candidate = Path(name) if Path(name).is_absolute() else base / name
        return load_array(candidate if candidate.exists() else Path(name))
    except WirosError as exc:
        raise InputFileError(path, f"aps[{i}]: array {spec!r}: {exc}") from None


def read_aps_yaml(path: str | Path, *, require_pose: bool = False) -> list[ApEntry]:
    """The APs of an APS YAML; ``require_pose`` makes position and yaw_deg mandatory."""
    path = Path(path)
    doc = read_yaml(path)
    if not isinstance(doc, dict) or not isinstance(doc.get("aps"), list) or not doc["aps"]:
        raise InputFileError(path, "expected a mapping with a non-empty list under 'aps'")
    out: list[ApEntry] = []
    for i, e in enumerate(doc["aps"]):
        if not isinstance(e, dict):
            raise InputFileError(path, f"aps[{i}]: expected a mapping, got {e!r}")
        ap_id = str(e.get("id", e.get("rx_id", f"ap{i}")))
        xy = None
        if e.get("position") is not None:
            try:
                pos = e["position"]
                xy = (float(pos[0]), float(pos[1]))
            except (TypeError, ValueError, IndexError, KeyError):
                raise InputFileError(path, f"aps[{i}]: position must be [x, y], got {e['position']!r}") from None
        yaw = None
        if e.get("yaw_deg") is not None:
            try:
                yaw = math.radians(float(e["yaw_deg"]))
            except (TypeError, ValueError):
                raise InputFileError(path, f"aps[{i}]: yaw_deg must be a number, got {e['yaw_deg']!r}") from None
        if not all(math.isfinite(v) for v in (*(xy or ()), *(() if yaw is None else (yaw,)))):
            raise InputFileError(path, f"aps[{i}]: position/yaw_deg not finite")
        if require_pose and (xy is None or yaw is None):
            raise InputFileError(path, f"aps[{i}] ({ap_id}): needs position and yaw_deg")
        out.append(ApEntry(ap_id, str(e.get("rx_id", ap_id)), str(e.get("mac", "")).lower(), xy, yaw,
                           _array(e.get("array"), path.parent, path, i), dict(e)))
    return out
