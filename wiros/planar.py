"""Planar frame helpers (the SLAM back end, the localizer's odometry track, the benchmarks): a 2-D rigid fit, and
GTSAM's body-frame Pose2 covariances in the world (map) frame."""

from __future__ import annotations

import numpy as np


def rigid_fit_2d(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None
                 ) -> tuple[float, np.ndarray, float]:
    """Least-squares rotation (rad) and shift taking points ``src`` (N, 2) onto ``dst`` (a proper rotation, no
    scale: Horn/Umeyama in 2-D), optionally with per-point ``weights``; and the RMS residual (m, unweighted)."""
    if weights is None:
        cs, cd = src.mean(0), dst.mean(0)
        a, b = src - cs, dst - cd
        num, den = np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), np.sum(a * b)
    else:
        cs, cd = np.average(src, axis=0, weights=weights), np.average(dst, axis=0, weights=weights)
        a, b = src - cs, dst - cd
        num, den = np.sum(weights * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])), np.sum(weights * np.sum(a * b, 1))
    rot = float(np.arctan2(num, den)) if len(src) > 1 else 0.0
    r = rotation_2d(rot)
    shift = cd - r @ cs
    res = dst - (src @ r.T + shift)
    return rot, shift, float(np.sqrt(np.mean(np.sum(res ** 2, 1))))


def rotation_2d(angle_rad: float) -> np.ndarray:
    """The 2x2 matrix of a rotation by ``angle_rad``."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s], [s, c]])


def world_xy_cov(yaw_rad: float, cov_tangent: np.ndarray) -> np.ndarray:
    """The xy block of a Pose2 tangent-space covariance rotated into the world frame (first order)."""
    return world_pose_cov(yaw_rad, np.asarray(cov_tangent)[:2, :2])


def world_pose_cov(yaw_rad: float, cov_tangent: np.ndarray) -> np.ndarray:
    """A Pose2 tangent-space (body-frame) covariance, 2x2 (x, y) or 3x3 (x, y, yaw), in the world frame: the
    translation rows and columns rotated by the yaw, the yaw variance unchanged (first order)."""
    cov = np.asarray(cov_tangent, float)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    j = np.eye(cov.shape[0])
    j[:2, :2] = [[c, -s], [s, c]]
    return j @ cov @ j.T
