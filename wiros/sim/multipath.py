"""Image-source ray tracing in a 2-D floor plan: line of sight plus first- and second-order specular reflections.

A path is kept only when every bounce point lies on its wall segment (strictly inside, not at an end point) and
every leg is a real segment; each leg that crosses a segment (a wall with ``attenuation_db > 0`` or an obstacle)
loses that segment's attenuation. Gains are free-space Friis amplitudes ``λ / (4π L)`` at the carrier (``L`` the
unfolded path length), times the reflection coefficients of the walls hit, times the crossing losses.

Angles follow :mod:`wiros.convention`: the AoA at the receiver points toward the last bounce point (or the
transmitter), the AoD at the transmitter toward the first bounce point (or the receiver).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wiros.convention import SPEED_OF_LIGHT_M_S, wrap_angle
from wiros.sim.channel import PathArrays, PathBatch

_EPS = 1e-9


@dataclass(frozen=True)
class Segments:
    """Wall and obstacle segments as arrays: ``p0``/``p1`` (S, 2) end points, ``reflection`` (S,) amplitude
    reflection coefficient (0: does not reflect), ``attenuation_db`` (S,) loss of a path crossing it."""

    p0: np.ndarray
    p1: np.ndarray
    reflection: np.ndarray
    attenuation_db: np.ndarray

    @classmethod
    def empty(cls) -> "Segments":
        z = np.zeros((0, 2))
        return cls(z, z.copy(), np.zeros(0), np.zeros(0))

    def __len__(self) -> int:
        return int(self.p0.shape[0])


@dataclass(frozen=True)
class TracedPath:
    """A path as its polyline ``vertices`` (tx, bounce points..., rx) and the walls it reflects off."""

    vertices: np.ndarray
    walls: tuple[int, ...]
    amplitude: float          # reflection product × crossing losses (real, may be negative), before spreading loss

    @property
    def order(self) -> int:
        return len(self.walls)

    @property
    def length_m(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.vertices, axis=0), axis=1)))


def _mirror(points: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """Mirror ``points`` (..., 2) across the lines through ``p0``/``p1`` (broadcasting)."""
    d = p1 - p0
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    v = points - p0
    along = np.sum(v * d, axis=-1, keepdims=True) * d
    return p0 + 2.0 * along - v


def _intersect(a: np.ndarray, b: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Parameters (t along a→b, u along p0→p1) of the intersection of the two segments' lines (nan if parallel)."""
    r = b - a
    s = p1 - p0
    denom = r[..., 0] * s[..., 1] - r[..., 1] * s[..., 0]
    q = p0 - a
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (q[..., 0] * s[..., 1] - q[..., 1] * s[..., 0]) / denom
        u = (q[..., 0] * r[..., 1] - q[..., 1] * r[..., 0]) / denom
    bad = np.abs(denom) < 1e-12
    return np.where(bad, np.nan, t), np.where(bad, np.nan, u)


def crossing_loss_db(a: np.ndarray, b: np.ndarray, segs: Segments, skip: tuple[int, ...] = ()) -> float:
    """Total attenuation (dB) of the segments that the leg a→b crosses (segments in ``skip`` are ignored)."""
    if len(segs) == 0:
        return 0.0
    t, u = _intersect(a[None, :], b[None, :], segs.p0, segs.p1)
    hit = (t > _EPS) & (t < 1 - _EPS) & (u >= 0) & (u <= 1)
    if skip:
        hit[list(skip)] = False
    return float(np.sum(segs.attenuation_db[hit]))


@dataclass(frozen=True)
class TracedBatch:
    """Paths of F (tx, rx) position pairs traced at once, one column per candidate wall sequence that is valid for
    at least one pair. ``vertices`` (F, C, 4, 2): tx, bounce points, rx (only the first ``order + 2`` are used);
    ``amplitude`` (F, C) reflection product × crossing losses; ``length_m`` (F, C, zero where invalid);
    ``valid`` (F, C); ``walls`` per column; ``order`` (C,). Columns are in :func:`trace` order (LoS, first order,
    second order)."""

    vertices: np.ndarray
    amplitude: np.ndarray
    length_m: np.ndarray
    valid: np.ndarray
    walls: tuple[tuple[int, ...], ...]
    order: np.ndarray

    def paths(self, i: int) -> list[TracedPath]:
        """Pair i's valid paths as :class:`TracedPath` objects."""
        return [TracedPath(self.vertices[i, c, :o + 2].copy(), self.walls[c], float(self.amplitude[i, c]))
                for c, o in enumerate(self.order) if self.valid[i, c]]


def _inside(t: np.ndarray, u: np.ndarray) -> np.ndarray:
    """A bounce at parameter u strictly inside its wall, on a leg parameter t strictly inside the leg."""
    return (t > _EPS) & (t < 1 - _EPS) & (u > _EPS) & (u < 1 - _EPS)


class TracePlan:
    """The pose-independent part of ray tracing in one floor plan, built once: the candidate wall sequences (none,
    one reflecting wall, two different reflecting walls, up to ``max_order``), their reflection products and which
    lossy segments each leg must not count (the walls at its own ends). :meth:`trace` then tests F position pairs
    against every candidate in a few vectorised numpy passes, without Python loops."""

    def __init__(self, segs: Segments, max_order: int = 2) -> None:
        self.segs, self.max_order = segs, int(max_order)
        refl = np.flatnonzero(segs.reflection != 0) if len(segs) else np.zeros(0, int)
        self._refl = refl if self.max_order >= 1 else refl[:0]
        w = self._refl.size
        first, second = np.meshgrid(np.arange(w), np.arange(w), indexing="ij")
        mask = (first != second) & (self.max_order >= 2)
        self._first, self._second = first[mask], second[mask]
        walls: list[tuple[int, ...]] = [()]
        walls += [(int(r),) for r in self._refl]
        walls += [(int(self._refl[i]), int(self._refl[j])) for i, j in zip(self._first, self._second)]
        self.walls = tuple(walls)
        self.order = np.array([len(ws) for ws in walls], dtype=int)
        self._gain = np.array([float(np.prod([segs.reflection[x] for x in ws])) if ws else 1.0 for ws in walls])
        self._lossy = np.flatnonzero(segs.attenuation_db > 0) if len(segs) else np.zeros(0, int)
        col = {int(s): i for i, s in enumerate(self._lossy)}
        self._skip = np.zeros((len(walls), 3, self._lossy.size), dtype=bool)     # (candidate, leg, lossy segment)
        for c, ws in enumerate(walls):
            for leg in range(3):
                for k, x in enumerate(ws):
                    if k in (leg - 1, leg) and x in col:
                        self._skip[c, leg, col[x]] = True

    def trace(self, tx_xy: np.ndarray, rx_xy: np.ndarray) -> TracedBatch:
        """All valid paths for F position pairs ``tx_xy``/``rx_xy`` (F, 2) (or (2,), broadcast)."""
        tx = np.atleast_2d(np.asarray(tx_xy, dtype=float))
        rx = np.atleast_2d(np.asarray(rx_xy, dtype=float))
        tx, rx = np.broadcast_arrays(tx, rx)
        n, n1, n2 = tx.shape[0], self._refl.size, self._first.size
        # vertices of every candidate, padded with rx: tx, bounce..., rx, rx (padding legs have zero length)
        v = np.empty((n, 1 + n1 + n2, 4, 2))
        v[:, :, 0] = tx[:, None]
        v[:, :, 1:] = rx[:, None, None]
        ok = np.empty((n, 1 + n1 + n2), dtype=bool)
        d = rx - tx
        ok[:, 0] = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) > _EPS
        if n1:
            p0, p1 = self.segs.p0[self._refl][None], self.segs.p1[self._refl][None]
            img1 = _mirror(tx[:, None, :], p0, p1)                                    # (F, W, 2)
            t, u = _intersect(img1, rx[:, None, :], p0, p1)
            v[:, 1:1 + n1, 1] = p0 + u[..., None] * (p1 - p0)
            ok[:, 1:1 + n1] = _inside(t, u)
        if n2:
            f, s = self._first, self._second
            img2 = _mirror(img1[:, f], p0[:, s], p1[:, s])                            # (F, Q, 2)
            t2, u2 = _intersect(img2, rx[:, None, :], p0[:, s], p1[:, s])
            b2 = p0[:, s] + u2[..., None] * (p1[:, s] - p0[:, s])
            t1, u1 = _intersect(img1[:, f], b2, p0[:, f], p1[:, f])
            v[:, 1 + n1:, 1] = p0[:, f] + u1[..., None] * (p1[:, f] - p0[:, f])
            v[:, 1 + n1:, 2] = b2
            ok[:, 1 + n1:] = _inside(t2, u2) & _inside(t1, u1)
        keep = np.flatnonzero(ok.any(axis=0))
        v, ok = v[:, keep], ok[:, keep]
        a, b = v[:, :, :3], v[:, :, 1:]                                               # (F, C, 3 legs, 2)
        diff = b - a
        leg = np.sqrt(diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1])
        length = leg[..., 0] + leg[..., 1] + leg[..., 2]                              # polyline order
        amplitude = np.broadcast_to(self._gain[keep], ok.shape)
        if self._lossy.size and keep.size:
            segs = self.segs
            t, u = _intersect(a[..., None, :], b[..., None, :], segs.p0[self._lossy], segs.p1[self._lossy])
            hit = (t > _EPS) & (t < 1 - _EPS) & (u >= 0) & (u <= 1) & ~self._skip[keep][None]   # (F, C, 3, S)
            per_leg = hit @ segs.attenuation_db[self._lossy]
            loss_db = per_leg[..., 0] + per_leg[..., 1] + per_leg[..., 2]
            amplitude = amplitude * 10.0 ** (-loss_db / 20.0)
        walls = tuple(self.walls[i] for i in keep)
        return TracedBatch(v, np.array(amplitude), np.where(ok, length, 0.0), ok, walls, self.order[keep])


def trace_batch(tx_xy: np.ndarray, rx_xy: np.ndarray, segs: Segments, max_order: int = 2) -> TracedBatch:
    """All valid paths up to ``max_order`` reflections for F position pairs ``tx_xy``/``rx_xy`` (F, 2) at once.

    A path is a wall sequence whose image-source construction puts every bounce strictly inside its wall and on a
    real leg (see :class:`TracePlan`; build one and call its ``trace`` to trace many batches in one floor plan)."""
    return TracePlan(segs, max_order).trace(tx_xy, rx_xy)


def trace(tx_xy: np.ndarray, rx_xy: np.ndarray, segs: Segments, max_order: int = 2) -> list[TracedPath]:
    """All valid paths from ``tx_xy`` to ``rx_xy`` up to ``max_order`` reflections (LoS first): one pair of
    :func:`trace_batch`."""
    return trace_batch(np.asarray(tx_xy, dtype=float)[None], np.asarray(rx_xy, dtype=float)[None], segs,
                       max_order).paths(0)


def to_path_batch(traced: TracedBatch, tx_yaw_rad: np.ndarray | float, rx_yaw_rad: np.ndarray | float,
                  carrier_hz: float, min_amplitude: float = 0.0) -> PathBatch:
    """:class:`PathBatch` of a :class:`TracedBatch` (the batched :func:`to_path_arrays`); yaws are (F,) or scalars.

    Paths whose gain magnitude is not above ``min_amplitude`` are invalid (e.g. fully blocked legs)."""
    wavelength = SPEED_OF_LIGHT_M_S / carrier_hz
    v = traced.vertices
    n, c = traced.valid.shape
    last_i = traced.order + 1                                                      # index of rx in each column
    cols = np.arange(c)
    first = v[:, :, 1] - v[:, :, 0]
    last = v[:, cols, last_i - 1] - v[:, cols, last_i]
    gain = traced.amplitude * wavelength / (4.0 * np.pi * np.maximum(traced.length_m, wavelength))
    valid = traced.valid & (np.abs(gain) > min_amplitude)
    tx_yaw = np.reshape(np.asarray(tx_yaw_rad, dtype=float), (-1, 1))
    rx_yaw = np.reshape(np.asarray(rx_yaw_rad, dtype=float), (-1, 1))
    aod = np.broadcast_to(wrap_angle(np.arctan2(first[..., 1], first[..., 0]) - tx_yaw), (n, c))
    aoa = np.broadcast_to(wrap_angle(np.arctan2(last[..., 1], last[..., 0]) - rx_yaw), (n, c))
    return PathBatch(np.where(valid, gain, 0.0).astype(complex), np.where(valid, traced.length_m, 0.0)
                     / SPEED_OF_LIGHT_M_S, np.where(valid, aoa, 0.0), np.where(valid, aod, 0.0),
                     traced.order.copy(), valid)


def to_path_arrays(traced: list[TracedPath], tx_yaw_rad: float, rx_yaw_rad: float, carrier_hz: float,
                   min_amplitude: float = 0.0) -> PathArrays:
    """Convert traced polylines to :class:`PathArrays` (gain, delay, AoA in the rx frame, AoD in the tx frame).

    Paths whose gain magnitude is below ``min_amplitude`` are dropped (e.g. fully blocked legs).
    """
    wavelength = SPEED_OF_LIGHT_M_S / carrier_hz
    if not traced:
        z = np.zeros(0)
        return PathArrays(z.astype(complex), z, z, z, z.astype(int))
    lengths = np.array([p.length_m for p in traced])
    amp = np.array([p.amplitude for p in traced])
    first = np.array([p.vertices[1] - p.vertices[0] for p in traced])
    last = np.array([p.vertices[-2] - p.vertices[-1] for p in traced])
    gain = amp * wavelength / (4.0 * np.pi * np.maximum(lengths, wavelength))
    keep = np.abs(gain) > min_amplitude
    aod = wrap_angle(np.arctan2(first[:, 1], first[:, 0]) - tx_yaw_rad)
    aoa = wrap_angle(np.arctan2(last[:, 1], last[:, 0]) - rx_yaw_rad)
    order = np.array([p.order for p in traced])
    return PathArrays(gain[keep].astype(complex), lengths[keep] / SPEED_OF_LIGHT_M_S, np.atleast_1d(aoa)[keep],
                      np.atleast_1d(aod)[keep], order[keep])


__all__ = ["Segments", "TracedBatch", "TracedPath", "crossing_loss_db", "to_path_arrays", "to_path_batch", "trace",
           "TracePlan", "trace_batch"]
