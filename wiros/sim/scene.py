"""Scenes: a 2-D floor plan with access points, robots and static devices, loaded from YAML.

YAML layout (every key except ``radios`` entries' ``id``/``position`` is optional)::

    name: kidnapped
    description: four APs in a 5 x 10 m room
    walls:                       # reflect (coefficient, real amplitude) and optionally attenuate crossing paths
      - {from: [0, 0], to: [5, 0], reflection: -0.5, attenuation_db: 0}
      - {polygon: [[0, 0], [5, 0], [5, 10], [0, 10]], reflection: -0.5}     # closed outline shortcut
    obstacles:                   # block (attenuate) without reflecting: NLOS
      - {from: [2, 3], to: [3, 3], attenuation_db: 15}
    defaults: {channel: 36, bw_mhz: 80, tx_power_dbm: 20, noise_figure_db: 7}
    aps:
      - {id: ap1, mac: "02:00:00:00:01:01", position: [0.2, 0.2], yaw_deg: 45, array: square_0019,
         rate_hz: 20, rx_id: 127.0.1.1, ssid: lab-ap-1}
    robots:
      - id: robot
        mac: "02:00:00:00:00:02"
        array: rtac86u_ula
        mount_yaw_deg: 0
        rx_id: 127.0.0.2
        trajectory: {type: waypoints, points: [[1, 1], [4, 1]], speed_mps: 0.5, loop: true}
                    # or {type: random, centre: [x, y], radius_m: 5, speed_mps: 0.4}
                    # or {type: static, pose: [x, y, yaw_deg]}
        odometry: {trans_sigma_frac: 0.02, rot_sigma_rad_per_rad: 0.02, heading_bias_rad_per_m: 0.002}
    devices:
      - {id: phone, mac: "02:00:00:00:02:01", position: [3, 4], rate_hz: 10}   # single antenna by default
    impairments: {sto: true, noise: true, ...}   # overrides of ImpairmentConfig fields
    capture:                     # what ``wiros sim`` records (default: every receiver in its own tuning)
      receivers: [robot, ap1]
      tuning: {ap1: {channel: 36, bw_mhz: 80}}

Channels are *control* channels (as in ``wl chanspec 36/80``). Default receive ids (router IPs, loopback): AP i (1-based,
file order) -> ``127.0.1.i``, robot j -> ``127.0.0.(j+2)``; devices have no rx_id (they only transmit).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from wiros.arrays import ArrayGeometry, load_array
from wiros.csi.channels import SUPPORTED_BW_MHZ, centre_channel, validate_channel
from wiros.errors import ParameterError, WirosError
from wiros.io import YamlError, parse_yaml
from wiros.mapping import check_keys
from wiros.sim.errors import SceneError, UnknownNode
from wiros.sim.motion import OdometryNoise
from wiros.sim.multipath import Segments



@dataclass(frozen=True)
class Wall:
    """A segment that reflects with amplitude coefficient ``reflection`` and attenuates crossings by ``attenuation_db``."""

    p0: tuple[float, float]
    p1: tuple[float, float]
    reflection: float = -0.5
    attenuation_db: float = 0.0


@dataclass
class Radio:
    """A radio in the scene: an access point, a robot's router or a static device.

    ``pose`` is the array pose (x, y, yaw_deg) for static radios; robots get theirs from ``trajectory``.
    ``rate_hz`` is how often it transmits (0: never; a robot or AP can be switched to beacon mode at run time).
    """

    id: str
    kind: str                                   # "ap" | "robot" | "device"
    mac: str
    array: ArrayGeometry
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    channel: int = 36
    bw_mhz: int = 80
    tx_power_dbm: float = 20.0
    noise_figure_db: float = 7.0
    rate_hz: float = 0.0
    rx_id: str | None = None
    ssid: str = ""
    mount_yaw_deg: float = 0.0
    trajectory: dict | None = None
    odometry: dict = field(default_factory=dict)

    @property
    def centre_channel(self) -> int:
        return centre_channel(self.channel, self.bw_mhz)

    @property
    def n_antennas(self) -> int:
        return self.array.n_antennas

    @property
    def is_mobile(self) -> bool:
        return self.kind == "robot"


@dataclass
class Scene:
    """A floor plan and its radios. ``radios`` keeps file order: APs, then robots, then devices."""

    name: str
    walls: list[Wall]
    obstacles: list[Wall]
    radios: list[Radio]
    impairments: dict = field(default_factory=dict)
    capture: dict = field(default_factory=dict)
    description: str = ""
    source: str = "<dict>"

    def __post_init__(self) -> None:
        ids = [r.id for r in self.radios]
        dup = {i for i in ids if ids.count(i) > 1}
        if dup:
            raise SceneError(self.source, f"duplicate radio ids {sorted(dup)}")
        macs = [r.mac for r in self.radios]
        dup = {m for m in macs if macs.count(m) > 1}
        if dup:
            raise SceneError(self.source, f"duplicate MAC addresses {sorted(dup)}")
        rx_ids = [r.rx_id for r in self.radios if r.rx_id]
        dup = {m for m in rx_ids if rx_ids.count(m) > 1}
        if dup:
            raise SceneError(self.source, f"duplicate rx_id {sorted(dup)}")

    # lookup ----------------------------------------------------------------------------------------------------
    def radio(self, key: str) -> Radio:
        """A radio by id, rx_id (router IP) or MAC."""
        for r in self.radios:
            if key in (r.id, r.rx_id, r.mac):
                return r
        raise UnknownNode(f"scene {self.name!r} has no radio {key!r}; ids: {[r.id for r in self.radios]}")

    @property
    def aps(self) -> list[Radio]:
        return [r for r in self.radios if r.kind == "ap"]

    @property
    def robots(self) -> list[Radio]:
        return [r for r in self.radios if r.kind == "robot"]

    @property
    def devices(self) -> list[Radio]:
        return [r for r in self.radios if r.kind == "device"]

    @property
    def receivers(self) -> list[Radio]:
        return [r for r in self.radios if r.rx_id]

    def segments(self) -> Segments:
        """Walls and obstacles as one :class:`Segments` array set (walls first)."""
        items = self.walls + self.obstacles
        if not items:
            return Segments.empty()
        return Segments(np.array([w.p0 for w in items], float), np.array([w.p1 for w in items], float),
                        np.array([w.reflection for w in items], float),
                        np.array([w.attenuation_db for w in items], float))

    # loading ---------------------------------------------------------------------------------------------------
    @classmethod
    def load(cls, name_or_path: str | Path) -> "Scene":
        """Load a shipped scene by name (``available_scenes()``) or a YAML file by path."""
        path = Path(name_or_path)
        if not path.suffix and not path.exists():
            shipped = _scenes_dir() / f"{name_or_path}.yaml"
            if not shipped.is_file():
                raise SceneError(name_or_path, f"no such scene; shipped scenes: {available_scenes()}")
            text, source = shipped.read_text(), str(shipped)
        else:
            try:
                text, source = path.read_text(), str(path)
            except FileNotFoundError:
                raise SceneError(path, "file not found") from None
            except (OSError, UnicodeDecodeError) as exc:
                raise SceneError(path, f"cannot read: {exc}") from None
        try:
            data = parse_yaml(text, source)
        except YamlError as exc:
            raise SceneError(source, exc.problem) from None
        return cls.from_dict(data, source)

    @classmethod
    def from_dict(cls, data: Any, source: str = "<dict>") -> "Scene":
        if not isinstance(data, dict):
            raise SceneError(source, "a scene must be a YAML mapping")
        known = {"name", "description", "walls", "obstacles", "defaults", "aps", "robots", "devices", "impairments",
                 "capture"}
        check_keys(data, known, lambda unknown, allowed: SceneError(
            source, f"unknown top-level keys {sorted(unknown)}; known: {allowed}"))
        try:
            walls = _parse_segments(data.get("walls") or [], "walls", -0.5, 0.0)
            obstacles = _parse_segments(data.get("obstacles") or [], "obstacles", 0.0, 10.0)
            defaults = _mapping(data.get("defaults") or {}, "defaults")
            radios: list[Radio] = []
            for kind, key in (("ap", "aps"), ("robot", "robots"), ("device", "devices")):
                entries = data.get(key) or []
                if not isinstance(entries, list):
                    raise ValueError(f"'{key}' must be a list")
                for i, entry in enumerate(entries):
                    radios.append(_parse_radio(entry, kind, i, defaults, f"{key}[{i}]"))
            impairments = _mapping(data.get("impairments") or {}, "impairments")
            capture = _mapping(data.get("capture") or {}, "capture")
        except SceneError:
            raise
        except (WirosError, ValueError, TypeError, KeyError) as exc:
            raise SceneError(source, str(exc)) from None
        return cls(str(data.get("name", Path(source).stem)), walls, obstacles, radios, impairments, capture,
                   str(data.get("description", "")), source)


def _scenes_dir():
    return resources.files("wiros.sim") / "scenes"


def available_scenes() -> list[str]:
    """Names of the scenes shipped in ``wiros/sim/scenes``."""
    root = _scenes_dir()
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".yaml"))


def _mapping(value: Any, what: str) -> dict:
    if not isinstance(value, dict):
        raise ValueError(f"'{what}' must be a mapping")
    return value


def _point(value: Any, what: str) -> tuple[float, float]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be a finite [x, y] pair, got {value!r}")
    return float(arr[0]), float(arr[1])


def _parse_segments(entries: Any, what: str, default_refl: float, default_att: float) -> list[Wall]:
    if not isinstance(entries, list):
        raise ValueError(f"'{what}' must be a list")
    out: list[Wall] = []
    for i, e in enumerate(entries):
        e = _mapping(e, f"{what}[{i}]")
        refl = float(e.get("reflection", default_refl))
        att = float(e.get("attenuation_db", default_att))
        if not -1.0 <= refl <= 1.0:
            raise ValueError(f"{what}[{i}]: reflection must be in [-1, 1], got {refl}")
        if not 0.0 <= att <= 200.0:
            raise ValueError(f"{what}[{i}]: attenuation_db must be in [0, 200], got {att}")
        if "polygon" in e:
            pts = [_point(p, f"{what}[{i}].polygon") for p in e["polygon"]]
            if len(pts) < 3:
                raise ValueError(f"{what}[{i}]: a polygon needs at least 3 points")
            pairs = list(zip(pts, pts[1:] + pts[:1])) if e.get("closed", True) else list(zip(pts, pts[1:]))
        elif "from" in e and "to" in e:
            pairs = [(_point(e["from"], f"{what}[{i}].from"), _point(e["to"], f"{what}[{i}].to"))]
        else:
            raise ValueError(f"{what}[{i}]: needs 'from' and 'to', or 'polygon'")
        for a, b in pairs:
            if np.hypot(b[0] - a[0], b[1] - a[1]) < 1e-6:
                raise ValueError(f"{what}[{i}]: zero-length segment at {a}")
            out.append(Wall(a, b, refl, att))
    return out


_RADIO_KEYS = {"id", "mac", "array", "position", "yaw_deg", "channel", "bw_mhz", "tx_power_dbm", "noise_figure_db",
               "rate_hz", "rx_id", "ssid", "mount_yaw_deg", "trajectory", "odometry"}


def _parse_radio(entry: Any, kind: str, index: int, defaults: dict, what: str) -> Radio:
    e = {**{k: v for k, v in defaults.items() if k in ("channel", "bw_mhz", "tx_power_dbm", "noise_figure_db")},
         **_mapping(entry, what)}
    check_keys(e, _RADIO_KEYS, lambda unknown, _: ValueError(f"{what}: unknown keys {sorted(unknown)}"))
    if "id" not in e:
        raise ValueError(f"{what}: missing 'id'")
    rid = str(e["id"])
    mac = str(e.get("mac", _default_mac(kind, index))).lower()
    parts = mac.split(":")
    if len(parts) != 6 or not all(len(p) == 2 and all(c in "0123456789abcdef" for c in p) for p in parts):
        raise ValueError(f"{what}: bad MAC address {mac!r}")
    array = load_array(str(e.get("array", "single" if kind == "device" else "square_0019")))
    bw = int(e.get("bw_mhz", 80 if kind != "device" else 20))
    if bw not in SUPPORTED_BW_MHZ:
        raise ValueError(f"{what}: bw_mhz must be one of {SUPPORTED_BW_MHZ}, got {bw}")
    channel = e.get("channel", 36)
    if not isinstance(channel, int):
        raise ValueError(f"{what}: channel must be an integer control channel, got {channel!r}")
    validate_channel(channel, bw)
    trajectory = e.get("trajectory")
    if kind == "robot":
        if trajectory is None:
            raise ValueError(f"{what}: a robot needs a 'trajectory'")
        trajectory = _mapping(trajectory, f"{what}.trajectory")
        pose = (0.0, 0.0, 0.0)
    else:
        if "position" not in e:
            raise ValueError(f"{what}: missing 'position'")
        x, y = _point(e["position"], f"{what}.position")
        pose = (x, y, float(e.get("yaw_deg", 0.0)))
    rate = float(e.get("rate_hz", 10.0 if kind == "device" else 0.0))
    if not 0.0 <= rate <= 1000.0:
        raise ValueError(f"{what}: rate_hz must be in [0, 1000], got {rate}")
    default_rx = {"ap": f"127.0.1.{index + 1}", "robot": f"127.0.0.{index + 2}", "device": None}[kind]
    rx_id = e.get("rx_id", default_rx)
    if rx_id is not None and not str(rx_id).startswith("127."):
        raise ValueError(f"{what}: rx_id must be a loopback address (127.x.y.z), got {rx_id!r}")
    odometry_noise = dict(_mapping(e.get("odometry") or {}, f"{what}.odometry"))
    try:
        OdometryNoise.from_dict(odometry_noise)       # a typo is an error at load, not when odometry is first asked for
    except ParameterError as exc:
        raise ValueError(f"{what}.odometry: {exc}") from None
    return Radio(rid, kind, mac, array, pose, channel, bw, float(e.get("tx_power_dbm", 20.0 if kind != "device" else 15.0)),
                 float(e.get("noise_figure_db", 7.0)), rate, None if rx_id is None else str(rx_id),
                 str(e.get("ssid", rid if kind == "ap" else "")), float(e.get("mount_yaw_deg", 0.0)), trajectory,
                 odometry_noise)


def _default_mac(kind: str, index: int) -> str:
    code = {"ap": 1, "robot": 0, "device": 2}[kind]
    return f"02:00:00:00:{code:02x}:{index + 1:02x}"


__all__ = ["Radio", "Scene", "Wall", "available_scenes"]
