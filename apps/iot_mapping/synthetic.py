"""A synthetic IoT-mapping run: the simulator's ``iot`` room (3 devices in a 10 x 5 m room, wiros/sim/scenes/iot.yaml),
the robot (square array) driving the scene's waypoints once, and robot-side bearings of every device's transmissions
from ground-truth geometry plus an error model.

Two error models (``errors``):

- ``"heavy_tailed"``: what tests/test_iot_mapping.py used first: per bearing, independently, 15 % uniform outliers
  within ±60° and otherwise N(0, 9°); no per-link bias, no correlation. The draws (one ``default_rng(seed)`` for all
  devices in scene order, then the far device) are exactly the test's original ones;
- ``"wiros_real"`` (or a model YAML / :class:`wiros.sim.bearing_errors.BearingErrorModel`): the bearing-level
  model fitted to the real WiROS recording (per-link bias and scale, heavy tail, correlation over the distance the
  robot travels), issue #15; each device is one link with its own generator seeded from (seed, device MAC).

Optionally (``far_device``) a fourth transmitter far outside the room (40 m, 1.2 m) is heard only on the first 40
poses of the first straight leg, almost along it: no parallax, so a mapper must leave it unresolved.

**Bearings are not estimated from CSI here.** ``sigma_aoa_rad`` is what the bearing stage would report: 7° for the
heavy-tailed model and the real model's robust 1-sigma (11.4°).
"""

from __future__ import annotations

import csv
import functools
import math
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from wiros.bearing.io import write_bearings_csv
from wiros.bearing.types import Bearing
from wiros.convention import local_bearing, wrap_angle
from wiros.sim.scene import Scene

if TYPE_CHECKING:
    from wiros.sim.bearing_errors import BearingErrorModel

HEAVY_TAILED = "heavy_tailed"
FAR_MAC = "02:00:00:00:02:99"
FAR_XY_M = (40.0, 1.2)
FAR_N_POSES = 40
POSE_DT_S = 0.1


@dataclass
class IotRun:
    """One run: robot poses, robot-side bearings (time order), the true device positions and the errors drawn."""

    robot_id: str
    poses: np.ndarray                        # (N, 4) t, x, y, yaw of the robot (its array), 10 Hz
    bearings: list[Bearing]
    devices: dict[str, np.ndarray]           # lower-case MAC -> true (x, y), the room's devices (not the far one)
    abs_error_rad: dict[str, np.ndarray]     # lower-case MAC -> |measured - true| of its bearings, pose order
    far_mac: str | None                      # the no-parallax device's MAC, None without it
    sigma_rad: float                         # the sigma every bearing reports

    @property
    def median_abs_error_deg(self) -> float:
        """Median |bearing error| (deg) over the room's devices (the far one excluded)."""
        return float(np.degrees(np.median(np.concatenate(list(self.abs_error_rad.values())))))


def robot_path(points: list, speed_mps: float, dt_s: float) -> np.ndarray:
    """(N, 4) ``t, x, y, yaw`` rows driving ``points`` once at ``speed_mps``, one row every ``dt_s`` (yaw = leg
    heading; each leg starts at its first point and stops one step short of its last)."""
    out = []
    t = 0.0
    for a, b in zip(points[:-1], points[1:]):
        a, b = np.asarray(a, float), np.asarray(b, float)
        n = max(int(np.linalg.norm(b - a) / (speed_mps * dt_s)), 1)
        yaw = math.atan2(*(b - a)[::-1])
        for s in np.arange(n) / n:
            out.append((t, *(a + s * (b - a)), yaw))
            t += dt_s
    return np.array(out)


@functools.lru_cache(maxsize=8)
def _robust_sigma_rad(model: "BearingErrorModel") -> float:
    # the model's robust 1-sigma is a fixed-seed Monte Carlo of several seconds: once per model and process
    return math.radians(model.sigma_deg("robust"))


def _heavy_tailed_errors(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.where(rng.random(n) < 0.15, rng.uniform(-1, 1, n) * math.radians(60),
                    rng.normal(0, math.radians(9.0), n))


def make_run(seed: int, errors: object = HEAVY_TAILED, *, far_device: bool = True,
             scene: str | Path = "iot") -> IotRun:
    """Drive the scene's robot path once and draw the bearings of every device (see the module docstring)."""
    sc = Scene.load(scene)
    robot = sc.robots[0]
    spec = robot.trajectory or {}
    poses = robot_path(spec["points"], float(spec["speed_mps"]), POSE_DT_S)
    devices = {d.mac.lower(): np.asarray(d.pose[:2], float) for d in sc.devices}
    model = None
    if errors != HEAVY_TAILED:
        from wiros.sim.bearing_errors import BearingErrorModel
        model = BearingErrorModel.resolve(errors)           # type: ignore[arg-type]
    sigma_rad = math.radians(7.0) if model is None else _robust_sigma_rad(model)
    dist_m = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(poses[:, 1:3], axis=0), axis=1))]
    linear = robot.array.is_linear
    rng = np.random.default_rng(seed)
    rx_id = str(robot.rx_id)

    def rows(mac: str, t: np.ndarray, aoa: np.ndarray, rssi_dbm: float) -> list[Bearing]:
        return [Bearing(t=float(ti), rx_id=rx_id, txmac=mac, chan=36, bw_mhz=80, rssi_dbm=rssi_dbm,
                        aoa_rad=float(a), sigma_aoa_rad=sigma_rad) for ti, a in zip(t, aoa)]

    def measure(mac: str, true: np.ndarray, dist: np.ndarray) -> np.ndarray:
        assert model is not None
        link_rng = np.random.default_rng([seed, zlib.crc32(mac.lower().encode())])
        return model.measure(link_rng, dist, wrap_angle(true), linear)

    bearings: list[Bearing] = []
    abs_err: dict[str, np.ndarray] = {}
    for mac, xy in devices.items():
        truth = local_bearing(poses[:, 1:3], 0.0, xy) - poses[:, 3]
        if model is None:
            e = _heavy_tailed_errors(rng, len(poses))
            meas = wrap_angle(truth + e)
            abs_err[mac] = np.abs(e)
        else:
            meas = measure(mac, truth, dist_m)
            abs_err[mac] = np.abs(wrap_angle(meas - truth))
        bearings += rows(mac, poses[:, 0], meas, -50.0)
    if far_device:
        first_leg = poses[poses[:, 2] == poses[0, 2]][:FAR_N_POSES]
        far = np.asarray(FAR_XY_M)
        if model is None:
            meas = np.array([local_bearing(np.array([x, y]), yaw, far) + rng.normal(0, math.radians(5))
                             for _, x, y, yaw in first_leg])
        else:
            truth = local_bearing(first_leg[:, 1:3], 0.0, far) - first_leg[:, 3]
            meas = measure(FAR_MAC, truth, dist_m[: len(first_leg)])
        bearings += rows(FAR_MAC, first_leg[:, 0], meas, -80.0)
    bearings.sort(key=lambda b: b.t)
    return IotRun(rx_id, poses, bearings, devices, abs_err, FAR_MAC if far_device else None, sigma_rad)


def write_run(run: IotRun, out_dir: str | Path) -> None:
    """``bearings.csv``, ``poses.csv`` (t,x,y,yaw) and ``truth.csv`` (mac,x,y) of ``run`` into ``out_dir``."""
    out = Path(out_dir)
    write_bearings_csv(out / "bearings.csv", run.bearings)
    with open(out / "poses.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "x", "y", "yaw"])
        w.writerows(run.poses.tolist())
    with open(out / "truth.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["mac", "x", "y"])
        w.writerows([[m, *xy] for m, xy in run.devices.items()])


__all__ = ["FAR_MAC", "HEAVY_TAILED", "IotRun", "make_run", "robot_path", "write_run"]
