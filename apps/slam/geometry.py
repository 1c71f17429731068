"""Planar frame helpers of the SLAM back end: a 2-D rigid fit, and GTSAM's body-frame Pose2 covariances in the
world (map) frame."""

from __future__ import annotations

import numpy as np


def rigid_fit_2d(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, float]:
    """Least-squares rotation (rad) and shift taking points ``src`` (N, 2) onto ``dst``; and the RMS residual (m)."""
    cs, cd = src.mean(0), dst.mean(0)
    a, b = src - cs, dst - cd
    rot = float(np.arctan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), np.sum(a * b))) if len(src) > 1 else 0.0
    c, s = np.cos(rot), np.sin(rot)
    r = np.array([[c, -s], [s, c]])
    shift = cd - r @ cs
    res = dst - (src @ r.T + shift)
    return rot, shift, float(np.sqrt(np.mean(np.sum(res ** 2, 1))))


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
