"""One entry point for recorded CSI: nexmon pcap/pcapng captures, rosbag2 / ROS 1 bags of ``rf_msgs/Wifi`` and the
frame-mode ``.npz`` that ``wiros decode`` writes.

Receiver ids: a nexmon datagram's source address names its router, but the firmware sends every datagram from the
fixed 10.10.10.10, so captures of several routers all look alike; ``rx_id`` overrides the receiver id of every
frame read (pcap, bag or npz)."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from wiros.csi.errors import CaptureError
from wiros.csi.frames import Frame, assemble
from wiros.csi.nexmon_batch import decode_batch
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
    datagrams = sorted((d for batch in batches.values() for d in batch), key=lambda d: d.t)
    stats.datagrams += len(datagrams)
    for frame in assemble(datagrams, timeout_s=timeout_s, rx_id=rx_id or ""):
        stats.frames += 1
        yield frame


NPZ_FIELDS = ("csi", "valid", "mac", "seq", "chan", "bw", "rssi", "t")


def iter_npz_frames(path: str | Path, rx_id: str | None = None) -> Iterator[Frame]:
    """Frames of a frame-mode ``wiros decode`` archive (csi (N, nfft, 4, 4), valid, mac, seq, chan, bw, rssi, t)."""
    import numpy as np

    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: np.asarray(z[k]) for k in z.files}
    except (OSError, ValueError, EOFError) as exc:
        raise CaptureError(path, f"not a readable .npz: {exc}") from None
    missing = [k for k in NPZ_FIELDS if k not in data]
    if missing:
        raise CaptureError(path, f"not a frame-mode wiros decode archive (missing {missing}; a --per-datagram "
                                 f"archive holds datagrams, not frames)")
    csi, n = data["csi"], len(data["csi"])
    if csi.ndim != 4 or csi.shape[2:] != (4, 4) or any(len(data[k]) != n for k in NPZ_FIELDS):
        raise CaptureError(path, f"inconsistent arrays (csi {csi.shape})")
    rx = data.get("rx_id", np.full(n, ""))
    chanspec = data.get("chanspec", np.zeros(n, int))
    chip = data.get("chip", np.full(n, "4366c0"))
    for i in range(n):
        rssi = float(data["rssi"][i])
        yield Frame(np.array(csi[i], dtype=complex), np.array(data["valid"][i], bool), str(data["mac"][i]).lower(),
                    int(data["seq"][i]), int(data["chan"][i]), int(data["bw"][i]),
                    None if not np.isfinite(rssi) else int(rssi), float(data["t"][i]),
                    rx_id if rx_id is not None else str(rx[i]), int(chanspec[i]), str(chip[i]),
                    n_datagrams=int(np.asarray(data["valid"][i]).sum()))


def iter_frames(path: str | Path, rx_id: str | None = None, **kwargs) -> Iterator[Frame]:
    """Frames of any supported recording: pcap/pcapng (decoded here), a bag (``wiros.csi.bag``) or a frame-mode
    ``wiros decode`` .npz. ``rx_id``: the receiver id of every frame (default: from the recording)."""
    path = Path(path)
    if not path.exists():
        raise CaptureError(path, "file not found")
    if is_pcap(path):
        yield from iter_pcap_frames(path, rx_id=rx_id, **kwargs)
        return
    if path.suffix.lower() == ".npz":
        yield from iter_npz_frames(path, rx_id)
        return
    from wiros.csi import bag  # rosbags is imported only for bags

    for frame in bag.read_frames(path):
        if rx_id is not None:
            frame.rx_id = rx_id
        yield frame
