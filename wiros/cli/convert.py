"""``wiros convert CAPTURE.pcap OUT.mcap``: decode a nexmon capture into a rosbag2 recording of rf_msgs/Wifi."""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

from typing import TYPE_CHECKING

from wiros.csi.chips import CHIPS

if TYPE_CHECKING:
    from wiros.csi.nexmon import Datagram

_PROGRESS_MIN_DATAGRAMS = 5000  # below this a progress bar is only noise


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("convert", help="convert a nexmon pcap/pcapng capture to a rosbag2 (rf_msgs/Wifi)",
                              description="Decode the nexmon CSI datagrams of CAPTURE, assemble frames and record "
                                          "them as rf_msgs/msg/Wifi. OUT ending in .mcap/.db3 is a single storage "
                                          "file, any other OUT a rosbag2 directory.")
    p.add_argument("capture", type=Path, help="pcap or pcapng capture of nexmon UDP datagrams")
    p.add_argument("out", type=Path, help="output recording (.mcap, .db3 or directory)")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), default=None,
                   help="storage plugin (default: from OUT's suffix, else mcap)")
    p.add_argument("--chip", choices=CHIPS, default=None, help="override the chip id in the datagram headers")
    p.add_argument("--topic", default="/csi", help="topic to record on (default: %(default)s)")
    p.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    p.add_argument("--rx-id", default=None, help="receiver id (Wifi rx_id) of every message (default: the datagram "
                                                 "source, which nexmon fixes at 10.10.10.10 on every router)")
    p.set_defaults(func=run)


def _datagrams(capture: Path, chip: str | None, drops: Counter) -> Iterator[Datagram]:
    from tqdm import tqdm

    from wiros.csi.errors import DecodeError
    from wiros.csi.nexmon import decode_datagram
    from wiros.csi.pcap import read_udp

    records = read_udp(capture)
    n = len(records)
    bar = tqdm(total=n, unit="dgram", desc="decoding", file=sys.stderr, disable=None if n >= _PROGRESS_MIN_DATAGRAMS
               else True)
    try:
        for t, src, payload in zip(records.t, records.src, records.payloads):
            bar.update(1)
            try:
                yield decode_datagram(payload, chip=chip, t=float(t), src=src)
            except DecodeError as exc:
                drops[exc.reason] += 1
    finally:
        bar.close()


def run(args: argparse.Namespace) -> int:
    from wiros.csi.bag import write_frames
    from wiros.csi.frames import assemble

    drops: Counter = Counter()
    decoded = 0

    def counted() -> Iterator[Datagram]:
        nonlocal decoded
        for d in _datagrams(args.capture, args.chip, drops):
            decoded += 1
            yield d

    n_frames = write_frames(args.out, assemble(counted(), rx_id=args.rx_id or ""), topic=args.topic,
                            storage=args.storage, overwrite=args.force)
    print(f"{args.capture}: {decoded} datagrams -> {n_frames} frames on {args.topic} in {args.out}")
    if drops:
        detail = ", ".join(f"{reason}={count}" for reason, count in sorted(drops.items()))
        print(f"dropped {sum(drops.values())} bad datagrams: {detail}", file=sys.stderr)
    if n_frames == 0:
        print(f"error: {args.capture} holds no decodable nexmon CSI", file=sys.stderr)
        return 2
    return 0
