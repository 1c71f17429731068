"""Antenna array geometries, in CSI chain order, in the array frame of :mod:`wiros.convention`.

Presets:

- ``rtac86u_ula``: the RT-AC86U's four antennas as a uniform linear array on the array frame's y axis, 0.026 m
  apart, centred on the origin, broadside (front) along +x. The router's RF chains sit on the physical antenna
  positions in the port order ``[0, 2, 1, 3]``: chain 0 at slot 0, chain 1 at slot 2, chain 2 at slot 1, chain 3 at
  slot 3 (slot s at ``y = 0.026 · (s − 1.5)``).
- ``square_0019``: four antennas on the corners of a 0.019 m square centred on the origin (360° coverage), chains
  counter-clockwise from the (+x, +y) corner.
- ``single``: one antenna at the origin (no bearing; used for transmitters such as phones).

YAML form (``ArrayGeometry.from_yaml``)::

    name: my_array                 # optional
    preset: rtac86u_ula            # either a preset ...
    positions_m: [[0, -0.039], ...]  # ... or explicit positions, one [x, y] per CSI chain
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from wiros.errors import InputFileError, ParameterError

RTAC86U_SPACING_M = 0.026
RTAC86U_PORT_ORDER = (0, 2, 1, 3)
SQUARE_SIDE_M = 0.019


@dataclass(frozen=True)
class ArrayGeometry:
    """Antenna positions ``positions_m`` (n, 2) in metres, row m = CSI chain m, in the array frame."""

    name: str
    positions_m: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        pos = np.asarray(self.positions_m, dtype=float)
        if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] < 1 or not np.all(np.isfinite(pos)):
            raise ParameterError(f"array {self.name!r}: positions_m must be a finite (n, 2) array, got {pos.shape}")
        pos.setflags(write=False)
        object.__setattr__(self, "positions_m", pos)

    @property
    def n_antennas(self) -> int:
        return int(self.positions_m.shape[0])

    @cached_property
    def is_linear(self) -> bool:
        """True when all antennas lie on one line (then ``θ`` and its mirror are ambiguous)."""
        if self.n_antennas < 3:
            return True
        centred = self.positions_m - self.positions_m.mean(axis=0)
        return bool(np.linalg.matrix_rank(centred, tol=1e-9) <= 1)

    @cached_property
    def is_y_axis_linear(self) -> bool:
        """True for a linear array along the y axis, which resolves the front half-plane ``[−π/2, π/2]``."""
        return self.is_linear and bool(np.allclose(self.positions_m[:, 0], self.positions_m[0, 0]))

    def to_dict(self) -> dict:
        return {"name": self.name, "positions_m": self.positions_m.tolist()}

    @classmethod
    def from_dict(cls, data: dict, source: str = "<dict>") -> "ArrayGeometry":
        if not isinstance(data, dict):
            raise InputFileError(source, "array description must be a mapping")
        if "preset" in data:
            geometry = preset(str(data["preset"]))
            return ArrayGeometry(str(data.get("name", geometry.name)), geometry.positions_m)
        if "positions_m" not in data:
            raise InputFileError(source, "array description needs 'preset' or 'positions_m'")
        try:
            return cls(str(data.get("name", Path(source).stem)), np.asarray(data["positions_m"], dtype=float))
        except (TypeError, ValueError) as exc:
            raise InputFileError(source, f"bad positions_m: {exc}") from exc

    @classmethod
    def from_yaml(cls, path: str | Path) -> "ArrayGeometry":
        from wiros.io import read_yaml

        return cls.from_dict(read_yaml(path), str(path))

    def to_yaml(self, path: str | Path) -> None:
        import yaml

        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))


def rtac86u_ula() -> ArrayGeometry:
    slots = np.asarray(RTAC86U_PORT_ORDER, dtype=float)
    y = RTAC86U_SPACING_M * (slots - 1.5)
    return ArrayGeometry("rtac86u_ula", np.stack([np.zeros(4), y], axis=1))


def square_0019() -> ArrayGeometry:
    h = SQUARE_SIDE_M / 2.0
    return ArrayGeometry("square_0019", np.array([[h, h], [-h, h], [-h, -h], [h, -h]]))


def single() -> ArrayGeometry:
    return ArrayGeometry("single", np.zeros((1, 2)))


PRESETS = {"rtac86u_ula": rtac86u_ula, "square_0019": square_0019, "single": single}


def preset(name: str) -> ArrayGeometry:
    """An array preset by name (``rtac86u_ula``, ``square_0019``, ``single``)."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise ParameterError(f"unknown array preset {name!r}; known: {sorted(PRESETS)}") from None


def load_array(spec: str | Path) -> ArrayGeometry:
    """A preset name or the path of an array YAML file."""
    if isinstance(spec, str) and spec in PRESETS:
        return preset(spec)
    return ArrayGeometry.from_yaml(spec)
