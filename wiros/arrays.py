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
    chains: [0, 1, 3]              # optional: the CSI chains (router cores) the rows belong to; default 0..n-1

An array may cover a subset of the receiver's chains (a 3-core capture on cores 0, 1, 3 of an RT-AC86U): ``chains``
names the CSI chain of each row, ``positions_for`` maps a frame's chain indices to positions, and frames are
estimated on the chains the array lists (:meth:`ArrayGeometry.usable_chains`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from wiros.errors import InputFileError, ParameterError
from wiros.mapping import check_keys

RTAC86U_SPACING_M = 0.026
RTAC86U_PORT_ORDER = (0, 2, 1, 3)
SQUARE_SIDE_M = 0.019


@dataclass(frozen=True)
class ArrayGeometry:
    """Antenna positions ``positions_m`` (n, 2) in metres in the array frame; row i belongs to CSI chain
    ``chains[i]`` (default: row m = chain m)."""

    name: str
    positions_m: np.ndarray = field(repr=False)
    # the constructor takes None (the default: chains 0..n-1) or any sequence of ints; __post_init__ always stores a
    # tuple, which mypy cannot see from a dataclass field, hence the constructor signature spelled out for it below
    chains: tuple[int, ...] = None  # type: ignore[assignment]

    if TYPE_CHECKING:
        def __init__(self, name: str, positions_m: np.ndarray, chains: Sequence[int] | None = None) -> None: ...

    def __post_init__(self) -> None:
        pos = np.asarray(self.positions_m, dtype=float)
        if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] < 1 or not np.all(np.isfinite(pos)):
            raise ParameterError(f"array {self.name!r}: positions_m must be a finite (n, 2) array, got {pos.shape}")
        pos.setflags(write=False)
        object.__setattr__(self, "positions_m", pos)
        chains = tuple(range(pos.shape[0])) if self.chains is None else tuple(int(c) for c in self.chains)
        if len(chains) != pos.shape[0] or len(set(chains)) != len(chains) or min(chains) < 0:
            raise ParameterError(f"array {self.name!r}: chains {list(chains)} must list {pos.shape[0]} distinct "
                                 f"non-negative CSI chain indices, one per row of positions_m")
        object.__setattr__(self, "chains", chains)

    @cached_property
    def _row_of_chain(self) -> np.ndarray:
        """Row of each CSI chain index (-1 where the array has no antenna on that chain)."""
        lut = np.full(max(self.chains) + 1, -1, dtype=int)
        lut[list(self.chains)] = np.arange(len(self.chains))
        lut.setflags(write=False)
        return lut

    @property
    def n_antennas(self) -> int:
        return int(self.positions_m.shape[0])

    @property
    def n_chain_slots(self) -> int:
        """Number of CSI chain slots the array spans (``max(chains) + 1``): the columns of a calibration."""
        return int(max(self.chains)) + 1

    @property
    def is_default_chains(self) -> bool:
        return self.chains == tuple(range(self.n_antennas))

    def has_chains(self, rx_chains) -> bool:
        """True when every CSI chain index in ``rx_chains`` is one of the array's chains."""
        idx = np.asarray(rx_chains, dtype=int)
        lut = self._row_of_chain
        return bool(np.all((idx >= 0) & (idx < lut.size)) and np.all(lut[np.clip(idx, 0, lut.size - 1)] >= 0))

    def positions_for(self, rx_chains) -> np.ndarray:
        """Positions (n, 2) of the given CSI chains; ParameterError when one is not in the array."""
        idx = np.asarray(rx_chains, dtype=int)
        if not self.has_chains(idx):
            raise ParameterError(f"array {self.name!r} (chains {list(self.chains)}) has no antenna for CSI "
                                 f"chain(s) {sorted(set(idx.tolist()) - set(self.chains))}")
        return self.positions_m[self._row_of_chain[idx]]

    def usable_chains(self, n_slots: int = 4) -> np.ndarray:
        """Boolean mask (n_slots,) of the CSI chain slots the array has an antenna for."""
        mask = np.zeros(n_slots, dtype=bool)
        mask[[c for c in self.chains if c < n_slots]] = True
        return mask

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
        out = {"name": self.name, "positions_m": self.positions_m.tolist()}
        if not self.is_default_chains:
            out["chains"] = list(self.chains)
        return out

    @classmethod
    def from_dict(cls, data: dict, source: str = "<dict>") -> "ArrayGeometry":
        if not isinstance(data, dict):
            raise InputFileError(source, "array description must be a mapping")
        check_keys(data, {"name", "preset", "positions_m", "chains"}, lambda unknown, _: InputFileError(
            source, f"unknown array key(s) {sorted(unknown)}; known: name, preset, positions_m, chains"))
        chains = data.get("chains")
        if chains is not None and (not isinstance(chains, (list, tuple))
                                   or not all(isinstance(c, int) and not isinstance(c, bool) for c in chains)):
            raise InputFileError(source, f"chains must be a list of CSI chain indices, got {chains!r}")
        try:
            if "preset" in data:
                geometry = preset(str(data["preset"]))
                return ArrayGeometry(str(data.get("name", geometry.name)), geometry.positions_m,
                                     chains if chains is not None else geometry.chains)
            if "positions_m" not in data:
                raise InputFileError(source, "array description needs 'preset' or 'positions_m'")
            return cls(str(data.get("name", Path(source).stem)), np.asarray(data["positions_m"], dtype=float),
                       chains)
        except ParameterError as exc:
            raise InputFileError(source, str(exc)) from exc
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
