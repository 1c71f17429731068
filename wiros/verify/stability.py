"""Measurement stability of a static link (WiROS paper Fig. 5): inter-antenna phase drift and jitter, magnitude.

Per frame (after :func:`wiros.bearing.preprocess.preprocess`: sub-band rotation, data subcarriers, timing-offset
removal) the phase of every receive chain relative to the first kept chain is taken at the centre subcarrier (the
kept subcarrier nearest DC that is a measured, not interpolated, value) of the first kept transmit stream, and the
magnitude of the first kept chain on every kept subcarrier.

Bounded memory: frames are accumulated into time bins (:class:`StabilityAccumulator`), never kept. A bin holds, per
chain, the count, a reference phase and the sums of the (small) phase deviations from it and of their squares, plus
the summed magnitudes. When there would be more than ``max_bins`` bins, the bin width doubles and neighbours merge,
so memory is O(max_bins · n_subcarriers) for any recording length.

Figures of merit (:func:`fit_drift`): the drift of each chain is the slope of a robust (Huber IRLS) linear fit of the
unwrapped bin-mean phase over time, in deg/hour; the jitter is the standard deviation of the per-frame residual about
that line, combining the within-bin spread and the bin means' residuals.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wiros.bearing.errors import BearingError
from wiros.bearing.preprocess import preprocess, subcarrier_plan
from wiros.csi.frames import N_CHAINS

DEFAULT_BIN_S = 1.0
DEFAULT_MAX_BINS = 512
HUBER_K = 1.5


def centre_index(bw_mhz: int) -> int:
    """Index (into the kept subcarriers of ``bw_mhz``) of the measured subcarrier nearest DC."""
    plan = subcarrier_plan(bw_mhz)
    order = np.argsort(np.abs(plan.k) + 0.1 * (plan.k > 0), kind="stable")     # prefer the lower on a tie
    interpolated = set(plan.interp_pos.tolist())
    return int(next(i for i in order if int(i) not in interpolated))


@dataclass
class _Bin:
    n: np.ndarray                    # (4,) frames per chain
    ref: np.ndarray                  # (4,) reference phase, rad
    sum_d: np.ndarray                # (4,) Σ deviation from ref
    sum_d2: np.ndarray               # (4,) Σ deviation²
    mag_sum: np.ndarray              # (n_sub,) Σ |h| of the magnitude chain
    n_frames: int = 0
    t_sum: float = 0.0

    def merge(self, other: "_Bin") -> None:
        have = other.n > 0
        fresh = have & (self.n == 0)
        self.ref[fresh] = other.ref[fresh]
        delta = np.angle(np.exp(1j * (other.ref - self.ref)))
        delta[~have] = 0.0
        self.sum_d2 += other.sum_d2 + 2 * delta * other.sum_d + other.n * delta ** 2
        self.sum_d += other.sum_d + other.n * delta
        self.n += other.n
        self.mag_sum += other.mag_sum
        self.n_frames += other.n_frames
        self.t_sum += other.t_sum


@dataclass
class StabilitySeries:
    """Binned series of one link: bin times, per-chain mean relative phase (unwrapped, deg), within-bin variance,
    counts, the magnitude spectrogram (bins x subcarriers, dB) and its subcarrier numbers."""

    t_s: np.ndarray
    phase_deg: np.ndarray            # (B, 4), NaN where a chain had no frames
    within_var_deg2: np.ndarray      # (B, 4)
    counts: np.ndarray               # (B, 4)
    magnitude_db: np.ndarray         # (B, n_sub)
    subcarriers: np.ndarray          # (n_sub,)
    bin_s: float
    chains: list[int] = field(default_factory=list)   # chains with data (0 = the reference)
    ref_chain: int = 0               # phase reference, also the magnitude chain


class StabilityAccumulator:
    """Bounded-memory binned statistics of one link (one rx_id, transmitter, channel and bandwidth)."""

    def __init__(self, bw_mhz: int, bin_s: float = DEFAULT_BIN_S, max_bins: int = DEFAULT_MAX_BINS) -> None:
        self.bw_mhz = int(bw_mhz)
        self.bin_s = float(bin_s)
        self.max_bins = max(8, int(max_bins))
        self.ci = centre_index(self.bw_mhz)
        self.k = subcarrier_plan(self.bw_mhz).k
        self.t0: float | None = None
        self.t_last: float | None = None
        self.bins: dict[int, _Bin] = {}
        self.n_frames = 0
        self.drops: dict[str, int] = {}
        self.ref_chain: int | None = None

    def _bin(self, t: float) -> _Bin:
        assert self.t0 is not None, "set by the first frame"
        idx = int(np.floor((t - self.t0) / self.bin_s))
        b = self.bins.get(idx)
        if b is None:
            z = np.zeros(N_CHAINS)
            b = self.bins[idx] = _Bin(z.copy(), z.copy(), z.copy(), z.copy(), np.zeros(self.k.size))
            while len(self.bins) > self.max_bins:
                self._coarsen()
                b = self.bins[int(np.floor((t - self.t0) / self.bin_s))]
        return b

    def _coarsen(self) -> None:
        self.bin_s *= 2.0
        merged: dict[int, _Bin] = {}
        for idx in sorted(self.bins):
            b = self.bins[idx]
            if idx // 2 in merged:
                merged[idx // 2].merge(b)
            else:
                merged[idx // 2] = b
        self.bins = merged

    def add(self, frame) -> bool:
        """Accumulate one frame; False (and a counted drop) when its CSI is unusable."""
        try:
            p = preprocess(frame)
        except BearingError as exc:
            reason = getattr(exc, "reason", "bad_csi")
            self.drops[reason] = self.drops.get(reason, 0) + 1
            return False
        if self.ref_chain is None:
            self.ref_chain = int(p.rx_chains[0])
        if self.ref_chain not in p.rx_chains:
            self.drops["reference_chain_missing"] = self.drops.get("reference_chain_missing", 0) + 1
            return False
        t = float(p.t)
        if self.t0 is None:
            self.t0 = t
        if t < self.t0:
            self.drops["time_before_start"] = self.drops.get("time_before_start", 0) + 1
            return False
        h = p.csi[:, :, 0]                                             # first kept stream (K, M)
        ref_pos = int(np.flatnonzero(p.rx_chains == self.ref_chain)[0])
        rel = h[self.ci] * np.conj(h[self.ci, ref_pos])
        phase = np.angle(rel)
        b = self._bin(t)
        for j, chain in enumerate(p.rx_chains.tolist()):
            if rel[j] == 0:
                continue
            if b.n[chain] == 0:
                b.ref[chain] = phase[j]
            d = float(np.angle(np.exp(1j * (phase[j] - b.ref[chain]))))
            b.n[chain] += 1
            b.sum_d[chain] += d
            b.sum_d2[chain] += d * d
        b.mag_sum += np.abs(h[:, ref_pos])
        b.n_frames += 1
        b.t_sum += t
        self.n_frames += 1
        self.t_last = t if self.t_last is None else max(self.t_last, t)
        return True

    def series(self) -> StabilitySeries:
        """The binned series (bins in time order; phases unwrapped along time)."""
        idx = sorted(self.bins)
        bins = [self.bins[i] for i in idx]
        n = np.array([b.n for b in bins]).reshape(-1, N_CHAINS)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean_d = np.array([b.sum_d for b in bins]).reshape(-1, N_CHAINS) / n
            var = np.array([b.sum_d2 for b in bins]).reshape(-1, N_CHAINS) / n - mean_d ** 2
            mag = np.array([b.mag_sum / max(b.n_frames, 1) for b in bins]).reshape(-1, self.k.size)
            mag_db = 20 * np.log10(np.where(mag > 0, mag, np.nan))
        ref = np.array([b.ref for b in bins]).reshape(-1, N_CHAINS)
        phase = np.angle(np.exp(1j * (ref + np.nan_to_num(mean_d))))
        chains = [c for c in range(N_CHAINS) if n[:, c].sum() > 0]
        out = np.full(phase.shape, np.nan)
        for c in chains:
            ok = n[:, c] > 0
            out[ok, c] = np.unwrap(phase[ok, c])
        t = np.array([b.t_sum / max(b.n_frames, 1) for b in bins])
        return StabilitySeries(t, np.rad2deg(out), np.maximum(var, 0) * (180.0 / np.pi) ** 2, n, mag_db,
                               np.asarray(self.k), self.bin_s, chains, self.ref_chain or 0)


@dataclass
class ChainStability:
    chain: int
    drift_deg_per_hour: float
    jitter_deg: float
    wander_deg: float                # RMS of the bin means about the fit
    n_frames: int


def robust_line(t: np.ndarray, y: np.ndarray, w: np.ndarray, iters: int = 20) -> tuple[float, float, np.ndarray]:
    """Huber-IRLS weighted line ``y ≈ a + b t``; returns (a, b, final robust weights)."""
    tc = t - np.average(t, weights=w)
    rw = np.ones_like(y)
    a = b = 0.0
    for _ in range(iters):
        ww = w * rw
        a_new = np.sum(ww * y) / np.sum(ww)
        denom = np.sum(ww * tc * tc)
        b_new = np.sum(ww * tc * (y - a_new)) / denom if denom > 0 else 0.0
        r = y - a_new - b_new * tc
        scale = 1.4826 * np.median(np.abs(r)) + 1e-9
        rw = np.minimum(1.0, HUBER_K * scale / np.maximum(np.abs(r), 1e-300))
        done = abs(b_new - b) < 1e-12 and abs(a_new - a) < 1e-9
        a, b = a_new, b_new
        if done:
            break
    return a - b * np.average(t, weights=w), b, rw


def fit_drift(series: StabilitySeries) -> list[ChainStability]:
    """Drift (deg/h) and jitter (deg) of every chain relative to the reference chain (see module docstring)."""
    out = []
    for c in series.chains:
        if c == series.ref_chain:
            continue
        ok = series.counts[:, c] > 0
        if ok.sum() < 3:
            continue
        t, y, n = series.t_s[ok], series.phase_deg[ok, c], series.counts[ok, c]
        a, b, _ = robust_line(t, y, n.astype(float))
        r = y - (a + b * t)
        within = np.nan_to_num(series.within_var_deg2[ok, c])
        jitter = float(np.sqrt(np.sum(n * (within + r * r)) / np.sum(n)))
        wander = float(np.sqrt(np.average(r * r, weights=n)))
        out.append(ChainStability(c, float(b * 3600.0), jitter, wander, int(n.sum())))
    return out


__all__ = ["ChainStability", "StabilityAccumulator", "StabilitySeries", "centre_index", "fit_drift", "robust_line"]
