"""``wiros view [BAG] [--port P] [--scene SCENE]``: a live view of the running stack in a web browser.

Serves a page on 127.0.0.1 (no internet needed) that draws the floor plan and ground truth of a simulated scene,
odometry, the SLAM path and its APs with 2-sigma ellipses, the localizer's fixes, the IoT devices with their
ellipses, the current bearing rays of each router, the latest profile images and each router's counters. Without
BAG it subscribes to the ROS 2 graph (the same topics as the demo recorder); with BAG it plays the recording. See
docs/view.md.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("view", help="a live view of the stack in a web browser (or of a recorded bag)",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("bag", nargs="?", type=Path, help="rosbag2 directory, .mcap, .db3 or ROS 1 .bag to play "
                   "(default: the live ROS 2 topics)")
    p.add_argument("--port", type=int, default=8766, help="TCP port of the page (default: 8766; 0: any free one)")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default: 127.0.0.1, this machine only)")
    p.add_argument("--scene", help="simulated scene (name or YAML) whose floor plan and ground truth to draw")
    p.add_argument("--seed", type=int, default=0, help="the simulation's seed, for the ground truth (default: 0)")
    p.add_argument("--epoch", type=float, help="unix time of simulated time 0 in the message stamps")
    p.add_argument("--registry", type=Path, help="a demo run's registry directory, to read the epoch from")
    p.add_argument("--kidnap", help=argparse.SUPPRESS)      # ROBOT,AT_S,SHIFT_S: the demo's teleport, for the truth
    p.add_argument("--rate", type=float, default=1.0,
                   help="bag playback speed, times the recorded speed (default: 1; 0: as fast as possible)")
    p.add_argument("--update-hz", type=float, default=4.0, help="page updates per second (default: 4)")
    p.add_argument("--exit-at-end", action="store_true", help="with BAG: exit when the bag has played")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from wiros.errors import ParameterError
    from wiros.view.app import ViewOptions, check_port, run_view

    if not (math.isfinite(args.rate) and args.rate >= 0):
        raise ParameterError(f"--rate must be >= 0, got {args.rate}")
    if not (math.isfinite(args.update_hz) and 0.2 <= args.update_hz <= 30):
        raise ParameterError(f"--update-hz must be in [0.2, 30], got {args.update_hz}")
    return run_view(ViewOptions(bag=args.bag, host=args.host, port=check_port(args.port), scene=args.scene,
                                seed=args.seed, epoch_s=args.epoch, registry=args.registry, kidnap=args.kidnap,
                                rate=args.rate, push_hz=args.update_hz, exit_at_end=args.exit_at_end))
