"""Demo scenarios: the demo config (wiros/config/demo_<scenario>.yaml), the derived scene, and the kidnap.

The demo runs a shipped scene with settings a 2-core machine keeps up with (20 MHz, ~10-20 frames/s per link,
one reported spatial stream), and deployed routers taken as calibrated (``chain_offsets: false``; the calibration
scenario is where calibration is exercised). The *kidnap* teleports the robot at ``kidnap.at_frac`` of the run: from
then on the ground truth follows the same loop ``kidnap.shift_s`` seconds further along, while the wheel odometry
keeps integrating its own increments and never sees the jump (that is what makes it a kidnapping).

The kidnap is applied through :meth:`wiros.sim.Simulator.teleport` by :func:`apply_kidnap` (the routers get it via
:mod:`wiros.demo.source`, the odometry publisher via :mod:`wiros.demo.odom`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from wiros.errors import InputFileError, ParameterError
from wiros.io import read_yaml
from wiros.mapping import dataclass_from_mapping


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
    robot_speed_mps: float | None = None   # None = the scene's; else every robot's trajectory speed
    max_aps: int = 0                 # 0 = all
    quick_max_aps: int = 3
    kidnap_at_frac: float | None = 0.5
    kidnap_shift_s: float = 60.0
    algorithm: str = "rx_svd"
    offline_algorithms: list[str] = field(default_factory=list)   # [] = every registered algorithm
    offline_max_frames: int = 250
    real_error_model: str = "wiros_real"   # the run replayed offline under this bearing-error model ("" = off)
    bearing_params: dict = field(default_factory=dict)
    csi_params: dict = field(default_factory=dict)
    robot_csi_params: dict = field(default_factory=dict)
    slam_params: dict = field(default_factory=dict)
    localizer_params: dict = field(default_factory=dict)
    iot_params: dict = field(default_factory=dict)
    nodes: dict = field(default_factory=lambda: {"bearing": True, "slam": True, "localizer": True, "iot": True})
    ssh: str = "auto"                # auto (real sshd when root and /usr/sbin/sshd exist) | sshd | paramiko
    start_lead_s: float = 3.0        # wall seconds between the graph being up and the scene clock starting
    impairments: dict = field(default_factory=lambda: {"chain_offsets": False})
    devices: list[dict] = field(default_factory=list)    # extra static transmitters added to the scene (IoT mapper)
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
            data = read_yaml(p) or {}
        except InputFileError as exc:
            raise InputFileError(p, f"cannot read the demo config: {exc.problem}") from None
        if not isinstance(data, dict):
            raise InputFileError(p, "the demo config must be a mapping")
        data.setdefault("scene", scenario)
        cfg = dataclass_from_mapping(cls, data, lambda unknown, _: InputFileError(
            p, f"unknown key(s) {', '.join(sorted(map(str, unknown)))}"), exclude=("scenario", "source"),
            scenario=scenario, source=str(p))
        cfg.validate()
        return cfg

    def validate(self) -> None:
        if self.bw_mhz not in (20, 40, 80):
            raise ParameterError(f"{self.source}: bw_mhz must be 20, 40 or 80")
        for name in ("robot_rate_hz", "ap_rate_hz", "device_rate_hz"):
            if not 0 < getattr(self, name) <= 100:
                raise ParameterError(f"{self.source}: {name} must be in (0, 100]")
        if self.robot_speed_mps is not None and not 0 < self.robot_speed_mps <= 10:
            raise ParameterError(f"{self.source}: robot_speed_mps must be in (0, 10] or null")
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
    """The shipped scene with the demo's bandwidth, frame rates, robot speed and impairments (a YAML-able mapping)."""
    data = read_yaml(shipped_scene_path(cfg.scene))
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
        if cfg.robot_speed_mps is not None and isinstance(r.get("trajectory"), dict):
            r["trajectory"] = {**r["trajectory"], "speed_mps": cfg.robot_speed_mps}
        r.setdefault("rx_id", f"127.0.0.{j + 2}")
    data["devices"] = [*(data.get("devices") or []), *(dict(d) for d in cfg.devices)]
    for d in data["devices"]:
        d["bw_mhz"] = cfg.bw_mhz
        d["rate_hz"] = cfg.device_rate_hz
    data["impairments"] = {**(data.get("impairments") or {}), **cfg.impairments}
    data.pop("capture", None)
    return data


# ---------------------------------------------------------------------------------------------------------------
# The kidnap

def apply_kidnap(sim: Any, spec: KidnapSpec) -> None:
    """Teleport ``spec.robot`` of a :class:`wiros.sim.Simulator` at ``spec.at_s`` to where its loop would be
    ``spec.shift_s`` later (:meth:`~wiros.sim.Simulator.teleport`; the odometry does not see the jump)."""
    sim.teleport(spec.robot, spec.at_s, to_time_s=spec.at_s + spec.shift_s)


__all__ = ["DemoConfig", "KidnapSpec", "apply_kidnap", "available_demo_scenarios", "derive_scene",
           "shipped_scene_path"]
