"""Vectorised building blocks of batched estimation (:meth:`BearingEstimator.estimate_batch`).

The per-frame estimators compute, for every frame, a 2-D matched-filter profile ``P[θ, d] = Σ_c |a_θᴴ Y_c t_d|²``
(or a 1-D beamscan), pick the direct path and evaluate the sigma model. Here the same quantities are computed for a
stack of frames at once, with two exact rewrites that cut the arithmetic:

- *delay stage*: the kept subcarriers are symmetric about DC (all plans of :mod:`wiros.bearing.preprocess`), so
  ``Σ_k e^{+jφ_k d} x_k = Σ_{k>0} cos(φ_k d)(x_k + x_−k) + j sin(φ_k d)(x_k − x_−k)``: two real GEMMs on half the
  subcarriers instead of one complex GEMM on all of them (half the multiplications). An asymmetric set falls back
  to the complex product.
- *angle stage*: ``Σ_c |a_θᴴ y_c|² = a_θᴴ Q a_θ`` with ``Q = Σ_c y_c y_cᴴ`` (M x M per range bin), and
  ``conj(a_θm) a_θn`` depends only on the antenna offset ``r_n − r_m``; grouping antenna pairs by offset turns the
  scan into one real GEMM ``B[θ, g] · coef[g, (frame, d)]`` with ``1 + 2·(number of distinct offsets)`` columns
  (7 for a 4-element ULA instead of 4 complex ones per stream).

Both are algebraic identities. The range bin of the direct path (a discrete choice over the whole profile) is made
on a float32 *screening* scan; a choice closer than :data:`SCREEN_TOL` to going otherwise is redone in float64, and
all values past the choice come from float64 products, so the results equal the per-frame path up to rounding
(tests/test_bearing_batch.py).
The remaining steps (direct-path picking, parabolic refinement, SNR, sigma model) are the per-frame formulas of
:mod:`wiros.bearing.algorithms.base` written over a frame axis.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import erfc
from typing import Hashable, Iterable, Sequence

import numpy as np

from wiros.convention import SPEED_OF_LIGHT_M_S, wrap_angle

SUB_BATCH = 32      # frames per vectorised chunk of the matched filters (their CSI and outputs stay in L2/L3)
_EPS = 1e-300       # as in the per-frame refine_peak_1d / peak_width_rad


def group_indices(keys: Iterable[Hashable]) -> dict[Hashable, list[int]]:
    """Positions of equal keys, in first-seen order of the keys and increasing position inside a group."""
    groups: dict[Hashable, list[int]] = {}
    for i, key in enumerate(keys):
        groups.setdefault(key, []).append(i)
    return groups


def chunks(items: Sequence, size: int = SUB_BATCH) -> Iterable[Sequence]:
    """Consecutive slices of at most ``size`` items."""
    for start in range(0, len(items), max(1, int(size))):
        yield items[start:start + size]


def _index(idx: np.ndarray) -> slice | np.ndarray:
    """A contiguous index run (step ±1) as a slice (a view instead of a gather), else the index array."""
    idx = np.asarray(idx, int)
    if idx.size >= 2 and np.all(np.diff(idx) == idx[1] - idx[0]) and abs(int(idx[1] - idx[0])) == 1:
        step = int(idx[1] - idx[0])
        stop = int(idx[-1]) + step
        return slice(int(idx[0]), None if stop < 0 else stop, step)
    return idx


@dataclass(frozen=True)
class DelayPlan:
    """The delay matched filter ``y[d] = Σ_k exp(+j 2π f_k d / c) x_k`` on one subcarrier set and range grid.

    ``kernel`` (n_range, K) is the complex filter itself. Symmetric sets also get the real split: ``pos``/``neg``
    select the subcarrier pairs (f, −f), ``zero`` the DC subcarrier (or −1), ``cos_t``/``sin_t`` (n_range,
    n_pairs) are the real kernels, in float64 and float32 (``*_32``).
    """

    kernel: np.ndarray
    kernel_32: np.ndarray
    symmetric: bool
    pos: slice | np.ndarray
    neg: slice | np.ndarray
    zero: int
    cos_t: np.ndarray
    sin_t: np.ndarray
    cos_t_32: np.ndarray
    sin_t_32: np.ndarray

    @classmethod
    def build(cls, baseband_hz: np.ndarray, range_m: np.ndarray) -> "DelayPlan":
        f = np.asarray(baseband_hz, float)
        r = np.asarray(range_m, float)
        kernel = np.ascontiguousarray(np.exp(2j * np.pi * np.outer(r, f) / SPEED_OF_LIGHT_M_S))
        order = np.argsort(f)
        symmetric = bool(np.array_equal(f[order], -f[order][::-1]))
        pos = np.flatnonzero(f > 0) if symmetric else np.zeros(0, int)
        lookup = {float(v): i for i, v in enumerate(f)}
        neg = np.array([lookup[float(-f[i])] for i in pos], dtype=int)
        zero = int(np.flatnonzero(f == 0)[0]) if symmetric and np.any(f == 0) else -1
        phase = 2.0 * np.pi * np.outer(r, f[pos]) / SPEED_OF_LIGHT_M_S                      # (n_range, n_pairs)
        cos_t, sin_t = np.ascontiguousarray(np.cos(phase)), np.ascontiguousarray(np.sin(phase))
        return cls(kernel, kernel.astype(np.complex64), symmetric, _index(pos), _index(neg), zero, cos_t, sin_t,
                   cos_t.astype(np.float32), sin_t.astype(np.float32))

    def apply(self, x: np.ndarray, single: bool = False) -> np.ndarray:
        """``x`` (K, ...) complex (inputs on the K subcarriers, any strides) -> (n_range, ...) complex outputs;
        ``single``: the inputs are rounded to complex64 once and the GEMMs run in float32."""
        cplx = np.complex64 if single else np.complex128
        parts = self._products(x, single)
        if len(parts) == 1:
            return parts[0].view(cplx).reshape((-1,) + x.shape[1:])
        a, b, zero = parts
        y = a.view(cplx)
        bc = b.view(cplx)
        y.real -= bc.imag                                                                    # y = C x⁺ + j S x⁻
        y.imag += bc.real
        if zero is not None:
            y += zero
        return y.reshape((-1,) + x.shape[1:])

    def apply_split(self, vectors: np.ndarray, single: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """The filter on ``vectors`` (F, K, M, C), returned as contiguous real and imaginary parts laid out (M, C, F,
        n_range) for :meth:`AnglePlan.coefficients` (the combination of the two real products and the transposition
        are one pass each)."""
        n_f, _, m, c = vectors.shape
        x = vectors.transpose(1, 0, 2, 3)
        parts = self._products(x, single)
        real = np.float32 if single else np.float64
        shape = (-1, n_f, m, c, 2)
        if len(parts) == 1:
            v = parts[0].reshape(shape).transpose(2, 3, 1, 0, 4)
            return np.ascontiguousarray(v[..., 0]), np.ascontiguousarray(v[..., 1])
        a, b, zero = parts
        a = a.reshape(shape).transpose(2, 3, 1, 0, 4)
        b = b.reshape(shape).transpose(2, 3, 1, 0, 4)
        yr, yi = np.empty(a.shape[:-1], real), np.empty(a.shape[:-1], real)                # C-contiguous
        np.subtract(a[..., 0], b[..., 1], out=yr)
        np.add(a[..., 1], b[..., 0], out=yi)
        if zero is not None:
            z = zero.reshape(n_f, m, c).transpose(1, 2, 0)[..., None]
            yr += z.real
            yi += z.imag
        return yr, yi

    def _products(self, x: np.ndarray, single: bool) -> tuple:
        """The real GEMM products of ``x`` (K, ...): ``(C x⁺, S x⁻, x_DC or None)`` as (n_range, 2N) real arrays for
        symmetric sets, ``(kernel x,)`` (n_range, 2N) otherwise."""
        cplx, real = (np.complex64, np.float32) if single else (np.complex128, np.float64)
        lead = x.shape[1:]
        n = int(np.prod(lead))
        if not self.symmetric:
            xs = np.ascontiguousarray(x, dtype=cplx).reshape(x.shape[0], n)
            return (((self.kernel_32 if single else self.kernel) @ xs).view(real),)
        x = np.ascontiguousarray(x)             # one gather; the pair sums below then read contiguous rows
        xp, xn = x[self.pos], x[self.neg]
        h = xp.shape[0]
        plus, minus = np.empty((h,) + lead, cplx), np.empty((h,) + lead, cplx)
        np.add(xp, xn, out=plus, casting="same_kind")
        np.subtract(xp, xn, out=minus, casting="same_kind")
        a = (self.cos_t_32 if single else self.cos_t) @ plus.reshape(h, n).view(real)          # C (x+ + x-)
        b = (self.sin_t_32 if single else self.sin_t) @ minus.reshape(h, n).view(real)         # S (x+ - x-)
        zero = x[self.zero].reshape(1, n).astype(cplx) if self.zero >= 0 else None
        return a, b, zero


@dataclass(frozen=True)
class AnglePlan:
    """The Hermitian beamscan ``a_θᴴ Q a_θ`` on one array (positions) and θ grid at one frequency.

    ``pairs_m``/``pairs_n``: one ordered antenna pair per unordered pair, oriented so that its offset ``r_n − r_m``
    is canonical; ``groups`` (n_pairs, G) sums pairs into their distinct offset; ``basis`` (n_theta, 1 + 2G) is
    ``[1, 2 cos φ_g(θ), −2 sin φ_g(θ)]`` with ``φ_g = k (r_n − r_m)·u(θ)`` (``basis_32``: float32)."""

    pairs_m: np.ndarray
    pairs_n: np.ndarray
    groups: np.ndarray
    basis: np.ndarray
    basis_32: np.ndarray

    @property
    def n_groups(self) -> int:
        return int(self.groups.shape[1])

    @classmethod
    def build(cls, positions_m: np.ndarray, theta_rad: np.ndarray, freq_hz: float) -> "AnglePlan":
        pos = np.asarray(positions_m, float)
        m_ant = pos.shape[0]
        scale = max(float(np.abs(pos).max(initial=0.0)), 1e-3)
        offsets: dict[tuple[int, ...], int] = {}
        pm: list[int] = []
        pn: list[int] = []
        pg: list[int] = []
        deltas: list[np.ndarray] = []
        for m in range(m_ant):
            for n in range(m + 1, m_ant):
                delta = pos[n] - pos[m]
                key = tuple(int(v) for v in np.round(delta / scale * 1e9))
                a, b = m, n
                if key < (0, 0):                     # canonical orientation: first non-zero component positive
                    delta, key, (a, b) = -delta, (-key[0], -key[1]), (n, m)
                if key not in offsets:
                    offsets[key] = len(deltas)
                    deltas.append(delta)
                pm.append(a)
                pn.append(b)
                pg.append(offsets[key])
        groups = np.zeros((len(pg), len(deltas)))
        groups[np.arange(len(pg)), pg] = 1.0
        k = 2.0 * np.pi * float(freq_hz) / SPEED_OF_LIGHT_M_S
        theta = np.asarray(theta_rad, float)
        u = np.stack([np.cos(theta), np.sin(theta)], 1)                                      # (n_theta, 2)
        phi = k * (u @ np.asarray(deltas, float).reshape(-1, 2).T)                          # (n_theta, G)
        basis = np.ascontiguousarray(np.concatenate([np.ones((theta.size, 1)), 2.0 * np.cos(phi),
                                                     -2.0 * np.sin(phi)], axis=1))
        return cls(np.array(pm, int), np.array(pn, int), groups, basis, basis.astype(np.float32))

    def coefficients(self, yr: np.ndarray, yi: np.ndarray) -> np.ndarray:
        """Real and imaginary parts (M, C, *cells) of C snapshots per cell -> the scan's real coefficients
        (1 + 2G, *cells): ``Σ_mc |y_mc|²``, then Re and Im of ``S_g = Σ_{pairs (a,b) of g} Σ_c y_ac conj(y_bc)``."""
        pm, pn = self.pairs_m, self.pairs_n
        ra, rb, ia, ib = yr[pm], yr[pn], yi[pm], yi[pn]                                      # (P, C, *cells)
        cross_re = (ra * rb + ia * ib).sum(axis=1)
        cross_im = (ia * rb - ra * ib).sum(axis=1)
        cells = yr.shape[2:]
        groups = self.groups.T.astype(yr.dtype, copy=False)                                  # (G, P)
        coef = np.empty((1 + 2 * self.n_groups,) + cells, yr.dtype)
        coef[0] = (yr * yr + yi * yi).sum(axis=(0, 1))
        np.matmul(groups, cross_re.reshape(cross_re.shape[0], -1), out=coef[1:1 + self.n_groups].reshape(
            self.n_groups, -1))
        np.matmul(groups, cross_im.reshape(cross_im.shape[0], -1), out=coef[1 + self.n_groups:].reshape(
            self.n_groups, -1))
        return coef

    def coefficients_cov(self, r: np.ndarray) -> np.ndarray:
        """Coefficients (1 + 2G, F) from covariances ``r`` (F, M, M) with ``r[m, n] = Σ h_m conj(h_n)``."""
        sums = r[:, self.pairs_m, self.pairs_n] @ self.groups                                # (F, G)
        return np.concatenate([np.einsum("fmm->f", r).real[None], sums.real.T, sums.imag.T])


def scan_coefficients(delay: DelayPlan, angle: AnglePlan, vectors: np.ndarray, single: bool = False) -> np.ndarray:
    """The angle-scan coefficients (1 + 2G, F, n_range) of the matched filter on ``vectors`` (F, K, M, C)."""
    return angle.coefficients(*delay.apply_split(vectors, single))


def profile_2d_batch(delay: DelayPlan, angle: AnglePlan, vectors: np.ndarray) -> np.ndarray:
    """``Σ_c |Σ_km conj(A[θ,m] T[k,d]) X_fc[k,m]|²`` for ``vectors`` (F, K, M, C): power (n_theta, F, n_range),
    the batched :meth:`BearingEstimator.profile_2d` (float64)."""
    coef = scan_coefficients(delay, angle, vectors)
    power = (angle.basis @ coef.reshape(coef.shape[0], -1)).reshape((-1,) + coef.shape[1:])
    np.maximum(power, 0.0, out=power)               # a sum of squares: clip rounding below zero
    return power


def screen_range_profiles(delay: DelayPlan, angle: AnglePlan, vectors: np.ndarray) -> np.ndarray:
    """``max_θ`` of the 2-D profiles of ``vectors`` (F, K, M, C), computed in float32: (F, n_range)."""
    coef = scan_coefficients(delay, angle, vectors, single=True)
    return (angle.basis_32 @ coef.reshape(coef.shape[0], -1)).max(axis=0).reshape(coef.shape[1:])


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
    j, certain = first_strong_peak(screen_range_profiles(delay, angle, vectors), rel_threshold, SCREEN_TOL)
    if not certain.all():
        redo = np.flatnonzero(~certain)
        exact = profile_2d_batch(delay, angle, vectors[redo])
        j[redo] = first_strong_peak(exact.max(axis=0), rel_threshold)[0]
    n_range = range_m.size
    jj = np.clip(j[:, None] + np.arange(-1, 2)[None, :], 0, n_range - 1)                   # (F, 3)
    y3 = np.matmul(delay.kernel[jj], vectors.reshape(n_f, k, m * c)).reshape(n_f, 3, m, c)
    y3 = y3.transpose(2, 3, 0, 1)                                                            # (M, C, F, 3)
    coef3 = angle.coefficients(y3.real, y3.imag)                                             # (G', F, 3)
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


def csi_power_and_snr(csi: np.ndarray, baseband_hz: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """(``Σ|h|²`` (F,), :func:`~wiros.bearing.algorithms.sigma.estimate_snr` (F,)) of ``csi`` (F, K, M, T).

    The SNR's noise term, the mean ``|h_{k−1} − 2h_k + h_{k+1}|²`` over runs of consecutive subcarriers, is
    expanded into per-subcarrier power and lag-1/lag-2 correlations (three read-only passes, no temporaries);
    the SNR is None when the subcarrier set has no three consecutive subcarriers (the per-frame fallback)."""
    n_f, k_sub, m, t = csi.shape
    v = np.ascontiguousarray(csi).view(np.float64).reshape(n_f, k_sub, -1)                   # (F, K, 2MT)
    e0 = np.einsum("fkj,fkj->fk", v, v)                                                      # Σ|h_k|²
    power = e0.sum(axis=1)
    k = np.round(np.asarray(baseband_hz) / 312_500.0).astype(int)
    mid = ((k[1:-1] - k[:-2] == 1) & (k[2:] - k[1:-1] == 1)).astype(float)                  # centres 1..K-2
    n_mid = int(mid.sum())
    if n_mid == 0:
        return power, None
    l1 = np.einsum("fkj,fkj->fk", v[:, :-1], v[:, 1:])                                       # Re Σ h_k conj h_k+1
    l2 = np.einsum("fkj,fkj->fk", v[:, :-2], v[:, 2:])                                       # Re Σ h_k conj h_k+2
    d2 = e0[:, :-2] + 4.0 * e0[:, 1:-1] + e0[:, 2:] - 4.0 * (l1[:, :-1] + l1[:, 1:]) + 2.0 * l2
    noise = d2 @ mid / (n_mid * m * t) / 6.0
    total = power / (k_sub * m * t)
    with np.errstate(divide="ignore", invalid="ignore"):
        snr = np.minimum(np.maximum(total - noise, 0.0) / noise, 1e6)
    return power, np.where(noise <= 0, 1e6, snr)


def peak_width_batch(cut: np.ndarray, i: np.ndarray, step_rad: float, periodic: bool) -> np.ndarray:
    """Row-wise :func:`~wiros.bearing.algorithms.sigma.peak_width_rad` of ``cut`` (F, n) at ``i`` (F,)."""
    n = cut.shape[1]
    rows = np.arange(cut.shape[0])
    if periodic:
        lo, hi = cut[rows, (i - 1) % n], cut[rows, (i + 1) % n]
    else:
        i = np.clip(i, 1, n - 2)
        lo, hi = cut[rows, i - 1], cut[rows, i + 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        d2 = (np.log(lo + _EPS) - 2 * np.log(cut[rows, i] + _EPS) + np.log(hi + _EPS)) / step_rad ** 2
        ok = np.isfinite(d2) & (d2 < 0)
        width = np.where(ok, 1.0 / np.sqrt(np.where(ok, -d2, 1.0)), np.pi)
    return np.minimum(np.pi, width)


def ambiguity_var_batch(cut: np.ndarray, i: np.ndarray, theta_rad: np.ndarray, periodic: bool,
                        rel_std: np.ndarray) -> np.ndarray:
    """Row-wise :func:`~wiros.bearing.algorithms.sigma.ambiguity_var` of ``cut`` (F, n) at ``i`` (F,)."""
    n_f, n = cut.shape
    rows = np.arange(n_f)
    if periodic:
        left, right = np.roll(cut, 1, axis=1), np.roll(cut, -1, axis=1)
    else:
        pad = np.full((n_f, 1), -np.inf)
        left, right = np.concatenate([pad, cut[:, :-1]], 1), np.concatenate([cut[:, 1:], pad], 1)
    peaks = (cut >= left) & (cut > right)
    i = np.clip(i, 0, n - 1)
    peaks &= np.abs(np.arange(n)[None, :] - i[:, None]) > 1
    c_i = cut[rows, i]
    valid = peaks.any(axis=1) & (c_i > 0) & (rel_std > 0)
    out = np.zeros(n_f)
    if not valid.any():
        return out
    k = np.where(peaks, cut, -np.inf).argmax(axis=1)
    f = np.flatnonzero(valid)
    rho = np.minimum(1.0, cut[f, k[f]] / c_i[f])
    p_win = 0.5 * _erfc((1.0 - rho) / (rel_std[f] * np.sqrt(2.0))).astype(float)
    dtheta = np.abs(wrap_angle(theta_rad[k[f]] - theta_rad[i[f]]))
    out[f] = dtheta ** 2 * p_win
    return out


_erfc = np.frompyfunc(erfc, 1, 1)


def calibrated_sigma_batch(positions_m: np.ndarray, theta_rad: np.ndarray, freqs_hz: np.ndarray, snr: np.ndarray,
                           n_snapshots: np.ndarray, grid_theta_rad: np.ndarray, periodic: bool, cut: np.ndarray,
                           i_peak: np.ndarray, kappa: float, floor_rad: float, ambiguity_rel_std: float,
                           fit_fraction: np.ndarray) -> np.ndarray:
    """Frame-wise :func:`~wiros.bearing.algorithms.sigma.calibrated_sigma` (rad, (F,)) of frames on one array and
    subcarrier set: ``theta_rad``, ``snr``, ``n_snapshots``, ``i_peak``, ``fit_fraction`` (NaN: none) are (F,),
    ``cut`` (F, n_theta)."""
    f = np.asarray(freqs_hz, float).ravel()
    theta = np.asarray(theta_rad, float)
    d = np.asarray(positions_m) @ np.stack([-np.sin(theta), np.cos(theta)])                # (M, F)
    spread = np.sum((d - d.mean(axis=0)) ** 2, axis=0)
    w2 = float(np.sum((2.0 * np.pi * f / SPEED_OF_LIGHT_M_S) ** 2))
    snr = np.asarray(snr, float)
    n_snap = np.asarray(n_snapshots, float)
    bad = (spread <= 0) | ~np.isfinite(snr) | (snr <= 0) | (n_snap <= 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        var = 1.0 / (2.0 * snr * n_snap * w2 * spread)
        fit = np.asarray(fit_fraction, float)
        has_fit = np.isfinite(fit)
        if has_fit.any():
            width = peak_width_batch(cut, i_peak, float(grid_theta_rad[1] - grid_theta_rad[0]), periodic)
            eps = np.maximum(0.0, 1.0 - fit - 1.0 / (1.0 + snr))
            var = var + np.where(has_fit, (kappa * width) ** 2 * eps, 0.0)
        rel_std = np.hypot(ambiguity_rel_std, np.sqrt(2.0 / np.maximum(snr * n_snap * f.size * d.shape[0], 1e-12)))
    var = var + ambiguity_var_batch(cut, i_peak, grid_theta_rad, periodic, np.where(bad, 0.0, rel_std))
    sigma = np.minimum(np.pi, np.sqrt(var + floor_rad ** 2))
    return np.where(bad, np.pi, sigma)


__all__ = ["AnglePlan", "DelayPlan", "SCREEN_TOL", "SUB_BATCH", "Scan2D", "ambiguity_var_batch",
           "calibrated_sigma_batch", "chunks", "first_strong_peak", "csi_power_and_snr", "group_indices",
           "parabolic_batch", "peak_width_batch", "profile_2d_batch", "refine_peak_batch", "scan_2d_batch",
           "scan_coefficients", "screen_range_profiles"]
