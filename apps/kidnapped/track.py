"""Track mode: a GTSAM fixed-lag smoother over robot positions with a motion prior and online AP-yaw calibration.

Graph: robot ``Point2`` keys ``X(k)`` at keyframes every ``keyframe_s``; each AP a ``Pose2`` key ``A(i)`` whose
position is pinned and whose array yaw has a ``ap_yaw_sigma_deg`` prior (self-calibrated online: a yaw error of a few
degrees is the dominant systematic error at 5-10 m range); every new AP-side bearing is a robust
:func:`wiros.factors.ap_bearing_factor` (``BearingFactor2D``) on its keyframe. Motion prior (``motion``):

- ``random_walk``: ``BetweenFactorPoint2(X(k-1), X(k), 0, σ = walk_sigma_m_rts·√Δt)``;
- ``constant_velocity``: velocity keys ``V(k)`` (Point2), ``x_k = x_{k-1} + v_{k-1}·Δt`` (a small linear
  CustomFactor, σ = ``walk_sigma_m_rts·√Δt``) and ``v_k = v_{k-1}`` (σ = ``accel_sigma_m_s2·√Δt``), with a
  ``speed_prior_m_s`` prior on the first velocity.

``gtsam.IncrementalFixedLagSmoother`` keeps the last ``lag_s`` seconds (AP keys get a fresh timestamp at every update
so they are never marginalised). The reported fix of keyframe ``k`` is its smoothed estimate ``output_lag_s`` later
(0 = causal/filtered), stamped with the keyframe's own time.

**Odometry** (``track_odometry: auto`` and odometry given, :class:`Odometry`): once a segment's path spans
``odom_heading_extent_m`` (RMS radius), the heading of the odometry frame in the map is fitted (the rotation of the
odometry path onto the segment's snapshot fixes, robustly) and the segment is re-seeded at the track's estimate with
``Pose2`` keyframes joined by ``BetweenFactorPose2`` odometry edges (sigmas ``odom_sigma_*``, as the SLAM back end's),
over a longer window (``odom_lag_s``). Real AoA errors persist for metres of travel, so within a keyframe an AP's
bearings are one measurement (their median), and it counts ``1/κ`` of an independent one, κ from the distance the
odometry travelled since that AP's previous one (``bearing_corr_length_m`` / ``bearing_corr_frac``, the real-error
model's slow part, as in the SLAM back end); the gate still tests each bearing. The reported covariance is then the
smoother's (the correlation is modelled; no snapshot floor). Without odometry, or before the heading is known, the
motion prior above. A keyframe without odometry coasts on the random walk (counted in ``n_odom_gaps``).

Outlier gating: a bearing whose residual against the predicted position exceeds ``gate_sigmas`` times its predicted
spread is not added (counted in ``n_gated``). Lost rule (kidnap detection): when the inlier fraction over the last
``lost_window_s`` drops below ``lost_inlier_fraction`` (robust residuals blew up), or a snapshot fix computed from the
same bearings disagrees by more than ``lost_jump_m`` for ``lost_window_s``, the track is declared lost and re-started
from the next snapshot fix. Through a gap in the bearings the track coasts on the motion prior and its covariance
grows with it. The AP yaw estimates survive a re-start (they describe the APs, not the robot).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import A, V, X

from wiros.factors import ap_bearing_factor
from wiros.factors.noise import correlated_count
from wiros.planar import rigid_fit_2d, rotation_2d, world_xy_cov
from kidnapped.aps import AccessPoint
from kidnapped.config import LocalizerConfig
from kidnapped.snapshot import BearingArrays, _effective_sigma, snapshot_batch

#: extra yaw sigma added to a carried-over AP yaw estimate at a re-start (a wrong calibration must stay correctable)
_YAW_CARRY_INFLATION_RAD = math.radians(1.0)
#: fewest fixes (keyframes) a heading fit of the odometry frame uses
_HEADING_MIN_PAIRS = 10
#: floor of the fitted heading's sigma (rad)
_HEADING_SIGMA_MIN_RAD = math.radians(5.0)
#: an odometry gap's coasting edge: yaw sigma = this turn rate (rad/s) x the keyframe interval
_GAP_YAW_RATE_RAD_S = 1.0


@dataclass
class Odometry:
    """Wheel odometry: stamps ``t`` (s, increasing) and poses (N, 3) x, y, yaw (m, m, rad) in the odometry frame."""

    t: np.ndarray
    poses: np.ndarray

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=float).reshape(-1)
        self.poses = np.asarray(self.poses, dtype=float).reshape(-1, 3)
        if len(self.t) != len(self.poses):
            raise ValueError(f"odometry: {len(self.t)} stamps for {len(self.poses)} poses")
        self._yaw = np.unwrap(self.poses[:, 2]) if len(self.t) else np.zeros(0)

    def at(self, t: float, max_gap_s: float = 0.5) -> np.ndarray | None:
        """The pose at ``t``, linearly interpolated; None outside the stamps or across a gap over ``max_gap_s``."""
        if len(self.t) == 0 or not self.t[0] <= t <= self.t[-1]:
            return None
        j = int(np.searchsorted(self.t, t, side="left"))
        if j > 0 and self.t[j] - self.t[j - 1] > max_gap_s and self.t[j] != t:
            return None
        return np.array([np.interp(t, self.t, self.poses[:, 0]), np.interp(t, self.t, self.poses[:, 1]),
                         math.remainder(float(np.interp(t, self.t, self._yaw)), 2 * math.pi)])


def fit_heading(map_xy: np.ndarray, odom_xy: np.ndarray, sigma_m: float) -> tuple[float, float] | None:
    """The rotation (rad) that maps the odometry path ``odom_xy`` (N, 2) onto the fixes ``map_xy`` (Procrustes,
    one Cauchy re-weighting against outlying fixes) and its sigma; None when the path has no extent."""
    extent = float(np.sqrt(np.mean(np.sum((odom_xy - odom_xy.mean(axis=0)) ** 2, axis=1))))
    if extent <= 0:
        return None
    w = np.ones(len(odom_xy))
    for _ in range(2):
        phi, shift, _ = rigid_fit_2d(odom_xy, map_xy, w)
        res = np.linalg.norm(map_xy - (odom_xy @ rotation_2d(phi).T + shift), axis=1)
        scale = max(1.4826 * float(np.median(res)), 1e-3)
        w = 1.0 / (1.0 + (res / (2.0 * scale)) ** 2)
    return phi, max(sigma_m / extent, _HEADING_SIGMA_MIN_RAD)




@dataclass
class TrackResult:
    t: np.ndarray
    xy: np.ndarray
    sigma_xy: np.ndarray
    cov: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 2)))
    n_gated: int = 0
    n_used: int = 0
    reinit_times: list[float] = field(default_factory=list)
    lost_times: list[float] = field(default_factory=list)
    yaw: np.ndarray = field(default_factory=lambda: np.zeros(0))       # robot heading (rad, map), NaN = unknown
    yaw_var: np.ndarray = field(default_factory=lambda: np.zeros(0))   # its variance (rad²), NaN = unknown


def _cv_error(dt: float):
    """CustomFactor error ``x_k − x_{k−1} − v_{k−1}·dt`` on keys (X(k−1), V(k−1), X(k))."""
    eye = np.eye(2)

    def err(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        k0, kv, k1 = this.keys()
        e = np.asarray(values.atPoint2(k1)) - np.asarray(values.atPoint2(k0)) - dt * np.asarray(values.atPoint2(kv))
        if H is not None:
            H[0], H[1], H[2] = -eye, -dt * eye, eye
        return e

    return err


class TrackLocalizer:
    """Incremental tracker. Feed keyframes in time order with :meth:`add_keyframe`; read :attr:`xy` / :attr:`cov`
    (newest keyframe) or :meth:`lagged` (the smoothed estimate ``output_lag_s`` back)."""

    def __init__(self, aps: list[AccessPoint], cfg: LocalizerConfig) -> None:
        self.aps, self.cfg = aps, cfg
        self.k = -1
        self.t_last: float | None = None
        self.xy: np.ndarray | None = None
        self.cov: np.ndarray | None = None
        self.lost = True
        self.events: deque = deque()          # (t, inlier: bool)
        self.disagree_since: float | None = None
        self.n_gated = self.n_used = 0
        self.n_solver_failures = 0            # smoother updates gtsam refused (ill-conditioned): track restarted
        self.reinit_times: list[float] = []
        self.lost_times: list[float] = []
        self.kf: deque = deque()              # (t, k) of keyframes still inside the smoother window
        # per keyframe: the snapshot fix's covariance there, added to what the smoother reports (see reported_cov)
        self.cov_floor: dict[int, np.ndarray] = {}
        self._floor = np.zeros((2, 2))
        self.k_first = 0                      # first keyframe of the current track segment
        # AP yaw calibration (rad) and its sigma, carried across re-starts
        self.ap_yaw = np.array([a.yaw_rad for a in aps], dtype=float)
        self.ap_yaw_sigma = np.full(len(aps), max(math.radians(cfg.ap_yaw_sigma_deg), 1e-6))
        # per-AP whitened innovations |res| / sigma, for the adaptive noise scale (also carried across re-starts)
        self.innov: list[deque] = [deque(maxlen=max(cfg.adaptive_window, 1)) for _ in aps]
        self._yaw_at_start = (self.ap_yaw.copy(), self.ap_yaw_sigma.copy())
        # odometry (see the module docs): the segment's keyframes are Pose2 when odom_mode
        self.odom_mode = False
        self.odom_prev: np.ndarray | None = None         # odometry pose at the previous keyframe
        self.odom_dist_m = 0.0                           # distance the odometry travelled (m)
        self.ap_last_dist_m = np.full(len(aps), -math.inf)
        self.heading_pairs: list[tuple[np.ndarray, np.ndarray, float]] = []   # (fix xy, odometry xy, fix sigma)
        self.n_odom_gaps = 0
        self.lagged_k = -1
        self._marginals: dict[int, np.ndarray] = {}   # of the current smoother state (see _marginal)

    def noise_scale(self, ap: int) -> float:
        """Robust scale (1.4826·MAD about 0) of AP ``ap``'s recent whitened innovations, clipped to [0.5, 4];
        1 until ``adaptive_window / 4`` innovations are in (or with ``adaptive_sigma`` off)."""
        n_min = max(self.cfg.adaptive_window // 4, 1)
        if not self.cfg.adaptive_sigma or len(self.innov[ap]) < n_min:
            return 1.0
        scales = [float(np.median(q)) for q in self.innov if len(q) >= n_min]
        # relative: the nominal sigma keeps the overall level (gating, balance with the motion prior)
        rel = float(np.median(self.innov[ap])) / math.exp(float(np.mean(np.log(np.maximum(scales, 1e-9)))))
        return float(np.clip(rel, 0.5, 4.0))

    @property
    def cv(self) -> bool:
        return self.cfg.motion == "constant_velocity"

    @property
    def window_s(self) -> float:
        """The smoother's lag (s) in the current segment."""
        return self.cfg.odom_lag_s if self.odom_mode else self.cfg.lag_s

    def _xy(self, est: gtsam.Values, k: int) -> np.ndarray:
        return np.asarray(est.atPose2(X(k)).translation() if self.odom_mode else est.atPoint2(X(k)), dtype=float)

    def _xy_cov(self, est: gtsam.Values, k: int) -> np.ndarray:
        """Keyframe ``k``'s 2x2 position marginal in the map frame (a Pose2's is in its body frame)."""
        cov = self._marginal(k)
        return world_xy_cov(est.atPose2(X(k)).theta(), cov) if self.odom_mode else cov

    def _marginal(self, k: int) -> np.ndarray:
        """Keyframe ``k``'s marginal covariance from the current smoother state (once per update: the position
        and the heading of an output read the same one)."""
        if k not in self._marginals:
            self._marginals[k] = np.asarray(self.smoother.marginalCovariance(X(k)))
        return self._marginals[k]

    def _reset(self, t: float, xy: np.ndarray, sigma_m: float, yaw: float | None = None,
               yaw_sigma: float = math.pi, odom_pose: np.ndarray | None = None) -> None:
        """Start a segment at ``xy``; with ``yaw`` (the robot's map heading) and ``odom_pose`` an odometry one."""
        cfg = self.cfg
        self.odom_mode = yaw is not None and odom_pose is not None
        self.odom_prev = odom_pose if self.odom_mode else None
        if not self.odom_mode:     # the AP yaws a motion-prior segment starts from (see _try_odometry)
            self._yaw_at_start = (self.ap_yaw.copy(), self.ap_yaw_sigma.copy())
        self.ap_last_dist_m[:] = -math.inf
        self.heading_pairs.clear()
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(0.01)
        params.relinearizeSkip = 1
        self.smoother = gtsam.IncrementalFixedLagSmoother(self.window_s, params)
        self.t0 = t
        self.k += 1
        self.k_first = self.k
        self.kf.clear()
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        for i, ap in enumerate(self.aps):
            pose = gtsam.Pose2(ap.xy_m[0], ap.xy_m[1], float(self.ap_yaw[i]))
            sig = np.array([1e-4, 1e-4, float(self.ap_yaw_sigma[i])])
            graph.add(gtsam.PriorFactorPose2(A(i), pose, gtsam.noiseModel.Diagonal.Sigmas(sig)))
            values.insert(A(i), pose)
        if self.odom_mode:
            assert yaw is not None
            pose = gtsam.Pose2(float(xy[0]), float(xy[1]), float(yaw))
            sig = np.array([max(sigma_m, 0.5), max(sigma_m, 0.5), yaw_sigma])
            graph.add(gtsam.PriorFactorPose2(X(self.k), pose, gtsam.noiseModel.Diagonal.Sigmas(sig)))
            values.insert(X(self.k), pose)
        else:
            graph.add(gtsam.PriorFactorPoint2(X(self.k), xy, gtsam.noiseModel.Isotropic.Sigma(2, max(sigma_m, 0.5))))
            values.insert(X(self.k), np.asarray(xy, float))
        keys = [X(self.k)]
        if self.cv and not self.odom_mode:
            graph.add(gtsam.PriorFactorPoint2(V(self.k), np.zeros(2),
                                              gtsam.noiseModel.Isotropic.Sigma(2, max(cfg.speed_prior_m_s, 1e-3))))
            values.insert(V(self.k), np.zeros(2))
            keys.append(V(self.k))
        if not self._update(graph, values, keys, t):
            self.t_last, self.lost = t, True
            return
        self.t_last, self.lost = t, False
        self.events.clear()
        self.disagree_since = None

    def _update(self, graph, values, new_keys, t) -> bool:
        """One smoother step; False (counted in ``n_solver_failures``) when gtsam refuses the system as
        ill-conditioned (IndeterminateSystemException, a RuntimeError)."""
        stamps = gtsam.FixedLagSmootherKeyTimestampMap()
        rel = t - self.t0
        for i in range(len(self.aps)):
            stamps.insert((A(i), rel))
        for key in new_keys:
            stamps.insert((key, rel))
        self._marginals.clear()
        try:
            self.smoother.update(graph, values, stamps)
            est = self.smoother.calculateEstimate()
            cov = self._xy_cov(est, self.k)
        except RuntimeError:
            self.n_solver_failures += 1
            return False
        self.est = est
        self.xy = self._xy(est, self.k)
        self.cov = cov
        self.kf.append((t, self.k))
        self.cov_floor[self.k] = self._floor
        while self.kf and self.kf[0][0] < t - 0.9 * self.window_s:
            self.cov_floor.pop(self.kf.popleft()[1], None)
        return True

    def reported_cov(self, k: int | None = None, cov: np.ndarray | None = None) -> np.ndarray:
        """The covariance to report for keyframe ``k`` (default the newest): the smoother's marginal plus, with
        ``cfg.track_cov_floor == "snapshot"``, the snapshot fix's covariance at that keyframe. The smoother treats
        every bearing as independent, but real AoA errors persist for metres and are biased per link: within the
        lag they do not average, so the estimate is about as uncertain as one snapshot of one bearing per AP."""
        k = self.k if k is None else k
        base = self.cov if cov is None else cov
        assert base is not None, "no covariance before the first keyframe"
        if self.cfg.track_cov_floor != "snapshot" or self.odom_mode:   # odometry: correlation is modelled
            return base
        return base + self.cov_floor.get(k, self._floor)

    def _save_ap_yaws(self) -> None:
        for i in range(len(self.aps)):
            try:
                yaw = self.est.atPose2(A(i)).theta()
                var = float(np.asarray(self.smoother.marginalCovariance(A(i)))[2, 2])
            except RuntimeError:
                continue
            prior = math.radians(self.cfg.ap_yaw_sigma_deg)
            self.ap_yaw[i] = yaw
            self.ap_yaw_sigma[i] = min(math.sqrt(max(var, 0.0) + _YAW_CARRY_INFLATION_RAD**2), max(prior, 1e-6))

    def heading(self, k: int | None = None) -> tuple[float, float] | None:
        """``(yaw, variance)`` (rad, rad²) of keyframe ``k``'s robot heading in the map (default the newest): known
        in an odometry segment only (AP-side bearings do not see the heading); None otherwise."""
        k = self.k if k is None else k
        if not self.odom_mode or self.lost or k < self.k_first:
            return None
        try:
            return float(self.est.atPose2(X(k)).theta()), float(self._marginal(k)[2, 2])
        except RuntimeError:                 # marginalised already
            return None

    def lagged(self) -> tuple[float, np.ndarray, np.ndarray] | None:
        """``(t, xy, cov)`` of the newest keyframe at least ``output_lag_s`` old, from the current smoothed estimate
        (the newest keyframe when the lag is 0 or the segment is younger than the lag); None when lost. The
        keyframe's index is left in :attr:`lagged_k` (for :meth:`heading`)."""
        if self.lost or self.xy is None or self.t_last is None:
            return None
        target = self.t_last - self.cfg.output_lag_s
        t_k, k = self.kf[-1]
        for tt, kk in reversed(self.kf):
            if tt <= target + 1e-9:
                t_k, k = tt, kk
                break
        else:
            t_k, k = self.kf[0]
        self.lagged_k = k
        if k == self.k:
            return t_k, self.xy, self.reported_cov()
        try:
            return t_k, self._xy(self.est, k), self.reported_cov(k, self._xy_cov(self.est, k))
        except RuntimeError:
            return t_k, self.xy, self.reported_cov()

    def add_keyframe(self, t: float, ap_index: np.ndarray, aoa_rad: np.ndarray, sigma_rad: np.ndarray,
                     snapshot_xy: np.ndarray | None, snapshot_sigma: float,
                     snapshot_cov: np.ndarray | None = None, odom_pose: np.ndarray | None = None) -> None:
        """Close the keyframe at ``t`` with its new bearings; ``snapshot_xy`` is the snapshot fix at ``t`` (or None),
        ``snapshot_cov`` its covariance (kept as the floor of the reported covariance, see :meth:`reported_cov`),
        ``odom_pose`` the odometry's (x, y, yaw) at ``t`` (or None; see the module docs)."""
        cfg = self.cfg
        if cfg.track_odometry == "none" or (odom_pose is not None and not np.all(np.isfinite(odom_pose))):
            odom_pose = None
        snap_ok = snapshot_xy is not None and bool(np.all(np.isfinite(snapshot_xy)))
        if snapshot_cov is not None and np.all(np.isfinite(snapshot_cov)):
            self._floor = np.asarray(snapshot_cov, dtype=float)
        if self.lost:
            if snap_ok:
                assert snapshot_xy is not None
                if self.t_last is not None:
                    self.reinit_times.append(t)
                self._reset(t, snapshot_xy, snapshot_sigma)
                if not self.lost and odom_pose is not None:
                    self.heading_pairs.append((np.asarray(snapshot_xy, float), odom_pose[:2].copy(), snapshot_sigma))
            return
        assert self.t_last is not None and self.xy is not None and self.cov is not None   # set by _reset
        dt = max(t - self.t_last, 1e-3)
        prev = self.k
        self.k += 1
        key = X(self.k)
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        walk = cfg.walk_sigma_m_rts * math.sqrt(dt)
        keys = [key]
        odom_step_m = 0.0
        if self.odom_mode:
            if odom_pose is not None and self.odom_prev is not None:
                delta = gtsam.Pose2(*self.odom_prev).between(gtsam.Pose2(*odom_pose))
                odom_step_m = math.hypot(delta.x(), delta.y())
                sxy = max(cfg.odom_sigma_xy_per_m * odom_step_m, cfg.odom_sigma_min_xy_m)
                syaw = max(cfg.odom_sigma_yaw_per_rad * abs(delta.theta()) + cfg.odom_sigma_yaw_per_m * odom_step_m,
                           cfg.odom_sigma_min_yaw_rad)
                sigmas = np.array([sxy, sxy, syaw])
            else:                                          # an odometry gap: coast on the random walk
                self.n_odom_gaps += 1
                delta = gtsam.Pose2()
                sigmas = np.array([walk, walk, _GAP_YAW_RATE_RAD_S * dt])
            self.odom_prev = odom_pose if odom_pose is not None else self.odom_prev
            graph.add(gtsam.BetweenFactorPose2(X(prev), key, delta, gtsam.noiseModel.Diagonal.Sigmas(sigmas)))
            guess = self.est.atPose2(X(prev)).compose(delta)
            values.insert(key, guess)
            pred = np.array([guess.x(), guess.y()])
            pred_var = float(np.trace(self.cov)) / 2.0 + float(sigmas[0]) ** 2
        elif self.cv:
            v_prev = np.asarray(self.est.atPoint2(V(prev)))
            graph.add(gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(2, walk), [X(prev), V(prev), key],
                                         _cv_error(dt)))
            graph.add(gtsam.BetweenFactorPoint2(V(prev), V(self.k), np.zeros(2),
                                                gtsam.noiseModel.Isotropic.Sigma(2, cfg.accel_sigma_m_s2 * math.sqrt(dt))))
            pred = self.xy + v_prev * dt
            values.insert(key, pred)
            values.insert(V(self.k), v_prev)
            keys.append(V(self.k))
            pred_var = float(np.trace(self.cov)) / 2.0 + walk**2
        else:
            pred = self.xy
            graph.add(gtsam.BetweenFactorPoint2(X(prev), key, np.zeros(2), gtsam.noiseModel.Isotropic.Sigma(2, walk)))
            values.insert(key, pred)
            pred_var = float(np.trace(self.cov)) / 2.0 + walk**2
        self.odom_dist_m += odom_step_m
        robust = cfg.robust if cfg.robust != "none" else None
        kept: dict[int, list[tuple[float, float]]] = {}
        for a, aoa, sig in zip(ap_index, aoa_rad, sigma_rad):
            ap = self.aps[a]
            s_nom = float(_effective_sigma(np.array(aoa), np.array(sig), np.array(ap.linear), cfg))
            s_eff = s_nom * self.noise_scale(int(a))
            d = pred - np.asarray(ap.xy_m)
            rng = max(float(np.hypot(*d)), 0.3)
            res = math.remainder(math.atan2(d[1], d[0]) - self.ap_yaw[a] - aoa, 2 * math.pi)
            self.innov[int(a)].append(abs(res) / math.sqrt(s_nom**2 + pred_var / rng**2))
            spread = math.sqrt(s_eff**2 + pred_var / rng**2 + float(self.ap_yaw_sigma[a]) ** 2)
            inlier = abs(res) <= cfg.gate_sigmas * spread
            self.events.append((t, inlier))
            if not inlier:
                self.n_gated += 1
                continue
            self.n_used += 1
            if self.odom_mode:
                kept.setdefault(int(a), []).append((float(aoa), s_eff))
                continue
            graph.add(ap_bearing_factor(A(int(a)), key, float(aoa), s_eff, robot="point", robust=robust,
                                        robust_k=cfg.track_robust_k))
        for a, rows in kept.items():                       # odometry mode: one decorrelated bearing per AP
            z = np.array([r[0] for r in rows])
            z_med = float(z[0] + np.median(np.remainder(z - z[0] + math.pi, 2 * math.pi) - math.pi))
            kappa = correlated_count(self.odom_dist_m - self.ap_last_dist_m[a], cfg.bearing_corr_length_m,
                                     cfg.bearing_corr_frac)
            self.ap_last_dist_m[a] = self.odom_dist_m
            sigma = float(np.mean([r[1] for r in rows])) * math.sqrt(kappa)
            graph.add(ap_bearing_factor(A(a), key, math.remainder(z_med, 2 * math.pi), sigma, robot="pose",
                                        robust=robust, robust_k=cfg.odom_robust_k))
        if not self._update(graph, values, keys, t):      # drop the track, restart from a snapshot
            self.t_last = t
            self._declare_lost(t)
            return
        for i in range(len(self.aps)):
            self.ap_yaw[i] = self.est.atPose2(A(i)).theta()
        self.t_last = t
        while self.events and self.events[0][0] < t - cfg.lost_window_s:
            self.events.popleft()
        self._check_lost(t, snapshot_xy)
        if not self.lost and not self.odom_mode and odom_pose is not None:
            self._try_odometry(t, snapshot_xy if snap_ok else None, snapshot_sigma, odom_pose)

    def _try_odometry(self, t: float, snapshot_xy: np.ndarray | None, snapshot_sigma: float,
                      odom_pose: np.ndarray) -> None:
        """Collect (fix, odometry) pairs; once the path spans ``odom_heading_extent_m``, re-seed the segment as an
        odometry one at the track's estimate, heading = odometry yaw + the fitted frame rotation."""
        if snapshot_xy is not None:
            self.heading_pairs.append((np.asarray(snapshot_xy, float), odom_pose[:2].copy(), snapshot_sigma))
        if len(self.heading_pairs) < _HEADING_MIN_PAIRS:
            return
        odom_xy = np.array([p[1] for p in self.heading_pairs])
        extent = float(np.sqrt(np.mean(np.sum((odom_xy - odom_xy.mean(axis=0)) ** 2, axis=1))))
        if extent < self.cfg.odom_heading_extent_m:
            return
        fit = fit_heading(np.array([p[0] for p in self.heading_pairs]), odom_xy,
                          float(np.median([p[2] for p in self.heading_pairs])))
        if fit is None:
            return
        phi, phi_sigma = fit
        assert self.xy is not None and self.cov is not None
        sigma_m = math.sqrt(max(float(np.trace(self.reported_cov())) / 2.0, 0.0))
        # the AP yaws as they were when this segment began: a motion-prior track's yaw calibration absorbs errors
        # that persist for metres (bench/RESULTS.md, #15), which the odometry segment can tell apart
        self.ap_yaw, self.ap_yaw_sigma = (v.copy() for v in self._yaw_at_start)
        self._reset(t, self.xy.copy(), sigma_m, yaw=math.remainder(float(odom_pose[2]) + phi, 2 * math.pi),
                    yaw_sigma=phi_sigma, odom_pose=np.asarray(odom_pose, float))

    def _declare_lost(self, t: float) -> None:
        self._save_ap_yaws()
        self.heading_pairs.clear()
        self.lost = True
        self.lost_times.append(t)

    def _check_lost(self, t: float, snapshot_xy: np.ndarray | None) -> None:
        cfg = self.cfg
        if len(self.events) >= 8:
            frac = sum(1 for _, ok in self.events if ok) / len(self.events)
            if frac < cfg.lost_inlier_fraction:
                self._declare_lost(t)
                return
        if snapshot_xy is not None and np.all(np.isfinite(snapshot_xy)) \
                and np.hypot(*(snapshot_xy - self.xy)) > cfg.lost_jump_m:
            self.disagree_since = t if self.disagree_since is None else self.disagree_since
            if t - self.disagree_since >= cfg.lost_window_s:
                self._declare_lost(t)
        else:
            self.disagree_since = None


def track_batch(aps: list[AccessPoint], b: BearingArrays, cfg: LocalizerConfig,
                odom: Odometry | None = None) -> TrackResult:
    """Run the tracker over all bearings (with ``odom``, see the module docs); one output per keyframe once
    initialised (see :meth:`TrackLocalizer.lagged`)."""
    if len(b.t) == 0:
        return TrackResult(np.zeros(0), np.zeros((0, 2)), np.zeros(0))
    kf_times = np.arange(b.t[0] + cfg.keyframe_s, b.t[-1] + cfg.keyframe_s, cfg.keyframe_s)
    snap = snapshot_batch(aps, b, kf_times, cfg.track_snapshots())
    snap_cov = snap.cov
    tracker = TrackLocalizer(aps, cfg)
    bounds = np.searchsorted(b.t, kf_times, side="right")
    out: dict[float, tuple[np.ndarray, np.ndarray, tuple[float, float] | None]] = {}
    lo = 0
    for j, t in enumerate(kf_times):
        hi = bounds[j]
        sl = slice(lo, hi)
        lo = hi
        sx = snap.xy[j] if snap.n_aps[j] >= cfg.min_aps else None
        was_lost = tracker.lost
        tracker.add_keyframe(float(t), b.ap_index[sl], b.aoa_rad[sl], b.sigma_rad[sl], sx, float(snap.sigma_xy[j]),
                             snap_cov[j] if sx is not None else None, odom.at(float(t)) if odom is not None else None)
        if tracker.lost:
            continue
        assert tracker.xy is not None                  # not lost: a keyframe was solved
        if was_lost or cfg.output_lag_s <= 0:
            out[float(t)] = (tracker.xy, tracker.reported_cov(), tracker.heading())
        else:
            # every keyframe gets its causal estimate now and its smoothed one once it is output_lag_s old
            out.setdefault(float(t), (tracker.xy, tracker.reported_cov(), tracker.heading()))
            r = tracker.lagged()
            if r is not None:
                out[float(r[0])] = (r[1], r[2], tracker.heading(tracker.lagged_k))
    ts = np.array(sorted(out))
    xy = np.array([out[t][0] for t in ts]).reshape(-1, 2)
    cov = np.array([out[t][1] for t in ts]).reshape(-1, 2, 2)
    heading = np.array([out[t][2] or (math.nan, math.nan) for t in ts], dtype=float).reshape(-1, 2)
    sig = np.sqrt(np.clip(np.trace(cov, axis1=1, axis2=2) / 2.0, 0.0, None))
    return TrackResult(ts, xy, sig, cov, tracker.n_gated, tracker.n_used, tracker.reinit_times, tracker.lost_times,
                       heading[:, 0], heading[:, 1])


__all__ = ["Odometry", "TrackLocalizer", "TrackResult", "fit_heading", "track_batch"]
