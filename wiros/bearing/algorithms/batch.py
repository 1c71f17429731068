"""Vectorised building blocks of batched estimation (:meth:`BearingEstimator.estimate_batch`).

The per-frame estimators compute, for every frame, a 2-D matched-filter profile ``P[θ, d] = Σ_c |a_θᴴ Y_c t_d|²``
(or a 1-D beamscan), pick the direct path and evaluate the sigma model. Here the same quantities are computed for a
stack of frames at once, on the plans of :mod:`wiros.bearing.algorithms.batch_plans` (exact rewrites of the delay
and angle stages). The range bin of the direct path (a discrete choice over the whole profile) is made on a float32
*screening* scan; a choice closer than :data:`SCREEN_TOL` to going otherwise is redone in float64, and all values
past the choice come from float64 products, so the results equal the per-frame path up to rounding
(tests/test_bearing_batch.py). The remaining steps (direct-path picking, parabolic refinement) are the per-frame
formulas of :mod:`wiros.bearing.algorithms.spectrum` written over a frame axis; the SNR and sigma model are in
:mod:`wiros.bearing.algorithms.sigma_batch`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Hashable, Iterable, Sequence

import numpy as np

from wiros.bearing.algorithms.batch_plans import AnglePlan, DelayPlan

SUB_BATCH = 32      # default frames per vectorised chunk (see chunk_frames)
CHUNK_BYTES = 6 << 20   # newest-frame CSI per chunk: 102 frames at 80 MHz 4x4, 128 at 4x1 (measured on 16-100 frames:
                        # fewer, larger chunks win; the large temporaries are blocked, see SCREEN_BLOCK_CELLS)
_EPS = 1e-300       # as in the per-frame refine_peak_1d / peak_width_rad


def group_indices(keys: Iterable[Hashable]) -> dict[Hashable, list[int]]:
    """Positions of equal keys, in first-seen order of the keys and increasing position inside a group."""
    groups: dict[Hashable, list[int]] = {}
    for i, key in enumerate(keys):
        groups.setdefault(key, []).append(i)
    return groups


def chunk_frames(frame_nbytes: int) -> int:
    """Frames per vectorised chunk for frames of ``frame_nbytes`` CSI bytes (:data:`CHUNK_BYTES`, 16..128)."""
    return int(min(128, max(16, CHUNK_BYTES // max(1, int(frame_nbytes)))))


def chunks(items: Sequence, size: int = SUB_BATCH) -> Iterable[Sequence]:
    """Consecutive slices of at most ``size`` items."""
    for start in range(0, len(items), max(1, int(size))):
        yield items[start:start + size]


def scan_coefficients(delay: DelayPlan, angle: AnglePlan, vectors: np.ndarray, single: bool = False) -> np.ndarray:
    """The angle-scan coefficients (1 + 2G, F, n_range) of the matched filter on ``vectors`` (F, K, M, C)."""
    yr, yi = delay.apply_frames(vectors, single, angle.order)
    return angle.coefficients(yr, yi, ordered=True)


def profile_2d_batch(delay: DelayPlan, angle: AnglePlan, vectors: np.ndarray) -> np.ndarray:
    """``Σ_c |Σ_km conj(A[θ,m] T[k,d]) X_fc[k,m]|²`` for ``vectors`` (F, K, M, C): power (n_theta, F, n_range),
    the batched :meth:`BearingEstimator.profile_2d` (float64)."""
    coef = scan_coefficients(delay, angle, vectors)
    power = (angle.basis @ coef.reshape(coef.shape[0], -1)).reshape((-1,) + coef.shape[1:])
    np.maximum(power, 0.0, out=power)               # a sum of squares: clip rounding below zero
    return power


def screen_range_profiles(delay: DelayPlan, angle: AnglePlan, vectors: np.ndarray) -> np.ndarray:
    """``max_θ`` of the 2-D profiles of ``vectors`` (F, K, M, C), computed in float32: (F, n_range). The θ scan runs
    in blocks of :data:`SCREEN_BLOCK_CELLS` (range, frame) cells: the whole (n_theta, cells) product of a chunk is
    several MB and, written at once, evicts the chunk's other data from the caches (measured: 30% of the batched
    fft's time)."""
    coef = scan_coefficients(delay, angle, vectors, single=True)
    flat = coef.reshape(coef.shape[0], -1)
    out = np.empty(flat.shape[1], flat.dtype)
    for start in range(0, flat.shape[1], SCREEN_BLOCK_CELLS):
        part = slice(start, start + SCREEN_BLOCK_CELLS)
        np.max(angle.basis_32 @ flat[:, part], axis=0, out=out[part])
    return out.reshape(coef.shape[1:])


SCREEN_BLOCK_CELLS = 2048   # ~1.5 MB of float32 θ-scan output per block at 181 θ


def first_strong_peak(rp: np.ndarray, rel_threshold: float, tol_rel: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The direct-path range bin of :func:`~wiros.bearing.algorithms.spectrum.pick_direct_path` for each row of the
    range profiles ``rp`` (F, n_range): the first bin at least ``rel_threshold`` of the row's maximum and a local
    maximum (else the maximum). Returns (j, certain): ``certain`` is False where a comparison that decided ``j``
    was within ``tol_rel`` x the row maximum (``rp`` computed in lower precision might then choose otherwise)."""
    top = rp.max(axis=1, keepdims=True)
    c1 = rp - rel_threshold * top                       # strong enough
    c2 = np.full(rp.shape, np.inf, rp.dtype)            # not below the next bin (the last bin has none)
    c3 = np.full(rp.shape, np.inf, rp.dtype)            # not below the previous bin (the first bin has none)
    c2[:, :-1] = rp[:, :-1] - rp[:, 1:]
    c3[:, 1:] = rp[:, 1:] - rp[:, :-1]
    ok = (c1 >= 0) & (c2 >= 0) & (c3 >= 0)
    has = ok.any(axis=1)
    j = np.where(has, ok.argmax(axis=1), rp.argmax(axis=1))
    if tol_rel <= 0:
        return j, np.ones(j.shape, bool)
    tol = tol_rel * top
    sure_true = ok & (np.minimum(np.minimum(np.abs(c1), np.abs(c2)), np.abs(c3)) > tol)
    sure_false = (c1 < -tol) | (c2 < -tol) | (c3 < -tol)
    before = np.arange(rp.shape[1])[None, :] < j[:, None]
    certain = has & sure_true[np.arange(rp.shape[0]), j] & np.all(sure_false | ~before, axis=1)
    return j, certain


@dataclass
class Scan2D:
    """The direct path of a batch of 2-D profiles: (F,) arrays ``theta_rad``, ``range_m``, ``i`` (θ bin),
    ``j`` (range bin), the θ cut ``cut`` (F, n_theta) at each frame's ``j`` and ``power`` (n_theta, F, n_range) when
    the whole profile was asked for; all float64."""

    theta_rad: np.ndarray
    range_m: np.ndarray
    i: np.ndarray
    j: np.ndarray
    cut: np.ndarray
    power: np.ndarray | None = None

    @property
    def peak(self) -> np.ndarray:
        """The profile at the chosen (θ, range) bin, (F,)."""
        return self.cut[np.arange(self.i.size), self.i]

    @classmethod
    def concatenate(cls, scans: Sequence["Scan2D"]) -> "Scan2D":
        """The scans of consecutive chunks as one (along the frame axis)."""
        if len(scans) == 1:
            return scans[0]
        power = None if any(s.power is None for s in scans) else np.concatenate([s.power for s in scans], axis=1)
        theta_rad, range_m, i, j, cut = (np.concatenate([getattr(s, name) for s in scans])
                                         for name in ("theta_rad", "range_m", "i", "j", "cut"))
        return cls(theta_rad, range_m, i, j, cut, power=power)


SCREEN_TOL = 1e-4   # relative margin under which a float32 screening decision is redone in float64


def scan_2d_batch(delay: DelayPlan, angle: AnglePlan, vectors: np.ndarray, theta_rad: np.ndarray,
                  range_m: np.ndarray, periodic: bool, rel_threshold: float, full_power: bool = False) -> Scan2D:
    """Batched :func:`~wiros.bearing.algorithms.spectrum.pick_direct_path` on the 2-D matched-filter profiles of
    ``vectors`` (F, K, M, C).

    ``full_power``: the float64 profiles of :func:`profile_2d_batch` (kept in the result). Otherwise the profile is
    *screened* in float32 (half the cost) only to choose each frame's range bin ``j``; a frame whose choice was
    closer than :data:`SCREEN_TOL` of its maximum to going otherwise is redone in float64, and everything past the
    choice (the θ cut at ``j``, the θ peak, both refinements) is computed exactly in float64 from the data, so the
    result equals the float64 path."""
    n_f, k, m, c = vectors.shape
    rows = np.arange(n_f)
    if full_power:
        power = profile_2d_batch(delay, angle, vectors)
        j, _ = first_strong_peak(power.max(axis=0), rel_threshold)
        cut = np.ascontiguousarray(power[:, rows, j].T)
        i = cut.argmax(axis=1)
        ti = refine_peak_batch(cut, i, periodic)
        rj = refine_peak_batch(power[i, rows, :], j, False)
        return Scan2D(theta_rad[0] + (theta_rad[1] - theta_rad[0]) * ti,
                      range_m[0] + (range_m[1] - range_m[0]) * rj, i, j, cut, power)
    j, coef3 = direct_path_cells(delay, angle, vectors, rel_threshold)
    return direct_path_from_cells(angle, j, coef3, theta_rad, range_m, periodic)


def direct_path_cells(delay: DelayPlan, angle: AnglePlan, vectors: np.ndarray,
                      rel_threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """The part of :func:`scan_2d_batch` that needs the data ``vectors`` (F, K, M, C): each frame's direct-path
    range bin ``j`` (F,) from the float32 screen (uncertain choices redone in float64), and the float64 scan
    coefficients (1 + 2G, F, 3) of the range bins j−1, j, j+1 (clipped to the grid), for
    :func:`direct_path_from_cells` (which can then run once for many chunks)."""
    n_f, k, m, c = vectors.shape
    j, certain = first_strong_peak(screen_range_profiles(delay, angle, vectors), rel_threshold, SCREEN_TOL)
    if not certain.all():
        redo = np.flatnonzero(~certain)
        exact = profile_2d_batch(delay, angle, vectors[redo])
        j[redo] = first_strong_peak(exact.max(axis=0), rel_threshold)[0]
    n_range = delay.kernel.shape[0]
    jj = np.clip(j[:, None] + np.arange(-1, 2)[None, :], 0, n_range - 1)                   # (F, 3)
    y3 = np.matmul(delay.kernel[jj], vectors.reshape(n_f, k, m * c)).reshape(n_f, 3, m, c)
    y3 = y3.transpose(2, 3, 0, 1)                                                            # (M, C, F, 3)
    return j, angle.coefficients(y3.real, y3.imag)


def direct_path_from_cells(angle: AnglePlan, j: np.ndarray, coef3: np.ndarray, theta_rad: np.ndarray,
                           range_m: np.ndarray, periodic: bool) -> Scan2D:
    """The direct path of frames from their :func:`direct_path_cells`: the θ cut at ``j``, its peak, and both
    parabolic refinements, all float64."""
    n_range = range_m.size
    cut = np.maximum((angle.basis @ coef3[:, :, 1]).T, 0.0)                                  # (F, n_theta)
    i = cut.argmax(axis=1)
    ti = refine_peak_batch(cut, i, periodic)
    row = np.maximum(np.einsum("fg,gfq->fq", angle.basis[i], coef3), 0.0)                  # (F, 3): j-1, j, j+1
    rj = j + parabolic_batch(row[:, 0], row[:, 1], row[:, 2], (j == 0) | (j == n_range - 1))
    return Scan2D(theta_rad[0] + (theta_rad[1] - theta_rad[0]) * ti,
                  range_m[0] + (range_m[1] - range_m[0]) * rj, i, j, cut)


def parabolic_batch(lo: np.ndarray, mid: np.ndarray, hi: np.ndarray, edge: np.ndarray) -> np.ndarray:
    """Vertex offsets (grid steps) of the log-power parabolas through (lo, mid, hi), as
    :func:`~wiros.bearing.algorithms.spectrum.refine_peak_1d` (0 at an edge or without a maximum)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        y_lo, y0, y_hi = np.log(lo + _EPS), np.log(mid + _EPS), np.log(hi + _EPS)
        den = y_lo - 2.0 * y0 + y_hi
        ok = (den < 0) & np.isfinite(den) & ~edge
        return np.where(ok, np.clip(0.5 * (y_lo - y_hi) / np.where(ok, den, -1.0), -0.5, 0.5), 0.0)


def refine_peak_batch(p: np.ndarray, i: np.ndarray, periodic: bool) -> np.ndarray:
    """Row-wise :func:`~wiros.bearing.algorithms.spectrum.refine_peak_1d`: ``p`` (F, n), ``i`` (F,) -> positions (F,)."""
    n = p.shape[1]
    rows = np.arange(p.shape[0])
    if periodic:
        lo, hi = p[rows, (i - 1) % n], p[rows, (i + 1) % n]
        edge = np.zeros(i.shape, bool)
    else:
        edge = (i == 0) | (i == n - 1)
        lo, hi = p[rows, np.clip(i - 1, 0, n - 1)], p[rows, np.clip(i + 1, 0, n - 1)]
    return i + parabolic_batch(lo, p[rows, i], hi, edge)


__all__ = ["AnglePlan", "CHUNK_BYTES", "DelayPlan", "SCREEN_TOL", "SUB_BATCH", "Scan2D", "chunk_frames", "chunks", "direct_path_cells",
           "direct_path_from_cells", "first_strong_peak", "group_indices", "parabolic_batch", "profile_2d_batch", "refine_peak_batch", "scan_2d_batch",
           "scan_coefficients", "screen_range_profiles"]
