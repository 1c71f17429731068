"""Cramér–Rao bound of the angle of arrival for one source (deterministic, known-waveform model).

Model: for packet t and subcarrier k the receive vector is ``y_kt = β_kt a(θ, f_k) + n_kt`` with the steering vector
``a`` of :mod:`wiros.convention` (M antennas), an unknown complex nuisance gain ``β_kt`` per (subcarrier, packet)
that absorbs path delay, timing offset and common phase, ``|β_kt|² / σ² = snr`` (per antenna and subcarrier),
and circular white noise ``n ~ CN(0, σ² I)``. With ``p_m(θ) = r_m · u'(θ) = −x_m sin θ + y_m cos θ`` and
``w_k = 2π f_k / c``, the Fisher information of θ after eliminating the nuisance gains is::

    J(θ) = 2 · snr · T · Σ_k w_k² · Σ_m (p_m − p̄)²

so ``CRB(θ) = 1 / J(θ)`` (rad²). Its maximum-likelihood estimator is the subcarrier- and packet-averaged beamscan
``θ̂ = argmax Σ_kt |a_k(θ)^H y_kt|²`` (:func:`beamscan_ml`), which attains it at high SNR.
"""

from __future__ import annotations

import numpy as np

from wiros.arrays import ArrayGeometry
from wiros.convention import SPEED_OF_LIGHT_M_S, steering_vector
from wiros.errors import ParameterError


def aoa_crb_rad2(array: ArrayGeometry, aoa_rad: float, freqs_hz: np.ndarray, snr_db: float,
                 n_packets: int = 1) -> float:
    """CRB (rad²) of the AoA for ``array`` at ``aoa_rad``, subcarrier frequencies ``freqs_hz`` (absolute, the
    subcarriers used), per-element SNR ``snr_db`` and ``n_packets`` independent packets."""
    if n_packets < 1:
        raise ParameterError("n_packets must be >= 1")
    f = np.asarray(freqs_hz, dtype=float).ravel()
    pos = array.positions_m
    p = -pos[:, 0] * np.sin(aoa_rad) + pos[:, 1] * np.cos(aoa_rad)
    spread = float(np.sum((p - p.mean()) ** 2))
    w2 = float(np.sum((2 * np.pi * f / SPEED_OF_LIGHT_M_S) ** 2))
    info = 2.0 * 10 ** (snr_db / 10) * n_packets * w2 * spread
    return float("inf") if info <= 0 else 1.0 / info


def beamscan_ml(y: np.ndarray, array: ArrayGeometry, freqs_hz: np.ndarray, grid_rad: np.ndarray,
                refine_step_rad: float = 1e-5, refine_halfwidth_rad: float | None = None) -> float:
    """ML AoA of ``y`` (T, K, M) under the model above: beamscan on ``grid_rad`` then a fine local grid.

    The power is ``Σ_tk |a_k(θ)^H y_tk|²``; the refinement scans ±one coarse step at ``refine_step_rad``.
    """
    y = np.asarray(y)
    f = np.asarray(freqs_hz, dtype=float)
    grid = np.asarray(grid_rad, dtype=float)
    cov = np.einsum("tkm,tkn->kmn", y, y.conj())          # Σ_t y y^H per subcarrier

    def power(angles: np.ndarray) -> np.ndarray:
        a = steering_vector(array.positions_m, angles, f)  # (A, K, M)
        return np.einsum("akm,kmn,akn->a", a.conj(), cov, a).real

    best = grid[int(np.argmax(power(grid)))]
    half = refine_halfwidth_rad if refine_halfwidth_rad is not None else (
        float(np.max(np.diff(grid))) if grid.size > 1 else 0.01)
    fine = np.arange(best - half, best + half + refine_step_rad / 2, refine_step_rad)
    return float(fine[int(np.argmax(power(fine)))])


__all__ = ["aoa_crb_rad2", "beamscan_ml"]
