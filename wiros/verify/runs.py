"""What each recording is for: the run list, from the command line or a manifest YAML.

Manifest (``wiros verify --manifest runs.yaml``; relative paths are relative to the manifest's directory)::

    array: array_robot.yaml          # optional here; --array on the command line wins
    poses: poses.csv                 # default ground truth for every run: t,x,y,yaw (map frame, yaw rad)
    tx: [0.0, 0.0]                   # default transmitter map position (m)
    mac: "02:00:00:00:02:01"         # optional: the transmitter to evaluate (default: the most frequent one)
    mount_yaw_deg: 0                 # optional: array yaw relative to the robot
    calibration: [cal/]              # optional calibration files/directories, keyed by (rx_id, chan, bw)
    aps: aps.yaml                    # optional AP positions for the channel-switching map (wiros sim aps.yaml)
    runs:
      - {file: static.pcap, role: stability}
      - {file: cal_ch36_r0.pcap, role: calibration, reset: 0}
      - {file: test_ch36_r0.pcap, role: test, reset: 0}
      - {file: test_ch36_r1.pcap, role: test, reset: 1, calibration: [old_cal.wcal.npz]}
      - {file: drive.mcap, role: drive, poses: drive_poses.csv}

Roles: ``stability`` (a static pair; section 1), ``calibration`` (a calibration drive: its calibration is computed
here and applied to the test runs of the same reset), ``test`` (bearing errors, sections 2 and 3), ``drive`` (channel
switching, section 4). ``role`` may be a list. ``reset`` counts router reboots (0 = as first powered on): a
calibration is valid only within its reset. A run's own ``poses``/``tx``/``mac``/``calibration`` override the
top-level ones.

Without a manifest every RECORDING is a ``stability`` and ``drive`` candidate (used when it is static / switches
channels), and also a ``test`` run when ``--poses`` and ``--tx`` are given; all are reset 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from wiros.errors import InputFileError
from wiros.io import read_yaml
from wiros.mapping import check_keys
from wiros.verify.errors import ManifestError

ROLES = ("stability", "calibration", "test", "drive")


@dataclass
class Run:
    """One recording and what to do with it."""

    path: Path
    roles: frozenset[str]
    reset: int = 0
    poses: Path | None = None
    tx_xy: tuple[float, float] | None = None
    mac: str | None = None
    calibration: list[Path] = field(default_factory=list)
    mount_yaw_deg: float = 0.0
    explicit: bool = False              # roles given by a manifest (not guessed)

    @property
    def name(self) -> str:
        return self.path.name

    def has_truth(self) -> bool:
        return self.poses is not None and self.tx_xy is not None


@dataclass
class RunSet:
    runs: list[Run]
    array: Path | str | None = None
    aps: Path | None = None
    calibration: list[Path] = field(default_factory=list)
    source: str = "command line"


def _path(base: Path, value: Any, where: str, manifest: Path) -> Path:
    if not isinstance(value, str) or not value:
        raise ManifestError(manifest, f"{where}: expected a file name, got {value!r}")
    p = Path(value)
    p = p if p.is_absolute() else base / p
    if not p.exists():
        raise ManifestError(manifest, f"{where}: {p} not found")
    return p


def _tx(value: Any, where: str, manifest: Path) -> tuple[float, float] | None:
    if value is None:
        return None
    try:
        x, y = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ManifestError(manifest, f"{where}: tx must be [x, y] in metres, got {value!r}") from None
    return (x, y)


def _paths(base: Path, value: Any, where: str, manifest: Path) -> list[Path]:
    if value is None:
        return []
    items = value if isinstance(value, list) else [value]
    return [_path(base, v, where, manifest) for v in items]


def load_manifest(path: str | Path) -> RunSet:
    """Parse and check a manifest (every file must exist; calibration/test runs need poses and tx)."""
    path = Path(path)
    try:
        doc = read_yaml(path)
    except InputFileError as exc:
        raise ManifestError(path, exc.problem if exc.problem == "file not found" else
                            f"not a readable YAML manifest: {exc.problem}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("runs"), list) or not doc["runs"]:
        raise ManifestError(path, "expected a mapping with a non-empty 'runs' list")
    check_keys(doc, {"array", "poses", "tx", "mac", "mount_yaw_deg", "calibration", "aps", "runs"},
               lambda unknown, _: ManifestError(path, f"unknown top-level keys {sorted(unknown)}"))
    base = path.parent
    poses = _path(base, doc["poses"], "poses", path) if doc.get("poses") is not None else None
    tx = _tx(doc.get("tx"), "tx", path)
    cal = _paths(base, doc.get("calibration"), "calibration", path)
    default_mount_yaw_deg: float = doc.get("mount_yaw_deg", 0.0)
    runs = []
    for i, entry in enumerate(doc["runs"]):
        where = f"runs[{i}]"
        if not isinstance(entry, dict) or "file" not in entry:
            raise ManifestError(path, f"{where}: expected a mapping with 'file'")
        check_keys(entry, {"file", "role", "reset", "poses", "tx", "mac", "calibration", "mount_yaw_deg"},
                   lambda unknown, _: ManifestError(path, f"{where}: unknown keys {sorted(unknown)}"))
        roles = entry.get("role", "test")
        roles = set(roles if isinstance(roles, list) else [roles])
        if not roles or not roles <= set(ROLES):
            raise ManifestError(path, f"{where}: role must be one or more of {list(ROLES)}, got {entry.get('role')!r}")
        try:
            reset = int(entry.get("reset", 0))
        except (TypeError, ValueError):
            raise ManifestError(path, f"{where}: reset must be an integer, got {entry.get('reset')!r}") from None
        run = Run(_path(base, entry["file"], f"{where}.file", path), frozenset(roles), reset,
                  _path(base, entry["poses"], f"{where}.poses", path) if entry.get("poses") else poses,
                  _tx(entry.get("tx"), f"{where}.tx", path) or tx, (entry.get("mac") or doc.get("mac") or None),
                  _paths(base, entry.get("calibration"), f"{where}.calibration", path) or list(cal),
                  float(entry.get("mount_yaw_deg", default_mount_yaw_deg)), True)
        if run.mac is not None:
            run.mac = str(run.mac).lower()
        if roles & {"calibration", "test"} and not run.has_truth():
            raise ManifestError(path, f"{where} ({run.name}): a {'/'.join(sorted(roles & {'calibration', 'test'}))} "
                                      f"run needs poses and tx (in the entry or at the top level)")
        runs.append(run)
    array = doc.get("array")
    if isinstance(array, str) and (base / array).exists():
        array = base / array
    aps = _path(base, doc["aps"], "aps", path) if doc.get("aps") else None
    return RunSet(runs, array, aps, cal, str(path))


def runs_from_args(recordings: list[str], poses: str | None, tx: tuple[float, float] | None, mac: str | None,
                   calibration: list[str], mount_yaw_deg: float = 0.0) -> RunSet:
    """The run list of plain command-line recordings (see module docstring)."""
    from wiros.errors import InputFileError

    runs = []
    for r in recordings:
        p = Path(r)
        if not p.exists():
            raise InputFileError(p, "file not found")
        roles = {"stability", "drive"} | ({"test"} if poses and tx else set())
        runs.append(Run(p, frozenset(roles), 0, Path(poses) if poses else None, (tx[0], tx[1]) if tx else None,
                        mac.lower() if mac else None, [Path(c) for c in calibration], mount_yaw_deg))
    return RunSet(runs, None, None, [Path(c) for c in calibration])


__all__ = ["ROLES", "Run", "RunSet", "load_manifest", "runs_from_args"]
