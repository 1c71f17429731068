"""One entry point for recorded CSI: nexmon pcap/pcapng captures and rosbag2 / ROS 1 bags of ``rf_msgs/Wifi``."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from wiros.csi.errors import CaptureError
from wiros.csi.frames import Frame, FrameAssembler
from wiros.csi.nexmon import decode_batch
from wiros.csi.pcap import read_udp

PCAP_SUFFIXES = (".pcap", ".pcapng", ".cap")


@dataclass
class CaptureStats:
    """What happened while reading a capture: datagrams decoded, frames emitted, drops by reason."""

    datagrams: int = 0
    frames: int = 0
    drops: Counter = field(default_factory=Counter)


def is_pcap(path: str | Path) -> bool:
    return Path(path).suffix.lower() in PCAP_SUFFIXES


def iter_pcap_frames(path: str | Path, *, chip: str | None = None, autoscale: bool = False,
                     timeout_s: float = 0.05, rx_id: str | None = None,
                     stats: CaptureStats | None = None) -> Iterator[Frame]:
    """Frames of a nexmon capture, in arrival order. ``rx_id`` defaults to each datagram's source IP."""
    stats = stats if stats is not None else CaptureStats()
    records = read_udp(path)
    batches, drops = decode_batch(records, chip=chip, autoscale=autoscale)
    stats.drops.update(drops)
    if records.skipped:
        stats.drops["not_nexmon_udp"] += records.skipped
    assembler = FrameAssembler(timeout_s=timeout_s, rx_id=rx_id or "")
    datagrams = sorted((d for batch in batches.values() for d in batch), key=lambda d: d.t)
    stats.datagrams += len(datagrams)
    for d in datagrams:
        for frame in assembler.poll(d.t) + assembler.push(d):
            stats.frames += 1
            yield frame
    for frame in assembler.flush():
        stats.frames += 1
        yield frame


def iter_frames(path: str | Path, **kwargs) -> Iterator[Frame]:
    """Frames of any supported recording: pcap/pcapng (decoded here) or a bag (``wiros.csi.bag``)."""
    path = Path(path)
    if not path.exists():
        raise CaptureError(path, "file not found")
    if is_pcap(path):
        yield from iter_pcap_frames(path, **kwargs)
        return
    from wiros.csi import bag  # rosbags is imported only for bags

    yield from bag.read_frames(path)
