"""``wiros bag reindex PATH...`` and ``wiros bag info PATH``: recover and inspect rosbag2 recordings."""

from __future__ import annotations

import argparse
import sys
from datetime import datetime, timezone
from pathlib import Path

from wiros.errors import WirosError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("bag", help="recover (reindex) or inspect rosbag2 recordings",
                              description="Tools for recordings of rf_msgs/Wifi (rosbag2 directory, .mcap, .db3).")
    sub = p.add_subparsers(dest="bag_command", metavar="ACTION", required=True)
    r = sub.add_parser("reindex", help="make recordings cut off by a killed writer readable again",
                       description="Recover the written part of recordings whose writer died: an .mcap without "
                                   "footer gets a new summary, a .db3 with a left-over journal is rolled back, a "
                                   "rosbag2 directory without metadata.yaml gets one. Intact recordings are left "
                                   "untouched. Run it only once the writer has stopped.")
    r.add_argument("paths", type=Path, nargs="+", metavar="PATH", help="rosbag2 directory, .mcap or .db3")
    r.set_defaults(func=run_reindex)
    i = sub.add_parser("info", help="topics, message counts and time span of a recording")
    i.add_argument("path", type=Path, metavar="PATH", help="rosbag2 directory, .mcap, .db3 or ROS 1 .bag")
    i.set_defaults(func=run_info)


def run_reindex(args: argparse.Namespace) -> int:
    from wiros.csi.bag_repair import reindex

    failed = 0
    for path in args.paths:
        try:
            report = reindex(path)
        except WirosError as exc:
            print(f"wiros bag reindex: error: {exc}", file=sys.stderr)
            failed += 1
            continue
        print(report.describe())
        if report.messages == 0:
            print(f"warning: {path}: no messages recovered", file=sys.stderr)
    return 1 if failed else 0


def _stamp(t_ns: int | None) -> str:
    if t_ns is None:
        return "-"
    utc = datetime.fromtimestamp(t_ns / 1e9, tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f UTC")
    return f"{t_ns / 1e9:.6f} s ({utc})"


def run_info(args: argparse.Namespace) -> int:
    from wiros.csi.bag import bag_info

    info = bag_info(args.path)
    print(f"path:     {info.path} ({info.kind})")
    print(f"messages: {info.messages}")
    print(f"start:    {_stamp(info.start_ns)}")
    print(f"end:      {_stamp(info.end_ns)}")
    print(f"duration: {info.duration_s:.3f} s")
    width = max((len(t.topic) for t in info.topics), default=0)
    for t in info.topics:
        print(f"topic:    {t.topic:<{width}}  {t.msgtype}  {t.messages} messages")
    if not info.topics:
        print("topic:    none")
    return 0
