"""Pose tracks: the ``t,x,y,yaw`` CSV (yaw in rad, CCW; poses, odometry and trajectories all use it) and time
interpolation. One reader for every tool, with typed errors that name the file and line."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from wiros.convention import wrap_angle
from wiros.errors import InputFileError
from wiros.io import read_text

_NUMBER = re.compile(r"^[-+0-9.eE]+$")


def read_pose_csv(path: str | Path, min_rows: int = 1) -> np.ndarray:
    """Rows ``t,x,y,yaw`` -> (N, 4) float array sorted by t (stable). A header line is optional; when present it
    must name the columns t, x, y, yaw (in any order). Blank lines and ``#`` comments are skipped."""
    path = Path(path)
    columns = [0, 1, 2, 3]
    rows: list[list[float]] = []
    for i, line in enumerate(read_text(path).splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = [p.strip() for p in s.split(",")]
        if not rows and not _NUMBER.match(parts[0]):
            if not {"t", "x", "y", "yaw"} <= set(parts):
                raise InputFileError(path, f"line {i}: header must name t,x,y,yaw, got {parts}")
            columns = [parts.index(c) for c in ("t", "x", "y", "yaw")]
            continue
        if len(parts) <= max(columns):
            raise InputFileError(path, f"line {i}: expected t,x,y,yaw, got {len(parts)} fields")
        try:
            values = [float(parts[c]) for c in columns]
        except ValueError:
            raise InputFileError(path, f"line {i}: not numeric: {s!r}") from None
        if not np.all(np.isfinite(values)):
            raise InputFileError(path, f"line {i}: non-finite value")
        rows.append(values)
    if len(rows) < min_rows:
        raise InputFileError(path, f"needs at least {min_rows} pose rows, found {len(rows)}")
    data = np.asarray(rows, dtype=float).reshape(-1, 4)
    return data[np.argsort(data[:, 0], kind="stable")]


def write_pose_csv(path: str | Path, t: np.ndarray, poses: np.ndarray) -> None:
    """Write ``t,x,y,yaw`` rows (yaw wrapped to [-π, π)) with a header."""
    data = np.column_stack([t, poses[:, 0], poses[:, 1], wrap_angle(np.asarray(poses[:, 2], dtype=float))])
    np.savetxt(path, data, delimiter=",", header="t,x,y,yaw", comments="", fmt="%.6f")


def interpolate_poses(poses: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x, y, yaw) at times ``t`` from an (N, 4) ``t,x,y,yaw`` track, linear in position and (unwrapped) yaw.

    Returns ``(xyyaw (M, 3), inside (M,))``; outside the track's time span the end poses are held and ``inside`` is
    False."""
    t = np.asarray(t, dtype=float)
    yaw = np.unwrap(poses[:, 3])
    out = np.stack([np.interp(t, poses[:, 0], poses[:, 1]), np.interp(t, poses[:, 0], poses[:, 2]),
                    wrap_angle(np.interp(t, poses[:, 0], yaw))], axis=1)
    inside = (t >= poses[0, 0]) & (t <= poses[-1, 0])
    return out, inside
