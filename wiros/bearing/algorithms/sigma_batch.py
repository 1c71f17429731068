"""Batched uncertainty model: the per-frame formulas of :mod:`wiros.bearing.algorithms.sigma` (``calibrated_sigma``,
``peak_width_rad``, ``ambiguity_var``, ``estimate_snr``) written over a frame axis, for
:meth:`~wiros.bearing.algorithms.base.BearingEstimator.estimate_batch`. Equal to the per-frame values up to rounding
(tests/test_bearing_batch.py)."""

from __future__ import annotations

from functools import lru_cache
from math import erfc

import numpy as np

from wiros.convention import SPEED_OF_LIGHT_M_S, wrap_angle

_EPS = 1e-300       # as in the per-frame peak_width_rad


@lru_cache(maxsize=32)
def _snr_plan(baseband_bytes: bytes) -> tuple[int, int, np.ndarray]:
    """(number of noise centres, number X of the other centres 1..K-2, the rows to gather: the other centres'
    left neighbours, themselves, right neighbours (X each), then subcarriers 0, 1, K-2, K-1) of
    :func:`~wiros.bearing.algorithms.sigma.estimate_snr` on a subcarrier set: a centre counts when it and both
    neighbours are consecutive subcarriers."""
    k = np.round(np.frombuffer(baseband_bytes) / 312_500.0).astype(int)
    mid = (k[1:-1] - k[:-2] == 1) & (k[2:] - k[1:-1] == 1)
    excluded = np.flatnonzero(~mid) + 1
    rows = np.concatenate([excluded - 1, excluded, excluded + 1, [0, 1, k.size - 2, k.size - 1]]).astype(int)
    rows.setflags(write=False)
    return int(mid.sum()), int(excluded.size), rows


def csi_power_and_snr(csi: np.ndarray, baseband_hz: np.ndarray,
                      power: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """(``Σ|h|²`` (F,), :func:`~wiros.bearing.algorithms.sigma.estimate_snr` (F,)) of ``csi`` (F, K, ...): any
    layout of the chain axes after the subcarrier axis (the sums run over all of them). ``power``: ``Σ|h|²`` if the
    caller has it already (e.g. a covariance's trace), saving one pass.

    The SNR's noise term, ``Σ |h_{k−1} − 2h_k + h_{k+1}|²`` over the centres whose neighbours are consecutive, is the
    same sum over *all* centres 1..K−2 minus the few others (next to pilots, DC, band gaps). The all-centre sum
    expands into the total power and the lag-1 and lag-2 correlations of the whole band, three long dot products
    per frame (BLAS) instead of per-subcarrier passes; the excluded centres are evaluated directly. The SNR is None
    when the set has no three consecutive subcarriers (the per-frame fallback)."""
    n_f, k_sub = csi.shape[:2]
    v = np.ascontiguousarray(csi).view(np.float64).reshape(n_f, k_sub, -1)                  # (F, K, J) real
    per_k = v.shape[2] // 2                                                                 # complex values per k
    if power is None:
        power = np.vecdot(v.reshape(n_f, -1), v.reshape(n_f, -1))
    n_mid, n_ex, rows = _snr_plan(np.ascontiguousarray(baseband_hz, float).tobytes())
    if n_mid == 0:
        return power, None
    lag1 = np.vecdot(v[:, :-1].reshape(n_f, -1), v[:, 1:].reshape(n_f, -1))                  # Σ_k Re h_k·conj h_k+1
    lag2 = np.vecdot(v[:, :-2].reshape(n_f, -1), v[:, 2:].reshape(n_f, -1))
    few = np.take(v, rows, axis=1)                                                           # (F, 3X + 4, J)
    edge = few[:, 3 * n_ex:]
    e0, e1, e_m2, e_m1 = np.einsum("fej,fej->ef", edge, edge)
    l_first, l_last = np.einsum("fej,fej->ef", edge[:, 0::2], edge[:, 1::2])                # (0, 1), (K-2, K-1)
    all_centres = (6.0 * power - 5.0 * (e0 + e_m1) - (e1 + e_m2) - 8.0 * lag1 + 4.0 * (l_first + l_last)
                   + 2.0 * lag2)
    if n_ex:
        d2 = few[:, :n_ex] + few[:, 2 * n_ex:3 * n_ex]
        d2 -= 2.0 * few[:, n_ex:2 * n_ex]
        all_centres -= np.einsum("fxj,fxj->f", d2, d2)
    noise = all_centres / (n_mid * per_k) / 6.0
    total = power / (k_sub * per_k)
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
        peaks = (cut >= np.roll(cut, 1, axis=1)) & (cut > np.roll(cut, -1, axis=1))
    else:                               # the per-frame -inf padding, without building padded copies
        peaks = np.empty((n_f, n), bool)
        peaks[:, 1:-1] = (cut[:, 1:-1] >= cut[:, :-2]) & (cut[:, 1:-1] > cut[:, 2:])
        peaks[:, 0] = cut[:, 0] > cut[:, 1]
        peaks[:, -1] = cut[:, -1] >= cut[:, -2]
    i = np.clip(i, 0, n - 1)
    for d in (-1, 0, 1):                # not the chosen peak itself (|k - i| <= 1, no wrap, as per frame)
        peaks[rows, np.clip(i + d, 0, n - 1)] = False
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


__all__ = ["ambiguity_var_batch", "calibrated_sigma_batch", "csi_power_and_snr", "peak_width_batch"]
