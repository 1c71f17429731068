"""When an AP's buffered bearings let it enter the SLAM map, and at which initial pose.

An AP enters once a multi-ray intersection of its bearings (:func:`wiros_slam.apinit.init_ap_pose`) is well
determined: enough bearings, parallax and inliers, a small enough sigma counting correlated bearings as 1/κ each,
and (``init_max_region_m``) its robot-side rays confining it (:func:`wiros_slam.apinit.ray_region_radius_m`). With
``use_ap_priors`` an AP listed with a position enters there (its yaw from the APS YAML, or fitted to its AP-side
bearings).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import gtsam
import numpy as np

from .apinit import _best_yaw, init_ap_pose, ray_region_radius_m
from .bearings import ApState, Obs
from .config import SlamConfig


def entry_pose(cfg: SlamConfig, ap: ApState, keyframe_poses: Callable[[], Sequence[gtsam.Pose2]]
               ) -> tuple[np.ndarray, float, float] | None:
    """(xy (m), yaw (rad), position sigma (m)) at which ``ap`` enters the map, or None while it may not yet.

    ``keyframe_poses`` gives the current keyframe estimates; it is called only once the buffer is large enough to
    try (a fresh estimate costs a full iSAM2 solve).
    """
    step = max(1, len(ap.buffer) // cfg.init_max_obs)      # bounded cost: an even subsample
    rob = [o for o in ap.buffer[::step] if o.robot_side]
    aps = [o for o in ap.buffer[::step] if not o.robot_side]
    if len(ap.buffer) < cfg.init_min_bearings and not (cfg.use_ap_priors and ap.spec.xy_m is not None):
        return None
    if len(rob) < cfg.init_min_robot_side and not (cfg.use_ap_priors and ap.spec.xy_m is not None):
        return None

    kf = keyframe_poses()
    mount = cfg.robot_mount.pose2()

    def pose_t(o: Obs) -> gtsam.Pose2:          # robot array pose at the bearing time
        return kf[o.kf].compose(o.delta).compose(mount)

    if cfg.use_ap_priors and ap.spec.xy_m is not None:
        xy = np.asarray(ap.spec.xy_m, float)
        sigma_xy = cfg.ap_prior_sigma_xy_m
        yaw = ap.spec.yaw_rad
        if yaw is None:
            if len(aps) < 3:
                return None
            pr = np.array([[pose_t(o).x(), pose_t(o).y()] for o in aps])
            d = pr - xy[None, :]
            yaw = _best_yaw(np.arctan2(d[:, 1], d[:, 0]), np.array([o.local_rad for o in aps]),
                            np.array([o.sigma_rad for o in aps]), ap.spec.array_linear)
        return xy, yaw, sigma_xy
    rp = [pose_t(o) for o in rob]
    res = init_ap_pose(
        np.array([[p.x(), p.y()] for p in rp]).reshape(-1, 2),
        np.array([p.theta() + o.local_rad for p, o in zip(rp, rob)]),
        np.array([o.sigma_rad for o in rob]),
        np.array([[pose_t(o).x(), pose_t(o).y()] for o in aps]).reshape(-1, 2),
        np.array([o.local_rad for o in aps]), np.array([o.sigma_rad for o in aps]),
        ap.spec.array_linear)
    # the fit counts its bearings as independent: correlated ones carry 1/kappa of the information each
    n_eff = float(sum(1.0 / o.kappa for o in ap.buffer))
    infl = float(np.sqrt(max(1.0, (len(rob) + len(aps)) / max(n_eff, 1e-9))))
    if res is not None:
        res = dataclasses.replace(res, sigma_xy_m=res.sigma_xy_m * infl)
    if (res is None or res.sigma_xy_m > cfg.init_max_sigma_m
            or res.parallax_rad < cfg.init_min_parallax_rad
            or res.n_inliers < cfg.init_min_inlier_frac * res.n_total):
        return None
    if cfg.init_max_region_m > 0:
        sub = rob[::max(1, len(rob) // 48)]
        n_eff_rob = float(sum(1.0 / o.kappa for o in ap.buffer if o.robot_side))
        sp = [pose_t(o) for o in sub]
        radius = ray_region_radius_m(res.xy_m, np.array([[p.x(), p.y()] for p in sp]).reshape(-1, 2),
                                     np.array([p.theta() + o.local_rad for p, o in zip(sp, sub)]),
                                     np.array([o.sigma_rad for o in sub]), min(1.0, n_eff_rob / max(len(sub), 1)))
        if radius > cfg.init_max_region_m:
            return None
    return res.xy_m, res.yaw_rad, res.sigma_xy_m
