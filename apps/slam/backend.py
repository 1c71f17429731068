"""The iSAM2 back end of wiros SLAM (P2SLAM-style): odometry keyframes plus robot-side and AP-side bearings.

ROS-free; the ``wiros slam`` CLI, the ``slam_node`` and the tests all drive :class:`SlamBackend`.

Model:

- Variables: robot keyframes ``x<k>`` (Pose2) and access points ``a<j>`` (Pose2: position *and* array yaw unknown).
- Gauge: a tight prior on ``x0`` at the first odometry pose, so the map frame is the odometry frame at start and no
  trajectory alignment is needed (or allowed) when scoring.
- Odometry: between consecutive keyframes (selected by distance, angle or time), with a diagonal noise proportional
  to the increment. With the heading bias ``b`` (rad/m, variable ``b0``) the measured increment's yaw is corrected by
  ``-b·dist``; every odometry edge is then two native GTSAM factors (:func:`wiros_slam.factors.odometry_factors`):
  a ``BetweenFactorPose2`` for the translation (yaw left free) and an exactly linear yaw factor on
  ``(x<k-1>, x<k>, b0)`` held in a ``LinearContainerFactor``. No Python callback runs when iSAM2 relinearises.
- Bearings: ``BearingFactorPose2`` robot→AP (AoA at the robot) and AP→robot (AoA at the AP). A bearing is attached
  to the nearest keyframe in time; the odometry increment between the keyframe and the bearing time is folded into
  the measurement using the current estimate of the range (exact for the ray direction, second-order in the range).
- Robustness: RSSI threshold, innovation (Mahalanobis) gating against the current estimate once an AP is settled,
  and an M-estimator (Cauchy by default) on every bearing factor.
- New APs: bearings are buffered until a multi-ray intersection has enough parallax (:mod:`wiros_slam.apentry`,
  :mod:`wiros_slam.apinit`); the AP then enters with a weak prior (or the APS YAML prior when asked), so iSAM2 never
  sees an indeterminate system.

Real bearing errors (issue #15; :meth:`~wiros_slam.config.SlamConfig.before_issue15` turns all of this off):

- Correlation: a link's errors persist over metres of travel, so its bearings are not independent. Each one counts
  as 1/κ of an independent bearing, κ from the robot's travel since the link's previous one
  (``bearing_corr_length_m``, ``bearing_corr_frac``): its sigma is inflated by √κ while the kernel and the gate
  keep the per-bearing scale. The AP initialisation counts its rays the same way, and an AP enters only once its
  robot-side rays place it within ``init_max_region_m`` (:func:`wiros_slam.apinit.ray_region_radius_m`).
- Per-link bias: the AP-side bearings' constant bias is the AP's (unknown) yaw. The robot-side bearings of AP ``j``
  get a bias state ``d<j,·>`` (prior ``link_bias_sigma_rad``), one per pass by the AP, chained from pass to pass,
  through native factors only: a robot-side bearing is a ``BearingFactorPose2`` from a sensor pose ``v<j,k>`` (the
  keyframe turned by the bias, one per ``sensor_pose_spacing_m`` of travel) tied to ``x<k>`` and ``d`` exactly
  (:func:`wiros_slam.factors.sensor_pose_factors`).
- Re-anchoring: far, consistent fixes are not taken for a kidnap while the AP-side bearings held meanwhile fit the
  map's pose better than the fixes' (``reanchor_check_bearings``; :mod:`wiros_slam.reanchor`).

Here: the estimator (keyframes, the graph, iSAM2 updates and estimates). Its parts: :mod:`~wiros_slam.config`,
:mod:`~wiros_slam.factors`, :mod:`~wiros_slam.bearings`, :mod:`~wiros_slam.apentry`, :mod:`~wiros_slam.reanchor`,
:mod:`~wiros_slam.odometry`, :mod:`wiros.planar`.
"""

from __future__ import annotations

import bisect
import time

import gtsam
import numpy as np

from wiros.errors import ParameterError
from wiros.factors import bearing_factor, weak_pose_prior
from wiros.planar import world_pose_cov, world_xy_cov

from .apentry import entry_pose
from .bearings import (ApState, BearingLike, LinkCorrelation, LinkTable, LinkThinner, Obs, factor_sigma,
                       keyframe_measurement, make_obs)
from .config import ApSpec, SlamConfig
from .factors import (BIAS, V_STRIDE, A, D, V, X, link_bias_factor, odometry_edge, relinearize_thresholds,
                      sensor_pose_factors)
from .odometry import OdometryTrack
from .reanchor import Anchor, Reanchorer

__all__ = ["SlamBackend"]

_PASS_GAP_M = 10.0                     # sensor poses of an AP this far apart belong to different passes


class SlamBackend:
    """Incremental P2SLAM-style estimator. Feed odometry and bearings in (roughly) time order."""

    def __init__(self, aps: list[ApSpec], robot_id: str, robot_mac: str | None = None,
                 config: SlamConfig | None = None) -> None:
        self.cfg = config or SlamConfig()
        self.robot_id = robot_id
        self.robot_mac = robot_mac.lower() if robot_mac else None
        self.aps = [ApState(spec, j) for j, spec in enumerate(aps)]
        self._links = LinkTable(self.aps, self.robot_id, self.robot_mac)
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(relinearize_thresholds(self.cfg))
        params.relinearizeSkip = self.cfg.relinearize_skip
        params.enablePartialRelinearizationCheck = self.cfg.relinearize_partial_check
        self.isam = gtsam.ISAM2(params)
        self._graph = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self._needs_extra = False                  # an AP entered: extra iSAM2 iterations at the next update
        self._estimate_stale = False               # _kf_est older than the latest update
        self._odom = OdometryTrack()               # odometry samples (all)
        self.kf_t: list[float] = []                # keyframes
        self._kf_odom: list[gtsam.Pose2] = []
        self._kf_est: list[gtsam.Pose2] = []       # latest estimate of each keyframe (refreshed lazily)
        self._pending: list[tuple[float, int, BearingLike]] = []
        self._seq = 0
        self._rob_cov = np.diag([1e-6, 1e-6, 1e-6])
        self._bias = 0.0
        self.update_times_s: list[float] = []
        self._thinner = LinkThinner(self.cfg)                 # see bearing_min_interval_s
        self._correlation = LinkCorrelation(self.cfg)         # see bearing_corr_length_m
        self.stats: dict[str, int] = {k: 0 for k in (
            "bearings_in", "thinned", "robot_side", "ap_side", "dropped_unmatched", "dropped_rssi", "dropped_before_odom",
            "dropped_bad_value", "dropped_suspect", "gated", "factors", "buffered", "ap_initialised", "fixes_in",
            "fixes_untrusted", "reanchors", "reanchors_vetoed")}
        self._reanchor = Reanchorer(self.cfg, self.aps, self._links, self._odom, self.stats)

    # ------------------------------------------------------------------ inputs
    def add_odometry(self, t: float, x: float, y: float, yaw: float) -> int | None:
        """Add an odometry pose (odom frame). Returns the new keyframe index if this sample became a keyframe."""
        if not all(np.isfinite(v) for v in (t, x, y, yaw)):
            self.stats["dropped_bad_value"] += 1
            return None
        if self._odom.t and t <= self._odom.t[-1]:
            return None
        pose = gtsam.Pose2(x, y, yaw)
        self._odom.append(t, pose)
        new_kf = None
        anchor = self._reanchor.anchor
        if not self.kf_t:
            new_kf = self._add_keyframe(t, pose, first=True)
        elif anchor is not None and t >= anchor.t_s:
            new_kf = self._add_keyframe(t, pose, anchor=anchor)
        else:
            d = self._kf_odom[-1].between(pose)
            if (np.hypot(d.x(), d.y()) >= self.cfg.kf_dist_m or abs(d.theta()) >= self.cfg.kf_angle_rad
                    or t - self.kf_t[-1] >= self.cfg.kf_dt_s):
                new_kf = self._add_keyframe(t, pose)
        self._drain_pending()
        if new_kf is not None:
            self._update()
        return new_kf

    def add_bearing(self, b: BearingLike) -> None:
        """Queue a bearing; it is used once odometry covers its time stamp."""
        self.stats["bearings_in"] += 1
        if not (np.isfinite(b.t) and np.isfinite(b.aoa_rad)):
            self.stats["dropped_bad_value"] += 1
            return
        if self._odom.t and b.t < self._odom.t[0]:
            self.stats["dropped_before_odom"] += 1
            return
        if not self._thinner.admit(b):
            self.stats["thinned"] += 1
            return
        self._seq += 1
        bisect.insort(self._pending, (float(b.t), self._seq, b), key=lambda e: (e[0], e[1]))
        if self._odom.t and b.t <= self._odom.t[-1]:
            self._drain_pending()

    def flush(self, n_updates: int = 3) -> None:
        """Use every queued bearing that odometry covers and run a few more iSAM2 iterations.

        The extra iterations relinearise every variable (a Gauss-Newton step on the whole graph, ~0.2 s at 2,000
        keyframes): the final map does not keep the approximation of the incremental ``relinearize_threshold``.
        """
        self._drain_pending()
        self._update()
        for _ in range(max(0, n_updates - 1)):
            self.isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), force_relinearize=True)
        self._refresh_estimates()

    def offer_fix(self, t: float, xy_m: np.ndarray, cov_xy: np.ndarray, status: str | None = None) -> bool:
        """A global position fix (e.g. the kidnapped localizer's ``initialpose``). Returns True if it re-anchored.

        Only trustworthy fixes are considered (the others count in ``stats["fixes_untrusted"]``): the source's
        ``status`` must be ``tracking`` when given, the jump from the SLAM pose must exceed ``reanchor_jump_sigmas``
        times the fix's own sigma (largest axis of ``cov_xy``), and the fix must not lie within
        ``reanchor_min_ap_dist_m`` of an AP (mapped estimate or known position): bearings to an AP the robot is next
        to constrain almost nothing, and AoA fixes there collapse onto the AP. Fixes that agree with the SLAM pose are
        ignored. From the first fix that jumps away until a re-anchor or an agreeing fix (at most ``5·hold + 5`` s),
        bearings are held back: they may belong to kidnapped poses. If no re-anchor follows they are used as usual;
        if one does, those before the new segment are dropped (``stats["dropped_suspect"]``). When fixes stay more
        than ``reanchor_jump_m`` away for ``reanchor_hold_s`` and agree among themselves (after a rigid fit to the
        odometry, within ``reanchor_max_spread_m``), the robot was moved without its odometry seeing it: the next
        keyframe starts a new segment with a prior at the fitted pose (yaw from the fit; unconstrained when the robot
        barely moved) and no odometry factor across the jump. AP estimates are kept. Not when the AP-side bearings
        held meanwhile fit the map better than the fixes (``reanchor_check_bearings``). See
        :class:`~wiros_slam.reanchor.Reanchorer`.
        """
        anchor = self._reanchor.offer(t, xy_m, cov_xy, status, self.map_to_odom, self._pending)
        if anchor is None:
            return False
        keep = [e for e in self._pending if not anchor.held_since_s <= e[0] < anchor.t_s]
        self.stats["dropped_suspect"] += len(self._pending) - len(keep)
        self._pending = keep
        return True

    @property
    def segment_starts_s(self) -> list[float]:
        """Times (s) of the re-anchors (kidnaps), see :meth:`offer_fix`."""
        return self._reanchor.segment_starts_s

    def segments(self) -> list[tuple[float, float]]:
        """(first, last) keyframe time of each segment (a new segment starts at every re-anchor)."""
        return self._reanchor.segments(self.kf_t)

    # ------------------------------------------------------------------ outputs
    def keyframes(self) -> tuple[np.ndarray, np.ndarray]:
        """Keyframe times (s) and optimised poses (K, 3) as x, y, yaw in the map frame."""
        self._refresh_estimates()
        poses = np.array([[p.x(), p.y(), p.theta()] for p in self._kf_est]).reshape(-1, 3)
        return np.asarray(self.kf_t), poses

    def corrected_odometry(self) -> tuple[np.ndarray, np.ndarray]:
        """Every odometry sample corrected by the map->odom transform interpolated between its bracketing keyframes."""
        self._refresh_estimates()
        corr = [e.compose(o.inverse()) for e, o in zip(self._kf_est, self._kf_odom)]
        return np.asarray(self._odom.t), self._odom.corrected(self.kf_t, corr)

    def map_to_odom(self) -> gtsam.Pose2:
        """The correction T_map_odom = est(last keyframe) · odom(last keyframe)⁻¹."""
        if not self.kf_t:
            return gtsam.Pose2()
        est = self.isam.calculateEstimatePose2(X(len(self.kf_t) - 1)) if self.isam.valueExists(
            X(len(self.kf_t) - 1)) else self._kf_est[-1]
        return est.compose(self._kf_odom[-1].inverse())

    def current_pose(self) -> tuple[float, gtsam.Pose2, np.ndarray]:
        """(t, corrected pose of the latest odometry sample, 3x3 covariance (x, y, yaw) of the latest keyframe in
        the map frame, as ROS poses with covariance carry it; GTSAM's marginal is in the body frame)."""
        if not self._odom.t:
            raise ParameterError("no odometry yet")
        pose = self.map_to_odom().compose(self._odom.poses[-1])
        return self._odom.t[-1], pose, world_pose_cov(pose.theta(), self._rob_cov)

    def heading_bias_rad_per_m(self) -> float:
        """The estimated odometry heading bias (0 when not estimated)."""
        return self._bias

    def ap_estimates(self) -> dict[str, tuple[np.ndarray, float, np.ndarray]]:
        """Initialised APs: id -> (xy_m, yaw_rad, 3x3 covariance of x, y, yaw in the map frame)."""
        out = {}
        for s in self.aps:
            if s.initialised and self.isam.valueExists(A(s.index)):
                p = self.isam.calculateEstimatePose2(A(s.index))
                cov = world_pose_cov(p.theta(), np.asarray(self.isam.marginalCovariance(A(s.index))))
                out[s.spec.id] = (np.array([p.x(), p.y()]), float(p.theta()), cov)
        return out

    def keyframe_position_covariances(self, ks: list[int]) -> np.ndarray:
        """(len(ks), 2, 2) marginal covariances (m²) of keyframes ``ks``' positions, in the map frame.

        (GTSAM's Pose2 marginals are in the body-frame tangent: the xy block is rotated by the estimated yaw.)"""
        self._refresh_estimates()
        return np.array([world_xy_cov(self._kf_est[k].theta(), np.asarray(self.isam.marginalCovariance(X(k))))
                         for k in ks]).reshape(-1, 2, 2)

    def ap_position_covariance(self, ap_id: str) -> np.ndarray:
        """2x2 marginal covariance (m², map frame) of an initialised AP's position."""
        s = next((s for s in self.aps if s.spec.id == ap_id), None)
        if s is None or not s.initialised:
            raise ParameterError(f"AP {ap_id!r} is not in the map")
        p = self.isam.calculateEstimatePose2(A(s.index))
        return world_xy_cov(p.theta(), np.asarray(self.isam.marginalCovariance(A(s.index))))

    # ------------------------------------------------------------------ internals
    def _add_keyframe(self, t: float, odom: gtsam.Pose2, first: bool = False, anchor: Anchor | None = None) -> int:
        k = len(self.kf_t)
        if anchor is not None:      # a new segment: prior at the relocalized pose, no odometry across the jump
            est = anchor.map_to_odom.compose(odom)
            self._graph.add(gtsam.PriorFactorPose2(X(k), est, gtsam.noiseModel.Diagonal.Sigmas(anchor.sigmas)))
            self._reanchor.start_segment(k, t)
        elif first:
            est = odom
            self._graph.add(gtsam.PriorFactorPose2(X(0), odom, gtsam.noiseModel.Diagonal.Sigmas(np.array(
                [self.cfg.origin_sigma_xy_m, self.cfg.origin_sigma_xy_m, self.cfg.origin_sigma_yaw_rad]))))
            if self.cfg.estimate_heading_bias:
                self._values.insert(BIAS, np.zeros(1))
                self._graph.add(gtsam.PriorFactorVector(BIAS, np.zeros(1), gtsam.noiseModel.Isotropic.Sigma(
                    1, self.cfg.heading_bias_prior_rad_per_m)))
        else:
            est, factors = odometry_edge(self.cfg, k, self._kf_odom[-1].between(odom), self._kf_est[-1], self._bias)
            for f in factors:
                self._graph.add(f)
        self._values.insert(X(k), est)
        self.kf_t.append(t)
        self._kf_odom.append(odom)
        self._kf_est.append(est)
        return k

    def _drain_pending(self) -> None:
        if not self._odom.t:
            return
        t_last = self._odom.t[-1]
        held_from = self._reanchor.held_from(t_last)
        n = 0
        while n < len(self._pending) and self._pending[n][0] <= t_last:
            if held_from is not None and self._pending[n][0] >= held_from:
                break                   # held (time-ordered) until the suspicion is resolved either way
            self._use_bearing(self._pending[n][2])
            n += 1
        if n:
            del self._pending[:n]

    def _use_bearing(self, b: BearingLike) -> None:
        cls = self._links.classify(b)
        if cls is None:
            self.stats["dropped_unmatched"] += 1
            return
        ap, robot_side = cls
        rssi = getattr(b, "rssi_dbm", None)
        if rssi is not None and np.isfinite(rssi) and rssi < self.cfg.min_rssi_dbm:
            self.stats["dropped_rssi"] += 1
            return
        kt = self.kf_t
        i = bisect.bisect_left(kt, b.t)
        k = i if i < len(kt) and (i == 0 or kt[i] - b.t < b.t - kt[i - 1]) else max(i - 1, 0)
        k = self._reanchor.same_segment(k, b.t, self.kf_t)
        sig = float(b.sigma_aoa_rad) if np.isfinite(getattr(b, "sigma_aoa_rad", np.nan)) else np.deg2rad(10.0)
        dist = self._odom.dist_at(b.t)
        odom_t = self._odom.pose_at(b.t)

        def obs_at(rs: bool, angle: float, sigma: float) -> Obs:
            kk = self._sensor_kf(ap, k, dist) if rs else k
            return make_obs(self.cfg, rs, kk, self._kf_odom[kk].between(odom_t), angle, sigma, ap)

        obs = [obs_at(robot_side, float(b.aoa_rad), sig)]
        obs[0].kappa = self._correlation.kappa((str(b.rx_id), str(b.txmac).lower(), False), dist)
        aod = getattr(b, "aod_rad", None)
        if aod is not None and np.isfinite(aod):
            s_aod = getattr(b, "sigma_aod_rad", None)
            s_aod = float(s_aod) if s_aod is not None and np.isfinite(s_aod) else sig
            obs.append(obs_at(not robot_side, float(aod), s_aod))
            obs[1].kappa = self._correlation.kappa((str(b.rx_id), str(b.txmac).lower(), True), dist)
        for o in obs:
            self.stats["robot_side" if o.robot_side else "ap_side"] += 1
            if ap.initialised:
                self._add_bearing_factor(ap, o, gate=ap.n_factors >= self.cfg.gate_after_factors)
            else:
                ap.buffer.append(o)
                ap.n_since_try += 1
                self.stats["buffered"] += 1
        # retry every init_every new bearings, but no more often than every 10 % of the buffer (bounded cost)
        if not ap.initialised and ap.n_since_try >= max(self.cfg.init_every, len(ap.buffer) // 10):
            ap.n_since_try = 0
            self._try_init(ap)

    def _sensor_kf(self, ap: ApState, k: int, dist_m: float) -> int:
        """The keyframe a robot-side bearing of ``ap`` attaches to: with the bias state, the AP's latest sensor-pose
        keyframe while the robot is within ``sensor_pose_spacing_m`` of it (same segment), else ``k``."""
        spacing = self.cfg.sensor_pose_spacing_m
        if self.cfg.link_bias_sigma_rad <= 0 or spacing <= 0:
            return k
        anchor = ap.sensor_anchor
        if (anchor is not None and 0.0 <= dist_m - anchor[1] < spacing
                and self._reanchor.same_segment(anchor[0], self.kf_t[k], self.kf_t) == anchor[0]):
            return anchor[0]
        ap.sensor_anchor = (k, self._odom.dist_at(self.kf_t[k]))
        return k

    def _add_bearing_factor(self, ap: ApState, o: Obs, gate: bool) -> bool:
        meas, innov, pred_sigma = keyframe_measurement(self.cfg, ap, o, self._kf_est[o.kf], self._rob_cov)
        if gate and abs(innov) > self.cfg.gate_k * np.hypot(o.sigma_rad, pred_sigma):
            self.stats["gated"] += 1
            return False
        robust = None if self.cfg.robust == "none" else self.cfg.robust
        sigma, robust_k = factor_sigma(self.cfg, o)
        if o.robot_side and self.cfg.link_bias_sigma_rad > 0:
            f = bearing_factor(self._sensor_pose(ap, o.kf), A(ap.index), meas, sigma,
                               observer_mount=self.cfg.robot_mount, robust=robust, robust_k=robust_k)
        elif o.robot_side:
            f = bearing_factor(X(o.kf), A(ap.index), meas, sigma, observer_mount=self.cfg.robot_mount,
                               robust=robust, robust_k=robust_k)
        else:
            f = bearing_factor(A(ap.index), X(o.kf), meas, sigma, target_lever_arm_m=self.cfg.robot_mount.lever_arm_m,
                               robust=robust, robust_k=robust_k)
        self._graph.add(f)
        ap.n_factors += 1
        self.stats["factors"] += 1
        return True

    def _sensor_pose(self, ap: ApState, k: int) -> int:
        """The key of keyframe ``k``'s sensor pose for ``ap``'s robot-side bearings (created on first use)."""
        kv = V(ap.index * V_STRIDE + k)
        if k in ap.sensor_kfs:
            return kv
        dist = self._odom.dist_at(self.kf_t[k])
        if ap.bias_key is None or abs(dist - ap.sensor_dist_m) > _PASS_GAP_M:
            # a new pass: a new bias state, equal to the previous pass's (up to the random walk)
            kd = D(ap.index * V_STRIDE + k)
            self._values.insert(kd, np.array([ap.bias_rad]))
            self._graph.add(link_bias_factor(self.cfg, ap.bias_key, kd, abs(dist - ap.bias_dist_m)))
            ap.bias_key, ap.bias_dist_m = kd, dist
        v_lin, factors = sensor_pose_factors(X(k), kv, ap.bias_key, self._kf_est[k], ap.bias_rad)
        self._values.insert(kv, v_lin)
        for f in factors:
            self._graph.add(f)
        ap.sensor_kfs.add(k)
        ap.sensor_dist_m = dist
        return kv

    def _try_init(self, ap: ApState) -> None:
        entry = entry_pose(self.cfg, ap, self._fresh_kf_est)
        if entry is None:
            return
        xy, yaw, sigma_xy = entry
        ap.xy = np.asarray(xy, float)
        ap.yaw = float(yaw)
        ap.cov = np.diag([sigma_xy ** 2, sigma_xy ** 2, np.deg2rad(10.0) ** 2])
        self._values.insert(A(ap.index), gtsam.Pose2(ap.xy[0], ap.xy[1], ap.yaw))
        if self.cfg.use_ap_priors and ap.spec.xy_m is not None:
            s_yaw = self.cfg.ap_prior_sigma_yaw_rad if ap.spec.yaw_rad is not None else self.cfg.ap_weak_prior_sigma_yaw_rad
            sig = np.array([self.cfg.ap_prior_sigma_xy_m, self.cfg.ap_prior_sigma_xy_m, s_yaw])
        else:
            sig = np.array([self.cfg.ap_weak_prior_sigma_xy_m, self.cfg.ap_weak_prior_sigma_xy_m,
                            self.cfg.ap_weak_prior_sigma_yaw_rad])
        self._graph.add(weak_pose_prior(A(ap.index), gtsam.Pose2(ap.xy[0], ap.xy[1], ap.yaw), sig[0], sig[2]))
        ap.initialised = True
        self.stats["ap_initialised"] += 1
        for o in ap.buffer:
            self._add_bearing_factor(ap, o, gate=True)
        ap.buffer.clear()
        self._needs_extra = True

    def _update(self) -> None:
        t0 = time.perf_counter()
        self.isam.update(self._graph, self._values)
        if self._needs_extra:
            for _ in range(self.cfg.extra_updates_on_init):
                self.isam.update()
            self._needs_extra = False
        self.update_times_s.append(time.perf_counter() - t0)
        self._graph = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        k = len(self.kf_t) - 1
        self._kf_est[k] = self.isam.calculateEstimatePose2(X(k))
        if self.cfg.estimate_heading_bias:
            self._bias = float(self.isam.calculateEstimateVector(BIAS)[0])
        for s in self.aps:
            if s.initialised:
                p = self.isam.calculateEstimatePose2(A(s.index))
                s.xy, s.yaw = np.array([p.x(), p.y()]), float(p.theta())
                if s.bias_key is not None:
                    s.bias_rad = float(self.isam.calculateEstimateVector(s.bias_key)[0])
        if k % self.cfg.cov_refresh_keyframes == 0:
            self._rob_cov = np.asarray(self.isam.marginalCovariance(X(k)))
            for s in self.aps:
                if s.initialised:
                    s.cov = np.asarray(self.isam.marginalCovariance(A(s.index)))
        self._estimate_stale = True

    def _fresh_kf_est(self) -> list[gtsam.Pose2]:
        """The keyframe estimates, refreshed from iSAM2 first if an update came since."""
        self._refresh_estimates()
        return self._kf_est

    def _refresh_estimates(self) -> None:
        if not self._estimate_stale or not self.kf_t:
            return
        est = self.isam.calculateEstimate()
        for k in range(len(self.kf_t)):
            if est.exists(X(k)):
                self._kf_est[k] = est.atPose2(X(k))
        self._estimate_stale = False
