"""The estimators' uncertainty model: per-bearing 1-sigma AoA (CRB, peak width, multipath, ambiguity) and the SNR
it is computed at."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wiros.bearing.algorithms.spectrum import Grid
from wiros.convention import SPEED_OF_LIGHT_M_S, wrap_angle

SIGMA_FLOOR_RAD = np.deg2rad(0.1)  # residual model error


@dataclass(frozen=True)
class SigmaParams:
    """Uncertainty model constants (see :func:`calibrated_sigma`): multipath-bias gain ``kappa`` and a floor."""

    kappa: float = 1.0
    floor_rad: float = float(SIGMA_FLOOR_RAD)
    ambiguity_rel_std: float = 0.05


def aoa_sigma(positions_m: np.ndarray, theta_rad: float, freq_hz: float, snr: float, n_eff: float) -> float:
    """CRB-like 1-sigma AoA (rad) of one path at per-element SNR ``snr`` with ``n_eff`` independent snapshots:
    ``var = 1 / (2 · snr · n_eff · Σ_m (k · ∂(r_m·u)/∂θ − mean)²)``, plus a floor for residual model error."""
    k = 2.0 * np.pi * freq_hz / SPEED_OF_LIGHT_M_S
    d = np.asarray(positions_m) @ np.array([-np.sin(theta_rad), np.cos(theta_rad)]) * k
    spread = float(np.sum((d - d.mean()) ** 2))
    if spread <= 0 or snr <= 0 or n_eff <= 0:
        return float(np.pi)
    var = 1.0 / (2.0 * snr * n_eff * spread)
    return float(min(np.pi, np.sqrt(var + SIGMA_FLOOR_RAD ** 2)))


def peak_width_rad(cut: np.ndarray, i: int, step_rad: float, periodic: bool) -> float:
    """Gaussian-equivalent width of the peak at index i of a power cut: ``(−d² ln P/dθ²)^(-1/2)`` (rad)."""
    n = cut.size
    if periodic:
        lo, hi = cut[(i - 1) % n], cut[(i + 1) % n]
    else:
        i = min(max(i, 1), n - 2)
        lo, hi = cut[i - 1], cut[i + 1]
    eps = 1e-300
    d2 = (np.log(lo + eps) - 2 * np.log(cut[i] + eps) + np.log(hi + eps)) / step_rad ** 2
    if not np.isfinite(d2) or d2 >= 0:
        return float(np.pi)
    return float(min(np.pi, 1.0 / np.sqrt(-d2)))


def ambiguity_var(cut: np.ndarray, i: int, grid: Grid, rel_std: float) -> float:
    """Variance added by a competing peak of the cut (grating lobe at a ULA's end-fire, a comparable reflection):
    ``Δθ² · P(competitor wins)`` with ``P = Q((1 − ρ) / rel_std)``, ρ = competitor / chosen peak power, Δθ their
    separation and ``rel_std`` the relative uncertainty of a peak's power (noise + model error)."""
    from math import erfc, sqrt

    n = cut.size
    left = np.roll(cut, 1) if grid.periodic else np.concatenate([[-np.inf], cut[:-1]])
    right = np.roll(cut, -1) if grid.periodic else np.concatenate([cut[1:], [-np.inf]])
    peaks = np.flatnonzero((cut >= left) & (cut > right))
    i = min(max(i, 0), n - 1)
    peaks = peaks[np.abs(peaks - i) > 1]
    if peaks.size == 0 or cut[i] <= 0 or rel_std <= 0:
        return 0.0
    k = peaks[int(np.argmax(cut[peaks]))]
    rho = min(1.0, float(cut[k] / cut[i]))
    p_win = 0.5 * erfc((1.0 - rho) / (rel_std * sqrt(2.0)))
    dtheta = float(abs(wrap_angle(grid.theta_rad[k] - grid.theta_rad[i])))
    return dtheta ** 2 * p_win


def calibrated_sigma(positions_m: np.ndarray, theta_rad: float, freqs_hz: np.ndarray, snr: float,
                     n_snapshots: float, grid: Grid, cut: np.ndarray | None, i_peak: int | None,
                     params: SigmaParams, fit_fraction: float | None = None) -> float:
    """Per-bearing 1-sigma AoA (rad): ``σ² = CRB + (κ · w)² · ε + floor²``.

    - CRB: the single-path bound of :mod:`wiros.sim.crb` (all subcarriers, ``n_snapshots`` = frames x streams,
      per-element ``snr``): the noise part, reached in clean line of sight.
    - ``w``: the peak's width from the curvature of the log-power cut at the chosen peak (:func:`peak_width_rad`).
    - ``ε``: the part of the energy the single chosen path does *not* explain beyond noise,
      ``max(0, 1 − fit_fraction − 1/(1+snr))``: multipath biases a peak by a fraction of its width that grows with
      the unexplained energy. ``κ`` and the floor are fitted per estimator on simulated multipath scenes
      (bench/bench_bearing.py, std(err/σ) in RESULTS.md);
    - plus :func:`ambiguity_var` for a competing peak of the same cut."""
    f = np.asarray(freqs_hz, float).ravel()
    d = np.asarray(positions_m) @ np.array([-np.sin(theta_rad), np.cos(theta_rad)])
    spread = float(np.sum((d - d.mean()) ** 2))
    w2 = float(np.sum((2.0 * np.pi * f / SPEED_OF_LIGHT_M_S) ** 2))
    if spread <= 0 or not np.isfinite(snr) or snr <= 0 or n_snapshots <= 0:
        return float(np.pi)
    var = 1.0 / (2.0 * snr * n_snapshots * w2 * spread)
    if cut is not None and i_peak is not None and fit_fraction is not None and np.isfinite(fit_fraction):
        width = peak_width_rad(np.asarray(cut, float), int(i_peak), float(grid.theta_rad[1] - grid.theta_rad[0]),
                               grid.periodic)
        eps = max(0.0, 1.0 - float(fit_fraction) - 1.0 / (1.0 + snr))
        var += (params.kappa * width) ** 2 * eps
    if cut is not None and i_peak is not None:
        # relative std of a peak's power: model error, plus noise after the array/band/snapshot gain
        rel_std = float(np.hypot(params.ambiguity_rel_std, np.sqrt(2.0 / max(snr * n_snapshots * f.size * d.size,
                                                                            1e-12))))
        var += ambiguity_var(np.asarray(cut, float), int(i_peak), grid, rel_std)
    return float(min(np.pi, np.sqrt(var + params.floor_rad ** 2)))


def estimate_snr(csi: np.ndarray, baseband_hz: np.ndarray) -> float:
    """Per-element SNR from the CSI itself, unaffected by multipath: the noise power is the mean squared second
    difference along consecutive subcarriers divided by 6 (a channel with a delay spread of tens of ns is nearly
    linear over 3 subcarriers; white noise has E|n₋ − 2n₀ + n₊|² = 6σ²)."""
    k = np.round(np.asarray(baseband_hz) / 312_500.0).astype(int)
    mid = np.flatnonzero((k[1:-1] - k[:-2] == 1) & (k[2:] - k[1:-1] == 1)) + 1
    if mid.size == 0:
        return spatial_snr(csi)
    d2 = csi[mid - 1] - 2.0 * csi[mid] + csi[mid + 1]
    noise = float(np.mean(np.abs(d2) ** 2)) / 6.0
    total = float(np.mean(np.abs(csi) ** 2))
    if noise <= 0:
        return 1e6
    return float(min(max(total - noise, 0.0) / noise, 1e6))


def spatial_snr(csi: np.ndarray) -> float:
    """Ratio of the dominant eigenvalue of the spatial covariance to the mean of the others (per element)."""
    x = csi.transpose(1, 0, 2).reshape(csi.shape[1], -1)
    w = np.linalg.eigvalsh(x @ x.conj().T)[::-1].real
    m = w.size
    rest = max(float(w[1:].mean()) if m > 1 else 0.0, 1e-12 * float(w[0]) + 1e-300)
    return max(float(w[0] - rest) / (m * rest), 0.0)


__all__ = ["SIGMA_FLOOR_RAD", "SigmaParams", "ambiguity_var", "aoa_sigma", "calibrated_sigma", "estimate_snr",
           "peak_width_rad", "spatial_snr"]
