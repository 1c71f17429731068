"""The precomputed plans of batched estimation (:mod:`wiros.bearing.algorithms.batch`): the delay matched filter on
a subcarrier set and range grid (:class:`DelayPlan`), and the Hermitian angle scan on an array and θ grid
(:class:`AnglePlan`), with the two exact rewrites that cut the arithmetic:

- *delay stage*: the kept subcarriers are symmetric about DC (all plans of :mod:`wiros.bearing.preprocess`), so
  ``Σ_k e^{+jφ_k d} x_k = Σ_{k>0} cos(φ_k d)(x_k + x_−k) + j sin(φ_k d)(x_k − x_−k)``: two real GEMMs on half the
  subcarriers instead of one complex GEMM on all of them (half the multiplications). An asymmetric set falls back
  to the complex product. The float32 screen also factors each real kernel at its numerical rank.
- *angle stage*: ``Σ_c |a_θᴴ y_c|² = a_θᴴ Q a_θ`` with ``Q = Σ_c y_c y_cᴴ`` (M x M per range bin), and
  ``conj(a_θm) a_θn`` depends only on the antenna offset ``r_n − r_m``; grouping antenna pairs by offset turns the
  scan into one real GEMM ``B[θ, g] · coef[g, (frame, d)]`` with ``1 + 2·(number of distinct offsets)`` columns
  (7 for a 4-element ULA instead of 4 complex ones per stream).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wiros.convention import SPEED_OF_LIGHT_M_S


def _index(idx: np.ndarray) -> slice | np.ndarray:
    """A contiguous index run (step ±1) as a slice (a view instead of a gather), else the index array."""
    idx = np.asarray(idx, int)
    if idx.size >= 2 and np.all(np.diff(idx) == idx[1] - idx[0]) and abs(int(idx[1] - idx[0])) == 1:
        step = int(idx[1] - idx[0])
        stop = int(idx[-1]) + step
        return slice(int(idx[0]), None if stop < 0 else stop, step)
    return idx


def _low_rank_transpose(kernel: np.ndarray, rel_tol: float = 1e-7) -> tuple[np.ndarray, np.ndarray]:
    """float32 factors (right (n, r), left (r, m)) with ``right @ left ≈ kernel.T`` for a real kernel (m, n),
    keeping the singular values above ``rel_tol`` of the largest."""
    u, s, vt = np.linalg.svd(kernel, full_matrices=False)
    r = max(1, int(np.sum(s > rel_tol * s[0])))
    return np.ascontiguousarray(vt[:r].T, np.float32), np.ascontiguousarray(s[:r, None] * u[:, :r].T, np.float32)


@dataclass(frozen=True)
class DelayPlan:
    """The delay matched filter ``y[d] = Σ_k exp(+j 2π f_k d / c) x_k`` on one subcarrier set and range grid.

    ``kernel`` (n_range, K) is the complex filter itself. Symmetric sets also get the real split: ``pos``/``neg``
    select the subcarrier pairs (f, −f), ``zero`` the DC subcarrier (or −1), ``cos_t``/``sin_t`` (n_range,
    n_pairs) are the real kernels, in float64 and float32 (``*_32``). ``screen_32``: for the float32 screen only,
    each real kernel's transpose as a product ``right @ left`` of rank r (n_pairs x r, r x n_range): a delay
    kernel over a band B and range span D has numerical rank ~ B·D/c (23 of 100 at 80 MHz over 80 m), so the
    factors cut the screen's GEMM by half; the singular values dropped are below 1e-7 of the largest, the
    float32 rounding the factors carry anyway.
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
    screen_32: tuple = ()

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
        screen = tuple(_low_rank_transpose(t) for t in (cos_t, sin_t)) if symmetric else ()
        return cls(kernel, kernel.astype(np.complex64), symmetric, _index(pos), _index(neg), zero, cos_t, sin_t,
                   cos_t.astype(np.float32), sin_t.astype(np.float32), screen)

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

    def apply_frames(self, vectors: np.ndarray, single: bool = False,
                     order: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The filter on ``vectors`` (F, K, M, C): real and imaginary parts, each (M, C, F, n_range) C-contiguous
        with the antennas in ``order`` (None: as given), the layout :meth:`AnglePlan.coefficients` reads.

        One transposing copy in the working precision feeds the pair sums; the GEMMs put (frame, chain) on the
        output's row axis, so the real/imaginary combination reads whole range rows and writes each antenna's block
        in its final place (measured: ~20% less than combining in the transposed layout)."""
        n_f, k, m, c = vectors.shape
        n = m * c
        cplx, real = (np.complex64, np.float32) if single else (np.complex128, np.float64)
        x = vectors.reshape(n_f, k, n)
        antennas = range(m) if order is None else [int(a) for a in order]
        if not self.symmetric:
            xs = np.ascontiguousarray(x.transpose(1, 0, 2), dtype=cplx).reshape(k, -1)     # (K, F·N)
            y = (xs.T @ (self.kernel_32 if single else self.kernel).T).reshape(n_f, m, c, -1)
            y = y.transpose(1, 2, 0, 3)[list(antennas)]                                       # (M, C, F, D)
            return np.ascontiguousarray(y.real), np.ascontiguousarray(y.imag)
        xt = np.empty((k, n_f, n), cplx)
        np.copyto(xt, x.transpose(1, 0, 2), casting="same_kind")      # one pass; a casting add is 2x slower
        xp, xn = xt[self.pos], xt[self.neg]
        h = xp.shape[0]
        plus, minus = np.add(xp, xn), np.subtract(xp, xn)
        if single and self.screen_32:
            (cr, cl), (sr, sl) = self.screen_32
            a = ((plus.view(real).reshape(h, -1).T @ cr) @ cl).reshape(n_f, n, 2, -1)       # C x⁺, (F, N, re/im, D)
            b = ((minus.view(real).reshape(h, -1).T @ sr) @ sl).reshape(n_f, n, 2, -1)      # S x⁻
        else:
            cos_t, sin_t = (self.cos_t_32, self.sin_t_32) if single else (self.cos_t, self.sin_t)
            a = (plus.view(real).reshape(h, -1).T @ cos_t.T).reshape(n_f, n, 2, -1)
            b = (minus.view(real).reshape(h, -1).T @ sin_t.T).reshape(n_f, n, 2, -1)
        a, b = a.reshape(n_f, m, c, 2, -1), b.reshape(n_f, m, c, 2, -1)
        yr, yi = np.empty((m, c, n_f, a.shape[-1]), real), np.empty((m, c, n_f, a.shape[-1]), real)
        for dst, src in enumerate(antennas):                                                 # y = C x⁺ + j S x⁻
            np.subtract(a[:, src, :, 0], b[:, src, :, 1], out=yr[dst].transpose(1, 0, 2))
            np.add(a[:, src, :, 1], b[:, src, :, 0], out=yi[dst].transpose(1, 0, 2))
        if self.zero >= 0:
            z = xt[self.zero].reshape(n_f, m, c).transpose(1, 2, 0)[list(antennas)]          # (M, C, F)
            yr += z.real[..., None]
            yi += z.imag[..., None]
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
    is canonical; ``groups`` (n_pairs, G) sums pairs into their distinct offset. ``order``: None, or an antenna
    order (sorted along the array's axis) in which every offset's pairs are two runs of consecutive antennas, as on a
    uniform linear array; ``group_pairs``: per offset, its pairs' (first, second) antennas in that order (slices when
    there is an ``order``), for :meth:`coefficients`. ``basis`` (n_theta, 1 + 2G) is ``[1, 2 cos φ_g(θ), −2 sin φ_g(θ)]`` with ``φ_g = k (r_n − r_m)·u(θ)``
    (``basis_32``: float32)."""

    pairs_m: np.ndarray
    pairs_n: np.ndarray
    groups: np.ndarray
    order: np.ndarray | None
    group_pairs: tuple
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
        pm_a, pn_a, pg_a = np.array(pm, int), np.array(pn, int), np.array(pg, int)
        order, group_pairs = _slice_order(pos, pm_a, pn_a, pg_a, len(deltas))
        return cls(pm_a, pn_a, groups, order, group_pairs, basis, basis.astype(np.float32))

    def coefficients(self, yr: np.ndarray, yi: np.ndarray, ordered: bool = False) -> np.ndarray:
        """Real and imaginary parts (M, C, *cells) of C snapshots per cell -> the scan's real coefficients
        (1 + 2G, *cells): ``Σ_mc |y_mc|²``, then Re and Im of ``S_g = Σ_{pairs (a,b) of g} Σ_c y_ac conj(y_bc)``.
        Any strides (e.g. transposed views); each sum is one einsum over (pair, snapshot) on views of the inputs.
        ``ordered``: the antennas of the inputs are already in :attr:`order`."""
        n_g = self.n_groups
        if self.order is not None and not ordered:      # one gather of each input; every pair set is then a view
            yr, yi = yr[self.order], yi[self.order]
        coef = np.empty((1 + 2 * n_g,) + yr.shape[2:], np.result_type(yr, yi))
        dot = "pc...,pc...->..."
        np.einsum(dot, yr, yr, out=coef[0])
        coef[0] += np.einsum(dot, yi, yi)
        for g, (a, b) in enumerate(self.group_pairs):
            ra, rb, ia, ib = yr[a], yr[b], yi[a], yi[b]
            np.einsum(dot, ra, rb, out=coef[1 + g])
            coef[1 + g] += np.einsum(dot, ia, ib)
            np.einsum(dot, ia, rb, out=coef[1 + n_g + g])
            coef[1 + n_g + g] -= np.einsum(dot, ra, ib)
        return coef

    def coefficients_cov(self, r: np.ndarray) -> np.ndarray:
        """Coefficients (1 + 2G, F) from covariances ``r`` (F, M, M) with ``r[m, n] = Σ h_m conj(h_n)``."""
        sums = r[:, self.pairs_m, self.pairs_n] @ self.groups                                # (F, G)
        return np.concatenate([np.einsum("fmm->f", r).real[None], sums.real.T, sums.imag.T])


def _slice_order(pos: np.ndarray, pm: np.ndarray, pn: np.ndarray, pg: np.ndarray,
                 n_groups: int) -> tuple[np.ndarray | None, tuple]:
    """(order, group_pairs) of :class:`AnglePlan`: the antennas sorted along the array's principal axis, if every
    offset's pairs are then two consecutive runs; else (None, the pairs as index arrays in array order)."""
    fallback = None, tuple((pm[pg == g], pn[pg == g]) for g in range(n_groups))
    if pos.shape[0] < 2:
        return fallback
    centred = pos - pos.mean(axis=0)
    axis = np.linalg.svd(centred, full_matrices=False)[2][0]
    order = np.argsort(centred @ axis, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    pairs = []
    for g in range(n_groups):
        a, b = rank[pm[pg == g]], rank[pn[pg == g]]
        s = np.argsort(a, kind="stable")
        a, b = a[s], b[s]
        if np.any(np.diff(a) != 1) or np.any(np.diff(b) != 1):
            return fallback
        pairs.append((slice(int(a[0]), int(a[-1]) + 1), slice(int(b[0]), int(b[-1]) + 1)))
    return order, tuple(pairs)


__all__ = ["AnglePlan", "DelayPlan"]
