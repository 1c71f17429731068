"""What a repair of a rosbag2 recording found and did (:class:`RepairReport`), and the read-back check that every
repair of :mod:`wiros.csi.bag_repair` ends with (:func:`readable_messages`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from rosbags.rosbag2 import Reader

from wiros.csi.errors import CaptureError


@dataclass(frozen=True)
class RepairReport:
    """What :func:`wiros.csi.bag_repair.reindex` found and did.

    ``messages``: messages readable after the repair (all of them when the recording was intact).
    ``bytes_truncated``: bytes of the storage file's cut-off tail that were dropped (0 when nothing was cut).
    ``actions``: what was done, in order; empty when the recording was intact and left untouched.
    """

    path: Path
    storage: str
    messages: int
    bytes_truncated: int = 0
    actions: tuple[str, ...] = ()

    @property
    def changed(self) -> bool:
        return bool(self.actions)

    def describe(self) -> str:
        """One line for the command line."""
        done = "; ".join(self.actions) if self.actions else "intact, left untouched"
        return f"{self.path}: {self.storage}: {done}; {self.messages} messages readable"


def readable_messages(path: Path) -> int:
    """Messages of a rosbag2 storage file or directory, counted by reading every one back with rosbags."""
    try:
        with Reader(path) as reader:
            return sum(1 for _ in reader.messages())
    except Exception as exc:  # rosbags, sqlite and codec errors have no common base
        raise CaptureError(path, f"does not read back: {type(exc).__name__}: {exc}") from exc


__all__ = ["RepairReport", "readable_messages"]
