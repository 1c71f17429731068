"""A synthetic kidnapped-robot run: the simulator's ``kidnapped`` room (4 APs in a 5 x 10 m room), AP-side bearings
of the robot's transmissions from ground-truth geometry plus an error model, and a teleport half-way.

Two error models (``errors``):

- ``"heavy_tailed"``: what the tests used first, an AR(1) Gaussian core (9° innovations, lag-one 0.7 per update)
  with 15 % uniform outliers within ±60°; errors of different links independent, no per-link bias;
- ``"wiros_real"`` (or a model YAML / :class:`wiros.sim.bearing_errors.BearingErrorModel`): the bearing-level
  model fitted to the real WiROS recording (per-link bias and scale, heavy tail, correlation over the distance the
  robot travels, the ULA fold), issue #15.

**Bearings are not estimated from CSI here.** ``sigma_rad`` is what the bearing stage would report: 7° for the
heavy-tailed model (the pipeline's sigma at the real data's level) and the real model's robust 1-sigma (11.4°).
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from wiros.convention import local_bearing, wrap_angle
from wiros.errors import ParameterError
from wiros.sim.motion import OdometryNoise, kidnapped, odometry, waypoint_trajectory
from wiros.sim.scene import Scene

from .aps import AccessPoint
from .snapshot import BearingArrays
from .track import Odometry

HEAVY_TAILED = "heavy_tailed"


@dataclass
class KidnapRun:
    """One run: the APs (true geometry), AP-side bearings, the truth as a function of time, and the teleport."""

    aps: list[AccessPoint]
    bearings: BearingArrays
    truth_xy: Callable[[np.ndarray], np.ndarray]
    t_kidnap_s: float
    jump_m: float
    abs_error_rad: np.ndarray          # |measured - true| of every bearing, in the order of ``bearings``
    odom: Odometry | None = None       # wheel odometry (blind to the teleport) at the path's 50 Hz


def _heavy_tailed_errors(rng: np.random.Generator, n: int) -> np.ndarray:
    core = np.zeros(n)
    for k in range(1, n):                       # AR(1): errors persist over a few updates (multipath)
        core[k] = 0.7 * core[k - 1] + math.sqrt(1 - 0.49) * rng.normal(0.0, math.radians(9.0))
    outlier = rng.random(n) < 0.15
    return np.where(outlier, rng.uniform(-1.0, 1.0, n) * math.radians(60.0), core)


def make_run(seed: int, *, errors: object = HEAVY_TAILED, duration_s: float = 120.0, t_kidnap_s: float = 60.0,
             rate_hz: float = 20.0, scene: str | Path = "kidnapped",
             odometry_noise: OdometryNoise | None = OdometryNoise()) -> KidnapRun:
    """Drive the scene's loop for ``duration_s``; from ``t_kidnap_s`` on the robot is where it would have been
    half a loop later (a teleport of several metres). ``t_kidnap_s >= duration_s``: no kidnap. The odometry
    (``odometry_noise``; None: none) has its own random stream, so the bearings do not depend on it."""
    sc = Scene.load(scene)
    spec = sc.robots[0].trajectory
    if spec is None:
        raise ParameterError(f"scene {sc.name!r}: its robot has no trajectory")
    speed = float(spec["speed_mps"])
    traj = waypoint_trajectory(np.asarray(spec["points"], float), speed, 2 * duration_s, loop=True)
    shift_s = traj.length_m / speed / 2.0 / 2.0
    aps = [AccessPoint(r.id, r.rx_id or r.id, r.mac, (r.pose[0], r.pose[1]), math.radians(r.pose[2]),
                       r.array.is_linear) for r in sc.aps]

    def scene_time(t: np.ndarray) -> np.ndarray:
        return np.asarray(t, float) + np.where(np.asarray(t) >= t_kidnap_s, shift_s, 0.0)

    def truth_xy(t: np.ndarray) -> np.ndarray:
        return traj.pose_at(scene_time(t))[:, :2]

    model = None
    if errors != HEAVY_TAILED:
        from wiros.sim.bearing_errors import BearingErrorModel
        model = BearingErrorModel.resolve(errors)       # type: ignore[arg-type]
    sigma_rad = math.radians(7.0) if model is None else math.radians(model.sigma_deg("robust"))
    rng = np.random.default_rng(seed)
    cols = []
    for i, ap in enumerate(aps):
        t = np.sort(rng.uniform(0.0, duration_s, int(duration_s * rate_hz)))
        xy = truth_xy(t)
        true = local_bearing(np.asarray(ap.xy_m), ap.yaw_rad, xy)
        if model is None:
            meas = wrap_angle(true + _heavy_tailed_errors(rng, len(t)))
        else:
            # distance travelled by the robot, along the scene path (the teleport jumps it; the link's multipath
            # state is then that of the new place, which the OU process reaches by moving on)
            step = np.r_[0.0, np.linalg.norm(np.diff(xy, axis=0), axis=1)]
            dist = np.cumsum(step)
            link_rng = np.random.default_rng([seed, zlib.crc32(ap.mac.encode())])
            meas = model.measure(link_rng, dist, true, ap.linear)
        err = np.abs(wrap_angle(meas - true))
        cols.append(np.c_[t, np.full(len(t), i), meas, np.full(len(t), sigma_rad), err])
    arr = np.concatenate(cols)
    arr = arr[np.argsort(arr[:, 0], kind="stable")]
    b = BearingArrays(arr[:, 0], arr[:, 1].astype(int), arr[:, 2], arr[:, 3])
    jump_m = float(np.linalg.norm(traj.pose_at(t_kidnap_s + shift_s)[:2] - traj.pose_at(t_kidnap_s)[:2]))
    odom = None
    if odometry_noise is not None:
        wheels = traj if t_kidnap_s >= duration_s else kidnapped(traj, t_kidnap_s, to_time_s=t_kidnap_s + shift_s)[1]
        path = odometry(wheels, odometry_noise, np.random.default_rng([seed, zlib.crc32(b"odometry")]))
        keep = path.t <= duration_s + 1.0
        odom = Odometry(path.t[keep], path.poses[keep])
    return KidnapRun(aps, b, truth_xy, t_kidnap_s, jump_m, arr[:, 4], odom)


__all__ = ["HEAVY_TAILED", "KidnapRun", "make_run"]
