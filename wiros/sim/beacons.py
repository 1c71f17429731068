"""Beacons of the virtual routers: the frames ``send.sh`` injects, and the registry a scene's routers share.

While ``send.sh`` runs, a router is a transmitter in the scene. It announces that in a :class:`BeaconRegistry` (a
directory of JSON files shared by every virtual router of the scene), which the other routers read and pass to
their simulator as extra transmitters.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from wiros.sim.errors import VirtualRouterError


@dataclass(frozen=True)
class Beacon:
    """An injected-frame stream of ``send.sh``: who sends, on which chanspec, how often, with which MAC."""

    router_id: str
    mac: str
    chanspec: int
    bw_mhz: int
    nss: int
    period_us: int
    hw_generation: int = 0


class BeaconRegistry:
    """A directory of ``<router_id>.json`` files: the beacons running right now, shared by a scene's routers.

    Writes are atomic (temp file + rename). Entries of dead processes are ignored. The directory also holds the
    scene's shared time origin (``epoch.json``, written once), so all routers agree on simulation time.
    """

    def __init__(self, directory: str | os.PathLike) -> None:
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)

    def epoch(self) -> float:
        """The scene's time origin (Unix seconds): written by the first router to ask, read by the others."""
        path = self.dir / "epoch.json"
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            for _ in range(50):
                try:
                    return float(json.loads(path.read_text())["epoch_unix_s"])
                except (ValueError, KeyError, OSError):
                    time.sleep(0.01)
            raise VirtualRouterError(f"{path}: unreadable time origin")
        now = time.time()
        with os.fdopen(fd, "w") as fh:
            json.dump({"epoch_unix_s": now}, fh)
        return now

    def publish(self, beacon: Beacon) -> None:
        """Announce (or update) a router's running beacon."""
        tmp = self.dir / f".{beacon.router_id}.{os.getpid()}.tmp"
        tmp.write_text(json.dumps({**asdict(beacon), "pid": os.getpid()}))
        os.replace(tmp, self.dir / f"{beacon.router_id}.json")

    def withdraw(self, router_id: str) -> None:
        """Remove a router's beacon, if any."""
        try:
            (self.dir / f"{router_id}.json").unlink()
        except FileNotFoundError:
            pass

    def beacons(self, exclude: str = "") -> list[Beacon]:
        """The beacons of live processes, except router ``exclude``'s."""
        out = []
        for path in sorted(self.dir.glob("*.json")):
            if path.name == "epoch.json" or path.stem == exclude:
                continue
            try:
                entry = json.loads(path.read_text())
                pid = int(entry.pop("pid"))
                if pid != os.getpid():
                    os.kill(pid, 0)
                out.append(Beacon(**entry))
            except (OSError, ValueError, KeyError, TypeError):
                continue
        return out


def default_registry_dir(scene: str | None) -> Path:
    """The registry directory of a scene when none is given: one per user and scene file, under ``$TMPDIR``."""
    key = hashlib.sha1(str(Path(scene).resolve() if scene else "no-scene").encode()).hexdigest()[:12]
    return Path(os.environ.get("TMPDIR", "/tmp")) / f"wiros-sim-{os.getuid()}" / key

