"""Search grids, cached steering matrices, peak picking and the model order: the profile math of the estimators.

Steering matrices are cached per (array positions, channel, bandwidth, grid).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from wiros.arrays import ArrayGeometry
from wiros.convention import SPEED_OF_LIGHT_M_S


@dataclass(frozen=True)
class Grid:
    """Search grid: AoA ``theta_rad`` (n_theta,) and relative path length ``range_m`` (n_range,)."""

    theta_rad: np.ndarray
    range_m: np.ndarray

    @classmethod
    def for_array(cls, array: ArrayGeometry, n_theta: int = 181, range_min_m: float = -20.0,
                  range_max_m: float = 60.0, n_range: int = 100,
                  theta_min_rad: float | None = None, theta_max_rad: float | None = None) -> "Grid":
        """A y-axis linear array searches only its front half-plane [−π/2, π/2]; other arrays search [−π, π)."""
        if theta_min_rad is None or theta_max_rad is None:
            if array.is_y_axis_linear:
                theta = np.linspace(-np.pi / 2, np.pi / 2, n_theta)
            else:
                theta = np.linspace(-np.pi, np.pi, n_theta, endpoint=False)
        else:
            theta = np.linspace(theta_min_rad, theta_max_rad, n_theta)
        return cls(theta, np.linspace(range_min_m, range_max_m, n_range))

    @property
    def periodic(self) -> bool:
        step = self.theta_rad[1] - self.theta_rad[0]
        return bool(abs(self.theta_rad[-1] + step - self.theta_rad[0] - 2 * np.pi) < 1e-9)


@lru_cache(maxsize=64)
def _steer_cached(pos_bytes: bytes, n_ant: int, theta_bytes: bytes, freq_c: float) -> np.ndarray:
    pos = np.frombuffer(pos_bytes).reshape(n_ant, 2)
    theta = np.frombuffer(theta_bytes)
    k = 2.0 * np.pi * freq_c / SPEED_OF_LIGHT_M_S
    return np.exp(1j * k * (np.stack([np.cos(theta), np.sin(theta)], 1) @ pos.T))     # (n_theta, M)


def angle_steering(positions_m: np.ndarray, theta_rad: np.ndarray, freq_hz: float) -> np.ndarray:
    """Narrowband steering ``A[i, m] = exp(+j 2π f/c r_m·u(θ_i))`` at one frequency (cached)."""
    pos = np.ascontiguousarray(positions_m, dtype=float)
    th = np.ascontiguousarray(theta_rad, dtype=float)
    return _steer_cached(pos.tobytes(), pos.shape[0], th.tobytes(), float(freq_hz))


@lru_cache(maxsize=64)
def _delay_cached(f_bytes: bytes, r_bytes: bytes) -> np.ndarray:
    f = np.frombuffer(f_bytes)
    r = np.frombuffer(r_bytes)
    return np.exp(-2j * np.pi * np.outer(f, r) / SPEED_OF_LIGHT_M_S)                  # (K, n_range)


def delay_steering(baseband_hz: np.ndarray, range_m: np.ndarray) -> np.ndarray:
    """``T[k, j] = exp(−j 2π f_k d_j / c)``: the delay signature of relative path length d_j (cached)."""
    return _delay_cached(np.ascontiguousarray(baseband_hz, float).tobytes(),
                         np.ascontiguousarray(range_m, float).tobytes())


def wideband_steering(positions_m: np.ndarray, theta_rad: np.ndarray, freqs_hz: np.ndarray) -> np.ndarray:
    """Per-subcarrier steering ``(n_theta, K, M)`` (used where the array aperture across the band matters)."""
    from wiros.convention import steering_vector
    return steering_vector(positions_m, theta_rad, freqs_hz)


def parabolic_offset(y_minus: float, y0: float, y_plus: float) -> float:
    """Vertex offset in grid steps (−0.5..0.5) of a parabola through three samples around a maximum."""
    den = y_minus - 2.0 * y0 + y_plus
    if den >= 0 or not np.isfinite(den):
        return 0.0
    return float(np.clip(0.5 * (y_minus - y_plus) / den, -0.5, 0.5))


def refine_peak_1d(p: np.ndarray, i: int, periodic: bool) -> float:
    """Sub-grid position of the maximum near index i (parabolic on the log power)."""
    n = p.size
    if periodic:
        lo, hi = p[(i - 1) % n], p[(i + 1) % n]
    else:
        if i == 0 or i == n - 1:
            return float(i)
        lo, hi = p[i - 1], p[i + 1]
    eps = 1e-300
    return i + parabolic_offset(np.log(lo + eps), np.log(p[i] + eps), np.log(hi + eps))


def interp_grid(grid: np.ndarray, x: float) -> float:
    step = grid[1] - grid[0]
    return float(grid[0] + step * x)


def pick_direct_path(power: np.ndarray, grid: Grid, rel_threshold: float = 0.5) -> tuple[float, float, int, int]:
    """The direct path of a 2-D (θ, d) profile: the *earliest* range whose peak is at least ``rel_threshold`` of
    the global maximum and a local maximum in range; then the best θ at that range, both refined sub-grid.
    Returns (theta_rad, range_m, i_theta, j_range)."""
    range_profile = power.max(axis=0)
    top = range_profile.max()
    n = range_profile.size
    j_best = int(np.argmax(range_profile))
    for j in range(n):
        if range_profile[j] >= rel_threshold * top and (j == n - 1 or range_profile[j] >= range_profile[j + 1]) \
                and (j == 0 or range_profile[j] >= range_profile[j - 1]):
            j_best = j
            break
    i_best = int(np.argmax(power[:, j_best]))
    ti = refine_peak_1d(power[:, j_best], i_best, grid.periodic)
    rj = refine_peak_1d(power[i_best, :], j_best, False)
    return interp_grid(grid.theta_rad, ti), interp_grid(grid.range_m, rj), i_best, j_best


def local_maxima_2d(power: np.ndarray, periodic_theta: bool) -> tuple[np.ndarray, np.ndarray]:
    """Indices (i_theta, j_range) of strict-enough 2-D local maxima (>= all 8 neighbours), excluding the first and
    last range bins (a peak there is the grid edge, not a path) and, for a non-periodic θ grid, the θ edges."""
    if periodic_theta:      # np.pad takes constant_values only with mode="constant"
        pad = np.pad(power, ((1, 1), (1, 1)), mode="wrap")
        pad[:, 0] = pad[:, -1] = -np.inf
    else:
        pad = np.pad(power, ((1, 1), (1, 1)), mode="constant", constant_values=-np.inf)
    n_t, n_r = power.shape
    is_max = np.ones(power.shape, bool)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di or dj:
                is_max &= power >= pad[1 + di:1 + di + n_t, 1 + dj:1 + dj + n_r]
    is_max[:, 0] = is_max[:, -1] = False
    if not periodic_theta:
        is_max[0, :] = is_max[-1, :] = False
    ii, jj = np.nonzero(is_max)
    return ii, jj


def pick_direct_path_peaks(power: np.ndarray, strength: np.ndarray, grid: Grid, rel_threshold: float = 0.5,
                           max_peaks: int = 8) -> tuple[float, float, int, int]:
    """Direct path of a *pseudo-spectrum* (MUSIC/SpotFi): among its ``max_peaks`` highest local maxima, those whose
    ``strength`` (a beamformer power on the same grid, which spurious subspace peaks lack) is at least
    ``rel_threshold`` of the strongest candidate; the earliest in range wins. Falls back to the global maximum."""
    ii, jj = local_maxima_2d(power, grid.periodic)
    i_best: int | np.intp
    j_best: int | np.intp
    if ii.size == 0:
        i_best, j_best = np.unravel_index(int(np.argmax(power)), power.shape)
    else:
        top = np.argsort(power[ii, jj])[::-1][:max_peaks]
        ii, jj = ii[top], jj[top]
        s = strength[ii, jj]
        ok = s >= rel_threshold * s.max()
        k = np.flatnonzero(ok)[int(np.argmin(jj[ok]))]
        i_best, j_best = int(ii[k]), int(jj[k])
    ti = refine_peak_1d(power[:, j_best], int(i_best), grid.periodic)
    rj = refine_peak_1d(power[i_best, :], int(j_best), False)
    return interp_grid(grid.theta_rad, ti), interp_grid(grid.range_m, rj), int(i_best), int(j_best)


def mdl_order(eigvals_desc: np.ndarray, n_snapshots: int, max_order: int | None = None) -> int:
    """Number of signals by the MDL criterion (Wax & Kailath) from eigenvalues sorted in descending order."""
    lam = np.maximum(np.asarray(eigvals_desc, float), 1e-300)
    p = lam.size
    max_order = p - 1 if max_order is None else min(max_order, p - 1)
    best, best_k = np.inf, 1
    for k in range(0, max_order + 1):
        tail = lam[k:]
        geo = np.exp(np.mean(np.log(tail)))
        ari = np.mean(tail)
        mdl = -n_snapshots * (p - k) * np.log(geo / ari) + 0.5 * k * (2 * p - k) * np.log(n_snapshots)
        if mdl < best:
            best, best_k = mdl, k
    return max(1, best_k)


__all__ = ["Grid", "angle_steering", "delay_steering", "interp_grid", "local_maxima_2d", "mdl_order",
           "parabolic_offset", "pick_direct_path", "pick_direct_path_peaks", "refine_peak_1d", "wideband_steering"]
