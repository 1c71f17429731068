"""IoT device mapping: triangulate every transmitter the robot hears from robot poses + robot-side bearings.

Per device (ROS-free, used by ``wiros iot-map``, the ``iot_mapper`` node and the tests):

1. each bearing gets the robot pose at its time (linear interpolation of the poses CSV; yaw on the circle);
2. multi-start initialisation: intersections of ray pairs with the widest angular separation, plus the least-squares
   ray intersection; the start with the lowest robust cost wins;
3. robust Levenberg-Marquardt on native ``BearingFactor2D`` (:func:`wiros.factors.robot_bearing_factor`, Cauchy,
   sigma from each bearing) with the robot poses pinned by tight priors; covariance from ``gtsam.Marginals``;
4. a device is ``unresolved`` (not guessed) when its measured rays (all, then the inliers of the estimate) span less
   than ``min_parallax_deg``, fewer than ``min_inlier_fraction`` of the rays agree with the estimate (3 sigma), or the
   covariance is ill-conditioned / larger than ``max_sigma_m``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, X

from wiros.bearing.types import Bearing
from wiros.errors import ParameterError
from wiros.poses import interpolate_poses as interp_track
from wiros.poses import read_pose_csv
from wiros.factors import ArrayMount, known_pose_prior, robot_bearing_factor


@dataclass
class MapperConfig:
    min_bearings: int = 5
    min_parallax_deg: float = 15.0
    min_inlier_fraction: float = 0.5
    max_sigma_m: float = 1.5
    robust: str = "cauchy"
    robust_k: float = 1.5
    sigma_floor_deg: float = 2.0
    max_starts: int = 12
    array_yaw_offset_deg: float = 0.0

    @classmethod
    def from_dict(cls, data: dict | None) -> "MapperConfig":
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(data or {}) - known)
        if unknown:
            raise ParameterError(f"unknown iot mapper parameters {unknown}; known: {sorted(known)}")
        return cls(**(data or {}))


@dataclass
class Device:
    mac: str
    x: float
    y: float
    sigma_x: float
    sigma_y: float
    n_bearings: int
    status: str                 # "ok" or "unresolved"
    cov: np.ndarray | None = None


def interpolate_poses(poses: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Robot (x, y, yaw) at times ``t`` from a (N, 4) ``t,x,y,yaw`` array; NaN outside the pose time span."""
    out, inside = interp_track(poses, np.asarray(t, dtype=float))
    out[~inside] = np.nan
    return out


def _robust_cost(p, origins, world, sigma, k):
    d = p[None, :] - origins
    res = (np.arctan2(d[:, 1], d[:, 0]) - world + np.pi) % (2 * np.pi) - np.pi
    z = res / sigma
    return float(np.sum(np.log1p((z / k) ** 2)))


def _starts(origins, world, max_starts):
    u = np.stack([np.cos(world), np.sin(world)], 1)
    nrm = np.stack([-u[:, 1], u[:, 0]], 1)
    M = nrm.T @ nrm + 1e-9 * np.eye(2)
    starts = [np.linalg.solve(M, (nrm * (nrm * origins).sum(1, keepdims=True)).sum(0))]
    rng = np.random.default_rng(0)
    n = len(world)
    for _ in range(max_starts * 4):
        if len(starts) > max_starts:
            break
        i, j = rng.choice(n, 2, replace=False)
        D = np.stack([u[i], -u[j]], 1)
        if abs(np.linalg.det(D)) < math.sin(math.radians(10.0)):
            continue
        s, r = np.linalg.solve(D, origins[j] - origins[i])
        if s > 0 and r > 0:
            starts.append(origins[i] + s * u[i])
    return starts


def circular_spread_rad(angles: np.ndarray) -> float:
    """Width of the smallest arc that holds all ``angles``."""
    a = np.sort(np.mod(angles, 2 * np.pi))
    gaps = np.diff(np.r_[a, a[0] + 2 * np.pi])
    return float(2 * np.pi - gaps.max())


def map_device(mac: str, poses_at: np.ndarray, bearings: list[Bearing], cfg: MapperConfig) -> Device:
    """Triangulate one device from its bearings and the robot poses at their times (rows of ``poses_at``)."""
    ok = np.all(np.isfinite(poses_at), axis=1)
    poses_at = poses_at[ok]
    bearings = [b for b, k in zip(bearings, ok) if k]
    n = len(bearings)
    if n < cfg.min_bearings:
        return Device(mac, math.nan, math.nan, math.nan, math.nan, n, "unresolved")
    yaw_off = math.radians(cfg.array_yaw_offset_deg)
    aoa = np.array([b.aoa_rad for b in bearings])
    sigma = np.maximum([b.sigma_aoa_rad for b in bearings], math.radians(cfg.sigma_floor_deg))
    origins = poses_at[:, :2]
    world = poses_at[:, 2] + yaw_off + aoa
    starts = _starts(origins, world, cfg.max_starts)
    p0 = min(starts, key=lambda p: _robust_cost(p, origins, world, sigma, cfg.robust_k))
    if circular_spread_rad(world) < math.radians(cfg.min_parallax_deg):     # all rays nearly parallel
        return Device(mac, math.nan, math.nan, math.nan, math.nan, n, "unresolved")
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    mount = ArrayMount(yaw_off)
    for i, (pose, b, s) in enumerate(zip(poses_at, bearings, sigma)):
        p = gtsam.Pose2(*pose)
        graph.add(known_pose_prior(X(i), p, 1e-4))
        values.insert(X(i), p)
        graph.add(robot_bearing_factor(X(i), L(0), b.aoa_rad, float(s), robot_mount=mount, robust=cfg.robust,
                                       robust_k=cfg.robust_k))
    values.insert(L(0), np.asarray(p0, float))
    try:
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(50)
        est = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
        xy = np.asarray(est.atPoint2(L(0)))
        cov = np.asarray(gtsam.Marginals(graph, est).marginalCovariance(L(0)))
    except RuntimeError:
        return Device(mac, math.nan, math.nan, math.nan, math.nan, n, "unresolved")
    ev = np.linalg.eigvalsh(cov)
    # Parallax of the rays that agree with the estimate (inliers): a point on the path line "explains" half the rays.
    d = xy[None, :] - origins
    res = np.abs((np.arctan2(d[:, 1], d[:, 0]) - world + np.pi) % (2 * np.pi) - np.pi)
    inl = res < 3.0 * sigma
    spread = circular_spread_rad(world[inl]) if inl.sum() >= 2 else 0.0
    status = "ok"
    if spread < math.radians(cfg.min_parallax_deg) or inl.mean() < cfg.min_inlier_fraction or not np.all(np.isfinite(ev)) or ev.min() <= 0 \
            or math.sqrt(ev.max()) > cfg.max_sigma_m:
        status = "unresolved"
    if status == "unresolved":
        return Device(mac, math.nan, math.nan, math.nan, math.nan, n, status, cov)
    return Device(mac, float(xy[0]), float(xy[1]), math.sqrt(cov[0, 0]), math.sqrt(cov[1, 1]), n, status, cov)


def map_devices(poses: np.ndarray, bearings: list[Bearing], robot_id: str, cfg: MapperConfig | None = None,
                exclude_macs: set[str] | None = None) -> list[Device]:
    """All devices heard by ``robot_id`` (bearings with ``rx_id == robot_id``), sorted by MAC."""
    cfg = cfg or MapperConfig()
    rid = robot_id.lower()
    mine = [b for b in bearings if b.rx_id.lower() == rid and b.txmac.lower() not in (exclude_macs or set())]
    by_mac: dict[str, list[Bearing]] = {}
    for b in mine:
        by_mac.setdefault(b.txmac.lower(), []).append(b)
    poses = poses[np.argsort(poses[:, 0])]
    out = []
    for mac in sorted(by_mac):
        bs = sorted(by_mac[mac], key=lambda b: b.t)
        at = interpolate_poses(poses, np.array([b.t for b in bs]))
        out.append(map_device(mac, at, bs, cfg))
    return out


def read_poses_csv(path) -> np.ndarray:
    """(N, 4) ``t,x,y,yaw`` from a poses CSV, at least two rows (:func:`wiros.poses.read_pose_csv`)."""
    return read_pose_csv(path, min_rows=2)


def write_devices_csv(path, devices: list[Device]) -> None:
    import csv

    def f(v):
        return "" if not math.isfinite(v) else f"{v:.4f}"

    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["mac", "x", "y", "sigma_x", "sigma_y", "n_bearings", "status"])
        for d in devices:
            w.writerow([d.mac, f(d.x), f(d.y), f(d.sigma_x), f(d.sigma_y), d.n_bearings, d.status])


__all__ = ["Device", "MapperConfig", "circular_spread_rad", "interpolate_poses", "map_device", "map_devices",
           "read_poses_csv", "write_devices_csv"]
