"""Stale-calibration detection: notice that a receiver's hardware offsets changed (a router reboot) after its
calibration was made, from the calibrated CSI alone.

Why this works: a correct calibration removes the per-chain phase/delay factors, so the inter-chain phases of a
frame are those of a plane wave on the array (plus multipath). A reboot re-draws the offsets; the old correction then
leaves random per-chain phases, which no steering vector fits. Per frame the monitor computes the *steering fit*

    q = max_θ |a(θ)ᴴ w|² / M²,   w_m = z_m / |z_m|,   z_m = Σ_k Σ_tx h[k, m, tx] · conj(h[k, 0, tx])

(1 for a perfect plane wave, about 0.4–0.9 for random phases on a 4-element array). Per receiver key
(rx_id, chan, bw) it learns a baseline (median and 5th percentile of q over the first ``learn_frames`` frames) and
then flags the key **stale** when, within ``suspect_frames`` frames after a gap in that key's stream of at least
``min_gap_s`` (a reboot always leaves one: the router is offline and must be reconfigured), the median of the last
``window`` frames falls below ``baseline_p05 - margin``. A stale key becomes fresh again only if q returns above the
threshold for a whole window (so a gap that was not a reboot, followed by a short stretch of bad geometry, clears).

Limits (measured in tests/test_reliability_stale_calibration.py on the simulator): a re-draw that happens to be
nearly consistent with a plane wave (about 1 in 8 on the ULA) is not detected; a calibration that was already stale
when loaded is not detected (the baseline is learned from it). State is bounded (``max_keys`` keys, LRU).
"""

from __future__ import annotations

from collections import OrderedDict, deque
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from wiros.arrays import ArrayGeometry
from wiros.bearing.preprocess import Prepared

_SPEED_OF_LIGHT_M_S = 299_792_458.0
_N_THETA = 361


@lru_cache(maxsize=64)
def _steering(positions: tuple, f0_hz: float) -> np.ndarray:
    """(M, n_theta) plane-wave phases for unit directions over the full circle at frequency ``f0_hz``."""
    pos = np.asarray(positions, dtype=float)
    theta = np.linspace(-np.pi, np.pi, _N_THETA, endpoint=False)
    k = 2 * np.pi * f0_hz / _SPEED_OF_LIGHT_M_S
    return np.exp(1j * k * (pos[:, 0:1] * np.cos(theta) + pos[:, 1:2] * np.sin(theta)))


def steering_fit(p: Prepared, array: ArrayGeometry) -> float | None:
    """The steering fit q of one preprocessed frame (see module docstring); None when it cannot be computed."""
    h = np.asarray(p.csi)
    if h.ndim != 3 or h.shape[1] < 2:
        return None
    z = np.einsum("kmt,kt->m", h, np.conj(h[:, 0, :]))
    mag = np.abs(z)
    if not np.all(np.isfinite(mag)) or np.any(mag <= 0):
        return None
    w = z / mag
    if not array.has_chains(p.rx_chains):
        return None
    pos = array.positions_for(p.rx_chains)
    a = _steering(tuple(map(tuple, np.round(pos, 6))), float(np.round(np.mean(p.freqs_hz), -3)))
    m = w.size
    return float(np.max(np.abs(np.conj(a).T @ w)) ** 2 / m ** 2)


@dataclass
class _KeyState:
    learn: list = field(default_factory=list)
    threshold: float | None = None
    baseline_median: float | None = None
    recent: deque = field(default_factory=lambda: deque(maxlen=20))
    last_t: float | None = None
    frames_since_gap: int | None = None       # None: no gap seen since the baseline was learned
    stale: bool = False
    stale_since_t: float | None = None
    stale_count: int = 0


class CalibrationMonitor:
    """Per-key steering-fit monitor (see module docstring). ``observe`` returns True when the key turned stale."""

    def __init__(self, array: ArrayGeometry, *, learn_frames: int = 50, window: int = 20, min_gap_s: float = 1.0,
                 suspect_frames: int = 200, margin: float = 0.02, max_keys: int = 64) -> None:
        self.array = array
        self.learn_frames = max(5, int(learn_frames))
        self.window = max(3, int(window))
        self.min_gap_s = float(min_gap_s)
        self.suspect_frames = max(self.window, int(suspect_frames))
        self.margin = float(margin)
        self.max_keys = max(1, int(max_keys))
        self._keys: OrderedDict[tuple, _KeyState] = OrderedDict()

    def _state(self, key: tuple) -> _KeyState:
        st = self._keys.pop(key, None)
        if st is None:
            st = _KeyState(recent=deque(maxlen=self.window))
        self._keys[key] = st
        while len(self._keys) > self.max_keys:
            self._keys.popitem(last=False)
        return st

    def observe(self, key: tuple, p: Prepared) -> bool:
        """Feed one *calibrated* frame of ``key``; True exactly when this frame made the key stale."""
        q = steering_fit(p, self.array)
        if q is None:
            return False
        st = self._state(key)
        t = float(p.t)
        gap = st.last_t is not None and t - st.last_t >= self.min_gap_s
        st.last_t = t
        if st.threshold is None:
            st.learn.append(q)
            if len(st.learn) >= self.learn_frames:
                arr = np.asarray(st.learn)
                st.baseline_median = float(np.median(arr))
                st.threshold = float(np.percentile(arr, 5)) - self.margin
                st.learn = []
            return False
        if gap:
            st.frames_since_gap = 0
            st.recent.clear()
        st.recent.append(q)
        if st.frames_since_gap is not None:
            st.frames_since_gap += 1
        full = len(st.recent) >= self.window
        median = float(np.median(st.recent)) if full else None
        if st.stale:
            if median is not None and median >= st.threshold:
                st.stale, st.stale_since_t = False, None
            return False
        if (median is not None and st.frames_since_gap is not None and st.frames_since_gap <= self.suspect_frames
                and median < st.threshold):
            st.stale, st.stale_since_t = True, t
            st.stale_count += 1
            return True
        if st.frames_since_gap is not None and st.frames_since_gap > self.suspect_frames:
            st.frames_since_gap = None
        return False

    def is_stale(self, key: tuple) -> bool:
        st = self._keys.get(key)
        return bool(st is not None and st.stale)

    def state(self, key: tuple) -> str:
        """``"stale"``, ``"learning"`` (baseline not yet known), ``"ok"`` or ``"unknown"`` (never observed)."""
        st = self._keys.get(key)
        if st is None:
            return "unknown"
        if st.stale:
            return "stale"
        return "learning" if st.threshold is None else "ok"

    @property
    def n_keys(self) -> int:
        return len(self._keys)


__all__ = ["CalibrationMonitor", "steering_fit"]
