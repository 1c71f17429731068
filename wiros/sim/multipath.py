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
from wiros.sim.channel import PathArrays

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


def trace(tx_xy: np.ndarray, rx_xy: np.ndarray, segs: Segments, max_order: int = 2) -> list[TracedPath]:
    """All valid paths from ``tx_xy`` to ``rx_xy`` up to ``max_order`` reflections (LoS first)."""
    tx = np.asarray(tx_xy, dtype=float)
    rx = np.asarray(rx_xy, dtype=float)
    found: list[tuple[np.ndarray, tuple[int, ...]]] = []
    if np.linalg.norm(rx - tx) > _EPS:
        found.append((np.stack([tx, rx]), ()))
    reflectors = np.flatnonzero(segs.reflection != 0) if len(segs) else np.zeros(0, int)
    if max_order >= 1 and reflectors.size:
        p0, p1 = segs.p0[reflectors], segs.p1[reflectors]
        img1 = _mirror(tx[None, :], p0, p1)                                   # (W, 2)
        t, u = _intersect(img1, rx[None, :], p0, p1)
        ok = (t > _EPS) & (t < 1 - _EPS) & (u > _EPS) & (u < 1 - _EPS)
        for i in np.flatnonzero(ok):
            bounce = p0[i] + u[i] * (p1[i] - p0[i])
            found.append((np.stack([tx, bounce, rx]), (int(reflectors[i]),)))
        if max_order >= 2 and reflectors.size >= 2:
            n = reflectors.size
            first, second = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
            mask = first != second
            first, second = first[mask], second[mask]
            img2 = _mirror(img1[first], p0[second], p1[second])               # (pairs, 2)
            t2, u2 = _intersect(img2, np.broadcast_to(rx, img2.shape), p0[second], p1[second])
            ok2 = (t2 > _EPS) & (t2 < 1 - _EPS) & (u2 > _EPS) & (u2 < 1 - _EPS)
            b2 = p0[second] + u2[:, None] * (p1[second] - p0[second])
            t1, u1 = _intersect(img1[first], b2, p0[first], p1[first])
            ok2 &= (t1 > _EPS) & (t1 < 1 - _EPS) & (u1 > _EPS) & (u1 < 1 - _EPS)
            for i in np.flatnonzero(ok2):
                b1 = p0[first[i]] + u1[i] * (p1[first[i]] - p0[first[i]])
                found.append((np.stack([tx, b1, b2[i], rx]),
                              (int(reflectors[first[i]]), int(reflectors[second[i]]))))
    return _with_gains(found, segs)


def _with_gains(found: list[tuple[np.ndarray, tuple[int, ...]]], segs: Segments) -> list[TracedPath]:
    """Attach reflection products and crossing losses (all legs against all segments in one vectorised test)."""
    if not found:
        return []
    refl = [float(np.prod([segs.reflection[w] for w in walls])) if walls else 1.0 for _, walls in found]
    loss_db = np.zeros(len(found))
    lossy = np.flatnonzero(segs.attenuation_db > 0) if len(segs) else np.zeros(0, int)
    if lossy.size:
        a, b, owner, skips = [], [], [], []
        for j, (v, walls) in enumerate(found):
            for i in range(len(v) - 1):
                a.append(v[i])
                b.append(v[i + 1])
                owner.append(j)
                skips.append([w for k, w in enumerate(walls) if k in (i - 1, i)])   # walls at the leg's ends
        a, b = np.array(a)[:, None, :], np.array(b)[:, None, :]
        t, u = _intersect(a, b, segs.p0[lossy][None], segs.p1[lossy][None])    # (legs, S)
        hit = (t > _EPS) & (t < 1 - _EPS) & (u >= 0) & (u <= 1)
        col = {int(s): c for c, s in enumerate(lossy)}
        for leg, sk in enumerate(skips):
            for w in sk:
                if w in col:
                    hit[leg, col[w]] = False
        per_leg = hit @ segs.attenuation_db[lossy]
        np.add.at(loss_db, np.array(owner), per_leg)
    return [TracedPath(v, walls, r * 10.0 ** (-l / 20.0)) for (v, walls), r, l in zip(found, refl, loss_db)]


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


__all__ = ["Segments", "TracedPath", "crossing_loss_db", "to_path_arrays", "trace"]
