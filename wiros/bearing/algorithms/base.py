"""The estimator base class, its :class:`Estimate` and the name -> class registry.

Every estimator consumes a *window* of :class:`~wiros.bearing.preprocess.Prepared` frames of one transmitter (oldest
first, the last is the newest; single-frame estimators use only the last) and returns an :class:`Estimate`. The grid,
steering and peak-picking math is in :mod:`wiros.bearing.algorithms.spectrum`, the uncertainty model in
:mod:`wiros.bearing.algorithms.sigma`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, ClassVar, Sequence

import numpy as np

from wiros.arrays import ArrayGeometry
from wiros.bearing.algorithms.batch import (AnglePlan, DelayPlan, Scan2D, chunk_frames, chunks, direct_path_cells,
                                            direct_path_from_cells, group_indices, scan_2d_batch)
from wiros.bearing.algorithms.sigma import SigmaParams, calibrated_sigma, estimate_snr
from wiros.bearing.algorithms.sigma_batch import calibrated_sigma_batch, csi_power_and_snr
from wiros.bearing.algorithms.spectrum import (Grid, angle_steering, delay_steering, pick_direct_path,
                                               pick_direct_path_peaks)
from wiros.bearing.errors import BadCsi, BearingError, UnknownAlgorithm
from wiros.bearing.preprocess import Prepared
from wiros.bearing.types import Profile
from wiros.convention import fold_to_front, wrap_angle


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
        rx = newest.rx_chains            # batched preprocessing shares one array per chain set: identity first
        return [f for f in frames if (f.rx_chains is rx or np.array_equal(f.rx_chains, rx)) and f.chan == newest.chan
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
            if isinstance(res, Estimate) and not math.isfinite(res.aoa_rad):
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
        return out      # type: ignore[return-value]  # every slot is filled above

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
        :meth:`batch_key`; each group's matched filters run in cache-sized chunks
        (:func:`~wiros.bearing.algorithms.batch.chunk_frames`), its θ cuts, refinements and sigma
        model once (:func:`~wiros.bearing.algorithms.batch.direct_path_from_cells`).
        ``make_vectors(windows, csi, csi_power)`` returns (vectors (F, K, M, C), energy (F,), ok (F,) bool) of a
        chunk (``csi``: the newest frames' CSI stacked, ``csi_power`` their ``Σ|h|²``); windows it marks not ok go
        through the per-window :meth:`estimate_window`."""
        out: list[Estimate | BearingError | None] = [None] * len(windows)
        for idx in group_indices(self.batch_key(w) for w in windows).values():
            kept: list[int] = []
            scans: list[Scan2D] = []
            cells: list[tuple[np.ndarray, np.ndarray]] = []
            energies: list[np.ndarray] = []
            snrs: list[np.ndarray | None] = []
            for part in chunks(idx, chunk_frames(windows[idx[0]][-1].csi.nbytes)):
                ws = [windows[i] for i in part]
                csi = np.stack([w[-1].csi for w in ws])
                csi_power, snr = csi_power_and_snr(csi, ws[0][-1].baseband_hz)
                vectors, energy, ok = make_vectors(ws, csi, csi_power)
                if not ok.all():
                    for i, res in self.estimate_windows_each(windows, with_profile,
                                                             [part[k] for k in np.flatnonzero(~ok).tolist()]).items():
                        out[i] = res
                    keep = np.flatnonzero(ok)
                    if keep.size == 0:
                        continue
                    part = [part[k] for k in keep.tolist()]
                    vectors, energy, snr = vectors[keep], energy[keep], None if snr is None else snr[keep]
                if with_profile:
                    scans.append(self.scan_2d_batch(vectors, windows[part[0]][-1], full_power=True))
                else:
                    delay, angle = self.batch_plans(windows[part[0]][-1])
                    cells.append(direct_path_cells(delay, angle, vectors, self.direct_path_threshold))
                kept += part
                energies.append(energy)
                snrs.append(snr)
            if not kept:
                continue
            present = [x for x in snrs if x is not None]
            snr_all = np.concatenate(present) if len(present) == len(snrs) else None
            if with_profile:
                scan = Scan2D.concatenate(scans)
            else:
                grid = self.grid
                j, coef3 = (np.concatenate([c[0] for c in cells]), np.concatenate([c[1] for c in cells], axis=1)) \
                    if len(cells) > 1 else cells[0]
                scan = direct_path_from_cells(self.batch_plans(windows[kept[0]][-1])[1], j, coef3, grid.theta_rad,
                                              grid.range_m, grid.periodic)
            ests = self.finish_2d_batch(scan, [windows[i] for i in kept], with_profile, np.concatenate(energies),
                                        snr_all)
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


__all__ = ["MIN_VECTORISED", "REGISTRY", "BearingEstimator", "Estimate", "Grid", "MakeVectors", "get_estimator",
           "make_estimator", "register"]
