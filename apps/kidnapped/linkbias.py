"""Per-link bearing bias, calibrated online from the bearings themselves (issue #15).

Real AoA errors are biased per link: each AP keeps its own offset (its array yaw as surveyed, plus the room's
multipath) for long stretches; on the WiROS recording the four links sit at +6, -7.5, -1.5 and -7.5 deg for the whole
run. One snapshot cannot see such an offset, but a stream of fixes from places spread over the room can: with more
APs than the two unknowns of a position, a link that is off by a constant leaves the same signed residual wherever the
robot is, while the slow and fast parts of its error change sign as the robot moves.

:class:`LinkBiasCalibrator` keeps one summary per AP and ``link_bias_epoch_s`` (the median AoA of its bearings in that
epoch) over the last ``link_bias_horizon_s`` and re-solves, every ``link_bias_update_s``, the joint problem "one free
position per epoch + one bias per link" by alternation, warm-started from the previous solution: positions from the
bias-corrected summaries (:func:`kidnapped.snapshot.snapshot_rows`, no prior, so a kidnap does not disturb it), then
each bias as the Cauchy-weighted mean of its link's residuals, with the residuals' robust scale learnt from the data
and a ``link_bias_prior_deg`` prior shrinking it toward the surveyed yaw. The residuals of one link are correlated
over ``link_bias_corr_s``, so the prior is weighed against one independent sample per correlation time, not one per
epoch. :func:`calibrate_bearings` runs it causally over a recording: every bearing is corrected by the estimate of the
last update before it.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from wiros.convention import local_bearing, wrap_angle_array

from kidnapped.aps import AccessPoint
from kidnapped.config import LocalizerConfig
from kidnapped.snapshot import BearingArrays, snapshot_rows

#: alternations (positions, then biases) per update; warm-started, so the solution keeps converging over updates
_ALTERNATIONS = 3
#: Gauss-Newton iterations of a warm-started position (from its previous solution)
_WARM_ITERATIONS = 4
#: Cauchy constant of the bias means, in robust sigmas of the link's residuals
_BIAS_CAUCHY_K = 3.0


class LinkBiasCalibrator:
    """Online per-AP bias of the local AoA (rad, to be subtracted from the measured AoA); see the module docs."""

    def __init__(self, aps: list[AccessPoint], cfg: LocalizerConfig) -> None:
        self.aps, self.cfg = aps, cfg
        # the fixes of the calibration: one summary per AP and epoch, sample-and-hold off (no age), plain
        self._solve_cfg = replace(cfg, per_ap="latest", per_ap_weight="each", min_aps=3)
        self.bias_rad = np.zeros(len(aps))
        self.bias_sigma_rad = np.full(len(aps), math.radians(cfg.link_bias_prior_deg))
        self.n_updates = 0
        self._t: list[float] = []
        self._aoa: list[np.ndarray] = []       # (A,) median local AoA per epoch, NaN = no bearing
        self._sigma: list[np.ndarray] = []
        self._xy: list[np.ndarray] = []        # (2,) last solved position of each epoch, NaN = not solved yet
        self._pending: list[tuple[float, int, float, float]] = []
        self._epoch_end: float | None = None
        self._next_update: float | None = None

    def add(self, t: np.ndarray, ap_index: np.ndarray, aoa_rad: np.ndarray, sigma_rad: np.ndarray) -> None:
        """Feed bearings (in time order, at or after everything fed before); epochs close as time passes them."""
        cfg = self.cfg
        for tt, a, z, s in zip(np.asarray(t, float), np.asarray(ap_index, int), np.asarray(aoa_rad, float),
                               np.asarray(sigma_rad, float)):
            if self._epoch_end is None:
                self._epoch_end = tt + cfg.link_bias_epoch_s
                self._next_update = tt + cfg.link_bias_update_s
            while tt >= self._epoch_end:
                self._close_epoch()
            self._pending.append((tt, int(a), z, s))

    def advance(self, t: float) -> bool:
        """Close the epochs that ended by ``t`` and re-calibrate if an update is due; True when it updated."""
        if self._epoch_end is None or self._next_update is None:
            return False
        while t >= self._epoch_end:
            self._close_epoch()
        if t < self._next_update:
            return False
        self._next_update = t + self.cfg.link_bias_update_s
        self._update()
        return True

    def _close_epoch(self) -> None:
        assert self._epoch_end is not None
        n = len(self.aps)
        aoa, sig = np.full(n, np.nan), np.full(n, np.nan)
        if self._pending:
            rows = np.array(self._pending)
            for a in range(n):
                m = rows[:, 1] == a
                if m.any():       # median about the first angle: an AP's bearings may straddle +-pi
                    z = rows[m, 2]
                    aoa[a] = float(wrap_angle_array(z[0] + np.median(wrap_angle_array(z - z[0]))))
                    sig[a] = float(np.median(rows[m, 3]))
        if np.isfinite(aoa).sum() >= 3:
            self._t.append(self._epoch_end)
            self._aoa.append(aoa)
            self._sigma.append(sig)
            self._xy.append(np.full(2, np.nan))
        self._pending = []
        self._epoch_end += self.cfg.link_bias_epoch_s
        while self._t and self._t[0] < self._epoch_end - self.cfg.link_bias_horizon_s:
            self._t.pop(0)
            self._aoa.pop(0)
            self._sigma.pop(0)
            self._xy.pop(0)

    def _update(self) -> None:
        cfg = self.cfg
        if len(self._t) < cfg.link_bias_min_epochs:
            return
        t = np.array(self._t)
        aoa, sig = np.array(self._aoa), np.array(self._sigma)
        valid = np.isfinite(aoa)
        aoa0, sig0 = np.where(valid, aoa, 0.0), np.where(valid, sig, 1.0)
        prior = math.radians(cfg.link_bias_prior_deg)
        per_indep = max(cfg.link_bias_corr_s / cfg.link_bias_epoch_s, 1.0)
        bias = self.bias_rad.copy()
        bias_sigma = self.bias_sigma_rad.copy()
        xy = np.array(self._xy)
        for _ in range(_ALTERNATIONS):
            xy = self._positions(t, aoa0 - bias, sig0, valid, xy)
            ok = np.isfinite(xy[:, 0])
            if ok.sum() < cfg.link_bias_min_epochs:
                return
            for a, ap in enumerate(self.aps):
                m = ok & valid[:, a]
                if m.sum() < cfg.link_bias_min_epochs:
                    continue
                pred = local_bearing(np.asarray(ap.xy_m), ap.yaw_rad, xy[m])
                r = wrap_angle_array(aoa[m, a] - pred)
                med = float(np.median(r))
                scale = max(1.4826 * float(np.median(np.abs(r - med))), math.radians(0.5))
                b = med
                for _ in range(5):
                    w = 1.0 / (1.0 + ((r - b) / (_BIAS_CAUCHY_K * scale)) ** 2)
                    # the prior counts against one independent residual per correlation time
                    lam = (scale / prior) ** 2 * per_indep
                    b = float((w * r).sum() / (w.sum() + lam))
                bias[a] = b
                bias_sigma[a] = scale / math.sqrt(w.sum() / per_indep + (scale / prior) ** 2)
        self.bias_rad, self.bias_sigma_rad = bias, bias_sigma
        self._xy = list(xy)
        self.n_updates += 1

    def _positions(self, t: np.ndarray, aoa: np.ndarray, sigma: np.ndarray, valid: np.ndarray,
                   xy_prev: np.ndarray) -> np.ndarray:
        """Fixes ``(N, 2)`` of the epoch summaries ``aoa``/``sigma``/``valid`` ``(N, A)``: multi-start for epochs never
        solved (NaN in ``xy_prev``), a few iterations from the previous position for the others."""
        cfg = self._solve_cfg
        xy = np.full((len(t), 2), np.nan)
        new = ~np.isfinite(xy_prev[:, 0])
        if new.any():
            xy[new] = snapshot_rows(self.aps, t[new], aoa[new], sigma[new], valid[new], cfg).xy
        old = ~new
        if old.any():
            xy[old] = snapshot_rows(self.aps, t[old], aoa[old], sigma[old], valid[old],
                                    replace(cfg, n_iter=_WARM_ITERATIONS), starts_xy=xy_prev[old]).xy
        return xy


def calibrate_bearings(aps: list[AccessPoint], b: BearingArrays, cfg: LocalizerConfig) -> BearingArrays:
    """``b`` with each AP's AoAs corrected by its causal bias estimate (:class:`LinkBiasCalibrator`: each bearing by
    the estimate of the last update strictly before it); ``b`` itself when ``cfg.link_bias == "none"``."""
    if cfg.link_bias == "none" or len(b.t) == 0:
        return b
    cal = LinkBiasCalibrator(aps, cfg)
    out = b.aoa_rad.copy()
    step = cfg.link_bias_update_s
    edges = np.arange(b.t[0] + step, b.t[-1] + step, step)
    bounds = np.searchsorted(b.t, edges, side="left")
    lo = 0
    for edge, hi in zip(edges, bounds):
        out[lo:hi] = b.aoa_rad[lo:hi] - cal.bias_rad[b.ap_index[lo:hi]]
        cal.add(b.t[lo:hi], b.ap_index[lo:hi], b.aoa_rad[lo:hi], b.sigma_rad[lo:hi])
        cal.advance(float(edge))
        lo = hi
    out[lo:] = b.aoa_rad[lo:] - cal.bias_rad[b.ap_index[lo:]]
    return BearingArrays(b.t, b.ap_index, out, b.sigma_rad)


__all__ = ["LinkBiasCalibrator", "calibrate_bearings"]
