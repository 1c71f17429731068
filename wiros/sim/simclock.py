"""Simulated time shared by the processes of one scene: a tiny memory-mapped file, one writer, many readers.

The scene clock maps wall time to simulated time piecewise linearly::

    t_sim = min(end_s, sim_anchor_s + (time.time() - wall_anchor_unix_s) * rate)

The writer (the demo's clock process) changes ``rate`` (0 pauses the scene, < 1 slows it) by re-anchoring at the
current simulated time, so simulated time never jumps or runs backwards; it stops exactly at ``end_s``. Readers
(virtual routers, simulated odometry, the CSI nodes, the demo runner) map the file and compute ``t_sim`` without a
system call beyond ``time.time()``. A sequence counter makes reads consistent while the writer updates (a seqlock:
odd while writing).

ROS stamps of a scene are ``epoch_unix_s + t_sim``; the clock process publishes the same on ``/clock`` for nodes
with ``use_sim_time``.
"""

from __future__ import annotations

import math
import mmap
import os
import struct
import time
from pathlib import Path

from wiros.errors import ParameterError

CLOCK_FILE = "clock.bin"
_MAGIC = 0x57495253434C4B31            # "WIRSCLK1"
_FMT = "<QQddddd"                      # magic, seq, epoch_unix_s, wall_anchor_unix_s, sim_anchor_s, rate, end_s
_SIZE = struct.calcsize(_FMT)
READ_TIMEOUT_S = 2.0                   # a reader waits this long for a writer stuck mid-update


class SimClockError(ParameterError):
    """The clock file is missing, truncated or not a scene clock."""


class SimClock:
    """Read side of a scene clock file."""

    def __init__(self, path: str | os.PathLike, *, _writable: bool = False) -> None:
        self.path = Path(path)
        try:
            fd = os.open(self.path, os.O_RDWR if _writable else os.O_RDONLY)
        except OSError as exc:
            raise SimClockError(f"{self.path}: no scene clock ({exc.strerror})") from None
        try:
            if os.fstat(fd).st_size < _SIZE:
                raise SimClockError(f"{self.path}: truncated scene clock")
            self._map = mmap.mmap(fd, _SIZE, access=mmap.ACCESS_WRITE if _writable else mmap.ACCESS_READ)
        finally:
            os.close(fd)
        if struct.unpack_from("<Q", self._map, 0)[0] != _MAGIC:
            raise SimClockError(f"{self.path}: not a scene clock file")

    @classmethod
    def find(cls, directory: str | os.PathLike) -> "SimClock | None":
        """The clock of a scene registry directory, or None when the scene runs on plain wall time."""
        path = Path(directory) / CLOCK_FILE
        return cls(path) if path.exists() else None

    def _read(self) -> tuple[float, float, float, float, float]:
        # The writer may be descheduled mid-update (seq odd) for tens of ms on a loaded machine: spin briefly, then
        # yield the CPU until it finishes, for at most READ_TIMEOUT_S
        deadline = None
        tries = 0
        while True:
            _, seq0, epoch, wall0, sim0, rate, end = struct.unpack_from(_FMT, self._map, 0)
            if seq0 % 2 == 0 and struct.unpack_from("<Q", self._map, 8)[0] == seq0:
                return epoch, wall0, sim0, rate, end
            tries += 1
            if tries < 100:
                continue
            now = time.monotonic()
            if deadline is None:
                deadline = now + READ_TIMEOUT_S
            elif now > deadline:
                raise SimClockError(f"{self.path}: the writer never finished an update "
                                    f"(sequence {seq0} odd for {READ_TIMEOUT_S:g} s)")
            time.sleep(0.0005)

    @property
    def epoch_unix_s(self) -> float:
        """Unix time of simulated time 0 (ROS stamps are ``epoch + t_sim``)."""
        return self._read()[0]

    @property
    def rate(self) -> float:
        """Simulated seconds per wall second right now (0: paused)."""
        return self._read()[3]

    @property
    def end_s(self) -> float:
        """Simulated time at which the clock stops for good (inf: never)."""
        return self._read()[4]

    def now_s(self, wall_unix_s: float | None = None) -> float:
        """Simulated time now (or at wall time ``wall_unix_s``), s."""
        _, wall0, sim0, rate, end = self._read()
        wall = time.time() if wall_unix_s is None else wall_unix_s
        return min(end, sim0 + max(0.0, wall - wall0) * rate)

    def stamp_s(self, wall_unix_s: float | None = None) -> float:
        """The ROS stamp of now (or of wall time ``wall_unix_s``, e.g. a datagram's kernel receive time):
        ``epoch + t_sim``, s."""
        epoch, wall0, sim0, rate, end = self._read()
        wall = time.time() if wall_unix_s is None else wall_unix_s
        return epoch + min(end, sim0 + max(0.0, wall - wall0) * rate)

    def close(self) -> None:
        self._map.close()


class SimClockWriter(SimClock):
    """The one writer of a scene clock: creates the file (paused at ``t_sim = 0``) and sets the rate."""

    def __init__(self, path: str | os.PathLike, epoch_unix_s: float, *, start_s: float = 0.0,
                 rate: float = 0.0, end_s: float = math.inf) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_bytes(struct.pack(_FMT, _MAGIC, 0, float(epoch_unix_s), time.time(), float(start_s), float(rate),
                                    float(end_s)))
        os.replace(tmp, path)
        super().__init__(path, _writable=True)
        self.paused_wall_s = 0.0             # wall seconds spent at rate 0 so far
        self._paused_since: float | None = time.monotonic() if rate == 0 else None

    def set_rate(self, rate: float) -> float:
        """Re-anchor at the current simulated time and run at ``rate`` from now; returns that simulated time."""
        if not 0.0 <= rate <= 100.0:
            raise ParameterError(f"clock rate {rate} not in [0, 100]")
        epoch, wall0, sim0, old, end = self._read()
        wall = time.time()
        t_sim = min(end, sim0 + max(0.0, wall - wall0) * old)
        if old == 0 and rate > 0 and self._paused_since is not None:
            self.paused_wall_s += time.monotonic() - self._paused_since
            self._paused_since = None
        elif old > 0 and rate == 0:
            self._paused_since = time.monotonic()
        seq = struct.unpack_from("<Q", self._map, 8)[0]
        struct.pack_into("<Q", self._map, 8, seq + 1)                 # odd: readers retry
        struct.pack_into("<ddddd", self._map, 16, epoch, wall, t_sim, float(rate), end)
        struct.pack_into("<Q", self._map, 8, seq + 2)
        return t_sim


__all__ = ["CLOCK_FILE", "SimClock", "SimClockError", "SimClockWriter"]
