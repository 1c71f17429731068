"""Priors that keep bearing-only graphs well posed.

A new AP (Pose2, orientation unknown) seen from one robot pose by one bearing pair has no range: its position along
the ray is unobservable and iSAM2 raises ``RuntimeError: Indeterminate linear system`` on the update that adds it. A
weak prior (metres, a radian) fixes the gauge without biasing the estimate once parallax arrives.
"""

from __future__ import annotations

import gtsam
import numpy as np

WEAK_AP_SIGMA_XY_M = 5.0
WEAK_AP_SIGMA_YAW_RAD = 1.0


def weak_pose_prior(key: int, pose: gtsam.Pose2, sigma_xy_m: float = WEAK_AP_SIGMA_XY_M,
                    sigma_yaw_rad: float = WEAK_AP_SIGMA_YAW_RAD) -> gtsam.PriorFactorPose2:
    """A weak Pose2 prior (default σ = 5 m, 5 m, 1 rad) for a newly seen AP."""
    sig = np.array([sigma_xy_m, sigma_xy_m, sigma_yaw_rad], dtype=float)
    return gtsam.PriorFactorPose2(key, pose, gtsam.noiseModel.Diagonal.Sigmas(sig))


def weak_point_prior(key: int, xy: np.ndarray, sigma_xy_m: float = WEAK_AP_SIGMA_XY_M) -> gtsam.PriorFactorPoint2:
    """A weak Point2 prior for a newly seen device/landmark."""
    return gtsam.PriorFactorPoint2(key, np.asarray(xy, dtype=float), gtsam.noiseModel.Isotropic.Sigma(2, sigma_xy_m))


def known_pose_prior(key: int, pose: gtsam.Pose2, sigma: float = 1e-6) -> gtsam.PriorFactorPose2:
    """A (near-)hard prior for a surveyed pose, e.g. an AP from aps.yaml."""
    return gtsam.PriorFactorPose2(key, pose, gtsam.noiseModel.Isotropic.Sigma(3, sigma))


__all__ = ["WEAK_AP_SIGMA_XY_M", "WEAK_AP_SIGMA_YAW_RAD", "known_pose_prior", "weak_point_prior", "weak_pose_prior"]
