"""Re-anchoring the SLAM trajectory on relocalization fixes: a kidnap (the robot moved without its odometry seeing
it) starts a new segment of keyframes at the pose the fixes imply.

:class:`Reanchorer` decides from the fixes (:meth:`SlamBackend.offer_fix <wiros_slam.backend.SlamBackend.offer_fix>`
documents the rules), holds bearings back while a jump is pending, and keeps the segments; the back end composes one,
adds the new segment's prior at the next keyframe and drops the bearings held for kidnapped poses.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import gtsam
import numpy as np

from wiros.convention import wrap_angle
from wiros.planar import rigid_fit_2d

from .bearings import ApState, BearingLike, LinkTable, pick_twin
from .config import SlamConfig
from .odometry import OdometryTrack

_VETO_MIN_BEARINGS = 4                 # AP-side bearings needed to veto a re-anchor (SlamConfig.reanchor_check_bearings)
_VETO_MARGIN = 0.1                     # ... and their mean robust cost must favour the map by this much


class Anchor(NamedTuple):
    """A re-anchor decided on: the first keyframe at or after ``t_s`` starts a new segment with a prior at
    ``map_to_odom`` ∘ odometry (``sigmas``: x, y, yaw); bearings from ``held_since_s`` to ``t_s`` are dropped."""

    t_s: float
    map_to_odom: gtsam.Pose2
    sigmas: np.ndarray
    held_since_s: float


class Reanchorer:
    """The re-anchor state of one back end: candidate fixes, the hold-off window of bearings, the pending anchor and
    the segments. Counts in the back end's ``stats``."""

    def __init__(self, cfg: SlamConfig, aps: list[ApState], links: LinkTable, odometry: OdometryTrack,
                 stats: dict[str, int]) -> None:
        self.cfg, self.aps, self.links, self.odometry, self.stats = cfg, aps, links, odometry, stats
        self.anchor: Anchor | None = None              # pending re-anchor, taken by the next keyframe
        self.segment_starts_s: list[float] = []        # times of the re-anchors (kidnaps)
        self.segment_first_kf: list[int] = [0]         # first keyframe of each segment
        self._fixes: list[tuple[float, np.ndarray, np.ndarray]] = []    # candidate relocalization fixes
        self._suspect_since: float | None = None    # first of the current run of far fixes (see offer)
        self._suspect_last = 0.0                    # ... and the latest

    def offer(self, t: float, xy_m: np.ndarray, cov_xy: np.ndarray, status: str | None,
              map_to_odom: Callable[[], gtsam.Pose2], pending: Sequence[tuple[float, int, BearingLike]]
              ) -> Anchor | None:
        """A global position fix; the new :attr:`anchor` when it re-anchors, else None. ``map_to_odom``: the back
        end's current correction; ``pending``: its queued (time, seq, bearing), time-ordered, for the veto."""
        self.stats["fixes_in"] += 1
        odom_t = self.odometry.t
        xy = np.asarray(xy_m, float).reshape(2)
        if not (np.isfinite(t) and np.all(np.isfinite(xy))) or not odom_t or t < odom_t[0]:
            self.stats["dropped_bad_value"] += 1
            return None
        if self.anchor is not None or (self.segment_starts_s and t <= self.segment_starts_s[-1]
                                       + self.cfg.reanchor_hold_s):
            return None
        slam_xy = map_to_odom().compose(self.odometry.pose_at(t))
        jump = float(np.hypot(xy[0] - slam_xy.x(), xy[1] - slam_xy.y()))
        if jump < self.cfg.reanchor_jump_m:
            self._fixes.clear()
            self._suspect_since = None
            return None
        if self._suspect_since is None:         # possibly kidnapped: hold off bearings until this is resolved
            self._suspect_since = float(t)
        self._suspect_last = float(t)
        cov = np.asarray(cov_xy, float).reshape(2, 2)
        sigma = float(np.sqrt(max(np.max(np.linalg.eigvalsh(0.5 * (cov + cov.T))), 0.0))) if np.all(
            np.isfinite(cov)) else np.inf
        if (status is not None and status != "tracking") or jump <= self.cfg.reanchor_jump_sigmas * sigma \
                or self.near_ap(xy):
            self.stats["fixes_untrusted"] += 1
            return None
        self._fixes.append((float(t), xy, np.asarray(cov_xy, float).reshape(2, 2)))
        self._fixes = [f for f in self._fixes if f[0] >= t - 3.0 * self.cfg.reanchor_hold_s]
        if t - self._fixes[0][0] < self.cfg.reanchor_hold_s:
            return None
        odo = np.array([[p.x(), p.y()] for p in (self.odometry.pose_at(f[0]) for f in self._fixes)])
        fx = np.array([f[1] for f in self._fixes])
        rot, shift, spread = rigid_fit_2d(odo, fx)
        if spread > self.cfg.reanchor_max_spread_m:
            self._fixes = self._fixes[len(self._fixes) // 2:]     # not consistent yet: keep the newer half
            return None
        if self.cfg.reanchor_check_bearings and self._held_bearings_favour_map(
                gtsam.Pose2(float(shift[0]), float(shift[1]), rot), map_to_odom, pending):
            # the robot's own bearings still agree with the map, not with the fixes: a wrong fix source (e.g. a
            # reflection on one of its links for a few seconds), not a kidnap
            self.stats["reanchors_vetoed"] += 1
            self._fixes.clear()
            self._suspect_since = None
            return None
        moved = float(np.max(np.hypot(*(odo - odo.mean(0)).T))) if len(odo) > 1 else 0.0
        s_xy = max(float(np.sqrt(max(np.trace(self._fixes[-1][2]) / 2, 0.0))), spread, 0.3)
        s_yaw = float(min(np.pi, np.arctan2(2.0 * s_xy, moved))) if moved > 0 else float(np.pi)
        # the map->odom transform of the new segment; the next keyframe is anchored at it. Held bearings from the
        # first far fix up to the new segment's start would attach to kidnapped poses
        self.anchor = Anchor(odom_t[-1], gtsam.Pose2(float(shift[0]), float(shift[1]), rot),
                             np.array([s_xy, s_xy, s_yaw]), self._suspect_since)
        self._fixes.clear()
        self._suspect_since = None
        self.stats["reanchors"] += 1
        return self.anchor

    def _held_bearings_favour_map(self, fix_map_to_odom: gtsam.Pose2, map_to_odom: Callable[[], gtsam.Pose2],
                                  pending: Sequence[tuple[float, int, BearingLike]]) -> bool:
        """Do the AP-side bearings held since the first far fix fit the current map pose better than the pose the
        fixes imply (``fix_map_to_odom`` ∘ odometry), by ``_VETO_MARGIN`` per bearing? Robust (Cauchy) cost of their
        residuals against the initialised APs; AP-side bearings locate the robot without its heading, which the
        fixes barely determine. Needs ``_VETO_MIN_BEARINGS`` bearings, else False (no evidence either way)."""
        since = self._suspect_since
        assert since is not None
        cur = map_to_odom()
        costs = np.zeros(2)
        n = 0
        for t, _, b in pending:
            if t < since or t > self.odometry.t[-1]:
                continue
            cls = self.links.classify(b)
            if cls is None or cls[1] or not cls[0].initialised:
                continue
            ap = cls[0]
            apx = ap.xy
            assert apx is not None
            odom = self.odometry.pose_at(t)
            sigma = max(self.cfg.bearing_sigma_min_rad, float(b.sigma_aoa_rad) if np.isfinite(
                getattr(b, "sigma_aoa_rad", np.nan)) else np.deg2rad(10.0))
            local = float(wrap_angle(b.aoa_rad))
            for i, m2o in enumerate((cur, fix_map_to_odom)):
                p = m2o.compose(odom).compose(self.cfg.robot_mount.pose2())
                pred = float(wrap_angle(np.arctan2(p.y() - apx[1], p.x() - apx[0]) - ap.yaw))
                r = float(wrap_angle(pick_twin(local, ap.spec.array_linear, pred) - pred)) / (self.cfg.robust_k * sigma)
                costs[i] += np.log1p(r * r)
            n += 1
        return n >= _VETO_MIN_BEARINGS and bool(costs[1] - costs[0] > _VETO_MARGIN * n)

    def near_ap(self, xy: np.ndarray) -> bool:
        """Is ``xy`` within ``reanchor_min_ap_dist_m`` of an AP (its SLAM estimate, or its APS position)?"""
        for s in self.aps:
            for p in (s.xy if s.initialised else None, s.spec.xy_m):
                if p is not None and np.hypot(*(np.asarray(p, float)[:2] - xy)) < self.cfg.reanchor_min_ap_dist_m:
                    return True
        return False

    def held_from(self, t_last: float) -> float | None:
        """The time from which bearings are held back at odometry time ``t_last`` (None: none are). A suspicion no
        re-anchor came of (no far fix for ``2·hold + 2`` s, or ``5·hold + 5`` s since the first) ends here."""
        hold = self.cfg.reanchor_hold_s
        if self._suspect_since is not None and (t_last - self._suspect_last > 2.0 * hold + 2.0
                                                or t_last - self._suspect_since > 5.0 * hold + 5.0):
            self._suspect_since = None          # no re-anchor came of it: use bearings again
        return self._suspect_since

    def start_segment(self, k: int, t: float) -> None:
        """Keyframe ``k`` at time ``t`` took the pending anchor: it starts a new segment."""
        self.segment_first_kf.append(k)
        self.segment_starts_s.append(float(t))
        self.anchor = None

    def segments(self, kf_t: list[float]) -> list[tuple[float, float]]:
        """(first, last) keyframe time of each segment, ``kf_t`` the keyframe times."""
        if not kf_t:
            return []
        firsts = self.segment_first_kf
        lasts = [f - 1 for f in firsts[1:]] + [len(kf_t) - 1]
        return [(kf_t[a], kf_t[b]) for a, b in zip(firsts, lasts)]

    def same_segment(self, k: int, t: float, kf_t: list[float]) -> int:
        """Keyframe ``k`` moved into the segment that contains time ``t`` (never attach across a re-anchor)."""
        for first in self.segment_first_kf[1:]:
            if t < kf_t[first] and k >= first:
                return first - 1
            if t >= kf_t[first] and k < first:
                k = first
        return k
