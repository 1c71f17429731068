"""Track mode: a GTSAM fixed-lag smoother over robot positions with a random-walk motion prior.

Graph (native factors only): robot ``Point2`` keys ``X(k)`` at keyframes every ``keyframe_s``; each AP a ``Pose2``
key ``A(i)`` pinned by :func:`wiros.factors.known_pose_prior`; every new AP-side bearing is a robust
:func:`wiros.factors.ap_bearing_factor` (``BearingFactor2D``) on its keyframe; consecutive keyframes are joined by a
zero-mean ``BetweenFactorPoint2`` with ``σ = walk_sigma_m_rts · √Δt``. ``gtsam.IncrementalFixedLagSmoother`` keeps the
last ``lag_s`` seconds (AP keys get a fresh timestamp at every update so they are never marginalised).

Outlier gating: a bearing whose residual against the predicted position exceeds ``gate_sigmas`` times its predicted
spread is not added (counted in ``n_gated``). Lost rule (kidnap detection): when the inlier fraction over the last
``lost_window_s`` drops below ``lost_inlier_fraction`` (robust residuals blew up), or a snapshot fix computed from the
same bearings disagrees by more than ``lost_jump_m`` for ``lost_window_s``, the track is re-initialised from that
snapshot fix.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import A, X

from wiros.factors import ap_bearing_factor, known_pose_prior
from kidnapped.aps import AccessPoint
from kidnapped.config import LocalizerConfig
from kidnapped.snapshot import BearingArrays, _effective_sigma, snapshot_batch


@dataclass
class TrackResult:
    t: np.ndarray
    xy: np.ndarray
    sigma_xy: np.ndarray
    n_gated: int = 0
    n_used: int = 0
    reinit_times: list[float] = field(default_factory=list)


class TrackLocalizer:
    """Incremental tracker. Feed bearings in time order with :meth:`add_keyframe`; read :attr:`xy` / :attr:`sigma_xy`."""

    def __init__(self, aps: list[AccessPoint], cfg: LocalizerConfig) -> None:
        self.aps, self.cfg = aps, cfg
        self.k = -1
        self.t_last = None
        self.xy = None
        self.cov = None
        self.lost = True
        self.events: deque = deque()          # (t, inlier: bool)
        self.disagree_since = None
        self.n_gated = self.n_used = 0
        self.reinit_times: list[float] = []

    def _reset(self, t: float, xy: np.ndarray, sigma_m: float) -> None:
        cfg = self.cfg
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(0.01)
        params.relinearizeSkip = 1
        self.smoother = gtsam.IncrementalFixedLagSmoother(self.cfg.lag_s, params)
        self.t0 = t
        self.k += 1
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        for i, ap in enumerate(self.aps):
            pose = gtsam.Pose2(ap.xy_m[0], ap.xy_m[1], ap.yaw_rad)
            # Position surveyed; the array yaw is estimated online (AP yaw calibration error / bias).
            sig = np.array([1e-4, 1e-4, max(math.radians(cfg.ap_yaw_sigma_deg), 1e-6)])
            graph.add(gtsam.PriorFactorPose2(A(i), pose, gtsam.noiseModel.Diagonal.Sigmas(sig)))
            values.insert(A(i), pose)
        graph.add(gtsam.PriorFactorPoint2(X(self.k), xy, gtsam.noiseModel.Isotropic.Sigma(2, max(sigma_m, 0.5))))
        values.insert(X(self.k), np.asarray(xy, float))
        self._update(graph, values, [X(self.k)], t)
        self.t_last, self.lost = t, False
        self.events.clear()
        self.disagree_since = None

    def _update(self, graph, values, new_keys, t) -> None:
        stamps = gtsam.FixedLagSmootherKeyTimestampMap()
        rel = t - self.t0
        for i in range(len(self.aps)):
            stamps.insert((A(i), rel))
        for key in new_keys:
            stamps.insert((key, rel))
        self.smoother.update(graph, values, stamps)
        est = self.smoother.calculateEstimate()
        self.xy = np.asarray(est.atPoint2(X(self.k)))
        self.cov = np.asarray(self.smoother.marginalCovariance(X(self.k)))

    def add_keyframe(self, t: float, ap_index: np.ndarray, aoa_rad: np.ndarray, sigma_rad: np.ndarray,
                     snapshot_xy: np.ndarray | None, snapshot_sigma: float) -> None:
        """Close the keyframe at ``t`` with its new bearings; ``snapshot_xy`` is the snapshot fix at ``t`` (or None)."""
        cfg = self.cfg
        if self.lost:
            if snapshot_xy is not None and np.all(np.isfinite(snapshot_xy)):
                if self.t_last is not None:
                    self.reinit_times.append(t)
                self._reset(t, snapshot_xy, snapshot_sigma)
            return
        dt = max(t - self.t_last, 1e-3)
        prev = X(self.k)
        self.k += 1
        key = X(self.k)
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        walk = cfg.walk_sigma_m_rts * math.sqrt(dt)
        graph.add(gtsam.BetweenFactorPoint2(prev, key, np.zeros(2), gtsam.noiseModel.Isotropic.Sigma(2, walk)))
        values.insert(key, self.xy)
        pred_var = float(np.trace(self.cov)) / 2.0 + walk**2
        for a, aoa, sig in zip(ap_index, aoa_rad, sigma_rad):
            ap = self.aps[a]
            s_eff = float(_effective_sigma(np.array(aoa), np.array(sig), np.array(ap.linear), cfg))
            d = self.xy - np.asarray(ap.xy_m)
            rng = max(float(np.hypot(*d)), 0.3)
            res = math.remainder(math.atan2(d[1], d[0]) - ap.yaw_rad - aoa, 2 * math.pi)
            spread = math.sqrt(s_eff**2 + pred_var / rng**2)
            inlier = abs(res) <= cfg.gate_sigmas * spread
            self.events.append((t, inlier))
            if not inlier:
                self.n_gated += 1
                continue
            self.n_used += 1
            graph.add(ap_bearing_factor(A(int(a)), key, float(aoa), s_eff, robot="point", robust=cfg.robust
                                        if cfg.robust != "none" else None, robust_k=cfg.robust_k))
        self._update(graph, values, [key], t)
        self.t_last = t
        while self.events and self.events[0][0] < t - cfg.lost_window_s:
            self.events.popleft()
        self._check_lost(t, snapshot_xy)

    def _check_lost(self, t: float, snapshot_xy: np.ndarray | None) -> None:
        cfg = self.cfg
        if len(self.events) >= 8:
            frac = sum(1 for _, ok in self.events if ok) / len(self.events)
            if frac < cfg.lost_inlier_fraction:
                self.lost = True
                return
        if snapshot_xy is not None and np.all(np.isfinite(snapshot_xy)) \
                and np.hypot(*(snapshot_xy - self.xy)) > cfg.lost_jump_m:
            self.disagree_since = t if self.disagree_since is None else self.disagree_since
            if t - self.disagree_since >= cfg.lost_window_s:
                self.lost = True
        else:
            self.disagree_since = None


def track_batch(aps: list[AccessPoint], b: BearingArrays, cfg: LocalizerConfig) -> TrackResult:
    """Run the tracker over all bearings; one output per keyframe once initialised."""
    if len(b.t) == 0:
        return TrackResult(np.zeros(0), np.zeros((0, 2)), np.zeros(0))
    kf_times = np.arange(b.t[0] + cfg.keyframe_s, b.t[-1] + cfg.keyframe_s, cfg.keyframe_s)
    snap = snapshot_batch(aps, b, kf_times, cfg)
    tracker = TrackLocalizer(aps, cfg)
    bounds = np.searchsorted(b.t, kf_times, side="right")
    out_t, out_xy, out_s = [], [], []
    lo = 0
    for j, t in enumerate(kf_times):
        hi = bounds[j]
        sl = slice(lo, hi)
        lo = hi
        sx = snap.xy[j] if snap.n_aps[j] >= cfg.min_aps else None
        tracker.add_keyframe(float(t), b.ap_index[sl], b.aoa_rad[sl], b.sigma_rad[sl], sx, float(snap.sigma_xy[j]))
        if not tracker.lost and tracker.xy is not None:
            out_t.append(t)
            out_xy.append(tracker.xy)
            out_s.append(math.sqrt(max(float(np.trace(tracker.cov)) / 2.0, 0.0)))
    return TrackResult(np.asarray(out_t), np.asarray(out_xy).reshape(-1, 2), np.asarray(out_s),
                       tracker.n_gated, tracker.n_used, tracker.reinit_times)


__all__ = ["TrackLocalizer", "TrackResult", "track_batch"]
