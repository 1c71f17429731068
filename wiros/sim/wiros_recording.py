"""The WiROS forward-localization recording that :mod:`wiros.sim.bearing_errors` is fitted to, and the error
statistics the fit and the bench compare (issue #15 item 1).

:func:`load_wiros_recording` rebuilds, per AP, the true and the estimated AoA on the recording's 50 Hz clock and the
robot's cumulative path length; :func:`error_statistics` summarises per-link AoA errors along distance travelled
(pooled median and p90, autocorrelation length, bias spread, long-window drift, mirror-flip fraction). Only the
recording's files are read, nothing is kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from wiros.errors import InputFileError
from wiros.sim.bearing_errors import fold_front_deg, wrap_deg

WIROS_APS = ("149", "151", "225", "227")
ACF_STEP_M = 0.05            # distance grid of the autocorrelation estimate
ACF_MAX_LAG_M = 20.0
WINDOW_M = 10.0              # "long window" of the bias-drift statistic
MIRROR_MIN_DEG = 30.0        # below this |θ| a mirror flip is indistinguishable from an ordinary error


@dataclass(frozen=True)
class WirosRecording:
    """The forward-localization recording, rebuilt: per AP the true and estimated AoA (rad) on the 50 Hz clock.

    ``distance_m`` is the robot's cumulative path length (path from the least-squares intersection of the 4 true
    bearings ``yaw_i + gnd_i``); ``updated[i]`` marks the rows where AP i's estimate changed value (a subset of the
    real updates: an update that repeats the grid value is invisible).
    """

    t_s: np.ndarray
    distance_m: np.ndarray
    aps: tuple[str, ...]
    true_rad: tuple[np.ndarray, ...]
    pred_rad: tuple[np.ndarray, ...]
    updated: tuple[np.ndarray, ...]


def load_wiros_recording(data_dir: str | Path) -> WirosRecording:
    """Read ``gnd/gnd_<ap>.npz`` and ``pred/<ap>-synced_aoa.npz`` of the 4 APs from ``data_dir``."""
    data_dir = Path(data_dir)
    gnd, pred = [], []
    for ap in WIROS_APS:
        for rel in (f"gnd/gnd_{ap}.npz", f"pred/{ap}-synced_aoa.npz"):
            if not (data_dir / rel).is_file():
                raise InputFileError(data_dir / rel, "file not found")
        gnd.append(np.load(data_dir / f"gnd/gnd_{ap}.npz"))
        pred.append(np.load(data_dir / f"pred/{ap}-synced_aoa.npz")["aoa"].astype(float))
    t = np.asarray(gnd[0]["t"], dtype=float)
    normal_sum = np.zeros((len(t), 2, 2))
    rhs = np.zeros((len(t), 2))
    for g in gnd:
        bearing = float(g["yaw"]) + g["gnd"]
        nrm = np.stack([-np.sin(bearing), np.cos(bearing)], axis=1)
        normal_sum += nrm[:, :, None] * nrm[:, None, :]
        rhs += nrm * (nrm @ np.asarray(g["xy"], dtype=float))[:, None]
    xy = np.linalg.solve(normal_sum, rhs[..., None])[..., 0]
    dist = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    updated = tuple(np.concatenate([[True], np.diff(p) != 0]) for p in pred)
    return WirosRecording(t, dist, WIROS_APS, tuple(np.asarray(g["gnd"], dtype=float) for g in gnd), tuple(pred),
                          updated)


def hold_at_updates(values: np.ndarray, updated: np.ndarray) -> np.ndarray:
    """Sample-and-hold: ``values`` (one per True in ``updated``) repeated until the next update."""
    idx = np.cumsum(np.asarray(updated, dtype=bool)) - 1
    return np.asarray(values)[np.maximum(idx, 0)]


def mirrored_mask(true_rad: np.ndarray, measured_rad: np.ndarray) -> np.ndarray:
    """Measurements that reported the end-fire mirror: |θ| >= 30° (front-folded) and closer to -θ than to θ."""
    th = fold_front_deg(np.rad2deg(true_rad))
    me = np.rad2deg(np.asarray(measured_rad, dtype=float))
    return (np.abs(th) >= MIRROR_MIN_DEG) & (np.abs(wrap_deg(me + th)) < np.abs(wrap_deg(me - th)))


def on_distance_grid(x: np.ndarray, distance_m: np.ndarray, step_m: float = ACF_STEP_M) -> np.ndarray:
    """Values held (last sample at or before) on a uniform distance grid."""
    d = np.asarray(distance_m, dtype=float)
    grid = np.arange(d[0], d[-1], step_m)
    idx = np.searchsorted(d, grid, side="right") - 1
    return np.asarray(x, dtype=float)[np.clip(idx, 0, len(d) - 1)]


def autocorrelation(x: np.ndarray, max_lag: int) -> np.ndarray:
    """Biased sample autocorrelation (mean removed) at lags 0..max_lag-1 (FFT)."""
    x = np.asarray(x, dtype=float) - np.mean(x)
    n = len(x)
    f = np.fft.rfft(x, 2 * n)
    r = np.fft.irfft(f * np.conj(f))[:max_lag] / n
    return r / r[0] if r[0] > 0 else np.zeros(max_lag)


def acf_length_m(acf: np.ndarray, step_m: float = ACF_STEP_M) -> float:
    """First distance (linearly interpolated) at which the autocorrelation falls below 1/e."""
    below = np.flatnonzero(acf < 1.0 / math.e)
    if len(below) == 0:
        return float("inf")
    k = int(below[0])
    if k == 0:
        return 0.0
    frac = (acf[k - 1] - 1.0 / math.e) / (acf[k - 1] - acf[k])
    return float((k - 1 + frac) * step_m)


def error_statistics(true_rad: Sequence[np.ndarray], measured_rad: Sequence[np.ndarray],
                     distance_m: np.ndarray | Sequence[np.ndarray]) -> dict:
    """The statistics the bench compares, from per-link true and measured AoAs along distance travelled.

    Errors are ``wrap(measured - true)`` in degrees. Keys: ``median_deg``/``p90_deg``/``ratio`` of the pooled
    |error|; ``acf_len_m`` (the pooled autocorrelation, i.e. the per-link curves averaged, falls below 1/e) and
    ``acf_len_link_m`` (per link); ``bias_spread_deg`` = std (ddof=1) over links of each link's median signed
    error; ``window_spread_deg`` = std over all 10 m windows (every link) of the window-mean error;
    ``mirror_frac`` = fraction of measurements with |θ| >= 30° that report the mirror (:func:`mirrored_mask`);
    ``median_link_deg`` per link.
    """
    n_links = len(true_rad)
    dists = [np.asarray(distance_m)] * n_links if isinstance(distance_m, np.ndarray) else list(distance_m)
    errs = [wrap_deg(np.rad2deg(np.asarray(m) - np.asarray(t))) for t, m in zip(true_rad, measured_rad)]
    pooled = np.abs(np.concatenate(errs))
    max_lag = int(ACF_MAX_LAG_M / ACF_STEP_M)
    acfs: list[np.ndarray] = []
    windows: list[np.floating] = []
    for e, d in zip(errs, dists):
        acfs.append(autocorrelation(on_distance_grid(e, d), max_lag))
        edges = np.arange(d[0], d[-1] + WINDOW_M, WINDOW_M)
        which = np.searchsorted(edges, d, side="right") - 1
        windows.extend(e[which == w].mean() for w in range(len(edges) - 1) if np.any(which == w))
    eligible = np.concatenate([np.abs(fold_front_deg(np.rad2deg(t))) >= MIRROR_MIN_DEG for t in true_rad])
    mirrored = np.concatenate([mirrored_mask(t, m) for t, m in zip(true_rad, measured_rad)])
    med = float(np.median(pooled))
    p90 = float(np.percentile(pooled, 90))
    return {
        "median_deg": med, "p90_deg": p90, "ratio": p90 / med,
        "acf_len_m": acf_length_m(np.mean(acfs, axis=0)),
        "acf_len_link_m": [acf_length_m(a) for a in acfs],
        "bias_spread_deg": float(np.std([np.median(e) for e in errs], ddof=1)) if n_links > 1 else 0.0,
        "window_spread_deg": float(np.std(windows, ddof=1)) if len(windows) > 1 else 0.0,
        "mirror_frac": float(mirrored.sum() / max(eligible.sum(), 1)),
        "median_link_deg": [float(np.median(np.abs(e))) for e in errs],
    }


__all__ = ["ACF_MAX_LAG_M", "ACF_STEP_M", "MIRROR_MIN_DEG", "WINDOW_M", "WIROS_APS", "WirosRecording",
           "acf_length_m", "autocorrelation", "error_statistics", "hold_at_updates", "load_wiros_recording",
           "mirrored_mask", "on_distance_grid"]
