"""Demo scenarios: the demo config (wiros/config/demo_<scenario>.yaml), the derived scene, and the kidnap.

The demo runs a shipped scene with settings a 2-core machine keeps up with (20 MHz, ~10-20 frames/s per link,
one reported spatial stream), and deployed routers taken as calibrated (``chain_offsets: false``; the calibration
scenario is where calibration is exercised). The *kidnap* teleports the robot at ``kidnap.at_frac`` of the run: from
then on the ground truth follows the same loop ``kidnap.shift_s`` seconds further along, while the wheel odometry
keeps integrating its own increments and never sees the jump (that is what makes it a kidnapping).

The simulator has no teleport event in a trajectory spec yet, so the kidnap is applied here through
:func:`apply_kidnap` (the routers get it via :mod:`wiros.demo.source`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from wiros.errors import InputFileError, ParameterError
from wiros.sim.motion import OdometryNoise, Trajectory, odometry

SCENARIOS = ("slam", "kidnapped", "iot", "enterprise", "calibration")


@dataclass
class KidnapSpec:
    robot: str
    at_s: float          # simulated time of the teleport
    shift_s: float       # the truth jumps to where the loop would be this much later

    def to_env(self) -> str:
        return f"{self.robot},{self.at_s:.6f},{self.shift_s:.6f}"

    @classmethod
    def from_env(cls, text: str) -> "KidnapSpec":
        robot, at, shift = text.split(",")
        return cls(robot, float(at), float(shift))


@dataclass
class DemoConfig:
    """Settings of one demo scenario (see wiros/config/demo_slam.yaml for every key and its meaning)."""

    scenario: str
    scene: str
    duration_s: float = 60.0
    quick_duration_s: float = 8.0
    seed: int = 1
    bw_mhz: int = 20
    robot_rate_hz: float = 15.0
    ap_rate_hz: float = 10.0
    device_rate_hz: float = 5.0
    nss_mask: int = 1
    max_aps: int = 0                 # 0 = all
    quick_max_aps: int = 3
    kidnap_at_frac: float | None = 0.5
    kidnap_shift_s: float = 60.0
    algorithm: str = "rx_svd"
    offline_algorithms: list[str] = field(default_factory=list)   # [] = every registered algorithm
    offline_max_frames: int = 250
    bearing_params: dict = field(default_factory=dict)
    csi_params: dict = field(default_factory=dict)
    robot_csi_params: dict = field(default_factory=dict)
    slam_params: dict = field(default_factory=dict)
    localizer_params: dict = field(default_factory=dict)
    iot_params: dict = field(default_factory=dict)
    nodes: dict = field(default_factory=lambda: {"bearing": True, "slam": True, "localizer": True, "iot": True})
    ssh: str = "auto"                # auto (real sshd when root and /usr/sbin/sshd exist) | sshd | paramiko
    start_lead_s: float = 3.0        # simulated time starts this long after the routers are launched
    impairments: dict = field(default_factory=lambda: {"chain_offsets": False})
    source: str = ""

    @classmethod
    def load(cls, scenario: str, path: str | Path | None = None) -> "DemoConfig":
        """The config of a scenario: ``path`` or the shipped wiros/config/demo_<scenario>.yaml."""
        if path is None:
            ref = resources.files("wiros") / "config" / f"demo_{scenario}.yaml"
            if not ref.is_file():
                raise ParameterError(f"no demo config for scenario {scenario!r} (wiros/config/demo_{scenario}.yaml); "
                                     f"shipped: {', '.join(available_demo_scenarios()) or 'none'}")
            path = Path(str(ref))
        p = Path(path)
        try:
            data = yaml.safe_load(p.read_text()) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise InputFileError(p, f"cannot read the demo config: {exc}") from None
        if not isinstance(data, dict):
            raise InputFileError(p, "the demo config must be a mapping")
        known = set(cls.__dataclass_fields__) - {"scenario", "source"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise InputFileError(p, f"unknown key(s) {', '.join(unknown)}")
        data.setdefault("scene", scenario)
        cfg = cls(scenario=scenario, source=str(p), **data)
        cfg.validate()
        return cfg

    def validate(self) -> None:
        if self.bw_mhz not in (20, 40, 80):
            raise ParameterError(f"{self.source}: bw_mhz must be 20, 40 or 80")
        for name in ("robot_rate_hz", "ap_rate_hz", "device_rate_hz"):
            if not 0 < getattr(self, name) <= 100:
                raise ParameterError(f"{self.source}: {name} must be in (0, 100]")
        if not 1 <= self.nss_mask <= 15:
            raise ParameterError(f"{self.source}: nss_mask must be in 1..15")
        if self.kidnap_at_frac is not None and not 0 < self.kidnap_at_frac < 1:
            raise ParameterError(f"{self.source}: kidnap_at_frac must be in (0, 1) or null")
        if self.ssh not in ("auto", "sshd", "paramiko"):
            raise ParameterError(f"{self.source}: ssh must be auto, sshd or paramiko")


def available_demo_scenarios() -> list[str]:
    d = resources.files("wiros") / "config"
    return sorted(p.name[5:-5] for p in d.iterdir() if p.name.startswith("demo_") and p.name.endswith(".yaml"))


def shipped_scene_path(name: str) -> Path:
    p = Path(name)
    if p.suffix in (".yaml", ".yml") and p.is_file():
        return p
    ref = resources.files("wiros") / "sim" / "scenes" / f"{name}.yaml"
    if not ref.is_file():
        raise ParameterError(f"unknown scene {name!r}")
    return Path(str(ref))


def derive_scene(cfg: DemoConfig, max_aps: int = 0) -> dict[str, Any]:
    """The shipped scene with the demo's bandwidth, frame rates and impairments (a YAML-able mapping)."""
    data = yaml.safe_load(shipped_scene_path(cfg.scene).read_text())
    data["name"] = f"{data.get('name', cfg.scene)}-demo"
    data.setdefault("defaults", {})["bw_mhz"] = cfg.bw_mhz
    aps = list(data.get("aps") or [])
    if max_aps:
        aps = aps[:max_aps]
    for i, ap in enumerate(aps):
        ap["bw_mhz"] = cfg.bw_mhz
        ap["rate_hz"] = cfg.ap_rate_hz
        ap.setdefault("rx_id", f"127.0.1.{i + 1}")
    data["aps"] = aps
    for j, r in enumerate(data.get("robots") or []):
        r["bw_mhz"] = cfg.bw_mhz
        r["rate_hz"] = cfg.robot_rate_hz
        r.setdefault("rx_id", f"127.0.0.{j + 2}")
    for d in data.get("devices") or []:
        d["bw_mhz"] = cfg.bw_mhz
        d["rate_hz"] = cfg.device_rate_hz
    data["impairments"] = {**(data.get("impairments") or {}), **cfg.impairments}
    data.pop("capture", None)
    return data


# ---------------------------------------------------------------------------------------------------------------
# The kidnap

def kidnapped_trajectory(truth: Trajectory, at_s: float, shift_s: float) -> Trajectory:
    """``truth`` until ``at_s``; afterwards ``truth(t + shift_s)`` (an instantaneous teleport at ``at_s``)."""
    t = truth.t
    before = t < at_s
    t_after = t[~before]
    poses_after = np.stack([np.interp(t_after + shift_s, t, truth.poses[:, i], right=np.nan) for i in range(3)], -1)
    if np.isnan(poses_after).any():   # past the trajectory's end: hold the last pose
        poses_after = np.where(np.isnan(poses_after), truth.poses[-1], poses_after)
    # a sample just before the teleport instant, so interpolation jumps instead of sliding across the map
    p_before = np.array([np.interp(at_s - 1e-6, t, truth.poses[:, i]) for i in range(3)])
    t_new = np.concatenate([t[before], [at_s - 1e-6], t_after])
    poses = np.concatenate([truth.poses[before], p_before[None], poses_after])
    order = np.argsort(t_new, kind="stable")
    return Trajectory(t_new[order], poses[order])


def kidnapped_odometry(truth: Trajectory, kidnapped: Trajectory, at_s: float, noise: OdometryNoise,
                       rng: np.random.Generator) -> Trajectory:
    """Wheel odometry of the kidnapped robot: the increments of ``kidnapped`` except across the teleport."""
    t = kidnapped.t
    p = kidnapped.poses.copy()
    k = int(np.searchsorted(t, at_s))          # first sample after the jump
    if 0 < k < len(t):
        # rigidly move the post-kidnap part so it continues from the pre-kidnap pose: no jump in the increments
        a, b = p[k - 1], p[k]
        dyaw = a[2] - b[2]
        c, s = math.cos(dyaw), math.sin(dyaw)
        rel = p[k:, :2] - b[:2]
        p[k:, 0] = a[0] + c * rel[:, 0] - s * rel[:, 1]
        p[k:, 1] = a[1] + s * rel[:, 0] + c * rel[:, 1]
        p[k:, 2] = p[k:, 2] + dyaw
    return odometry(Trajectory(t, p), noise, rng)


def apply_kidnap(sim: Any, spec: KidnapSpec) -> None:
    """Teleport ``spec.robot`` of a :class:`wiros.sim.Simulator` (its truth and odometry) at ``spec.at_s``.

    Uses the simulator's trajectory tables directly: it has no public trajectory setter or teleport event yet.
    """
    robot = sim.radio(spec.robot)
    truth = sim.trajectory(robot.id)
    new = kidnapped_trajectory(truth, spec.at_s, spec.shift_s)
    rng = np.random.default_rng([sim.seed, 11, sim.scene.robots.index(robot)])
    sim._trajectories[robot.id] = new
    sim._odometry[robot.id] = kidnapped_odometry(truth, new, spec.at_s, OdometryNoise.from_dict(robot.odometry), rng)


__all__ = ["DemoConfig", "KidnapSpec", "SCENARIOS", "apply_kidnap", "available_demo_scenarios", "derive_scene",
           "kidnapped_odometry", "kidnapped_trajectory", "shipped_scene_path"]
