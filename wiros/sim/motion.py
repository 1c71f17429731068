"""Robot motion: trajectories (waypoints at a speed with smooth heading, random calibration patterns, a kidnap's
jump), wheel odometry with drift, CSV export and nav_msgs/Odometry field dicts (no rclpy).

Poses are ``(x, y, yaw_rad)`` of the robot base in the world (map) frame; CSV files have the header ``t,x,y,yaw``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wiros.convention import wrap_angle
from wiros.csi.wifi_msg import stamp_from_time
from wiros import poses as poses_io
from wiros.errors import ParameterError
from wiros.mapping import check_keys, field_names
from wiros.poses import write_pose_csv

MAX_STEPS = 2_000_000


@dataclass(frozen=True)
class Trajectory:
    """Poses sampled at times ``t`` (N,), ``poses`` (N, 3) = x, y, yaw_rad (yaw continuous, not wrapped)."""

    t: np.ndarray
    poses: np.ndarray

    def pose_at(self, t: float | np.ndarray) -> np.ndarray:
        """Linearly interpolated pose(s) at ``t`` (clamped to the time span); yaw wrapped to [−π, π)."""
        tt = np.clip(np.asarray(t, dtype=float), self.t[0], self.t[-1])
        out = np.stack([np.interp(tt, self.t, self.poses[:, i]) for i in range(3)], axis=-1)
        out[..., 2] = wrap_angle(out[..., 2])
        return out

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def length_m(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.poses[:, :2], axis=0), axis=1)))

    def write_csv(self, path: str | Path) -> None:
        write_pose_csv(path, self.t, self.poses)


def static_trajectory(pose: tuple[float, float, float], duration_s: float) -> Trajectory:
    """A robot standing still at ``pose`` (x, y, yaw_rad)."""
    p = np.asarray(pose, dtype=float)
    return Trajectory(np.array([0.0, max(duration_s, 1e-3)]), np.stack([p, p]))


def waypoint_trajectory(points: np.ndarray, speed_mps: float, duration_s: float, *, dt_s: float = 0.02,
                        loop: bool = False, max_yaw_rate_rad_s: float = 1.5, tolerance_m: float = 0.15,
                        start_yaw_rad: float | None = None) -> Trajectory:
    """Drive through ``points`` (N, 2) at ``speed_mps`` with a rate-limited heading (a unicycle turning toward the
    next waypoint; it slows down while turning sharply). Stops at the last point unless ``loop``."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 1 or not np.all(np.isfinite(pts)):
        raise ParameterError(f"waypoints must be a finite (N, 2) array, got shape {pts.shape}")
    if speed_mps <= 0 or dt_s <= 0 or duration_s <= 0:
        raise ParameterError("speed_mps, dt_s and duration_s must be positive")
    n_steps = int(math.ceil(duration_s / dt_s))
    if n_steps > MAX_STEPS:
        raise ParameterError(f"{n_steps} steps exceed the limit {MAX_STEPS}; use a larger dt_s")
    x, y = pts[0]
    target = 1 if len(pts) > 1 else 0
    if start_yaw_rad is None:
        start_yaw_rad = math.atan2(pts[target, 1] - y, pts[target, 0] - x) if len(pts) > 1 else 0.0
    yaw = float(start_yaw_rad)
    out = np.empty((n_steps + 1, 3))
    out[0] = (x, y, yaw)
    done = len(pts) < 2
    for i in range(1, n_steps + 1):
        if not done:
            dx, dy = pts[target, 0] - x, pts[target, 1] - y
            if math.hypot(dx, dy) < tolerance_m:
                target += 1
                if target >= len(pts):
                    if loop:
                        target = 0
                    else:
                        done = True
        if not done:
            dx, dy = pts[target, 0] - x, pts[target, 1] - y
            err = wrap_angle(math.atan2(dy, dx) - yaw)
            turn = float(np.clip(err, -max_yaw_rate_rad_s * dt_s, max_yaw_rate_rad_s * dt_s))
            yaw += turn
            v = speed_mps * max(0.0, math.cos(err)) ** 2
            step = min(v * dt_s, math.hypot(dx, dy))
            x += step * math.cos(yaw)
            y += step * math.sin(yaw)
        out[i] = (x, y, yaw)
    return Trajectory(np.arange(n_steps + 1) * dt_s, out)


def random_waypoints(centre_xy: tuple[float, float], radius_m: float, n: int, rng: np.random.Generator,
                     min_step_m: float = 0.5) -> np.ndarray:
    """``n`` random points uniformly inside a disk (successive points at least ``min_step_m`` apart)."""
    if radius_m <= 0 or n < 1:
        raise ParameterError("radius_m must be positive and n >= 1")
    c = np.asarray(centre_xy, dtype=float)
    pts = [c.copy()]
    for _ in range(100 * n):
        if len(pts) > n:
            break
        r = radius_m * math.sqrt(rng.uniform())
        a = rng.uniform(-math.pi, math.pi)
        p = c + r * np.array([math.cos(a), math.sin(a)])
        if np.linalg.norm(p - pts[-1]) >= min(min_step_m, radius_m):
            pts.append(p)
    return np.array(pts[1:])


def random_pattern(centre_xy: tuple[float, float], radius_m: float, duration_s: float, rng: np.random.Generator,
                   speed_mps: float = 0.4, dt_s: float = 0.02) -> Trajectory:
    """A random drive inside ``radius_m`` of ``centre_xy`` (calibration pattern: many bearings to a fixed beacon)."""
    n = max(4, int(duration_s * speed_mps / max(radius_m * 0.5, 0.25)) + 4)
    pts = random_waypoints(centre_xy, radius_m, n, rng)
    return waypoint_trajectory(pts, speed_mps, duration_s, dt_s=dt_s, loop=True)


def trajectory_from_spec(spec: dict, duration_s: float, rng: np.random.Generator) -> Trajectory:
    """Build a trajectory from a scene's ``trajectory`` mapping (``type``: static | waypoints | random); a key the
    type does not use raises :class:`ParameterError` (a misspelt ``speed_mps`` must not silently drive at 0.5)."""
    kind = spec.get("type", "waypoints")
    allowed = {"static": {"pose"}, "waypoints": {"points", "speed_mps", "dt_s", "loop"},
               "random": {"centre", "radius_m", "speed_mps", "dt_s"}}.get(kind, set()) | {"type"}
    check_keys(spec, allowed, lambda unknown, known: ParameterError(
        f"trajectory type {kind!r}: unknown key(s) {sorted(map(str, unknown))}; known: {known}"))
    speed = float(spec.get("speed_mps", 0.5))
    dt = float(spec.get("dt_s", 0.02))
    if kind == "static":
        x, y, yaw_deg = (list(spec.get("pose", [0, 0, 0])) + [0.0])[:3]
        return static_trajectory((float(x), float(y), math.radians(float(yaw_deg))), duration_s)
    if kind == "waypoints":
        return waypoint_trajectory(np.asarray(spec["points"], dtype=float), speed, duration_s, dt_s=dt,
                                   loop=bool(spec.get("loop", True)))
    if kind == "random":
        return random_pattern(tuple(spec["centre"]), float(spec["radius_m"]), duration_s, rng, speed, dt)
    raise ParameterError(f"unknown trajectory type {kind!r}; use static, waypoints or random")


@dataclass(frozen=True)
class OdometryNoise:
    """Wheel-odometry error model, per increment: translation noise proportional to distance, rotation noise
    proportional to the turned angle plus a small floor, and a constant heading bias per metre travelled (the
    uncorrectable drift of mismatched wheel radii)."""

    trans_sigma_frac: float = 0.02
    rot_sigma_rad_per_rad: float = 0.02
    rot_sigma_floor_rad_per_m: float = 0.005
    heading_bias_rad_per_m: float = 0.002

    @classmethod
    def from_dict(cls, d: dict) -> "OdometryNoise":
        """From a scene's ``odometry`` mapping (values as numbers); an unknown key raises :class:`ParameterError`."""
        check_keys(d, field_names(cls), lambda unknown, known: ParameterError(
            f"unknown odometry noise parameters {sorted(map(str, unknown))}; known: {known}"))
        return cls(**{k: float(v) for k, v in d.items()})


def rigid_continue(poses: np.ndarray, start: np.ndarray) -> np.ndarray:
    """``poses`` (N, 3) moved rigidly so the first one lands on ``start`` (x, y, yaw): same relative motion."""
    dyaw = float(start[2] - poses[0, 2])
    c, s = math.cos(dyaw), math.sin(dyaw)
    rel = poses[:, :2] - poses[0, :2]
    out = np.empty_like(poses)
    out[:, 0] = start[0] + c * rel[:, 0] - s * rel[:, 1]
    out[:, 1] = start[1] + s * rel[:, 0] + c * rel[:, 1]
    out[:, 2] = poses[:, 2] + dyaw
    return out


def kidnapped(old: Trajectory, t_s: float, *, pose: tuple[float, float, float] | None = None,
              to_time_s: float | None = None) -> tuple[Trajectory, Trajectory]:
    """``old`` with a kidnap at ``t_s``, and the path its wheel odometry follows (the same without the jump).

    Exactly one target: ``to_time_s`` resumes along ``old`` from where it is at that time (held past its end), or
    ``pose`` (x, y, yaw_rad) where the robot lands and keeps driving the same relative motion. The odometry's path is
    the new truth with the post-jump part moved rigidly back onto the pre-jump pose.
    """
    if (pose is None) == (to_time_s is None):
        raise ParameterError("teleport needs exactly one of pose and to_time_s")
    t = old.t
    before = t < t_s
    t_after = t[~before]
    p_jump = np.array([np.interp(t_s - 1e-6, t, old.poses[:, i]) for i in range(3)])
    if to_time_s is not None:
        tq = t_after - t_s + float(to_time_s)
        after = np.stack([np.interp(tq, t, old.poses[:, i]) for i in range(3)], -1)   # held past the end
    else:
        after = rigid_continue(old.poses[~before], np.asarray(pose, float))
    new = Trajectory(np.concatenate([t[before], [t_s - 1e-6], t_after]),
                     np.concatenate([old.poses[before], p_jump[None], after]))
    k = int(before.sum()) + 1
    glued = new.poses.copy()
    if k < len(glued):
        glued[k:] = rigid_continue(glued[k:], glued[k - 1])
    return new, Trajectory(new.t, glued)


def odometry(traj: Trajectory, noise: OdometryNoise, rng: np.random.Generator) -> Trajectory:
    """Dead-reckoned poses from noisy body-frame increments of ``traj``; starts at the true first pose."""
    p = traj.poses
    d = np.diff(p[:, :2], axis=0)
    c, s = np.cos(p[:-1, 2]), np.sin(p[:-1, 2])
    fwd = c * d[:, 0] + s * d[:, 1]                 # body-frame increments
    lat = -s * d[:, 0] + c * d[:, 1]
    dyaw = np.diff(p[:, 2])
    dist = np.hypot(fwd, lat)
    n = len(dist)
    scale = 1.0 + noise.trans_sigma_frac * rng.standard_normal(n)
    rot_sigma = noise.rot_sigma_rad_per_rad * np.abs(dyaw) + noise.rot_sigma_floor_rad_per_m * dist
    dyaw_n = dyaw + rot_sigma * rng.standard_normal(n) + noise.heading_bias_rad_per_m * dist
    out = np.empty_like(p)
    out[0] = p[0]
    yaw = np.concatenate([[p[0, 2]], p[0, 2] + np.cumsum(dyaw_n)])
    cy, sy = np.cos(yaw[:-1]), np.sin(yaw[:-1])
    out[1:, 0] = p[0, 0] + np.cumsum(scale * (cy * fwd - sy * lat))
    out[1:, 1] = p[0, 1] + np.cumsum(scale * (sy * fwd + cy * lat))
    out[:, 2] = yaw
    return Trajectory(traj.t.copy(), out)


def read_pose_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(t, poses) from a ``t,x,y,yaw`` CSV (see :func:`wiros.poses.read_pose_csv`)."""
    data = poses_io.read_pose_csv(path)
    return data[:, 0], data[:, 1:4]


def odometry_message(t: float, pose: np.ndarray, twist: tuple[float, float] = (0.0, 0.0), *,
                     frame_id: str = "odom", child_frame_id: str = "base_link",
                     pose_sigma: tuple[float, float, float] = (0.05, 0.05, 0.02)) -> dict:
    """nav_msgs/Odometry fields as nested dicts (``header.stamp.sec`` ...); ``twist`` = (v m/s, ω rad/s)."""
    sec, nanosec = stamp_from_time(t)
    yaw = float(pose[2])
    cov = [0.0] * 36
    cov[0], cov[7], cov[35] = pose_sigma[0] ** 2, pose_sigma[1] ** 2, pose_sigma[2] ** 2
    cov[14] = cov[21] = cov[28] = 1e6   # z, roll, pitch: not observed
    return {
        "header": {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": frame_id},
        "child_frame_id": child_frame_id,
        "pose": {"pose": {"position": {"x": float(pose[0]), "y": float(pose[1]), "z": 0.0},
                          "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}},
                 "covariance": cov},
        "twist": {"twist": {"linear": {"x": float(twist[0]), "y": 0.0, "z": 0.0},
                            "angular": {"x": 0.0, "y": 0.0, "z": float(twist[1])}},
                  "covariance": list(cov)},
    }


__all__ = ["OdometryNoise", "Trajectory", "kidnapped", "odometry", "odometry_message", "random_pattern",
           "random_waypoints", "read_pose_csv", "rigid_continue", "static_trajectory", "trajectory_from_spec",
           "waypoint_trajectory", "write_pose_csv"]
