"""Every odometry sample the SLAM back end has been given (odom frame), with its path length: interpolated in time,
and corrected into the map frame."""

from __future__ import annotations

import bisect

import gtsam
import numpy as np


class OdometryTrack:
    """Odometry poses in time order (``t``, ``poses``) and the cumulative path length at each (``dist_m``)."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.poses: list[gtsam.Pose2] = []
        self.dist_m: list[float] = []

    def append(self, t: float, pose: gtsam.Pose2) -> None:
        """Add the sample ``pose`` at time ``t`` (s; the caller keeps the times increasing)."""
        self.dist_m.append(self.dist_m[-1] + float(np.hypot(pose.x() - self.poses[-1].x(),
                                                            pose.y() - self.poses[-1].y()))
                           if self.poses else 0.0)
        self.t.append(t)
        self.poses.append(pose)

    def pose_at(self, t: float) -> gtsam.Pose2:
        """The odometry pose at time ``t``: interpolated on SE(2) between its samples, held beyond either end."""
        i = bisect.bisect_left(self.t, t)
        if i <= 0:
            return self.poses[0]
        if i >= len(self.t):
            return self.poses[-1]
        t0, t1 = self.t[i - 1], self.t[i]
        p0, p1 = self.poses[i - 1], self.poses[i]
        s = (t - t0) / (t1 - t0)
        return p0.compose(gtsam.Pose2.Expmap(s * gtsam.Pose2.Logmap(p0.between(p1))))

    def dist_at(self, t: float) -> float:
        """The path length (m) travelled by time ``t``, interpolated linearly."""
        return float(np.interp(t, self.t, self.dist_m))

    def corrected(self, kf_t: list[float], corrections: list[gtsam.Pose2]) -> np.ndarray:
        """(N, 3) x, y, yaw of every sample corrected by the map->odom transforms ``corrections`` of the keyframes
        at times ``kf_t``, interpolated on SE(2) between the sample's bracketing keyframes."""
        kt = np.asarray(kf_t)
        out = np.empty((len(self.t), 3))
        for i, (t, o) in enumerate(zip(self.t, self.poses)):
            k = min(max(bisect.bisect_right(kf_t, t) - 1, 0), len(corrections) - 1)
            c = corrections[k]
            if k + 1 < len(corrections) and kt[k + 1] > kt[k]:
                s = (t - kt[k]) / (kt[k + 1] - kt[k])
                c = c.compose(gtsam.Pose2.Expmap(s * gtsam.Pose2.Logmap(c.between(corrections[k + 1]))))
            p = c.compose(o)
            out[i] = (p.x(), p.y(), p.theta())
        return out
