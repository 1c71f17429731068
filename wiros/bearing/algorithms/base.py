"""The estimator base class, grids, cached steering matrices, peak picking and the uncertainty model.

Every estimator consumes a *window* of :class:`~wiros.bearing.preprocess.Prepared` frames of one transmitter (oldest
first, the last is the newest; single-frame estimators use only the last) and returns an :class:`Estimate`.
Steering matrices are cached per (array positions, channel, bandwidth, grid).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Callable, ClassVar, Sequence

import numpy as np

from wiros.arrays import ArrayGeometry
from wiros.bearing.algorithms.batch import (AnglePlan, DelayPlan, Scan2D, calibrated_sigma_batch, chunks,
                                            csi_power_and_snr, group_indices, scan_2d_batch)
from wiros.bearing.errors import BadCsi, BearingError, UnknownAlgorithm
from wiros.bearing.preprocess import Prepared
from wiros.bearing.types import Profile
from wiros.convention import SPEED_OF_LIGHT_M_S, fold_to_front, wrap_angle

SIGMA_FLOOR_RAD = np.deg2rad(0.1)  # residual model error


@dataclass(frozen=True)
class SigmaParams:
    """Uncertainty model constants (see :func:`calibrated_sigma`): multipath-bias gain ``kappa`` and a floor."""

    kappa: float = 1.0
    floor_rad: float = float(SIGMA_FLOOR_RAD)
    ambiguity_rel_std: float = 0.05


@dataclass
class Estimate:
    """One estimator output: angles in rad (convention of :mod:`wiros.convention`), 1-sigma in rad, the profile."""

    aoa_rad: float
    sigma_aoa_rad: float
    aod_rad: float | None = None
    sigma_aod_rad: float | None = None
    profile: Profile | None = None
    range_m: float | None = None      # relative path length of the chosen (direct) path, 2-D estimators only
    n_paths: int | None = None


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
    return np.nonzero(is_max)


def pick_direct_path_peaks(power: np.ndarray, strength: np.ndarray, grid: Grid, rel_threshold: float = 0.5,
                           max_peaks: int = 8) -> tuple[float, float, int, int]:
    """Direct path of a *pseudo-spectrum* (MUSIC/SpotFi): among its ``max_peaks`` highest local maxima, those whose
    ``strength`` (a beamformer power on the same grid, which spurious subspace peaks lack) is at least
    ``rel_threshold`` of the strongest candidate; the earliest in range wins. Falls back to the global maximum."""
    ii, jj = local_maxima_2d(power, grid.periodic)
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


MIN_VECTORISED = 3      # estimate_batch loops the per-window path below this many windows (measured: the vectorised
                        # path costs 1.3-2.7x a per-frame estimate for one frame, and gains from three on)

# make_vectors(windows, newest CSI (F, K, M, T), its Σ|h|² (F,)) -> (vectors (F, K, M, C), energy (F,), ok (F,))
MakeVectors = Callable[[list[list[Prepared]], np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


class BearingEstimator:
    """Base class. Subclasses set ``name``, ``profile_kind`` and implement :meth:`estimate_window`."""

    name: ClassVar[str] = ""
    profile_kind: ClassVar[str] = "aoa_range"
    uses_window: ClassVar[bool] = True
    sigma_params: ClassVar[SigmaParams] = SigmaParams()

    def __init__(self, array: ArrayGeometry, grid: Grid | None = None, direct_path_threshold: float = 0.5,
                 sigma_scale: float = 1.0, **options) -> None:
        self.array = array
        self.grid = grid or Grid.for_array(array)
        self.direct_path_threshold = float(direct_path_threshold)
        self.sigma_scale = float(sigma_scale)
        self.options = options
        self._conj_cache: dict = {}
        self._batch_cache: dict = {}
        self._chains_fit: dict[tuple[str, bytes], bool] = {}
        self._y_linear = bool(array.is_y_axis_linear)

    def positions(self, p: Prepared) -> np.ndarray:
        return self.array.positions_for(p.rx_chains)

    def select_window(self, window: Prepared | Sequence[Prepared]) -> list[Prepared]:
        """The frames of ``window`` (oldest first) the estimator uses: those on the newest frame's receive chains,
        channel and bandwidth (only the newest for single-frame estimators). Raises :class:`BadCsi` for an empty
        window or a newest frame whose chains do not fit the array."""
        frames = [window] if isinstance(window, Prepared) else list(window)
        if not frames:
            raise BadCsi("empty window", "empty_window")
        newest = frames[-1]
        key = (newest.rx_chains.dtype.str, newest.rx_chains.tobytes())
        fits = self._chains_fit.get(key)
        if fits is None:
            fits = self.array.has_chains(newest.rx_chains)
            if len(self._chains_fit) > 64:
                self._chains_fit.clear()
            self._chains_fit[key] = fits
        if not fits:
            raise BadCsi(f"frame chains {newest.rx_chains.tolist()} do not fit array {self.array.name!r} (chains "
                         f"{list(self.array.chains)})", "array_mismatch")
        if not self.uses_window or len(frames) == 1:
            return [newest]
        return [f for f in frames if np.array_equal(f.rx_chains, newest.rx_chains) and f.chan == newest.chan
                and f.bw_mhz == newest.bw_mhz]

    def estimate(self, window: Prepared | Sequence[Prepared], with_profile: bool = True) -> Estimate:
        """Estimate from one prepared frame or a window of them (oldest first)."""
        est = self.estimate_window(self.select_window(window), with_profile)
        if not np.isfinite(est.aoa_rad):
            raise BadCsi("estimator produced a non-finite angle", "nonfinite_estimate")
        est.aoa_rad = self.fold(est.aoa_rad)
        est.sigma_aoa_rad = float(min(np.pi, est.sigma_aoa_rad * self.sigma_scale))
        return est

    def estimate_batch(self, windows: Sequence[Prepared | Sequence[Prepared]],
                       with_profile: bool = False) -> list[Estimate | BearingError]:
        """:meth:`estimate` of many windows at once (e.g. every frame a node found queued, or a whole capture):
        one result per window, in order, each an :class:`Estimate` or the :class:`BearingError` that
        :meth:`estimate` would have raised for that window (a bad window never costs its neighbours).

        Estimators that gain from it implement :meth:`estimate_windows` in vectorised numpy; the others (and any
        batch of fewer than :data:`MIN_VECTORISED` windows) run the per-window :meth:`estimate_window` in a loop.
        Either way the results equal :meth:`estimate`'s up to rounding (tests/test_bearing_batch.py)."""
        out: list[Estimate | BearingError | None] = [None] * len(windows)
        jobs: list[int] = []
        selected: list[list[Prepared]] = []
        for i, window in enumerate(windows):
            try:
                selected.append(self.select_window(window))
                jobs.append(i)
            except BearingError as exc:
                out[i] = exc
        if len(selected) >= MIN_VECTORISED:
            results = self.estimate_windows(selected, with_profile)
        else:                       # too few to gain: the per-window path (a node's single queued frame, live)
            results = BearingEstimator.estimate_windows(self, selected, with_profile)
        good: list[Estimate] = []
        for i, res in zip(jobs, results):
            if isinstance(res, Estimate) and not np.isfinite(res.aoa_rad):
                res = BadCsi("estimator produced a non-finite angle", "nonfinite_estimate")
            out[i] = res
            if isinstance(res, Estimate):
                good.append(res)
        if good:
            theta = np.array([e.aoa_rad for e in good], float)
            folded = fold_to_front(theta) if self._y_linear else wrap_angle(theta)
            sigma = np.minimum(np.pi, np.array([e.sigma_aoa_rad for e in good], float) * self.sigma_scale)
            for e, a, s in zip(good, np.atleast_1d(folded).tolist(), sigma.tolist()):
                e.aoa_rad, e.sigma_aoa_rad = a, s
        return out      # type: ignore[return-value]   (every slot is filled above)

    def fold(self, theta: float) -> float:
        return float(fold_to_front(theta)) if self._y_linear else float(wrap_angle(theta))

    def estimate_window(self, frames: list[Prepared], with_profile: bool) -> Estimate:
        raise NotImplementedError

    def estimate_windows(self, windows: list[list[Prepared]], with_profile: bool) -> list[Estimate | BearingError]:
        """Batched :meth:`estimate_window` on windows already checked by :meth:`select_window`: one
        :class:`Estimate` (angle not yet folded or scaled) or :class:`BearingError` per window. This default loops;
        vectorised estimators override it."""
        out: list[Estimate | BearingError] = []
        for frames in windows:
            try:
                out.append(self.estimate_window(frames, with_profile))
            except BearingError as exc:
                out.append(exc)
        return out

    def estimate_windows_each(self, windows: list[list[Prepared]], with_profile: bool,
                              items: Sequence[int]) -> dict[int, Estimate | BearingError]:
        """The default (looped) :meth:`estimate_windows` on ``windows[i]`` for ``i`` in ``items``: the fallback of
        a vectorised implementation for windows it does not vectorise."""
        return dict(zip(items, BearingEstimator.estimate_windows(self, [windows[i] for i in items], with_profile)))

    # helpers shared by the 2-D estimators ------------------------------------------------------------------
    def steering(self, p: Prepared) -> tuple[np.ndarray, np.ndarray]:
        centre = float(np.mean(p.freqs_hz))
        return angle_steering(self.positions(p), self.grid.theta_rad, centre), \
            delay_steering(p.baseband_hz, self.grid.range_m)

    def conj_steering(self, p: Prepared) -> tuple[np.ndarray, np.ndarray]:
        """Conjugated (angle, delay) steering matrices, cached per (positions, channel, subcarriers, grid)."""
        key = (p.chan, p.bw_mhz, p.rx_chains.tobytes(), p.baseband_hz.size)
        hit = self._conj_cache.get(key)
        if hit is None:
            a, tau = self.steering(p)
            hit = (np.ascontiguousarray(a.conj()), np.ascontiguousarray(tau.conj()))
            if len(self._conj_cache) > 32:
                self._conj_cache.clear()
            self._conj_cache[key] = hit
        return hit

    def _profile_z(self, vectors: np.ndarray, p: Prepared) -> np.ndarray:
        """Matched-filter outputs z[θ, d, c] of X_c = vectors[c] (K, M): two contiguous GEMMs with the cached
        steering (delay matched filter on all chains and columns at once, then the angle beamformer)."""
        a_c, tau_c = self.conj_steering(p)
        c, k, m = vectors.shape
        x = np.ascontiguousarray(np.moveaxis(vectors, 0, -1)).reshape(k, m * c)     # (K, M·C)
        y = (tau_c.T @ x).reshape(-1, m, c)                                          # (n_range, M, C)
        y = np.ascontiguousarray(y.transpose(1, 0, 2)).reshape(m, -1)                # (M, n_range·C)
        return (a_c @ y).reshape(a_c.shape[0], -1, c)                                # (n_theta, n_range, C)

    def profile_2d_each(self, vectors: np.ndarray, p: Prepared) -> np.ndarray:
        """|Σ_km conj(A[θ,m] T[k,d]) X_c[k,m]|² for each X_c = vectors[c] (K, M): (C, n_theta, n_range)."""
        z = self._profile_z(vectors, p)
        return np.moveaxis(z.real ** 2 + z.imag ** 2, -1, 0)

    def profile_2d(self, vectors: np.ndarray, p: Prepared) -> np.ndarray:
        """Σ_c |Σ_km conj(A[θ,m] T[k,d]) X_c[k,m]|² for X_c = vectors[c] (K, M): (n_theta, n_range)."""
        z = np.ascontiguousarray(self._profile_z(vectors, p)).view(np.float64)       # (n_theta, n_range, 2C)
        return np.einsum("tdi,tdi->td", z, z)                                         # Σ_c |z|², one fused pass

    def finish_2d(self, power: np.ndarray, frames: list[Prepared], with_profile: bool, snr: float | None = None,
                  n_paths: int | None = None, strength: np.ndarray | None = None,
                  energy: float | None = None) -> Estimate:
        """Direct path + sigma from a 2-D profile. ``strength``: a beamformer power on the same grid, given for
        pseudo-spectra (the direct path is then chosen among the pseudo-spectrum's peaks, see
        :func:`pick_direct_path_peaks`). ``energy``: the value the (strength) profile would reach at a path that
        explains all the data (for the fit fraction of the uncertainty model)."""
        newest = frames[-1]
        if strength is None:
            theta, rng, i, j = pick_direct_path(power, self.grid, self.direct_path_threshold)
            curv_power = power
        else:
            theta, rng, i, j = pick_direct_path_peaks(power, strength, self.grid, self.direct_path_threshold)
            curv_power = strength
        if snr is None:
            snr = estimate_snr(newest.csi, newest.baseband_hz)
        fit = float(curv_power[i, j] / energy) if energy else None
        sigma = self.sigma_model(newest, theta, snr, len(frames), curv_power[:, j], i, fit)
        prof = Profile(power, self.grid.theta_rad, self.grid.range_m, "aoa_range") if with_profile else None
        return Estimate(theta, sigma, profile=prof, range_m=rng, n_paths=n_paths)

    # batched helpers (estimate_windows of the 2-D estimators) ------------------------------------------------
    def batch_key(self, frames: list[Prepared]) -> tuple:
        """Windows with equal keys are estimated together: same channel, bandwidth, receive chains and CSI shapes."""
        newest = frames[-1]
        shapes = tuple(f.csi.shape for f in frames) if self.uses_window else newest.csi.shape
        return newest.chan, newest.bw_mhz, newest.rx_chains.tobytes(), newest.baseband_hz.size, shapes

    def batch_plans(self, p: Prepared) -> tuple[DelayPlan, AnglePlan]:
        """The (delay, angle) plans of :mod:`wiros.bearing.algorithms.batch` for frames like ``p`` (cached)."""
        key = (p.chan, p.bw_mhz, p.rx_chains.tobytes(), p.baseband_hz.size)
        hit = self._batch_cache.get(key)
        if hit is None:
            hit = (DelayPlan.build(p.baseband_hz, self.grid.range_m),
                   AnglePlan.build(self.positions(p), self.grid.theta_rad, float(np.mean(p.freqs_hz))))
            if len(self._batch_cache) > 32:
                self._batch_cache.clear()
            self._batch_cache[key] = hit
        return hit

    def scan_2d_batch(self, vectors: np.ndarray, p: Prepared, full_power: bool = False) -> Scan2D:
        """Batched matched filter + direct path (:func:`~wiros.bearing.algorithms.batch.scan_2d_batch`) of
        ``vectors`` (F, K, M, C) of frames like ``p``; ``full_power`` keeps the float64 profiles."""
        delay, angle = self.batch_plans(p)
        grid = self.grid
        return scan_2d_batch(delay, angle, vectors, grid.theta_rad, grid.range_m, grid.periodic,
                             self.direct_path_threshold, full_power)

    def finish_2d_batch(self, scan: Scan2D, windows: list[list[Prepared]], with_profile: bool,
                        energy: np.ndarray, snr: np.ndarray | None) -> list[Estimate]:
        """Batched :meth:`finish_2d` (beamformer profiles) of windows of one :meth:`batch_key`: ``energy`` (F,) as
        in :meth:`finish_2d`, ``snr`` (F,) of the newest frames (None: computed per frame); ``scan.power`` is
        needed for profiles."""
        newest = windows[0][-1]
        grid = self.grid
        if snr is None:
            snr = np.array([estimate_snr(w[-1].csi, w[-1].baseband_hz) for w in windows])
        energy = np.asarray(energy, float)
        with np.errstate(divide="ignore", invalid="ignore"):
            fit = np.where(energy != 0, scan.peak / np.where(energy != 0, energy, 1.0), np.nan)
        n_snap = np.array([len(w) for w in windows], float) * newest.csi.shape[2]
        prm = self.sigma_params
        sigma = calibrated_sigma_batch(self.positions(newest), scan.theta_rad, newest.freqs_hz, snr, n_snap,
                                       grid.theta_rad, grid.periodic, scan.cut, scan.i, prm.kappa, prm.floor_rad,
                                       prm.ambiguity_rel_std, fit)
        out = []
        for f, (t, s, r) in enumerate(zip(scan.theta_rad.tolist(), sigma.tolist(), scan.range_m.tolist())):
            prof = None
            if with_profile and scan.power is not None:
                prof = Profile(np.ascontiguousarray(scan.power[:, f, :]), grid.theta_rad, grid.range_m, "aoa_range")
            out.append(Estimate(t, s, profile=prof, range_m=r))
        return out

    def batch_2d(self, windows: list[list[Prepared]], with_profile: bool,
                 make_vectors: MakeVectors) -> list[Estimate | BearingError]:
        """The shared body of the 2-D estimators' :meth:`estimate_windows`. Windows are grouped by
        :meth:`batch_key`; each group's matched filters run in chunks of
        :data:`~wiros.bearing.algorithms.batch.SUB_BATCH` frames (cache-sized), its direct-path sigma model once.
        ``make_vectors(windows, csi, csi_power)`` returns (vectors (F, K, M, C), energy (F,), ok (F,) bool) of a
        chunk (``csi``: the newest frames' CSI stacked, ``csi_power`` their ``Σ|h|²``); windows it marks not ok go
        through the per-window :meth:`estimate_window`."""
        out: list[Estimate | BearingError | None] = [None] * len(windows)
        for idx in group_indices(self.batch_key(w) for w in windows).values():
            kept: list[int] = []
            scans: list[Scan2D] = []
            energies: list[np.ndarray] = []
            snrs: list[np.ndarray | None] = []
            for part in chunks(idx):
                ws = [windows[i] for i in part]
                csi = np.stack([w[-1].csi for w in ws])
                csi_power, snr = csi_power_and_snr(csi, ws[0][-1].baseband_hz)
                vectors, energy, ok = make_vectors(ws, csi, csi_power)
                if not ok.all():
                    for i, res in self.estimate_windows_each(windows, with_profile,
                                                             [part[k] for k in np.flatnonzero(~ok)]).items():
                        out[i] = res
                    keep = np.flatnonzero(ok)
                    if keep.size == 0:
                        continue
                    part = [part[k] for k in keep]
                    vectors, energy, snr = vectors[keep], energy[keep], None if snr is None else snr[keep]
                scans.append(self.scan_2d_batch(vectors, windows[part[0]][-1], full_power=with_profile))
                kept += part
                energies.append(energy)
                snrs.append(snr)
            if not kept:
                continue
            snr_all = None if any(x is None for x in snrs) else np.concatenate(snrs)
            ests = self.finish_2d_batch(Scan2D.concatenate(scans), [windows[i] for i in kept], with_profile,
                                        np.concatenate(energies), snr_all)
            for i, est in zip(kept, ests):
                out[i] = est
        return out      # type: ignore[return-value]

    def sigma_model(self, p: Prepared, theta: float, snr: float, n_frames: int, cut: np.ndarray | None = None,
                    i_peak: int | None = None, fit_fraction: float | None = None) -> float:
        """1-sigma AoA of an estimate (see :func:`calibrated_sigma`)."""
        return calibrated_sigma(self.positions(p), theta, p.freqs_hz, snr, n_frames * p.csi.shape[2],
                                self.grid, cut, i_peak, self.sigma_params, fit_fraction)


REGISTRY: dict[str, type[BearingEstimator]] = {}


def register(cls: type[BearingEstimator]) -> type[BearingEstimator]:
    """Class decorator adding an estimator to the name -> class registry."""
    REGISTRY[cls.name] = cls
    return cls


def get_estimator(name: str) -> type[BearingEstimator]:
    try:
        return REGISTRY[name]
    except KeyError:
        raise UnknownAlgorithm(f"unknown bearing algorithm {name!r}; known: {sorted(REGISTRY)}") from None


def make_estimator(name: str, array: ArrayGeometry, **kwargs) -> BearingEstimator:
    """Instantiate a registered estimator by name."""
    return get_estimator(name)(array, **kwargs)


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
