"""Bearing errors against ground truth: calibration efficacy (paper Fig. 7b) and accuracy per algorithm (Fig. 8a).

Ground truth is the expected AoA of the transmitter at its known map position seen from the receiver's pose at each
frame's time (:func:`wiros.bearing.calibration.expected_aoa`). The frames of calibration and test runs are kept as
preprocessed (uncalibrated) CSI in a :class:`Decimator`: at most ``cap`` frames per (run, transmitter, rx_id,
channel, bandwidth), evenly spread over the run whatever its length (the stride doubles when the cap is reached).

Errors are ``wrap(estimate − truth)``; for a y-axis linear array the truth is first folded into the half-plane it
resolves (:func:`wiros.convention.fold_to_front`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from wiros.arrays import ArrayGeometry
from wiros.bearing.algorithms import make_estimator
from wiros.bearing.calibration import Calibration, calibrate_wireless, expected_aoa
from wiros.bearing.errors import BearingError, CalibrationError
from wiros.bearing.preprocess import Prepared, apply_calibration
from wiros.convention import fold_to_front, wrap_angle

DEFAULT_CAP = 300


class Decimator:
    """Keep at most ``cap`` items of a stream, evenly strided over all of it (items 0, s, 2s, ...)."""

    def __init__(self, cap: int = DEFAULT_CAP) -> None:
        self.cap = max(2, int(cap))
        self.stride = 1
        self.seen = 0
        self.items: list = []

    def wants(self) -> bool:
        """Whether the next item would be kept (call :meth:`offer` either way)."""
        return self.seen % self.stride == 0

    def offer(self, make: Callable[[], object]) -> None:
        if self.wants():
            item = make()
            if item is not None:
                self.items.append(item)
                if len(self.items) > self.cap:
                    self.items = self.items[::2]
                    self.stride *= 2
        self.seen += 1


@dataclass
class Sample:
    """One preprocessed frame and its truth."""

    prepared: Prepared
    rssi_dbm: float | None
    truth_rad: float = float("nan")


@dataclass
class Group:
    """Frames of one (run, transmitter, rx_id, centre channel, bw)."""

    run_index: int
    txmac: str
    rx_id: str
    chan: int
    bw_mhz: int
    samples: list[Sample] = field(default_factory=list)
    n_seen: int = 0

    @property
    def key(self) -> tuple[str, int, int]:
        return (self.rx_id, self.chan, self.bw_mhz)


def error_rad(estimate_rad: np.ndarray | float, truth_rad: np.ndarray | float, array: ArrayGeometry) -> np.ndarray:
    """Signed bearing error, wrapped; truth folded to the front half-plane for y-axis linear arrays."""
    truth = fold_to_front(truth_rad) if array.is_y_axis_linear else truth_rad
    return np.asarray(wrap_angle(np.asarray(estimate_rad) - np.asarray(truth)))


def attach_truth(group: Group, poses: np.ndarray, tx_xy: tuple[float, float], mount_yaw_rad: float) -> int:
    """Set each sample's expected AoA; drops samples outside the poses' time span. Returns how many were dropped."""
    if not group.samples:
        return 0
    t = np.array([s.prepared.t for s in group.samples])
    aoa, inside = expected_aoa(poses, t, tx_xy, mount_yaw_rad)
    kept = []
    for s, a, ok in zip(group.samples, aoa, inside):
        if ok:
            s.truth_rad = float(a)
            kept.append(s)
    dropped = len(group.samples) - len(kept)
    group.samples = kept
    return dropped


def calibrate_group(group: Group, array: ArrayGeometry) -> Calibration:
    """Wireless calibration from a calibration run's frames (raises :class:`CalibrationError`)."""
    if len(group.samples) < 10:
        raise CalibrationError(f"only {len(group.samples)} usable frames with ground truth (need 10)")
    cal, _ = calibrate_wireless([s.prepared for s in group.samples], np.array([s.truth_rad for s in group.samples]),
                                array, group.rx_id)
    return cal


def _calibrated(p: Prepared, cal: Calibration | None, rx_id: str) -> Prepared:
    if cal is None:
        return p
    q = Prepared(p.csi.copy(), p.rx_chains, p.tx_chains, p.chan, p.bw_mhz, p.freqs_hz, p.baseband_hz, p.t)
    return apply_calibration(q, cal, rx_id=rx_id)


def errors_deg(samples: list[Sample], estimator, array: ArrayGeometry, cal: Calibration | None, rx_id: str,
               timings: list[float] | None = None) -> np.ndarray:
    """Absolute bearing errors (deg) of ``estimator`` on the samples, optionally calibrated. Frames the estimator
    rejects are left out. ``timings`` collects the CPU time of each estimate (s)."""
    out = []
    for s in samples:
        p = _calibrated(s.prepared, cal, rx_id)
        t0 = time.process_time()
        try:
            est = estimator.estimate([p])
        except BearingError:
            continue
        if timings is not None:
            timings.append(time.process_time() - t0)
        if np.isfinite(est.aoa_rad):
            out.append(abs(float(np.rad2deg(error_rad(est.aoa_rad, s.truth_rad, array)))))
    return np.asarray(out)


def error_stats(err_deg: np.ndarray) -> dict:
    """Median, p90, mean and count of absolute errors (None when empty)."""
    if err_deg.size == 0:
        return {"n": 0, "median_deg": None, "p90_deg": None, "mean_deg": None}
    return {"n": int(err_deg.size), "median_deg": float(np.median(err_deg)),
            "p90_deg": float(np.percentile(err_deg, 90)), "mean_deg": float(np.mean(err_deg))}


def algorithm_accuracy(samples: list[tuple[Sample, Calibration | None, str]], array: ArrayGeometry,
                       algorithms: list[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per algorithm: (absolute errors deg, CPU seconds per packet) on the same samples."""
    out = {}
    for name in algorithms:
        est = make_estimator(name, array)
        errs: list[float] = []
        times: list[float] = []
        for s, cal, rx_id in samples:
            e = errors_deg([s], est, array, cal, rx_id, times)
            errs.extend(e.tolist())
        out[name] = (np.asarray(errs), np.asarray(times))
    return out


__all__ = ["DEFAULT_CAP", "Decimator", "Group", "Sample", "algorithm_accuracy", "attach_truth", "calibrate_group",
           "error_rad", "error_stats", "errors_deg"]
